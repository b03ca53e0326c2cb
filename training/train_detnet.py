"""Train DetNet: ``python -m training.train_detnet --run-dir DIR [--variant lite|paper] [--steps N] [--bf16]``.

Batches come from the dataset named by ``--data``; for now that is only ``toy`` (painted stick hands,
``training.detnet_data``), until rendered shards exist. The run folder (outside the repository) holds the
checkpoint, the loss CSV and its plot, and a stopped run resumes where it stopped.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import torch

from .detnet_data import ToyHandDataset
from .detnet_losses import DetNetLossWeights, detnet_losses
from .loop import LoopConfig
from .loop_cli import add_loop_arguments, train_from_arguments
from .models.detnet import DetNet, DetNetConfig, readout


class DetNetDataset(Protocol):
    """A source of batches in the format of ``training.detnet_data``."""

    def description(self) -> dict[str, Any]: ...

    def batch(self, generator: np.random.Generator, batch_size: int) -> dict[str, torch.Tensor]: ...


DATASETS: dict[str, Callable[[], DetNetDataset]] = {"toy": ToyHandDataset}
"""``--data`` choices."""


class DetNetTask:
    """DetNet on a ``DetNetDataset``, as a ``training.loop.TrainingTask``.

    Besides the loss terms it logs two read-out metrics of the batch (not optimised): ``uv_px``, the mean
    2D error of visible joints in crop pixels, and ``xyz``, the mean 3D error of samples with 3D labels in
    reference-bone lengths.
    """

    name = "detnet"

    def __init__(
        self,
        model_config: DetNetConfig | None = None,
        dataset: DetNetDataset | None = None,
        loss_weights: DetNetLossWeights | None = None,
    ) -> None:
        self.config = model_config or DetNetConfig()
        self.dataset = dataset or ToyHandDataset()
        self.loss_weights = loss_weights or DetNetLossWeights()

    def build_model(self) -> torch.nn.Module:
        return DetNet(self.config)

    def model_config(self) -> dict[str, Any]:
        return dataclasses.asdict(self.config)

    def data_description(self) -> dict[str, Any]:
        return {**self.dataset.description(), "loss_weights": dataclasses.asdict(self.loss_weights)}

    def batch(self, generator: np.random.Generator, batch_size: int) -> dict[str, torch.Tensor]:
        return self.dataset.batch(generator, batch_size)

    def losses(self, model: torch.nn.Module, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        maps = model(batch["images"])
        terms = detnet_losses(maps, batch, self.loss_weights)
        with torch.no_grad():
            uv, xyz, _ = readout(maps)
            visible, has_3d = batch["visible"], batch["has_3d"]
            uv_error = (uv - batch["uv"]).norm(dim=-1)
            xyz_error = (xyz - batch["xyz"]).norm(dim=-1)
            terms["uv_px"] = uv_error[visible].mean() if visible.any() else uv_error.new_zeros(())
            terms["xyz"] = xyz_error[has_3d].mean() if has_3d.any() else xyz_error.new_zeros(())
        return terms


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", choices=("lite", "paper"), default=DetNetConfig.variant)
    parser.add_argument("--data", choices=sorted(DATASETS), default="toy", help="where the batches come from")
    defaults = LoopConfig(steps=20_000, batch_size=32, learning_rate=1e-3, warmup_steps=500, checkpoint_every=500)
    add_loop_arguments(parser, defaults)
    args = parser.parse_args(argv)
    train_from_arguments(DetNetTask(DetNetConfig(variant=args.variant), DATASETS[args.data]()), args, parser)


if __name__ == "__main__":
    main()
