"""Train DetNet inside a wall-clock budget, then export and evaluate it: one prepared command for a lent machine.

    python -m training.budgeted_run --seconds 420 --out OUT [--test-dir TEST --test-backgrounds BG] \\
        -- --run-dir RUN --variant paper --data rendered --data-dir RENDERS --backgrounds BG --device cuda ...

Everything after ``--`` is ``training.train_detnet``'s command line without ``--steps``: the run's length is
chosen here, so that training ends within ``--seconds`` of the command's start. A calibration run of
``--calibration-steps`` (the same model, batch, device and loader workers, in a scratch folder) times a step
and a checkpoint; the run's schedule (warm-up, then cosine decay to 1 %) then spans as many steps as the
seconds left buy, less ``--margin`` of them. A run folder that already holds a checkpoint resumes to its own
length, without calibration and without a budget.

Then OUT/detnet.onnx is exported (``training.export.export_model.export_detnet``, its parity checked), evaluated on
the held-out renders when ``--test-dir`` is given (``training.evaluation.evaluate_detnet``, report in OUT/evaluation/),
the run's loss curve is copied to OUT, and OUT/summary.json records the device, the calibration, the steps,
each phase's seconds and the model's sha256. The summary is rewritten as each phase ends (calibration, training,
export, evaluation), so a command stopped partway still leaves what it measured.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import platform
import shutil
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from addon.core.atomic import replacing

from . import train_detnet
from .evaluation import evaluate_detnet
from .export.export_model import export_detnet
from .runs.loop import CHECKPOINT_NAME, LoopConfig, TrainingTask, load_checkpoint, train, training_device
from .runs.loop_cli import loop_config, train_from_arguments
from .runs.run_dirs import outside_repository

log = logging.getLogger(__name__)


class StepClock:
    """``task`` as a ``TrainingTask``, noting when each step's ``losses`` call starts (``perf_counter`` seconds).

    On a CUDA batch it first waits for the GPU, so the gaps are whole steps rather than kernel launches.
    """

    def __init__(self, task: TrainingTask) -> None:
        self.task = task
        self.name = task.name
        self.step_starts: list[float] = []

    def build_model(self) -> torch.nn.Module:
        return self.task.build_model()

    def model_config(self) -> dict[str, Any]:
        return self.task.model_config()

    def data_description(self) -> dict[str, Any]:
        return self.task.data_description()

    def batch(self, generator: np.random.Generator, batch_size: int) -> dict[str, torch.Tensor]:
        return self.task.batch(generator, batch_size)

    def losses(self, model: torch.nn.Module, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        for value in batch.values():
            if value.is_cuda:
                torch.cuda.synchronize(value.device)
                break
        self.step_starts.append(time.perf_counter())
        return self.task.losses(model, batch)


@dataclass(frozen=True)
class Calibration:
    """What a step and a checkpoint cost on this machine.

    Attributes:
        steps: the calibration run's length.
        seconds_per_step: mean gap between step starts, the first quarter (warm-up of caches, workers) left out.
        seconds_per_checkpoint: from the last step's start to the run's return, less one step: the final
            checkpoint and loss plot, and the loader's shutdown (an over-estimate).
        seconds: the calibration's wall time, model building included.
    """

    steps: int
    seconds_per_step: float
    seconds_per_checkpoint: float
    seconds: float


def seconds_per_step(step_starts: Sequence[float]) -> float:
    """Mean gap between the step start times ``step_starts`` (seconds, ≥ 4 of them), skipping the first quarter."""
    if len(step_starts) < 4:
        raise ValueError(f"timing a step needs at least 4 steps (got {len(step_starts)})")
    first = len(step_starts) // 4
    return (step_starts[-1] - step_starts[first]) / (len(step_starts) - 1 - first)


def affordable_steps(seconds_left: float, calibration: Calibration, checkpoint_every: int, margin: float) -> int:
    """Steps whose cost, a checkpoint every ``checkpoint_every`` of them included, fits ``(1 − margin)`` of
    ``seconds_left``."""
    cost = calibration.seconds_per_step + calibration.seconds_per_checkpoint / checkpoint_every
    return max(0, math.floor(seconds_left * (1.0 - margin) / cost))


def calibrate(task: TrainingTask, config: LoopConfig, steps: int, device: str, loader_workers: int) -> Calibration:
    """Time ``steps`` steps of ``task`` under ``config`` (its ``steps`` replaced) in a scratch run folder."""
    clock = StepClock(task)
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="handmocap-calibration-") as scratch:
        short = dataclasses.replace(config, steps=steps, warmup_steps=min(config.warmup_steps, steps))
        train(clock, short, Path(scratch), progress=False, device=device, loader_workers=loader_workers)
        returned = time.perf_counter()
    per_step = seconds_per_step(clock.step_starts)
    return Calibration(
        steps=steps,
        seconds_per_step=per_step,
        seconds_per_checkpoint=max(0.0, returned - clock.step_starts[-1] - per_step),
        seconds=time.perf_counter() - started,
    )


def device_description(device: str) -> str:
    """The GPU's name for a CUDA ``device``; otherwise the CPU's architecture and core count."""
    if torch.device(device).type == "cuda":
        return torch.cuda.get_device_name(torch.device(device))
    return f"{platform.processor() or platform.machine()} CPU, {os.cpu_count()} cores"


def parse_args(argv: Sequence[str]) -> tuple[argparse.Namespace, list[str]]:
    """This command's options, and the ``training.train_detnet`` arguments after ``--``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, required=True, help="wall-clock budget up to the end of training")
    parser.add_argument("--out", type=Path, required=True, help="folder for detnet.onnx, summary.json, evaluation/")
    parser.add_argument("--calibration-steps", type=int, default=200, help="steps timed before the run (≥ 4)")
    parser.add_argument("--margin", type=float, default=0.05, help="share of the seconds left kept in reserve")
    parser.add_argument("--test-dir", type=Path, action="append", help="held-out render folder (repeatable)")
    parser.add_argument("--test-backgrounds", type=Path, help="with --test-dir: the background folder")
    parser.add_argument("--test-samples", type=int, help="evaluate a seeded choice of this many (default: all)")
    parser.add_argument("--crop-views", type=int, default=1, choices=evaluate_detnet.CROP_VIEW_COUNTS)
    own, separator, training = _split_at_separator(list(argv))
    args = parser.parse_args(own)
    if not separator:
        parser.error("give training.train_detnet's arguments after --")
    if any(argument == "--steps" or argument.startswith("--steps=") for argument in training):
        parser.error("--steps is chosen from --seconds; leave it out of the training arguments")
    if args.calibration_steps < 4:
        parser.error(f"--calibration-steps must be at least 4 (got {args.calibration_steps})")
    if not 0.0 <= args.margin < 1.0:
        parser.error(f"--margin must be in [0, 1) (got {args.margin})")
    if args.test_dir and args.test_backgrounds is None:
        parser.error("--test-dir needs --test-backgrounds")
    # The evaluation comes after the budget is spent: what it reads is checked before anything runs.
    for folder in [*(args.test_dir or []), *([args.test_backgrounds] if args.test_backgrounds else [])]:
        if not folder.is_dir():
            parser.error(f"{folder}: no such folder (--test-dir, --test-backgrounds)")
    if args.test_samples is not None and args.test_samples < 1:
        parser.error(f"--test-samples must be at least 1 (got {args.test_samples})")
    return args, training


