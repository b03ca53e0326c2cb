"""The hostile-input corpus of issue 40: every case of the reliability audit, built on the fly and run through the
command lines in a child process (``tests/hostile.py``).

Each case asserts what the audit asked for: a non-zero exit, exactly one error line naming the file and the
problem, no traceback nor any other library's notes, a peak memory under ``hostile.PEAK_MB`` (500 MB), and every
earlier file byte-identical with no temporary file left beside it. The full-disk cases run twice: on a filled tmpfs
where this machine lets the tests mount one, and under a file-size limit everywhere (``hostile`` module docstring).
"""

from __future__ import annotations

import os
import signal
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import numpy_helper

from addon.core.assets import asset_path
from addon.core.capture_result import CaptureResult
from tests import bombs
from tests.hostile import assert_clean, assert_refused, fill, remount_read_only, run, snapshot, tmpfs
from tests.media import synthetic_frames, write_image_folder, write_variable_rate_video, write_video

CAPTURE = ("--crop", "full", "--threads", "1", "--crop-views", "1")


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    """Ten 320 × 240 frames as an mp4 (its capture's .npz takes 18 kB, its preview 41 kB, .bvh 7 kB, .fbx and
    .blend over 400 kB: the full-disk cases leave room between them)."""
    return write_video(tmp_path_factory.mktemp("footage") / "clip.mp4", synthetic_frames(10, size=(320, 240)))


@pytest.fixture(scope="module")
def earlier(tmp_path_factory, clip) -> dict[str, bytes]:
    """The bytes of an earlier capture of ``clip``: its ``take.npz`` and ``prev.mp4``."""
    folder = tmp_path_factory.mktemp("earlier")
    outcome = run("capture", clip, "-o", folder / "take.npz", "--overlay", folder / "prev.mp4", *CAPTURE)
    assert outcome.status == 0, outcome.lines
    return {name: (folder / name).read_bytes() for name in ("take.npz", "prev.mp4")}


def place(folder: Path, earlier: dict[str, bytes], *names: str) -> None:
    """Put the earlier capture's files ``names`` in ``folder``."""
    for name in names:
        (folder / name).write_bytes(earlier[name])


@dataclass(frozen=True)
class Disk:
    """A folder whose disk is full but for ``free`` bytes: ``limit`` is the file-size limit to run the command
    under (0 on a filled tmpfs)."""

    folder: Path
    limit: int


@pytest.fixture(params=["tmpfs", "file-size-limit"])
def full_disk(request, tmp_path):
    """``make(free, files)``: a ``Disk`` holding ``files`` (name → bytes) with ``free`` bytes left (a multiple of
    tmpfs's 4 kB pages; see the module docstring)."""
    with tmpfs(tmp_path / "full", 4 << 20) as mounted:
        if request.param == "tmpfs" and not mounted:
            pytest.skip("no tmpfs can be mounted here (needs root and a mount that works)")

        def make(free: int, files: dict[str, bytes] | None = None) -> Disk:
            for name, data in (files or {}).items():
                (tmp_path / "full" / name).write_bytes(data)
            if request.param == "tmpfs":
                fill(tmp_path / "full", free)
                return Disk(tmp_path / "full", 0)
            return Disk(tmp_path / "full", free)

        yield make


@pytest.fixture
def read_only(tmp_path):
    """A read-only folder (a tmpfs remounted read-only; for a user other than root, a folder without write
    permission)."""
    folder = tmp_path / "locked"
    with tmpfs(folder, 1 << 20) as mounted:
        if mounted and remount_read_only(folder):
            yield folder
        elif not mounted and os.geteuid() != 0:
            folder.chmod(0o555)
            yield folder
            folder.chmod(0o755)
        else:
            pytest.skip("root here, and no read-only mount can be made")


# Data loss


