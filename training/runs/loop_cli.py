"""The command-line half of every training script: loop options, the run folder, and the run itself."""

from __future__ import annotations

import argparse
import dataclasses
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from .loop import LoopConfig, TrainingResult, TrainingTask, train, training_device
from .run_dirs import outside_repository

log = logging.getLogger(__name__)


def add_loop_arguments(parser: argparse.ArgumentParser, defaults: LoopConfig) -> None:
    """``--run-dir``, ``--init-from``, ``--carry-optimizer``, ``--device``, ``--loader-workers``, ``--threads``,
    ``--no-progress``, and one option per ``LoopConfig`` field.
    """
    parser.add_argument("--run-dir", type=Path, required=True, help="checkpoint folder, outside the repository")
    parser.add_argument("--init-from", type=Path, help="start a new run from this checkpoint's weights")
    parser.add_argument(
        "--carry-optimizer",
        action="store_true",
        help="with --init-from a run's checkpoint: take its AdamW moments too (new data without an optimiser restart)",
    )
    parser.add_argument("--device", default="cpu", help="where the model trains: cpu (default), cuda or cuda:N")
    parser.add_argument(
        "--loader-workers",
        type=int,
        default=0,
        help="processes building batches ahead of the step (the same batches; 0: in the training process)",
    )
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    for field in dataclasses.fields(LoopConfig):
        flag = "--" + field.name.replace("_", "-")
        default = getattr(defaults, field.name)
        if isinstance(default, bool):
            parser.add_argument(flag, action="store_true", default=default, help=f"LoopConfig.{field.name}")
        else:
            parser.add_argument(flag, type=type(default), default=default, help=f"default {default}")


def loop_config(args: argparse.Namespace) -> LoopConfig:
    """The ``LoopConfig`` of ``add_loop_arguments``' options (``ValueError`` naming a field out of range)."""
    return LoopConfig(**{field.name: getattr(args, field.name) for field in dataclasses.fields(LoopConfig)})


def train_from_arguments(
    task: TrainingTask,
    args: argparse.Namespace,
    parser: argparse.ArgumentParser,
    load_source: Callable[[Path], dict[str, Any]] | None = None,
) -> TrainingResult:
    """Train ``task`` with the options ``add_loop_arguments`` added, logging the outcome.

    ``load_source`` reads ``--init-from`` (``training.runs.loop.train``); without one, an exported ``.onnx`` source
    is refused (only the trainers that can rebuild a checkpoint from their exports pass one).
    """
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        run_dir = outside_repository(args.run_dir)
    except ValueError as error:
        parser.error(str(error))
    if args.init_from is not None and args.init_from.suffix == ".onnx" and load_source is None:
        parser.error(f"{args.init_from}: this trainer starts only from a run's checkpoint.pt, not an exported model")
    if args.carry_optimizer and (args.init_from is None or args.init_from.suffix == ".onnx"):
        parser.error(f"--carry-optimizer needs --init-from a run's checkpoint.pt (got {args.init_from})")
    if args.loader_workers < 0:
        parser.error(f"--loader-workers must be 0 or more (got {args.loader_workers})")
    try:
        training_device(args.device)
    except ValueError as error:
        parser.error(str(error))
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        config = loop_config(args)
        result = train(
            task,
            config,
            run_dir,
            progress=not args.no_progress,
            init_from=args.init_from,
            load_source=load_source,
            carry_optimizer=args.carry_optimizer,
            device=args.device,
            loader_workers=args.loader_workers,
        )
    except (ValueError, FileNotFoundError) as error:  # a setting, a resume that differs, an unreadable source
        parser.error(str(error))
    log.info("done: step %d, %.0f s of training, final metrics %s", result.step, result.seconds, result.metrics)
    return result
