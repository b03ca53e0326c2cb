"""The resumable training loop shared by DetNet and IKNet.

A run lives in a folder outside the repository::

    RUN/checkpoint.pt   model config, weights, optimiser, scheduler, step, metrics, data description
    RUN/losses.csv      every loss term every ``log_every`` steps
    RUN/losses.png      their curves, redrawn at each checkpoint

Batches are drawn from ``np.random.default_rng((seed, first_batch + step))``, so a resumed run sees exactly
the batches the uninterrupted one would have, without saving generator state. ``first_batch`` is 0 for a run
from scratch; a run started from another's weights (``init_from``) begins where its source's batches ended
(the source's ``first_batch`` plus its steps), so a fine-tune draws new batches instead of replaying the ones
its source already learnt from. With ``carry_optimizer`` it also takes its source's AdamW moments, so that new
data (which a resumed run would train on but record under its checkpoint's old description) does not cost a
restart of the optimiser's statistics.

The model trains on ``device`` (the CPU, or a CUDA GPU); neither it nor ``loader_workers``, the processes that
build batches ahead of the step, is a setting of the run, so a run started on one machine may resume on another.
The workers build the same batches in the same order (each from its step's generator), so they change only
the speed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import pickle
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from tqdm import tqdm

from .lineage import SOURCE_KEY
from .run_log import LossLog

log = logging.getLogger(__name__)

CHECKPOINT_NAME = "checkpoint.pt"


@dataclass(frozen=True)
class LoopConfig:
    """How long and how to optimise (saved in every checkpoint; a resume must match it).

    Attributes:
        steps: total optimiser steps.
        batch_size: samples per step.
        learning_rate: peak AdamW learning rate, after linear warm-up; cosine decay to 1% by ``steps``.
        warmup_steps: linear warm-up length.
        weight_decay: AdamW's decoupled weight decay (the paper's weight regulariser).
        log_every: steps between rows of ``losses.csv``.
        checkpoint_every: steps between checkpoints (one is also written at the end).
        seed: seeds the model initialisation and every batch.
        bf16: run forward and loss under bfloat16 autocast (AMX on recent Xeons).
        grad_clip: largest gradient norm; larger gradients are scaled down to it.
    """

    steps: int = 1000
    batch_size: int = 256
    learning_rate: float = 1e-3
    warmup_steps: int = 100
    weight_decay: float = 1e-4
    log_every: int = 50
    checkpoint_every: int = 1000
    seed: int = 0
    bf16: bool = False
    grad_clip: float = 1.0

    def __post_init__(self) -> None:
        counts = {"steps": self.steps, "batch_size": self.batch_size, "log_every": self.log_every}
        counts["checkpoint_every"] = self.checkpoint_every
        for name, value in counts.items():
            if value < 1:
                raise ValueError(f"LoopConfig.{name} is {value}; it must be at least 1")
        if self.warmup_steps < 0:
            raise ValueError(f"LoopConfig.warmup_steps is {self.warmup_steps}; it must be 0 or more")
        for name, lowest in (("learning_rate", "above"), ("grad_clip", "above"), ("weight_decay", "at least")):
            value = getattr(self, name)
            if not (math.isfinite(value) and (value > 0.0 or (lowest == "at least" and value == 0.0))):
                raise ValueError(f"LoopConfig.{name} is {value}; it must be a finite number {lowest} 0")


class TrainingTask(Protocol):
    """What a model's trainer supplies to the loop."""

    name: str

    def build_model(self) -> torch.nn.Module: ...

    def model_config(self) -> dict[str, Any]: ...

    def data_description(self) -> dict[str, Any]: ...

    def batch(self, generator: np.random.Generator, batch_size: int) -> dict[str, torch.Tensor]: ...

    def losses(self, model: torch.nn.Module, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Named loss terms; ``"total"`` is the one optimised."""
        ...


@dataclass
class TrainingResult:
    model: torch.nn.Module
    step: int
    metrics: dict[str, float]
    seconds: float


def train(
    task: TrainingTask,
    config: LoopConfig,
    run_dir: Path,
    progress: bool = True,
    init_from: Path | None = None,
    load_source: Callable[[Path], dict[str, Any]] | None = None,
    carry_optimizer: bool = False,
    device: str = "cpu",
    loader_workers: int = 0,
) -> TrainingResult:
    """Train ``task`` to ``config.steps``, resuming from ``run_dir/checkpoint.pt`` when it exists.

    ``init_from`` starts a new run from another run's weights (fine-tuning: new data, learning rate or
    schedule), drawing the batches that follow its source's; it is recorded in the checkpoint's data
    description and ignored once the run has its own. ``load_source`` reads it (default ``load_checkpoint``;
    any function returning a checkpoint's ``task``, ``model_config``, ``model``, ``step`` and ``data``, e.g.
    ``training.export.onnx_import`` for an exported model, whose ``name``, if any, is recorded instead of the path).
    ``carry_optimizer`` also loads the source checkpoint's AdamW state (first and second moments, step counts)
    under this run's learning rate, weight decay and schedule; a source without one (an exported model) is
    refused, naming it.

    ``device`` is a torch device name (``"cpu"``, ``"cuda"``, ``"cuda:1"``); one this machine lacks is refused.
    ``loader_workers`` > 0 builds batches in that many processes (``torch.utils.data.DataLoader``), 0 in this
    one. The returned model is on the CPU.
    """
    if carry_optimizer and init_from is None:
        raise ValueError("carry_optimizer needs init_from, the checkpoint whose optimiser state it carries")
    place = training_device(device)
    torch.manual_seed(config.seed)
    model = task.build_model().to(place)
    optimizer = torch.optim.AdamW(
        parameter_groups(model, config.learning_rate), lr=config.learning_rate, weight_decay=config.weight_decay
    )
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: _learning_rate_factor(step, config))
    checkpoint_path = run_dir / CHECKPOINT_NAME
    step, seconds, metrics, first_batch = 0, 0.0, {}, 0
    data = task.data_description()
    if init_from is not None and not checkpoint_path.exists():
        source = (load_source or load_checkpoint)(init_from)
        _check_same_model(source, task, init_from)
        model.load_state_dict(source["model"])
        first_batch = source.get("first_batch", 0) + source["step"]
        name = source.get("name", str(init_from))
        data = {**data, SOURCE_KEY: {"checkpoint": name, "step": source["step"], "data": source["data"]}}
        if carry_optimizer:
            _carry_optimizer(optimizer, source, init_from)
            data[SOURCE_KEY]["optimizer_carried"] = True
        log.info(
            "initialising %s from %s (step %d); batches from %d on", task.name, init_from, source["step"], first_batch
        )
    if checkpoint_path.exists():
        checkpoint = load_checkpoint(checkpoint_path)
        _check_resumable(checkpoint, task, config, checkpoint_path)
        model.load_state_dict(checkpoint["model"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        scheduler.load_state_dict(checkpoint["scheduler"])
        step, seconds, metrics = checkpoint["step"], checkpoint["seconds"], checkpoint["metrics"]
        first_batch = checkpoint.get("first_batch", 0)
        data = checkpoint["data"]
        log.info("resuming %s from step %d of %d (%s)", task.name, step, config.steps, checkpoint_path)
    run_dir.mkdir(parents=True, exist_ok=True)  # once the sources have been read: a refused run leaves no folder
    loss_log = LossLog(run_dir / "losses.csv", resume_step=step)

    def save() -> None:
        state = {
            "task": task.name,
            "model_config": task.model_config(),
            "loop_config": dataclasses.asdict(config),
            "data": data,
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "step": step,
            "first_batch": first_batch,
            "seconds": seconds,
            "metrics": metrics,
        }
        temporary = checkpoint_path.with_suffix(".tmp")
        torch.save(state, temporary)
        temporary.replace(checkpoint_path)
        loss_log.plot(run_dir / "losses.png", f"{task.name}: step {step}")

    if config.bf16 and place.type == "cpu" and not bf16_is_native():
        log.warning(
            "bf16 autocast on a CPU without native bfloat16 (%s): emulated, it is many times slower than float32 "
            "(fewer than 10 steps in 7 min against 3 s a step for DetNet lite on an AVX2 EPYC); train without --bf16",
            torch.backends.cpu.get_cpu_capability(),
        )
    model.train()
    bar = tqdm(total=config.steps, initial=step, desc=task.name, disable=not progress, dynamic_ncols=True)
    batches = torch.utils.data.DataLoader(
        RunBatches(task, config, first_batch),
        batch_size=None,
        sampler=range(step, config.steps),
        num_workers=loader_workers,
        pin_memory=place.type == "cuda",
    )
    with _cudnn_autotuning(place):
        started = time.perf_counter()
        for host_batch in batches:
            batch = {name: value.to(place, non_blocking=True) for name, value in host_batch.items()}
            with torch.autocast(place.type, dtype=torch.bfloat16, enabled=config.bf16):
                terms = task.losses(model, batch)
            optimizer.zero_grad(set_to_none=True)
            terms["total"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            optimizer.step()
            scheduler.step()
            step += 1
            seconds += time.perf_counter() - started
            if step % config.log_every == 0 or step == config.steps:
                metrics = {name: float(value.detach()) for name, value in terms.items()}
                loss_log.append(step, metrics)
                bar.set_postfix(loss=f"{metrics['total']:.4g}")
            if step % config.checkpoint_every == 0 or step == config.steps:
                save()
            bar.update(1)
            started = time.perf_counter()
    bar.close()
    model.to("cpu").eval()
    return TrainingResult(model=model, step=step, metrics=metrics, seconds=seconds)


def parameter_groups(model: torch.nn.Module, learning_rate: float) -> list[dict[str, Any]]:
    """The optimiser's parameter groups: the model's own ``parameter_groups(learning_rate)`` where it has them (a
    lower rate for a pretrained trunk, say), else all its parameters at ``learning_rate``; frozen parameters
    (``requires_grad`` false) are left out."""
    if hasattr(model, "parameter_groups"):
        groups = model.parameter_groups(learning_rate)
    else:
        groups = [{"params": list(model.parameters()), "lr": learning_rate}]
    return [{**group, "params": [p for p in group["params"] if p.requires_grad]} for group in groups]


@contextlib.contextmanager
def _cudnn_autotuning(place: torch.device) -> Iterator[None]:
    """On a GPU, let cuDNN time its convolution kernels once and keep the fastest for the block (every batch has
    one shape), then set the process's choice back."""
    if place.type != "cuda":
        yield
        return
    before = torch.backends.cudnn.benchmark
    torch.backends.cudnn.benchmark = True
    try:
        yield
    finally:
        torch.backends.cudnn.benchmark = before


