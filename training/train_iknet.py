"""Train IKNet on sampled poses: ``python -m training.train_iknet --run-dir DIR [--steps N] [--bf16]``.

Every batch is drawn fresh from the pose sampler (random gesture mixes, global rotation and β), half
of it corrupted by the DetNet noise model; the run folder (outside the repository) holds the
checkpoint, the loss CSV and its plot, and a stopped run resumes where it stopped.
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

import numpy as np
import torch

from addon.core.hand_model import HandModel, default_hand_model

from .ik_data import JointNoiseConfig, corrupt_joints, make_ik_samples
from .iknet_losses import IKLossWeights, iknet_losses
from .loop import LoopConfig
from .loop_cli import add_loop_arguments, train_from_arguments
from .models.iknet import IKNet, IKNetConfig
from .pose_sampler import PoseSampler, PoseSamplerConfig


class IKNetTask:
    """IKNet on the pose sampler, as a ``training.loop.TrainingTask``."""

    name = "iknet"

    def __init__(
        self,
        model_config: IKNetConfig | None = None,
        sampler_config: PoseSamplerConfig | None = None,
        noise_config: JointNoiseConfig | None = None,
        loss_weights: IKLossWeights | None = None,
        hand_model: HandModel | None = None,
    ) -> None:
        self.config = model_config or IKNetConfig()
        self.hand_model = hand_model or default_hand_model()
        self.sampler = PoseSampler(self.hand_model, sampler_config)
        self.noise_config = noise_config or JointNoiseConfig()
        self.loss_weights = loss_weights or IKLossWeights()

    def build_model(self) -> torch.nn.Module:
        return IKNet(self.config)

    def model_config(self) -> dict[str, Any]:
        return dataclasses.asdict(self.config)

    def data_description(self) -> dict[str, Any]:
        return {
            "source": "pose sampler (no MoCap): gestures, blends and uniform poses within joint limits",
            "hand_model": self.hand_model.source,
            "sampler": dataclasses.asdict(self.sampler.config),
            "noise": dataclasses.asdict(self.noise_config),
            "loss_weights": dataclasses.asdict(self.loss_weights),
        }

    def batch(self, generator: np.random.Generator, batch_size: int) -> dict[str, torch.Tensor]:
        poses = self.sampler.sample(generator, batch_size)
        samples = make_ik_samples(poses, corrupt_joints(poses.joints, generator, self.noise_config))
        return {
            "features": torch.from_numpy(samples.features),
            "target_joints": torch.from_numpy(samples.target_joints),
            "quat_global": torch.from_numpy(samples.quat_global),
            "has_rotation": torch.ones(batch_size, dtype=torch.bool),
        }

    def losses(self, model: torch.nn.Module, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        quat, raw = model.forward_with_raw(batch["features"])
        return iknet_losses(quat, raw, batch, self.loss_weights)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    defaults = LoopConfig(steps=60_000, batch_size=512, learning_rate=1e-3, warmup_steps=500, checkpoint_every=1000)
    add_loop_arguments(parser, defaults)
    parser.add_argument("--width", type=int, default=IKNetConfig.width)
    args = parser.parse_args(argv)
    train_from_arguments(IKNetTask(IKNetConfig(width=args.width)), args, parser)


if __name__ == "__main__":
    main()