def test_a_preview_into_a_read_only_folder_keeps_the_earlier_result(tmp_path, clip, earlier, read_only):
    place(tmp_path, earlier, "take.npz")
    before = snapshot(tmp_path)
    outcome = run("capture", clip, "-o", tmp_path / "take.npz", "--overlay", read_only / "p.mp4", *CAPTURE)
    assert_refused(outcome, f"{read_only / 'p.mp4'}: folder {read_only} is not writable (Read-only file system)")
    assert snapshot(tmp_path) == before


def test_a_preview_that_fails_after_the_capture_keeps_the_earlier_result(tmp_path, clip, earlier, full_disk):
    disk = full_disk(28 << 10)  # the new take.npz (18 kB) fits, the preview (41 kB) does not
    place(tmp_path, earlier, "take.npz")
    before = snapshot(tmp_path)
    preview = disk.folder / "prev.mp4"
    outcome = run(
        "capture", clip, "-o", tmp_path / "take.npz", "--overlay", preview, *CAPTURE, file_size_limit=disk.limit
    )
    assert_refused(outcome, f"{preview}: ", "does not play back whole")
    assert snapshot(tmp_path) == before and not preview.exists()


def test_a_blender_output_that_fails_keeps_the_earlier_preview(tmp_path, clip, earlier, full_disk):
    disk = full_disk(256 << 10)  # the new preview (41 kB) fits, the .blend (424 kB) does not
    place(tmp_path, earlier, "prev.mp4")
    before = snapshot(tmp_path)
    blend = disk.folder / "take.blend"
    outcome = run(
        "capture", clip, "-o", blend, "--overlay", tmp_path / "prev.mp4", *CAPTURE, file_size_limit=disk.limit
    )
    assert_refused(outcome, "take.blend: ")
    assert snapshot(tmp_path) == before and not blend.exists()


def test_a_preview_on_a_full_disk_is_not_reported_written(tmp_path, clip, full_disk):
    disk = full_disk(28 << 10)
    preview = disk.folder / "p.mp4"
    outcome = run(
        "capture", clip, "-o", tmp_path / "take.npz", "--overlay", preview, *CAPTURE, file_size_limit=disk.limit
    )
    assert_refused(outcome, f"{preview}: ")
    assert not (tmp_path / "take.npz").exists() and not preview.exists()


@pytest.mark.parametrize("suffix", [".npz", ".fbx", ".bvh"])
def test_a_result_on_a_full_disk_is_one_line_and_keeps_the_earlier_file(tmp_path, clip, earlier, full_disk, suffix):
    # ZipFile.__del__ after a failed save and Blender's exporter traces printed lines of their own.
    disk = full_disk(4 << 10, {f"take{suffix}": earlier["take.npz"][:1500]})  # an earlier file to keep as it was
    target = disk.folder / f"take{suffix}"
    before = snapshot(disk.folder)
    outcome = run("capture", clip, "-o", target, *CAPTURE, file_size_limit=disk.limit)
    assert_refused(outcome, f"take{suffix}: ")
    assert snapshot(disk.folder) == before


# Silent wrong results


def broken_model(name: str, folder: Path) -> Path:
    """A copy of the bundled ``name``.onnx (metadata kept) with a NaN in its largest weight."""
    model = onnx.load(asset_path(f"models/{name}.onnx"))
    weight = max(model.graph.initializer, key=lambda tensor: np.prod(tensor.dims))
    values = numpy_helper.to_array(weight).copy()
    values.flat[0] = np.nan
    weight.CopyFrom(numpy_helper.from_array(values, weight.name))
    path = folder / f"{name}_nan.onnx"
    onnx.save(model, path)
    return path


@pytest.mark.parametrize("name", ["iknet", "detnet"])
def test_a_model_with_nan_weights_is_refused(tmp_path, clip, name):
    model = broken_model(name, tmp_path)
    outcome = run("capture", clip, "-o", tmp_path / "take.npz", f"--{name}", model, *CAPTURE)
    assert_refused(outcome, f"{model}: output ", "is not finite")
    assert not (tmp_path / "take.npz").exists()


