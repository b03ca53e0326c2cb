"""Train IKNet on sampled poses: ``python -m training.train_iknet --run-dir DIR [--steps N] [--bf16]``.

Every batch is drawn fresh from the pose sampler (random gesture mixes, global rotation and β), half
of it corrupted by the DetNet noise model; the run folder (outside the repository) holds the
checkpoint, the loss CSV and its plot, and a stopped run resumes where it stopped.

With ``--posdata FILE`` (repeatable; ``training.evaluation.posdata``: DetNet's predictions on the training renders, the
paper's 3DPosData) a share ``--posdata-fraction`` of every batch (default 0.5) is drawn from those files instead,
their input built from DetNet's xyz as the product builds it; the rest still comes from the pose sampler.
Fine-tune a trained run with ``--init-from RUN/checkpoint.pt --posdata posdata.npz`` into a new ``--run-dir``, or
the shipped model with ``--init-from assets/models/iknet.onnx`` (``training.export.iknet_import`` rebuilds it).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import torch

from addon.core.hand_model import HandModel, default_hand_model

from .data.ik_data import IKSamples, JointNoiseConfig, corrupt_joints, make_ik_samples
from .evaluation.posdata import PosData, load_posdata
from .export.iknet_import import iknet_checkpoint_from_onnx
from .losses.iknet_losses import IKLossWeights, iknet_losses
from .models.iknet import IKNet, IKNetConfig
from .render.pose_sampler import PoseSampler, PoseSamplerConfig
from .runs.loop import LoopConfig, load_checkpoint
from .runs.loop_cli import add_loop_arguments, train_from_arguments

DEFAULT_POSDATA_FRACTION = 0.5


class IKNetTask:
    """IKNet on the pose sampler, and on DetNet's predictions when ``posdata`` is given, as a
    ``training.runs.loop.TrainingTask``.

    Args:
        posdata: ``training.evaluation.posdata`` samples, read with the same ``hand_model``.
        posdata_fraction: share of each batch drawn from ``posdata``, in (0, 1].
    """

    name = "iknet"

    def __init__(
        self,
        model_config: IKNetConfig | None = None,
        sampler_config: PoseSamplerConfig | None = None,
        noise_config: JointNoiseConfig | None = None,
        loss_weights: IKLossWeights | None = None,
        hand_model: HandModel | None = None,
        posdata: PosData | None = None,
        posdata_fraction: float = DEFAULT_POSDATA_FRACTION,
    ) -> None:
        if not 0.0 < posdata_fraction <= 1.0:
            raise ValueError(f"posdata fraction is {posdata_fraction}; expected a share in (0, 1]")
        self.config = model_config or IKNetConfig()
        self.hand_model = hand_model or default_hand_model()
        self.sampler = PoseSampler(self.hand_model, sampler_config)
        self.noise_config = noise_config or JointNoiseConfig()
        self.loss_weights = loss_weights or IKLossWeights()
        self.posdata = posdata
        self.posdata_fraction = posdata_fraction

    def build_model(self) -> torch.nn.Module:
        return IKNet(self.config)

    def model_config(self) -> dict[str, Any]:
        return dataclasses.asdict(self.config)

    def data_description(self) -> dict[str, Any]:
        description = {
            "source": "pose sampler (no MoCap): gestures, blends and uniform poses within joint limits",
            "hand_model": self.hand_model.source,
            "sampler": dataclasses.asdict(self.sampler.config),
            "noise": dataclasses.asdict(self.noise_config),
            "loss_weights": dataclasses.asdict(self.loss_weights),
        }
        if self.posdata is not None:
            description["posdata"] = {"files": self.posdata.files, "fraction": self.posdata_fraction}
        return description

    def batch(self, generator: np.random.Generator, batch_size: int) -> dict[str, torch.Tensor]:
        if self.posdata is None:
            return _as_batch([self._sampled(generator, batch_size)])
        from_posdata = round(self.posdata_fraction * batch_size)
        parts = [self.posdata.samples(generator.integers(len(self.posdata), size=from_posdata), self.hand_model)]
        if from_posdata < batch_size:
            parts.append(self._sampled(generator, batch_size - from_posdata))
        return _as_batch(parts)

    def _sampled(self, generator: np.random.Generator, count: int) -> IKSamples:
        """``count`` pose-sampler samples, corrupted by the DetNet noise model."""
        poses = self.sampler.sample(generator, count)
        return make_ik_samples(poses, corrupt_joints(poses.joints, generator, self.noise_config))

    def losses(self, model: torch.nn.Module, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        quat, raw = model.forward_with_raw(batch["features"])
        return iknet_losses(quat, raw, batch, self.loss_weights)


def _as_batch(parts: list[IKSamples]) -> dict[str, torch.Tensor]:
    """The samples of ``parts``, in order, as one batch for ``iknet_losses`` (all with rotations)."""
    features = np.concatenate([part.features for part in parts])
    return {
        "features": torch.from_numpy(features),
        "target_joints": torch.from_numpy(np.concatenate([part.target_joints for part in parts])),
        "quat_global": torch.from_numpy(np.concatenate([part.quat_global for part in parts])),
        "has_rotation": torch.ones(len(features), dtype=torch.bool),
    }


CALIBRATION_SAMPLES = 512
"""Training samples whose statistics an IKNet rebuilt from ONNX takes as its BatchNorm statistics."""


def load_source(path: Path, task: IKNetTask) -> dict[str, Any]:
    """The checkpoint ``--init-from`` names, or one rebuilt from an exported ``.onnx`` IKNet, its BatchNorm
    statistics from ``CALIBRATION_SAMPLES`` of ``task``'s batches (generator seeded 0; ``iknet_import``)."""
    if path.suffix != ".onnx":
        return load_checkpoint(path)
    return iknet_checkpoint_from_onnx(path, task.batch(np.random.default_rng(0), CALIBRATION_SAMPLES)["features"])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    defaults = LoopConfig(steps=60_000, batch_size=512, learning_rate=1e-3, warmup_steps=500, checkpoint_every=1000)
    add_loop_arguments(parser, defaults)
    parser.add_argument("--width", type=int, default=IKNetConfig.width)
    parser.add_argument("--posdata", type=Path, action="append", help="a training.evaluation.posdata file (repeatable)")
    parser.add_argument(
        "--posdata-fraction",
        type=float,
        default=DEFAULT_POSDATA_FRACTION,
        help=f"share of each batch from --posdata, in (0, 1] (default {DEFAULT_POSDATA_FRACTION})",
    )
    args = parser.parse_args(argv)
    if not 0.0 < args.posdata_fraction <= 1.0:
        parser.error(f"--posdata-fraction {args.posdata_fraction}: expected a share in (0, 1]")
    hand_model = default_hand_model()
    try:
        posdata = None if args.posdata is None else load_posdata(args.posdata, hand_model)
    except (OSError, ValueError) as error:
        parser.error(str(error))
    task = IKNetTask(
        IKNetConfig(width=args.width), hand_model=hand_model, posdata=posdata, posdata_fraction=args.posdata_fraction
    )
    train_from_arguments(task, args, parser, load_source=lambda path: load_source(path, task))


if __name__ == "__main__":
    main()
