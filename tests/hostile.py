"""Tools of the hostile-input corpus (``test_hostile_inputs.py``): a command run in a child process with its peak
memory, the one-line verdict on what it printed, snapshots of the files around it, and full or read-only folders.

Peak memory is measured in a fresh wrapper process: it runs the command as its only child and reads
``getrusage(RUSAGE_CHILDREN).ru_maxrss`` after it (the largest resident size of that child and its own waited-for
children), so that no earlier command of the test session counts.

A full disk is made two ways, each case running under both: a small tmpfs filled up, mounted on the test's own
folder and unmounted after it (where the tests run as root and ``mount`` works, as here), and, everywhere, a
file-size limit (``RLIMIT_FSIZE``) set in the child, under which a write past the limit fails with ``EFBIG`` as a
full disk fails with ``ENOSPC`` (the layer the code under test sees: a failed ``write``). A read-only folder is a
tmpfs remounted read-only, or, for a user other than root (whom permissions do not stop), a folder without write
permission.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

PEAK_MB = 500.0
"""The bound on every command's peak resident memory in the corpus (a capture's own is about 215 MB, Blender's
output about 290 MB)."""

_WRAPPER = """
import json, resource, subprocess, sys
limit, pid_file, result_file, *command = sys.argv[1:]

def limit_file_size():
    if int(limit):
        resource.setrlimit(resource.RLIMIT_FSIZE, (int(limit), int(limit)))

child = subprocess.Popen(command, preexec_fn=limit_file_size)
open(pid_file, "w").write(str(child.pid))
status = child.wait()
peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
open(result_file, "w").write(json.dumps({"status": status, "peak_kb": peak_kb}))
"""

LOG_PREFIXES = ("INFO: ", "WARNING: ", "ERROR: ")


@dataclass(frozen=True)
class Outcome:
    """What a command did: exit status (negative: killed by that signal), its stderr lines, stdout, peak memory."""

    status: int
    lines: list[str]
    stdout: str
    peak_mb: float


def run(
    *args: str | os.PathLike,
    module: str = "addon.cli",
    file_size_limit: int = 0,
    timeout: float = 300.0,
    signal_when: tuple[int, Callable[[int], bool]] | None = None,
) -> Outcome:
    """``python -m module args`` from the checkout, in a child of a fresh wrapper process.

    Args:
        file_size_limit: bytes; when not 0, the child's ``RLIMIT_FSIZE`` (its writes past it fail).
        signal_when: ``(signal, condition)``: ``condition(child's pid)`` is polled every 5 ms and the signal sent to
            the child once it holds.
    """
    with tempfile.TemporaryDirectory(prefix="hostile-") as scratch:
        folder = Path(scratch)
        command = [sys.executable, "-m", module, *map(str, args)]
        wrapper_args = [str(file_size_limit), str(folder / "pid"), str(folder / "result"), *command]
        with open(folder / "out", "wb") as out, open(folder / "err", "wb") as err:
            wrapper = subprocess.Popen(
                [sys.executable, "-c", _WRAPPER, *wrapper_args], stdout=out, stderr=err, cwd=REPO
            )
            if signal_when is not None:
                _signal_when(wrapper, folder / "pid", *signal_when, deadline=time.monotonic() + timeout)
            wrapper.wait(timeout=timeout)
        result = json.loads((folder / "result").read_text())
        lines = (folder / "err").read_text(encoding="utf-8", errors="replace").splitlines()
        stdout = (folder / "out").read_text(encoding="utf-8", errors="replace")
    return Outcome(result["status"], lines, stdout, result["peak_kb"] / 1024.0)


def _signal_when(
    wrapper: subprocess.Popen, pid_file: Path, signal: int, condition: Callable[[int], bool], deadline: float
) -> None:
    while wrapper.poll() is None and time.monotonic() < deadline:
        pid = int(pid_file.read_text()) if pid_file.is_file() and pid_file.read_text() else 0
        if pid and condition(pid):
            os.kill(pid, signal)
            return
        time.sleep(0.005)
    raise AssertionError("the command ended before the moment to signal it came")


def assert_clean(outcome: Outcome, also: tuple[str, ...] = ()) -> None:
    """Every stderr line is one of our log's (or starts with one of ``also``): no traceback, no library's notes;
    and the peak memory stayed under ``PEAK_MB``."""
    strays = [line for line in outcome.lines if not line.startswith(LOG_PREFIXES + also)]
    assert not strays, outcome.lines
    assert outcome.peak_mb < PEAK_MB, f"peak {outcome.peak_mb:.0f} MB"


def assert_refused(outcome: Outcome, *fragments: str, status: int = 1, also: tuple[str, ...] = ()) -> str:
    """A non-zero exit (``status``) with exactly one error line, holding every fragment (the file and the problem);
    ``assert_clean`` besides. Returns the error line."""
    errors = [line for line in outcome.lines if line.startswith("ERROR: ")]
    assert outcome.status == status and len(errors) == 1, (outcome.status, outcome.lines)
    assert all(fragment in errors[0] for fragment in fragments), (fragments, errors[0])
    assert_clean(outcome, also)
    return errors[0]


def snapshot(*folders: Path) -> dict[Path, str]:
    """sha256 of every file under ``folders`` (hidden ones included), by path."""
    return {
        path: hashlib.sha256(path.read_bytes()).hexdigest()
        for folder in folders
        for path in sorted(folder.rglob("*"))
        if path.is_file()
    }


@contextlib.contextmanager
def tmpfs(folder: Path, size: int) -> Iterator[bool]:
    """A tmpfs of ``size`` bytes mounted on ``folder`` (made here) for the block, unmounted after it; yields
    whether it could be mounted (root, and a ``mount`` that works here)."""
    folder.mkdir(parents=True, exist_ok=True)
    mounted = os.geteuid() == 0 and _mount("-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder))
    try:
        yield mounted
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(folder)], check=False, capture_output=True)


def remount_read_only(folder: Path) -> bool:
    """Make the tmpfs on ``folder`` read-only; whether it worked."""
    return _mount("-o", "remount,ro", str(folder))


def _mount(*args: str) -> bool:
    try:
        return subprocess.run(["mount", *args], check=False, capture_output=True).returncode == 0
    except FileNotFoundError:
        return False


def fill(folder: Path, free: int) -> None:
    """Fill the file system of ``folder`` until ``free`` bytes are left (a filler file, written until it is full,
    then cut back)."""
    filler = folder / "filler"
    with open(filler, "wb", buffering=0) as file, contextlib.suppress(OSError):
        while file.write(b"\0" * 65536):
            pass
    size = filler.stat().st_size
    os.truncate(filler, max(0, size - free))