def test_a_variable_rate_video_is_timed_by_its_timestamps(tmp_path):
    # 16 frames at 15 fps, then 8 at 60 fps: the average rate (19 fps) would put frame 23 at 1.15 s, not 1.2 s.
    times = [index / 15 for index in range(16)] + [16 / 15 + index / 60 for index in range(1, 9)]
    video = write_variable_rate_video(tmp_path / "phone.mp4", synthetic_frames(24, size=(160, 120)), times)
    outcome = run("capture", video, "-o", tmp_path / "take.npz", *CAPTURE)
    assert outcome.status == 0 and any("phone.mp4: variable frame rate" in line for line in outcome.lines)
    assert_clean(outcome)
    result = CaptureResult.load(tmp_path / "take.npz")
    assert np.allclose(result.frame_time, times, atol=1e-3) and np.allclose(result.times, times, atol=1e-3)


# Memory bombs


@pytest.mark.parametrize(
    ("name", "build"),
    [
        ("grey_25000.png", lambda path: bombs.blank_png(path, 25_000, 25_000)),
        ("rgba_32000.png", lambda path: bombs.blank_png(path, 32_000, 32_000, channels=4)),
        ("grey_40000.png", lambda path: bombs.blank_png(path, 40_000, 40_000)),
        ("declared_30000.jpg", lambda path: bombs.declared_jpeg(path, 30_000, 30_000)),
        ("declared_30000.tif", lambda path: bombs.declared_tiff(path, 30_000, 30_000)),
    ],
)
def test_an_image_declaring_a_huge_frame_is_refused_from_its_header(tmp_path, name, build):
    image = build(tmp_path / name)
    assert image.stat().st_size < 8 << 20
    outcome = run("capture", image, "-o", tmp_path / "take.npz", *CAPTURE)
    assert_refused(outcome, f"{image}: ", "megapixel limit")


def test_a_huge_image_in_a_folder_is_refused_too(tmp_path):
    folder = write_image_folder(tmp_path / "shots", synthetic_frames(2, size=(64, 48)))
    bombs.blank_png(folder / "frame2.png", 25_000, 25_000)
    assert_refused(run("capture", folder, "-o", tmp_path / "take.npz", *CAPTURE), "frame2.png: ", "megapixel limit")


@pytest.mark.parametrize(
    ("build", "fragment"),
    [
        (lambda path, folder: bombs.reconstructor_bomb(path), "copyreg._reconstructor of 'PickledArray'"),
        (lambda path, folder: bombs.declared_array_bomb(path), "'v_template': an array whose state is missing"),
        (lambda path, folder: bombs.csc_bomb(path, folder), "2000000 x 500000 sparse matrix declares"),
        (
            lambda path, folder: bombs.shared_list_bomb(path, folder),
            "'hands_coeffs': a nested list declares",
        ),
        (lambda path, folder: bombs.hash_bomb(path), "a dict key is a tuple"),
        (lambda path, folder: bombs.memo_bomb(path), "not a MANO model pickle: missing v_template"),
    ],
    ids=["reconstructor", "declared-array", "csc", "shared-list", "hash", "memo"],
)
def test_a_mano_pickle_bomb_is_refused_within_bounds(tmp_path, build, fragment):
    pickle_file = build(tmp_path / "MANO_RIGHT.pkl", tmp_path)
    assert pickle_file.stat().st_size < 8 << 20  # a valid model with a bomb inside is MANO-sized (5 MB)
    outcome = run("hand-model", pickle_file, timeout=120)
    assert_refused(outcome, f"{pickle_file}: ", fragment)


def test_a_mano_model_with_a_nan_is_refused_at_load(tmp_path, clip):
    model = bombs.nan_mano(tmp_path / "MANO_RIGHT.pkl", tmp_path)
    outcome = run("capture", clip, "-o", tmp_path / "take.npz", "--hand-model", model, *CAPTURE)
    assert_refused(outcome, f"{model}: 'v_template' holds values that are not finite numbers")