def _split_at_separator(argv: list[str]) -> tuple[list[str], bool, list[str]]:
    if "--" not in argv:
        return argv, False, []
    at = argv.index("--")
    return argv[:at], True, argv[at + 1 :]


def main(argv: Sequence[str] | None = None) -> None:
    started = time.perf_counter()
    args, training_argv = parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    parser = train_detnet.build_parser()
    training = parser.parse_args(training_argv)
    try:
        run_dir = outside_repository(training.run_dir)
    except ValueError as error:
        parser.error(str(error))
    try:
        training_device(training.device)
    except ValueError as error:
        parser.error(str(error))
    task = train_detnet.build_task(training, parser)
    if training.threads:
        torch.set_num_threads(training.threads)

    summary = Summary(args.out / "summary.json", started)
    summary.update(device=device_description(training.device), budget_seconds=args.seconds)
    checkpoint_path = run_dir / CHECKPOINT_NAME
    if checkpoint_path.exists():
        training.steps = load_checkpoint(checkpoint_path)["loop_config"]["steps"]
        log.info("%s holds a run: resuming it to its own %d steps, without a budget", checkpoint_path, training.steps)
        summary.update(resumed=True)
    else:
        summary.update(resumed=False)
        _choose_steps(task, training, args, summary)
    result = train_from_arguments(task, training, parser, load_source=lambda path: train_detnet.load_source(path, task))
    summary.update(steps=result.step, training_seconds=result.seconds, seconds_to_trained=summary.elapsed())
    onnx = _export(run_dir, training.variant, args.out, summary)
    if args.test_dir:
        _evaluate(onnx, args, summary)
    log.info("wrote %s (%d steps, %.0f s in all)", summary.path, result.step, summary.elapsed())


