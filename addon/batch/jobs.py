"""The jobs of a batch and the JSON report that records each one, which is what makes a batch resumable.

One input (a video, an image file, or a folder of images) is one ``BatchJob``: its ``CaptureSettings`` with the
output ``OUT_DIR/<name>.<format>``, and the hash of every setting that changes the result. Beside each output a
report ``OUT_DIR/<name>.report.json`` records the outcome (``JobReport``: frames, fps, mean confidence, lost-track
frames, warnings, error, seconds) with the source hash and settings hash it was made from; an input whose report
says ``ok`` with both hashes matching, and whose output exists, is skipped by the next run.

The output is written (atomically) before its report, so a run killed in between leaves an output without a
matching report, and the next run redoes it; a report never vouches for a missing or partial output.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ..core.assets import HAND_MODEL, IKNET_MODEL, asset_path
from ..core.atomic import replacing
from ..core.errors import HandMocapError
from ..inference.frame_source import VIDEO_SUFFIXES, folder_images, is_hidden
from ..inference.pipeline import CaptureSettings

FORMATS: tuple[str, ...] = ("npz", "blend", "fbx", "bvh")
REPORT_SUFFIX = ".report.json"
# Settings that do not change the result: where it goes, and how fast it is computed.
_NOT_IN_RESULT: tuple[str, ...] = ("input", "output", "overlay", "threads", "provider", "detnet", "iknet", "hand_model")
_CHUNK = 1 << 20


class BatchError(HandMocapError, ValueError):
    """The batch as a whole cannot start: no inputs, clashing output names, an unreachable scheduler."""


@dataclass(frozen=True)
class BatchJob:
    """One input of a batch.

    Attributes:
        settings: the capture's settings, ``input`` and ``output`` set (``output`` in the batch's folder).
        settings_hash: sha256 (hex) of ``settings_fingerprint``: equal hashes give equal outputs from equal sources.
        fingerprint: the settings the hash covers, as the report records them.
        root_motion: Blender formats: key the wrist's camera-space position too.
    """

    settings: CaptureSettings
    settings_hash: str
    fingerprint: dict[str, object]
    root_motion: bool = False

    @property
    def input(self) -> Path:
        return Path(self.settings.input)

    @property
    def output(self) -> Path:
        assert self.settings.output is not None
        return Path(self.settings.output)

    @property
    def report_path(self) -> Path:
        """``OUT_DIR/<name>.report.json`` beside the output."""
        return self.output.with_name(self.output.stem + REPORT_SUFFIX)


@dataclass(frozen=True)
class JobReport:
    """What one job did, as saved in its ``.report.json``.

    Attributes:
        input, output: the paths, as given.
        status: ``"ok"`` or ``"error"``.
        source_hash: sha256 (hex) of the input (``source_hash``); ``""`` when it could not be read.
        settings_hash, settings: as in ``BatchJob``.
        frames: frames in the result (0 on error).
        fps: the result's frame rate (0 on error).
        hand: ``"right"`` or ``"left"``, ``"right,left"`` for both hands (``""`` on error; ``--hand both`` that
            found one hand names it alone).
        mean_confidence: DetNet's joint confidence averaged over every frame and joint, in [0, 1] (two hands: over
            each hand's frames in view).
        lost_track_frames: frames whose mean joint confidence is below the tracker's ``min_confidence`` (the frames
            it counts as lost; unreadable frames, with zero confidence, among them); two hands: frames where neither
            is in view.
        absent_frames: per hand captured, the frames it is not in view (``CaptureResult.presence``).
        warnings: the capture's warnings (skipped frames, a missing frame rate), one line each.
        error: the one-line error of a failed job (``""`` when ``ok``).
        seconds: wall time of the job on its worker (hashing, capture and writing).
        worker: the Dask worker's address (``""`` outside a worker).
    """

    input: str
    output: str
    status: str
    source_hash: str
    settings_hash: str
    settings: dict[str, object] = field(default_factory=dict)
    frames: int = 0
    fps: float = 0.0
    hand: str = ""
    mean_confidence: float = 0.0
    lost_track_frames: int = 0
    absent_frames: dict[str, int] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    error: str = ""
    seconds: float = 0.0
    worker: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @classmethod
    def failure(cls, job: BatchJob, error: str, source: str = "", **details: object) -> JobReport:
        """The report of a job that failed with the one-line ``error`` (``details``: warnings, seconds, worker)."""
        return cls(
            str(job.input), str(job.output), "error", source, job.settings_hash, job.fingerprint, error=error, **details
        )

    def save(self, path: Path) -> None:
        """Write the report as JSON, atomically: a temporary file in the same folder (created with the umask's
        permissions, as the outputs are), then a rename over ``path``."""
        text = json.dumps(dataclasses.asdict(self), indent=2, ensure_ascii=False) + "\n"
        with replacing(path) as temporary:
            temporary.write_text(text, encoding="utf-8")

    @classmethod
    def load(cls, path: Path) -> JobReport | None:
        """The report at ``path``; ``None`` when there is none or it is not a report of this version."""
        try:
            values = json.loads(path.read_text(encoding="utf-8"))
            values["warnings"] = tuple(values.get("warnings", ()))
            return cls(**values)
        except (OSError, ValueError, TypeError):
            return None

    def matches(self, job: BatchJob, source: str) -> bool:
        """Whether this report vouches for ``job``'s output: ``ok``, same hashes, and the output is there."""
        return (
            self.ok and self.source_hash == source and self.settings_hash == job.settings_hash and job.output.is_file()
        )