class RunBatches(torch.utils.data.Dataset):
    """Batch ``k`` of a run: ``task.batch`` on the generator seeded ``(seed, first_batch + k)``, ``k`` its step.

    Indexed by step, so a ``DataLoader`` over the steps still to run gives the batches of an uninterrupted run in
    order, from any number of worker processes.
    """

    def __init__(self, task: TrainingTask, config: LoopConfig, first_batch: int) -> None:
        self.task, self.config, self.first_batch = task, config, first_batch

    def __len__(self) -> int:
        return self.config.steps

    def __getitem__(self, step: int) -> dict[str, torch.Tensor]:
        generator = np.random.default_rng((self.config.seed, self.first_batch + step))
        return self.task.batch(generator, self.config.batch_size)


def training_device(name: str) -> torch.device:
    """The torch device ``name`` names, refused (``ValueError``, naming it) where this machine has no such device."""
    try:
        device = torch.device(name)
    except RuntimeError as error:
        raise ValueError(f"device {name!r}: not a torch device name ({error})") from None
    if device.type == "cuda":
        count = torch.cuda.device_count()
        if count == 0 or (device.index or 0) >= count:
            raise ValueError(f"device {name!r}: this machine has {count} CUDA device(s); train on 'cpu'")
    elif device.type != "cpu":
        raise ValueError(f"device {name!r}: training runs on 'cpu' or 'cuda[:N]'")
    return device