class Summary:
    """``summary.json``'s record, written again (atomically) with ``seconds`` so far after every ``update``."""

    def __init__(self, path: Path, started: float) -> None:
        self.path, self.started = path, started
        self.record: dict[str, Any] = {}
        path.parent.mkdir(parents=True, exist_ok=True)

    def elapsed(self) -> float:
        """Seconds since the command started."""
        return time.perf_counter() - self.started

    def update(self, **values: Any) -> None:
        self.record.update(values, seconds=self.elapsed())
        with replacing(self.path) as temporary:
            temporary.write_text(json.dumps(self.record, indent=2) + "\n")


def _choose_steps(task: TrainingTask, training: argparse.Namespace, args: argparse.Namespace, summary: Summary) -> None:
    """Calibrate, set ``training.steps`` to what the seconds left buy, and record both in the summary."""
    loop = loop_config(training)
    calibration = calibrate(task, loop, args.calibration_steps, training.device, training.loader_workers)
    seconds_left = args.seconds - summary.elapsed()
    training.steps = affordable_steps(seconds_left, calibration, loop.checkpoint_every, args.margin)
    summary.update(calibration=dataclasses.asdict(calibration), seconds_left_after_calibration=seconds_left)
    log.info(
        "%.3f s a step, %.2f s a checkpoint: %.0f s left buy %d steps",
        calibration.seconds_per_step,
        calibration.seconds_per_checkpoint,
        seconds_left,
        training.steps,
    )
    if training.steps <= loop.warmup_steps:
        raise SystemExit(
            f"error: {args.seconds:g} s buy only {training.steps} steps after calibration "
            f"({calibration.seconds_per_step:.3f} s a step), no more than the {loop.warmup_steps} warm-up steps; "
            "give more --seconds or fewer --warmup-steps"
        )


def _export(run_dir: Path, variant: str, out: Path, summary: Summary) -> Path:
    """Export the run to ``out/detnet.onnx`` and copy its loss curve there; returns the ONNX file."""
    began = time.perf_counter()
    onnx = out / "detnet.onnx"
    parity = export_detnet(run_dir / CHECKPOINT_NAME, variant, onnx)
    for name in ("losses.csv", "losses.png"):
        if (run_dir / name).exists():
            shutil.copy2(run_dir / name, out / name)
    summary.update(
        export_parity=parity, onnx_sha256=evaluate_detnet.sha256(onnx), export_seconds=time.perf_counter() - began
    )
    return onnx


def _evaluate(onnx: Path, args: argparse.Namespace, summary: Summary) -> None:
    """Evaluate ``onnx`` on ``args.test_dir`` into ``args.out/evaluation`` and add its metrics to the summary."""
    began = time.perf_counter()
    evaluation = args.out / "evaluation"
    argv = ["--onnx", str(onnx), "--backgrounds", str(args.test_backgrounds), "--out", str(evaluation)]
    argv += [argument for folder in args.test_dir for argument in ("--data-dir", str(folder))]
    argv += ["--crop-views", str(args.crop_views)]
    argv += ["--samples", str(args.test_samples)] if args.test_samples else []
    evaluate_detnet.main(argv)
    metrics = json.loads((evaluation / "metrics.json").read_text())["metrics"]
    summary.update(metrics=metrics, evaluation_seconds=time.perf_counter() - began)


if __name__ == "__main__":
    main()
