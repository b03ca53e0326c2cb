"""The ``handmocap`` command line.

Commands arrive with the issues that build them; today:

- ``handmocap capture INPUT -o OUT.npz [...]`` captures the hand in a video or image folder (``--help`` lists
  the options; ``--hand both`` both hands) and writes the ``CaptureResult`` (a ``Take`` of two hands), with
  ``--overlay preview.mp4`` for checking it by eye;
  ``-o OUT.blend|OUT.fbx|OUT.bvh`` writes the rig with the capture's keys instead (needs the ``bpy`` module);
- ``handmocap batch INPUTS... --out-dir DIR [--format npz|blend|fbx|bvh]`` captures many files on Dask
  distributed (a local cluster of ``--workers`` processes, or ``--scheduler tcp://HOST:8786``), skipping those
  whose report shows them done with the same source and settings (``addon/batch``);
- ``handmocap bench [INPUT]`` times one capture per stage (on the bundled sample clip by default);
- ``handmocap hand-model [PATH]`` loads the bundled open hand model (or a ``.npz``/MANO ``.pkl`` the
  user names) and prints what it holds;
- ``handmocap info MODEL.onnx`` prints the contract and provenance an exported model carries, long values
  summarised to fit a screen (``--full``: every value whole); ``handmocap info TAKE.npz`` what a capture holds (its
  hands, frames, the frames each hand is in view).

Errors are one line naming the file, with exit status 1 (130 after Ctrl-C, 143 after SIGTERM, which is handled as
Ctrl-C); nothing partial is written, and no earlier file is replaced until every new one is whole.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .core.assets import DEFAULT_PRECISION, DETNET_PRECISIONS, SAMPLE_CLIP, asset_path
from .core.atomic import staged_files
from .core.errors import HandMocapError
from .core.filters import DEFAULT_SMOOTH
from .core.hand_model import HandModel, default_hand_model
from .core.interrupts import INTERRUPTED_STATUS, TERMINATED_STATUS, interrupt_status, terminate_as_interrupt
from .core.key_plan import add_key_arguments, key_settings
from .core.kinematics import bone_vectors, reference_length
from .core.metadata_summary import metadata_lines
from .core.skeleton import BONES, JOINT_NAMES, PARENTS
from .inference.crop_views import CROP_VIEW_COUNTS, DEFAULT_CROP_VIEWS
from .inference.model_file import read_model_file

if TYPE_CHECKING:
    # The capture commands import OpenCV and onnxruntime (the ``inference`` extra) only when they run.
    from .inference.pipeline import CaptureSettings

log = logging.getLogger(__name__)

_OPENCV_ERROR = 2
"""OpenCV's ``LOG_LEVEL_ERROR`` (``cv2.setLogLevel`` takes the number)."""
DASK_LOGGERS = ("distributed", "distributed.client", "distributed.gc", "tornado", "tornado.application")
"""The loggers importing distributed sets levels for (its ``logging`` defaults), quieted in a batch without -v."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="handmocap",
        description="Monocular hand motion capture (DetNet → IKNet) for Blender.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    hand = commands.add_parser("hand-model", help="describe a hand model (default: the bundled open hand)")
    hand.add_argument("path", nargs="?", help="a hand_model .npz or an official MANO_RIGHT.pkl/MANO_LEFT.pkl")
    hand.set_defaults(handler=_describe_hand_model)
    info = commands.add_parser("info", help="describe an ONNX model (its contract, provenance) or a capture .npz")
    info.add_argument("model", type=Path, help="a detnet.onnx or iknet.onnx, or a capture's .npz")
    info.add_argument("--full", action="store_true", help="an ONNX model: every metadata value whole, not summarised")
    info.set_defaults(handler=_describe)
    capture = commands.add_parser("capture", help="capture the hand in a video or image folder into a file")
    capture.add_argument("input", type=Path, help="a video file, an image file, or a folder of numbered images")
    capture.add_argument(
        "-o", "--output", type=Path, required=True, help="the result: .npz, or a keyed hand rig as .blend, .fbx, .bvh"
    )
    _add_capture_options(capture)
    capture.add_argument("--overlay", type=Path, help="also write a preview video with the 2D skeleton (.mp4, .avi)")
    capture.add_argument(
        "--root-motion", action="store_true", help="Blender output: key the wrist's camera-space position too"
    )
    add_key_arguments(capture)
    capture.set_defaults(handler=_capture)
    batch = commands.add_parser("batch", help="capture many videos or image folders on a Dask cluster (resumable)")
    batch.add_argument("inputs", type=Path, nargs="+", help="videos, image folders, or folders of them")
    batch.add_argument("--out-dir", type=Path, required=True, help="where outputs and their .report.json go")
    batch.add_argument("--format", choices=("npz", "blend", "fbx", "bvh"), default="npz", help="default: npz")
    cluster = batch.add_mutually_exclusive_group()
    cluster.add_argument("--workers", type=int, help="local worker processes (default: one per core, ≤ inputs)")
    cluster.add_argument("--scheduler", help="an existing Dask scheduler, e.g. tcp://HOST:8786, instead")
    batch.add_argument("--retries", type=int, default=2, help="extra attempts of a task that errs (default 2)")
    batch.add_argument("--root-motion", action="store_true", help="Blender formats: key the wrist position too")
    _add_capture_options(batch)
    batch.set_defaults(handler=_batch)
    bench = commands.add_parser("bench", help="time one capture per stage (decode, crop, DetNet, shape, IKNet, filter)")
    bench.add_argument("input", type=Path, nargs="?", help="footage to time (default: the sample clip)")
    _add_capture_options(bench)
    bench.set_defaults(handler=_bench)
    return parser


def _box(text: str) -> tuple[int, int, int, int]:
    try:
        x, y, w, h = (round(float(part)) for part in text.split(","))
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"expected x,y,w,h in pixels, got {text!r}") from None
    return x, y, w, h


def _add_capture_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--hand",
        choices=("right", "left", "auto", "both"),
        default="right",
        help="the hand to capture, or both hands, each kept apart (default: right)",
    )
    parser.add_argument(
        "--box",
        type=_box,
        help="x,y,w,h around the hand in the first frame (default: search); a negative x or y as --box=-20,-10,200,200",
    )
    parser.add_argument(
        "--crop", choices=("track", "full"), default="track", help="follow the hand, or use whole (pre-cropped) frames"
    )
    parser.add_argument("--start", type=int, default=0, help="first frame, 0-based (default 0)")
    parser.add_argument("--end", type=int, help="stop before this frame (default: the last)")
    parser.add_argument("--step", type=int, default=1, help="use every STEP-th frame (default 1)")
    parser.add_argument("--fps", type=float, help="frame rate instead of the file's (image folders: 30)")
    smooth = parser.add_mutually_exclusive_group()
    smooth.add_argument(
        "--smooth", type=float, default=DEFAULT_SMOOTH, help=f"smoothing strength in [0, 1] (default {DEFAULT_SMOOTH})"
    )
    smooth.add_argument("--no-smooth", action="store_true", help="no temporal filtering")
    parser.add_argument("--focal", type=float, help="focal length in pixels (default: a 60° field of view)")
    parser.add_argument(
        "--crop-views",
        type=int,
        choices=CROP_VIEW_COUNTS,
        default=DEFAULT_CROP_VIEWS,
        help="DetNet views of each crop, the crop and turned, zoomed copies of it (default %(default)s; 1 is fastest)",
    )
    parser.add_argument("--threads", type=int, default=0, help="onnxruntime threads (default: one per core)")
    parser.add_argument("--provider", choices=("cpu", "cuda"), default="cpu", help="onnxruntime provider")
    parser.add_argument(
        "--precision",
        choices=tuple(DETNET_PRECISIONS),
        default=DEFAULT_PRECISION,
        help="the bundled DetNet: int8 (default; about 1.6x as fast on a CPU) or the float model it is quantised from",
    )
    parser.add_argument("--detnet", type=Path, help="a DetNet .onnx instead of the bundled one")
    parser.add_argument("--iknet", type=Path, help="an IKNet .onnx instead of the bundled one")
    parser.add_argument("--hand-model", type=Path, help="a hand model .npz or MANO .pkl instead of the bundled one")
    parser.add_argument("--detector", type=Path, help="a palm detector .onnx instead of the bundled one")
    parser.add_argument(
        "--no-palm-detector",
        action="store_true",
        help="find the hand with DetNet alone (boxes near the last hand, then a grid), not the palm detector first",
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``handmocap`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s: %(message)s")
    # OpenCV and its FFmpeg print their own notes on stderr about files they cannot read; our errors say it once.
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    if "cv2" in sys.modules and os.environ["OPENCV_LOG_LEVEL"] == "ERROR":
        # Imported with the inference modules, it read the variable already (FFmpeg's is read at the first open).
        sys.modules["cv2"].setLogLevel(_OPENCV_ERROR)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        with terminate_as_interrupt():
            return args.handler(args)
    except (HandMocapError, FileNotFoundError) as error:
        log.error("%s", error)
        return 1
    except KeyboardInterrupt as interrupt:  # Ctrl-C, or SIGTERM: the staged files are gone, earlier ones kept
        status, word = interrupt_status(interrupt)
        outputs = [str(path) for path in (getattr(args, "output", None), getattr(args, "overlay", None)) if path]
        log.error("%s; nothing written%s", word, f" to {' or '.join(outputs)}" if outputs else "")
        return status


def _describe_hand_model(args: argparse.Namespace) -> int:
    model = HandModel.load(args.path) if args.path else default_hand_model()
    lengths_mm = 1000.0 * np.linalg.norm(bone_vectors(model.joint_template), axis=-1)
    unit_betas = 2.0 * np.eye(model.num_betas)
    reference_range_mm = 1000.0 * reference_length(model.rest_joints(np.concatenate((unit_betas, -unit_betas))))
    lines = [
        f"hand model: {model.source}",
        f"  hand: {model.hand}; vertices: {len(model.vertices)}; faces: {len(model.faces)}; β: {model.num_betas}",
        f"  wrist → middle MCP at β = 0: {1000.0 * reference_length(model.joint_template):.1f} mm "
        f"(β = ±2 on one direction: {reference_range_mm.min():.1f}–{reference_range_mm.max():.1f} mm)",
        "  bone lengths at β = 0 (mm):",
        *(f"    {JOINT_NAMES[PARENTS[b]]:>11} → {JOINT_NAMES[b]:<11} {lengths_mm[b]:6.1f}" for b in BONES),
    ]
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


def _describe(args: argparse.Namespace) -> int:
    if args.model.suffix.lower() == ".npz":
        from .core.take import Take
        from .core.take_summary import describe_take

        sys.stdout.write(describe_take(Take.load(args.model), args.model) + "\n")
        return 0
    return _describe_onnx_model(args)


def _describe_onnx_model(args: argparse.Namespace) -> int:
    model = read_model_file(args.model)
    lines = [f"{args.model}:"]
    lines += [f"  input {item.name}: {item.type} {item.shape}" for item in model.inputs]
    lines += [f"  output {item.name}: {item.type} {item.shape}" for item in model.outputs]
    metadata, cut = metadata_lines(model.metadata, full=args.full)
    lines += metadata
    if cut:
        lines.append(f"({cut} long values cut short; --full prints every value whole)")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


def _capture_settings(
    args: argparse.Namespace, source: Path | None, output: Path | None, overlay: Path | None
) -> CaptureSettings:
    from .inference.frame_source import FrameRange
    from .inference.pipeline import CaptureSettings

    return CaptureSettings(
        input=source,
        output=output,
        overlay=overlay,
        hand=args.hand,
        box=args.box,
        crop=args.crop,
        frame_range=FrameRange(args.start, args.end, args.step),
        fps=args.fps,
        smooth=0.0 if args.no_smooth else args.smooth,
        focal=args.focal,
        crop_views=args.crop_views,
        threads=args.threads,
        provider=args.provider,
        precision=args.precision,
        detnet=args.detnet,
        iknet=args.iknet,
        hand_model=args.hand_model,
        detector=args.detector,
        palm_detection=not args.no_palm_detector,
    )


class _ProgressLine:
    """``[####....] done/total  fps`` on one rewritten stderr line while stderr is a terminal; silent otherwise.

    The rate counts from the first frame (model loading excluded).
    """

    def __init__(self) -> None:
        self.start: float | None = None
        self.shown = 0.0
        self.active = sys.stderr.isatty()
        self.done = 0

    def __call__(self, done: int, total: int | None) -> None:
        now = time.perf_counter()
        if self.start is None:
            self.start = now
        self.done = done
        if not self.active or now - self.shown < 0.25:
            return
        self.shown = now
        rate = self.fps()
        if total:
            filled = round(30 * min(done / total, 1.0))
            bar = f"[{'#' * filled}{'.' * (30 - filled)}] {done}/{total}"
        else:
            bar = f"{done} frames"
        sys.stderr.write(f"\r{bar}  {rate:5.1f} fps")
        sys.stderr.flush()

    def clear(self) -> None:
        if self.active and self.shown:
            sys.stderr.write("\r\033[K")
            sys.stderr.flush()
            self.shown = 0.0

    def fps(self) -> float:
        """Frames per second after the first frame."""
        if self.start is None or self.done < 2:
            return 0.0
        return (self.done - 1) / max(time.perf_counter() - self.start, 1e-9)


def _capture(args: argparse.Namespace) -> int:
    from .inference.pipeline import BLENDER_FORMATS, CaptureModels, capture_take

    settings = _capture_settings(args, args.input, args.output, args.overlay)
    # Blender output: import bpy now, so that a missing one is said before the capture rather than after it.
    save_blender = _blender_writer(args.output) if args.output.suffix.lower() in BLENDER_FORMATS else None
    progress = _ProgressLine()

    def report(level: str, message: str) -> None:
        progress.clear()
        log.log(logging.WARNING if level == "WARNING" else logging.INFO, "%s", message)

    models = CaptureModels.load(settings)
    try:
        # Every output is written under a temporary name first; none replaces an earlier file until all are whole.
        with staged_files() as files:
            try:
                result = capture_take(settings, report=report, progress=progress, models=models, outputs=files)
            finally:
                progress.clear()
            if save_blender is not None:
                keys = key_settings(args)
                save_blender(
                    result, args.output, models.hand_model, root_motion=args.root_motion, outputs=files, keys=keys
                )
    except OSError as error:  # the final flush or rename of one of them
        raise HandMocapError(f"{error.filename}: could not write ({error.strerror or error})") from None
    written = f"{args.output}" + (f" and {args.overlay}" if args.overlay else "")
    rate = f" at {progress.fps():.1f} fps" if progress.fps() > 0.0 else ""
    summary = f"captured {result.num_frames} frames ({result.label}){rate}"
    log.info("%s; wrote %s", summary, written)
    return 0


def _blender_writer(output: Path) -> Callable[..., Path]:
    """``addon.blender.output.save_capture_output``, once ``output`` is known to take its file (before the capture);
    a one-line error when ``bpy`` cannot be imported or ``output`` cannot be written."""
    try:
        from .blender.output import check_output_path, save_capture_output
    except ModuleNotFoundError as error:
        if error.name != "bpy":
            raise
        raise HandMocapError(
            f"{output}: writing {output.suffix} needs Blender's bpy module (bash scripts/setup.sh blender), "
            "or write .npz and convert it inside Blender (python -m addon.blender.output)"
        ) from None
    check_output_path(output)
    return save_capture_output


def _batch(args: argparse.Namespace) -> int:
    import importlib.util

    from .batch.jobs import collect_inputs, plan_jobs

    if (args.workers is not None and args.workers < 1) or args.retries < 0:
        raise HandMocapError("--workers must be ≥ 1 and --retries ≥ 0")
    if args.format != "npz" and args.scheduler is None and importlib.util.find_spec("bpy") is None:
        raise HandMocapError(f"--format {args.format} needs Blender's bpy module (bash scripts/setup.sh blender)")
    if not args.verbose:
        os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "critical")  # for the local workers, which inherit it
    try:
        from .batch.runner import ProgressLine, check_scheduler_address, run_batch
    except ModuleNotFoundError as error:
        if error.name not in ("dask", "distributed"):
            raise
        raise HandMocapError(
            "handmocap batch needs Dask (the batch extra): bash scripts/setup.sh inference batch, "
            'or pip install "handmocap[batch]"'
        ) from None
    if not args.verbose:
        # Dask's own notes and traces only with -v: each failure is in its file's report and the summary. They are
        # a task that failed and is retried, workers stopped by Ctrl-C, a worker's heartbeat to a local scheduler
        # already closing (an ERROR with a traceback on a busy machine), a Ctrl-C landing while distributed's
        # ``sync`` starts a call (its cancel callback fails: tornado's "Exception in callback" and a traceback).
        # Set after the import: importing distributed gives its loggers and tornado's their own levels.
        for name in DASK_LOGGERS:
            logging.getLogger(name).setLevel(logging.CRITICAL)

    if args.scheduler is not None:
        check_scheduler_address(args.scheduler)
    # The settings are checked here, once, before the cluster starts; each job sets its own input and output.
    template = _capture_settings(args, Path(), None, None)
    inputs = collect_inputs(args.inputs)
    out_dir = Path(os.path.abspath(args.out_dir))  # "new/../out" names out, and new need not exist
    created = _make_out_dir(out_dir)
    try:
        jobs = plan_jobs(inputs, out_dir, args.format, template, args.root_motion)
        summary = run_batch(jobs, args.workers, args.scheduler, args.retries, on_result=ProgressLine(sys.stderr))
    except KeyboardInterrupt as interrupt:
        _remove_empty(created)
        status, word = interrupt_status(interrupt)
        log.error("%s; finished files are kept and the same command resumes the batch", word)
        return status
    except BaseException:
        _remove_empty(created)  # a refused batch (no cluster, clashing names) leaves no trace
        raise
    sys.stdout.write(summary.text() + "\n")
    return 0 if summary.ok else 1


def _remove_empty(folders: list[Path]) -> None:
    """Remove those of ``folders`` (innermost first) that hold nothing."""
    for folder in folders:
        with contextlib.suppress(OSError):
            folder.rmdir()


def _make_out_dir(out_dir: Path) -> list[Path]:
    """Create the batch's output folder (an absolute path) and any missing parents; returns those it created,
    innermost first."""
    if out_dir.exists() and not out_dir.is_dir():
        raise HandMocapError(f"{out_dir}: is a file; --out-dir names a folder")
    created = [folder for folder in (out_dir, *out_dir.parents) if not folder.exists()]
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise HandMocapError(f"{out_dir}: cannot be created ({error.strerror or error})") from None
    return created


def _bench(args: argparse.Namespace) -> int:
    from .inference.bench import run_bench

    footage = args.input or asset_path(SAMPLE_CLIP)
    settings = _capture_settings(args, footage, None, None)
    result = run_bench(footage, settings, report=lambda level, message: log.debug("%s: %s", level, message))
    sys.stdout.write(result.table() + "\n")
    return 0


def console_main() -> int:
    """The ``handmocap`` console script and ``python -m addon.cli``: ``main``, whose status ends the process.

    After an interrupt, once its clean-up has run and been reported, the process ends at once (``os._exit``) rather
    than through the interpreter's shutdown: there, a native library's thread caught mid-call by the signal once
    aborted it (``terminate called without an active exception``, status −6 for 143: once in CI, not in 100 runs
    here). Not while a child process (a batch's Dask workers) is still there: the interpreter's shutdown ends those.
    """
    status = main()
    if status in (INTERRUPTED_STATUS, TERMINATED_STATUS) and not multiprocessing.active_children():
        logging.shutdown()
        with contextlib.suppress(OSError, ValueError):  # a closed pipe: nothing more can be said
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(status)
    return status


if __name__ == "__main__":
    sys.exit(console_main())