def test_a_capture_with_a_huge_extra_member_reads_only_its_own(tmp_path, earlier):
    (tmp_path / "take.npz").write_bytes(earlier["take.npz"])
    padded = bombs.npz_with_zeros_member(tmp_path / "take.npz", tmp_path / "padded.npz", "extra", 600 << 20)
    assert padded.stat().st_size < 4 << 20
    outcome = run(padded, tmp_path / "padded.bvh", module="addon.blender.output")
    assert outcome.status == 0 and (tmp_path / "padded.bvh").is_file(), outcome.lines
    assert_clean(outcome)


def test_a_capture_member_declaring_80_gb_is_refused(tmp_path, earlier):
    (tmp_path / "take.npz").write_bytes(earlier["take.npz"])
    bomb = bombs.npz_with_declared_member(tmp_path / "take.npz", tmp_path / "bomb.npz", "joints_uv", (100_000, 100_000))
    outcome = run(bomb, tmp_path / "bomb.bvh", module="addon.blender.output")
    assert_refused(outcome, f"{bomb}: capture member joints_uv declares 100000 x 100000 float64")
    assert not (tmp_path / "bomb.bvh").exists()


# Interrupts


def staging(folder: Path, stem: str):
    """A condition: a hidden temporary folder of ``stem`` (``atomic.StagedFiles``) has appeared in ``folder``."""
    return lambda _pid: any(path.name.startswith(f".{stem}.") for path in folder.iterdir())


def reading(video: Path):
    """A condition: the child has ``video`` open (its capture is under way, past the models' loading)."""

    def condition(pid: int) -> bool:
        try:
            return any(Path(os.readlink(fd)) == video for fd in Path(f"/proc/{pid}/fd").iterdir())
        except OSError:
            return False

    return condition


@pytest.fixture(scope="module")
def long_clip(tmp_path_factory) -> Path:
    """Sixty 320 × 240 frames: a preview that takes long enough to be interrupted in."""
    return write_video(tmp_path_factory.mktemp("long") / "long.mp4", synthetic_frames(60, size=(320, 240)))


@pytest.mark.parametrize("sent", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_an_interrupt_while_the_preview_is_written_leaves_the_earlier_files(tmp_path, long_clip, earlier, sent):
    place(tmp_path, earlier, "take.npz", "prev.mp4")
    before = snapshot(tmp_path)
    args = ("capture", long_clip, "-o", tmp_path / "take.npz", "--overlay", tmp_path / "prev.mp4", *CAPTURE)
    outcome = run(*args, signal_when=(sent, staging(tmp_path, "prev")))
    word, status = ("terminated", 143) if sent == signal.SIGTERM else ("interrupted", 130)
    assert_refused(
        outcome, f"{word}; nothing written to {tmp_path / 'take.npz'} or {tmp_path / 'prev.mp4'}", status=status
    )
    assert snapshot(tmp_path) == before


def test_sigterm_while_a_blend_is_written_leaves_no_temporary_file(tmp_path, clip):
    outcome = run(
        "capture",
        clip,
        "-o",
        tmp_path / "take.blend",
        *CAPTURE,
        signal_when=(signal.SIGTERM, staging(tmp_path, "take")),
    )
    assert_refused(outcome, "terminated; nothing written", status=143)
    assert list(tmp_path.iterdir()) == []


def test_sigterm_before_the_outputs_says_so(tmp_path, long_clip):
    during = (signal.SIGTERM, reading(long_clip))
    outcome = run("capture", long_clip, "-o", tmp_path / "take.npz", *CAPTURE, signal_when=during)
    assert_refused(outcome, "terminated; nothing written", status=143)
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_in_the_blender_output_module_is_one_line(tmp_path, earlier):
    (tmp_path / "take.npz").write_bytes(earlier["take.npz"])
    outcome = run(
        tmp_path / "take.npz",
        tmp_path / "take.blend",
        module="addon.blender.output",
        signal_when=(signal.SIGINT, staging(tmp_path, "take")),
    )
    assert_refused(outcome, f"interrupted; {tmp_path / 'take.blend'} not written", status=130)
    assert sorted(path.name for path in tmp_path.iterdir()) == ["take.npz"]


# Tracebacks and the minor items


def test_a_scheduler_that_is_no_address_is_refused_before_any_folder_is_made(tmp_path, clip):
    outcome = run("batch", clip, "--out-dir", tmp_path / "new" / "out", "--scheduler", "notaurl")
    assert_refused(outcome, "--scheduler notaurl: not a Dask scheduler address")
    assert not (tmp_path / "new").exists()


def test_a_batch_interrupted_is_one_line_without_dask_traces(tmp_path, long_clip, clip):
    out = tmp_path / "out"
    outcome = run(
        "batch",
        long_clip,
        clip,
        "--out-dir",
        out,
        "--threads",
        "1",
        "--workers",
        "2",
        "--crop",
        "full",
        signal_when=(signal.SIGINT, lambda _pid: out.is_dir() and any(out.glob("*.report.json"))),
    )
    assert_refused(outcome, "interrupted; finished files are kept", status=130, also=("[",))
    assert not [path.name for path in out.iterdir() if path.name.startswith(".")]


def test_batch_workers_are_capped_by_the_inputs_and_failures_are_quiet(tmp_path, clip):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "clip.mp4").write_bytes(clip.read_bytes())
    (tmp_path / "in" / "broken.mp4").write_bytes(b"no video")
    outcome = run(
        "batch", tmp_path / "in", "--out-dir", tmp_path / "out", "--threads", "1", "--workers", "6", "--crop", "full"
    )
    assert outcome.status == 1 and "on 2 Dask workers: 1 converted, 0 skipped, 1 failed" in outcome.stdout
    assert_clean(outcome, also=("[",))