def bf16_is_native() -> bool:
    """Whether oneDNN has native bfloat16 kernels on this CPU (AVX-512 BF16 or AMX); otherwise autocast emulates."""
    return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


def load_checkpoint(path: Path) -> dict[str, Any]:
    """A checkpoint written by ``train`` (weights only in tensors; configs as plain dicts).

    Raises:
        FileNotFoundError: no such file; ValueError: one that is not a readable checkpoint, naming it.
    """
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such checkpoint") from None
    except (RuntimeError, EOFError, pickle.UnpicklingError) as error:
        raise ValueError(f"{path}: not a readable checkpoint ({str(error).splitlines()[0]})") from None


def _learning_rate_factor(step: int, config: LoopConfig) -> float:
    if step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps)
    return 0.01 + 0.99 * 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))


def _carry_optimizer(optimizer: torch.optim.Optimizer, source: dict[str, Any], path: Path) -> None:
    """Load ``source``'s optimiser state (moments, step counts) into ``optimizer``, keeping every hyperparameter
    ``optimizer`` was built with (learning rate and schedule, weight decay, betas, eps)."""
    if "optimizer" not in source:
        raise ValueError(f"{path}: holds no optimiser state to carry (an exported model?); start without it")
    own = [{key: value for key, value in group.items() if key != "params"} for group in optimizer.param_groups]
    optimizer.load_state_dict(source["optimizer"])
    for group, settings in zip(optimizer.param_groups, own, strict=True):
        group.update(settings)