@dataclass(frozen=True)
class JobResult:
    """A task's answer to the client: the job's report, and whether it was skipped (done by an earlier run)."""

    report: JobReport
    skipped: bool = False


def collect_inputs(paths: Sequence[Path]) -> list[Path]:
    """The inputs named on the command line, folders of footage expanded one level.

    A folder that holds images is one input (an image sequence); any other folder stands for the videos and
    image folders directly inside it, in name order (hidden ones, ``.name``, left out). Files are taken as they
    are (a missing or unreadable one fails as its own job).

    Raises:
        BatchError: a folder holds neither images nor videos nor image folders.
    """
    inputs: list[Path] = []
    for path in map(Path, paths):
        if not path.is_dir() or _holds_images(path):
            inputs.append(path)
            continue
        found = [entry for entry in sorted(path.iterdir()) if not is_hidden(entry) and _is_footage(entry)]
        if not found:
            raise BatchError(f"{path}: folder holds no images, videos ({', '.join(VIDEO_SUFFIXES)}) or image folders")
        inputs.extend(found)
    return inputs


def plan_jobs(
    inputs: Sequence[Path], out_dir: Path, fmt: str, template: CaptureSettings, root_motion: bool = False
) -> list[BatchJob]:
    """One job per input, writing ``out_dir/<name>.<fmt>`` (``<name>``: a file's stem, a folder's name).

    Args:
        inputs: the expanded inputs (``collect_inputs``).
        out_dir: an existing folder.
        fmt: one of ``FORMATS``.
        template: the capture settings every job shares (its ``input`` and ``output`` are replaced).
        root_motion: Blender formats: key the wrist position.

    Raises:
        BatchError: two inputs would write the same output.
        FileNotFoundError: a model file the settings name is missing.
    """
    if fmt not in FORMATS:
        raise BatchError(f"format {fmt!r}: expected one of {', '.join(FORMATS)}")
    fingerprint = settings_fingerprint(template, fmt, root_motion)
    digest = hashlib.sha256(json.dumps(fingerprint, sort_keys=True).encode()).hexdigest()
    jobs: list[BatchJob] = []
    claimed: dict[Path, Path] = {}
    for source in inputs:
        output = out_dir / f"{source.name if source.is_dir() else source.stem}.{fmt}"
        if output in claimed:
            raise BatchError(
                f"{claimed[output]} and {source} would both write {output}; rename one or batch them apart"
            )
        claimed[output] = source
        settings = dataclasses.replace(template, input=source, output=output, overlay=None)
        jobs.append(BatchJob(settings, digest, fingerprint, root_motion))
    return jobs


def settings_fingerprint(settings: CaptureSettings, fmt: str, root_motion: bool) -> dict[str, object]:
    """Everything that changes an output: the capture settings (not paths, threads or provider), the sha256 of
    each model file (so a new model invalidates old outputs), the format and root motion; JSON-serialisable."""
    values = dataclasses.asdict(settings)
    for name in _NOT_IN_RESULT:
        values.pop(name)
    if settings.detnet:
        values.pop("precision")  # the file's hash below says which DetNet read the footage
    values["models"] = {
        "detnet": file_hash(settings.detnet_file()),
        "iknet": file_hash(settings.iknet or asset_path(IKNET_MODEL)),
        "hand_model": file_hash(settings.hand_model or asset_path(HAND_MODEL)),
    }
    values["format"] = fmt
    values["root_motion"] = root_motion
    return json.loads(json.dumps(values))


def source_hash(path: Path) -> str:
    """sha256 (hex) of an input: a file's bytes; for an image folder, each image's name, size and bytes in name
    order (the files the frame source reads; other files in the folder do not count).

    Raises:
        OSError: the input cannot be read.
    """
    path = Path(path)
    if not path.is_dir():
        return file_hash(path)
    digest = hashlib.sha256()
    for image in sorted(folder_images(path)):
        digest.update(f"{image.name}\0{image.stat().st_size}\0".encode())
        for chunk in _chunks(image):
            digest.update(chunk)
    return digest.hexdigest()


def file_hash(path: Path) -> str:
    """sha256 (hex) of a file's bytes, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    for chunk in _chunks(Path(path)):
        digest.update(chunk)
    return digest.hexdigest()


def _chunks(path: Path) -> Iterator[bytes]:
    with path.open("rb") as file:
        while chunk := file.read(_CHUNK):
            yield chunk


def _is_footage(entry: Path) -> bool:
    """A video file, or a folder that holds images."""
    return (entry.is_file() and entry.suffix.lower() in VIDEO_SUFFIXES) or (entry.is_dir() and _holds_images(entry))


def _holds_images(folder: Path) -> bool:
    return bool(folder_images(folder))