def test_a_corrupt_first_image_is_skipped_like_a_middle_one(tmp_path):
    folder = write_image_folder(tmp_path / "shots", synthetic_frames(3, size=(64, 48)))
    (folder / "frame0.png").write_bytes((folder / "frame0.png").read_bytes()[:40])
    outcome = run("capture", folder, "-o", tmp_path / "take.npz", *CAPTURE)
    assert outcome.status == 0 and any("frame0.png: not a readable image; skipped" in line for line in outcome.lines)
    assert_clean(outcome)
    result = CaptureResult.load(tmp_path / "take.npz")
    assert result.frame_index.tolist() == [0, 1, 2] and np.all(result.confidence[0] == 0.0)


def test_one_pixel_frames_are_refused(tmp_path):
    folder = write_image_folder(tmp_path / "dots", [np.full((1, 1, 3), 200, np.uint8)] * 3)
    outcome = run("capture", folder, "-o", tmp_path / "take.npz", *CAPTURE)
    assert_refused(outcome, "frame0.png: 1 x 1 frames are under the 32-pixel minimum side")


def test_a_tampered_capture_names_the_file_not_the_footage_inside(tmp_path, earlier):
    (tmp_path / "take.npz").write_bytes(earlier["take.npz"])
    arrays = dict(np.load(tmp_path / "take.npz"))
    arrays["quat_global"] = arrays["quat_global"] * 2.0
    arrays["source"] = np.str_("/takes/footage.mp4")
    np.savez(tmp_path / "tampered.npz", **arrays)
    outcome = run(tmp_path / "tampered.npz", tmp_path / "out.bvh", module="addon.blender.output")
    line = assert_refused(outcome, f"{tmp_path / 'tampered.npz'}: quat_global holds quaternions that are not unit")
    assert "footage.mp4" not in line


def test_a_read_only_npz_destination_is_refused_before_any_model_loads(tmp_path, clip, read_only):
    # A missing DetNet would be the error if the models were loaded first.
    outcome = run("capture", clip, "-o", read_only / "take.npz", "--detnet", tmp_path / "missing.onnx", *CAPTURE)
    assert_refused(outcome, f"{read_only / 'take.npz'}: folder {read_only} is not writable")