RESUME_CHECKED_DATA: tuple[str, ...] = (
    "dataset",
    "loss_weights",
    "posdata",
    "negative_fraction",
    "fraction_2d_only",
    "augment",
    "procedural_backgrounds",
    "framing",
    "distillation",
)
"""The data-description fields a resume must keep: what each step optimises and how its batches are made. The rest
(where the renders lie, how many a render still adding them holds) may change."""


def _check_resumable(checkpoint: dict[str, Any], task: TrainingTask, config: LoopConfig, path: Path) -> None:
    """Refuse to resume a run whose model, optimisation or data settings differ, naming the field.

    ``steps`` may change (to train longer, or to end the schedule sooner); nothing else of the loop may, nor the
    ``RESUME_CHECKED_DATA`` fields of the data description.
    """
    _check_same_model(checkpoint, task, path)
    saved_loop = {k: v for k, v in checkpoint["loop_config"].items() if k != "steps"}
    wanted_loop = {k: v for k, v in dataclasses.asdict(config).items() if k != "steps"}
    check_same_settings("loop", saved_loop, wanted_loop, path)
    wanted_data = task.data_description()
    check_same_settings(
        "data",
        {key: checkpoint["data"].get(key) for key in RESUME_CHECKED_DATA},
        {key: wanted_data.get(key) for key in RESUME_CHECKED_DATA},
        path,
    )


def check_task(checkpoint: dict[str, Any], task_name: str, path: Path) -> None:
    """Raise ``ValueError`` naming ``path`` unless its ``checkpoint`` is of a ``task_name`` run."""
    if checkpoint.get("task") != task_name:
        raise ValueError(f"{path}: holds a {checkpoint.get('task')} run, not a {task_name} one")


def _check_same_model(checkpoint: dict[str, Any], task: TrainingTask, path: Path) -> None:
    check_task(checkpoint, task.name, path)
    check_same_settings("model", checkpoint["model_config"], task.model_config(), path)


def check_same_settings(label: str, old: dict[str, Any], new: dict[str, Any], path: Path) -> None:
    """Refuse to resume (``ValueError``, naming ``path`` and the field) where a saved setting is not the new one."""
    for key in sorted(old.keys() | new.keys()):
        if old.get(key) != new.get(key):
            raise ValueError(
                f"{path}: cannot continue: {label} setting {key!r} was {old.get(key)!r}, now {new.get(key)!r}; "
                "use another run folder or the same settings"
            )
