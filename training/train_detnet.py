"""Train DetNet: ``python -m training.train_detnet --run-dir DIR [--variant lite|paper|mediapipe] [--steps N]``.

Batches come from the dataset named by ``--data``: ``toy`` (painted stick hands, ``training.data.detnet_data``;
the default) or ``rendered``, Blender renders (``training.render.render_data``) composited over background photos
with augmentation (``training.data.render_dataset``)::

    python -m training.train_detnet --run-dir DIR --data rendered --data-dir RENDERS [RENDERS ...] --backgrounds BG

``BG`` holds the background files (``training.data.backgrounds`` says how to fetch them); only ``TRAIN_BACKGROUNDS``
are used. The run folder (outside the repository) holds the checkpoint, the loss CSV and its plot, and a
stopped run resumes where it stopped. ``--init-from`` takes another run's checkpoint or an exported ``lite`` or
``paper`` or ``mediapipe`` DetNet (``training.export.onnx_import``).

``--variant mediapipe`` (``training.models.landmark_detnet``) starts from MediaPipe's real-trained landmark network
(the pinned wheel is fetched once, ``training.convert``), reads 224 px upright crops turned by up to ±30° in
training (as the tracker gives them), and adds the distillation terms of ``training.losses.lwf`` to DetNet's loss. Keep
it in float32 (no ``--bf16``): autocast moves the converted network's landmarks by up to 20 px and is no faster here.
``--wheel-trunk`` takes only the heads from ``--init-from``: the trunk is MediaPipe's again, as the wheel holds it, so
a net whose trunk was trained can go on with more of it frozen (``--frozen-until``).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from .data.augment import UPRIGHT_AUGMENT, AugmentConfig
from .data.backgrounds import training_backgrounds
from .data.detnet_data import ToyHandConfig, ToyHandDataset
from .data.render_dataset import RenderedHandDataset, render_split
from .export.onnx_import import detnet_checkpoint_from_onnx
from .losses.detnet_losses import DetNetLossWeights, detnet_losses
from .losses.lwf import DistillationWeights, FrozenOriginal, distillation_losses
from .models.detnet import DetNetConfig, readout
from .models.landmark_detnet import FROZEN_SIDES, LandmarkDetNet, LandmarkDetNetOutput
from .models.variants import DETNET_VARIANTS, build_detnet, variant_framing
from .runs.loop import LoopConfig, load_checkpoint
from .runs.loop_cli import add_loop_arguments, train_from_arguments


class DetNetDataset(Protocol):
    """A source of batches in the format of ``training.data.detnet_data``."""

    def description(self) -> dict[str, Any]: ...

    def batch(self, generator: np.random.Generator, batch_size: int) -> dict[str, torch.Tensor]: ...


DATASETS = ("toy", "rendered")
"""``--data`` choices."""


class DetNetTask:
    """DetNet on a ``DetNetDataset``, as a ``training.runs.loop.TrainingTask``.

    Besides the loss terms it logs two read-out metrics of the batch (not optimised): ``uv_px``, the mean
    2D error of visible joints in crop pixels, and ``xyz``, the mean 3D error of samples with 3D labels in
    reference-bone lengths. The ``mediapipe`` variant's loss also holds the distillation terms
    (``training.losses.lwf``).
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
        self.distillation = DistillationWeights() if self.config.variant == "mediapipe" else None
        self._original: FrozenOriginal | None = None

    def build_model(self) -> torch.nn.Module:
        return build_detnet(self.config)

    def model_config(self) -> dict[str, Any]:
        """The config's fields; ``frozen_until`` only for the variant it applies to, so checkpoints and
        files of the other variants keep the settings they were written with."""
        config = dataclasses.asdict(self.config)
        if self.config.variant != "mediapipe":
            del config["frozen_until"]
        return config

    def data_description(self) -> dict[str, Any]:
        description = {**self.dataset.description(), "loss_weights": dataclasses.asdict(self.loss_weights)}
        if self.distillation is not None:
            description["distillation"] = dataclasses.asdict(self.distillation)
        return description

    def batch(self, generator: np.random.Generator, batch_size: int) -> dict[str, torch.Tensor]:
        return self.dataset.batch(generator, batch_size)

    def losses(self, model: torch.nn.Module, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        maps = model(batch["images"])
        terms = detnet_losses(maps, batch, self.loss_weights)
        if isinstance(maps, LandmarkDetNetOutput) and self.distillation is not None:
            self._original = self._original or FrozenOriginal()
            terms.update(distillation_losses(maps, self._original, self.distillation))
            terms["total"] = terms["total"] + terms["lwf"]
        with torch.no_grad():
            uv, xyz, _ = readout(maps, batch["images"].shape[1] / maps.heatmaps.shape[-1])
            visible, has_3d = batch["visible"], batch["has_3d"]
            uv_error = (uv - batch["uv"]).norm(dim=-1)
            xyz_error = (xyz - batch["xyz"]).norm(dim=-1)
            terms["uv_px"] = _masked_mean(uv_error, visible)
            terms["xyz"] = _masked_mean(xyz_error, has_3d)
        return terms


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` where ``mask`` holds (its leading dimensions: ``(N, 21)`` or ``(N,)`` for ``(N, 21)``
    values), 0 where it never does; values outside the mask may be NaN (2D-only samples' xyz). No host-device sync."""
    inside = mask.reshape(mask.shape + (1,) * (values.dim() - mask.dim())).expand_as(values)
    return torch.where(inside, values, 0.0).sum() / inside.sum().clamp_min(1)


CALIBRATION_CROPS = 64
"""Training crops whose statistics a DetNet rebuilt from ONNX takes as its BatchNorm statistics."""


def load_source(path: Path, task: DetNetTask, wheel_trunk: bool = False) -> dict[str, Any]:
    """The checkpoint ``--init-from`` names, or one rebuilt from an exported ``.onnx`` DetNet.

    The rebuilt net's BatchNorm statistics come from ``CALIBRATION_CROPS`` crops of ``task``'s data (batch
    generator seeded 0; ``training.export.onnx_import``). With ``wheel_trunk`` (a ``mediapipe`` source and task)
    the source's trunk weights are replaced by MediaPipe's own and its ``frozen_until`` by ``task``'s: only its
    heads carry over.
    """
    refusal = f"{path}: --wheel-trunk needs a mediapipe DetNet and --variant mediapipe"
    if wheel_trunk and task.config.variant != "mediapipe":
        raise ValueError(refusal)
    if path.suffix != ".onnx":
        source = load_checkpoint(path)
    else:
        images = task.batch(np.random.default_rng(0), CALIBRATION_CROPS)["images"]
        source = detnet_checkpoint_from_onnx(path, images)
    if wheel_trunk:
        if source["model_config"].get("variant") != "mediapipe":
            raise ValueError(refusal)
        wheel = LandmarkDetNet(task.config).state_dict()
        trunk = {key: value for key, value in wheel.items() if key.startswith("trunk.")}
        source["model"] = {**source["model"], **trunk}
        source["model_config"] = {**source["model_config"], "frozen_until": task.config.frozen_until}
    return source


def build_dataset(args: argparse.Namespace, parser: argparse.ArgumentParser) -> DetNetDataset:
    """The dataset ``--data`` names; a missing or empty folder ends the command with a message naming it."""
    framing = variant_framing(args.variant)
    if args.data == "toy":
        return ToyHandDataset(ToyHandConfig(crop_size=framing.size))
    if not args.data_dir or args.backgrounds is None:
        parser.error("--data rendered needs --data-dir and --backgrounds")
    held_out = [folder for folder in args.data_dir if render_split(folder) == "test"]
    if held_out:
        parser.error(f"{held_out[0]}: renders of the held-out test split (its tones and seed are never trained on)")
    try:
        backgrounds = training_backgrounds(args.backgrounds)
        return RenderedHandDataset(
            args.data_dir,
            backgrounds,
            augment=UPRIGHT_AUGMENT if framing.upright else AugmentConfig(),
            fraction_2d_only=args.fraction_2d_only,
            negative_fraction=args.negative_fraction,
            framing=framing,
        )
    except (OSError, ValueError) as error:
        parser.error(str(error))


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``main``: the data, the loss weights, and the loop options (``training.runs.loop_cli``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", choices=DETNET_VARIANTS, default=DetNetConfig.variant)
    parser.add_argument(
        "--frozen-until",
        type=int,
        choices=FROZEN_SIDES,
        default=DetNetConfig.frozen_until,
        help="mediapipe variant: the last trunk stage (map side) kept as MediaPipe trained it",
    )
    parser.add_argument("--data", choices=DATASETS, default="toy", help="where the batches come from")
    parser.add_argument("--data-dir", type=Path, nargs="+", help="render folders, for --data rendered")
    parser.add_argument(
        "--backgrounds", type=Path, help="background folder (training.data.backgrounds), --data rendered"
    )
    parser.add_argument(
        "--fraction-2d-only", type=float, default=0.0, help="rendered samples trained as if without 3D labels"
    )
    parser.add_argument(
        "--negative-fraction",
        type=float,
        default=0.0,
        help="rendered-data batches' share of background crops without a hand (trains a low confidence there)",
    )
    parser.add_argument(
        "--heatmap-weight",
        type=float,
        default=DetNetLossWeights.heatmap,
        help="weight of the heatmap term; above 1 makes up for the sigmoid's small slope while the maps are flat",
    )
    parser.add_argument("--heatmap-bce", action="store_true", help="cross-entropy heatmap term (DetNetLossWeights)")
    parser.add_argument(
        "--wheel-trunk",
        action="store_true",
        help="mediapipe variant, with --init-from: only its heads; the trunk is MediaPipe's as the wheel holds it",
    )
    defaults = LoopConfig(steps=20_000, batch_size=32, learning_rate=1e-3, warmup_steps=500, checkpoint_every=500)
    add_loop_arguments(parser, defaults)
    return parser


def build_task(args: argparse.Namespace, parser: argparse.ArgumentParser) -> DetNetTask:
    """The task ``build_parser``'s ``args`` describe (a bad data folder ends the command, naming it)."""
    weights = DetNetLossWeights(heatmap=args.heatmap_weight, heatmap_bce=args.heatmap_bce)
    config = DetNetConfig(variant=args.variant, frozen_until=args.frozen_until)
    return DetNetTask(config, build_dataset(args, parser), weights)


def main(argv: list[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.wheel_trunk and (args.init_from is None or args.variant != "mediapipe"):
        parser.error("--wheel-trunk takes the heads from --init-from onto a --variant mediapipe DetNet: name both")
    task = build_task(args, parser)
    train_from_arguments(task, args, parser, load_source=lambda path: load_source(path, task, args.wheel_trunk))


if __name__ == "__main__":
    main()
