"""DetNet: a 128×128 RGB hand crop → 21 heatmaps, delta maps and location maps (Zhou et al. 2020, §4).

Two named variants (``VARIANTS``) share the heads and the contract and differ in the trunk that turns the
crop into a 32×32 feature volume, and in the width of the heads:

- ``paper``: the paper's ResNet-50-style trunk as in its reference implementation (CalciferZh/minimal-hand,
  ``detnet.py``): a 7×7/2 stem, bottleneck stages of 256, 512 and 1024 channels that stop striding at 32×32
  and grow the receptive field by dilation (2, then 4) instead, and a 3×3 squeeze to 256 channels; heads
  256 wide. 12.97 M parameters, 27.5 GFLOPs per crop.
- ``lite``: a MobileNetV2-style inverted-residual encoder (64×64 → 32×32 → 16×16 → 8×8, the last stage
  dilated) whose coarser stages are upsampled and added back at 32×32 (96 channels), heads 96 wide (at
  the paper's 256 the heads alone would cost 1.96 GFLOPs). 2.42 M parameters, 1.32 GFLOPs per crop (0.58 in
  the trunk), real time on CPU.

``benchmarks/detnet_flops.py`` counts and times both (FLOPs = 2 × multiply-accumulates).

Heads (both variants, as in the paper): two normalised-coordinate channels are concatenated to the
features F; a 2-layer conv head (3×3 conv-BN-ReLU, 1×1 conv, sigmoid) gives the heatmaps H from F; the
delta maps D come from [F, H] and the location maps L from [F, H, D] through heads of the same shape
without the sigmoid.

Contract: input ``(N, 128, 128, 3)`` RGB, NHWC, uint8 or float in [0, 255]; normalisation
(``x / 255 − 0.5``) happens inside the graph. Maps are 32×32, one cell covering 4×4 crop pixels.
Joints are in DESIGN.md order (``addon.core.skeleton.JOINT_NAMES``); xyz is camera axes, relative to
the middle MCP (``ROOT_JOINT``), divided by the wrist → middle-MCP length (``REFERENCE_BONE``); delta map
``b`` holds the unit direction of bone ``b`` (parent(b) → b), zero for the wrist.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn

from addon.core.skeleton import NUM_JOINTS

CROP_SIZE = 128
"""Side of the input crop, pixels."""

MAP_SIZE = 32
"""Side of every output map, cells."""

MAP_STRIDE = CROP_SIZE // MAP_SIZE
"""Crop pixels per map cell along each axis (4)."""


@dataclass(frozen=True)
class DetNetConfig:
    """Which DetNet to build (saved in every checkpoint).

    Attributes:
        variant: a key of ``VARIANTS``: ``"lite"`` (real time on CPU) or ``"paper"`` (the paper's trunk).
        heatmap_prior: initial heatmap value everywhere (the bias of the sigmoid's input), so training
            starts near the mostly-zero targets instead of at 0.5.
        frozen_until: the ``mediapipe`` variant only: the side of the last trunk stage whose weights stay
            MediaPipe's (28, 14 or 7; ``landmark_detnet.TAPS``).
    """

    variant: str = "lite"
    heatmap_prior: float = 0.01
    frozen_until: int = 28


class DetNetMaps(NamedTuple):
    """DetNet's raw output for ``N`` crops (float32, or bfloat16 under autocast).

    Attributes:
        heatmaps: ``(N, 21, 32, 32)`` in (0, 1), per-joint confidence that a cell covers the joint.
        delta_maps: ``(N, 21, 3, 32, 32)`` unit bone directions (camera axes) read at the joint's cell.
        location_maps: ``(N, 21, 3, 32, 32)`` normalised xyz read at the joint's cell.
    """

    heatmaps: torch.Tensor
    delta_maps: torch.Tensor
    location_maps: torch.Tensor


# --- building blocks ---------------------------------------------------------------------------------


def conv_bn(
    in_channels: int,
    out_channels: int,
    kernel: int,
    stride: int = 1,
    dilation: int = 1,
    groups: int = 1,
    activation: type[nn.Module] | None = nn.ReLU,
) -> nn.Sequential:
    """Conv (no bias, "same" padding for odd kernels) → BatchNorm → optional activation."""
    layers: list[nn.Module] = [
        nn.Conv2d(
            in_channels,
            out_channels,
            kernel,
            stride=stride,
            padding=dilation * (kernel - 1) // 2,
            dilation=dilation,
            groups=groups,
            bias=False,
        ),
        nn.BatchNorm2d(out_channels),
    ]
    if activation is not None:
        layers.append(activation())
    return nn.Sequential(*layers)


class Bottleneck(nn.Module):
    """ResNet bottleneck as in the reference: 1×1 → 3×3 (stride, dilation) → 1×1, width ``out / 4``.

    The shortcut is the identity (or a ``stride``-max-pool) when the channels match, else a strided 1×1
    conv-BN; ReLU after the sum.
    """

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1, dilation: int = 1) -> None:
        super().__init__()
        width = out_channels // 4
        if in_channels != out_channels:
            self.shortcut: nn.Module = conv_bn(in_channels, out_channels, 1, stride, activation=None)
        elif stride > 1:
            self.shortcut = nn.MaxPool2d(stride, stride)
        else:
            self.shortcut = nn.Identity()
        self.residual = nn.Sequential(
            conv_bn(in_channels, width, 1),
            conv_bn(width, width, 3, stride, dilation),
            conv_bn(width, out_channels, 1, activation=None),
        )
        self.relu = nn.ReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.relu(self.shortcut(x) + self.residual(x))


class InvertedResidual(nn.Module):
    """MobileNetV2 block: 1×1 expand → 3×3 depthwise (stride, dilation) → 1×1 linear projection.

    Residual when the stride is 1 and the channels match; ReLU6 activations.
    """

    def __init__(self, in_channels: int, out_channels: int, expansion: int, stride: int = 1, dilation: int = 1) -> None:
        super().__init__()
        hidden = in_channels * expansion
        layers = [conv_bn(in_channels, hidden, 1, activation=nn.ReLU6)] if expansion != 1 else []
        layers += [
            conv_bn(hidden, hidden, 3, stride, dilation, groups=hidden, activation=nn.ReLU6),
            conv_bn(hidden, out_channels, 1, activation=None),
        ]
        self.block = nn.Sequential(*layers)
        self.residual = stride == 1 and in_channels == out_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.block(x)
        return x + y if self.residual else y


def inverted_stage(
    in_channels: int, out_channels: int, blocks: int, expansion: int, stride: int, dilations: tuple[int, ...] = (1,)
) -> nn.Sequential:
    """``blocks`` inverted residuals, the first one striding, dilations cycling over ``dilations``."""
    return nn.Sequential(
        *(
            InvertedResidual(
                in_channels if index == 0 else out_channels,
                out_channels,
                expansion,
                stride if index == 0 else 1,
                dilations[index % len(dilations)],
            )
            for index in range(blocks)
        )
    )


# --- trunks: (N, 3, 128, 128) normalised → (N, C, 32, 32) ---------------------------------------------


class PaperTrunk(nn.Module):
    """ResNet-50-style trunk of the reference implementation → ``(N, 256, 32, 32)``."""

    def __init__(self) -> None:
        super().__init__()
        self.stem = conv_bn(3, 64, 7, stride=2)  # 64×64
        self.stage1 = nn.Sequential(Bottleneck(64, 256), Bottleneck(256, 256), Bottleneck(256, 256, stride=2))
        self.stage2 = nn.Sequential(*(Bottleneck(256 if i == 0 else 512, 512, dilation=2) for i in range(4)))
        self.stage3 = nn.Sequential(*(Bottleneck(512 if i == 0 else 1024, 1024, dilation=4) for i in range(6)))
        self.squeeze = conv_bn(1024, 256, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.squeeze(self.stage3(self.stage2(self.stage1(self.stem(x)))))


class LiteTrunk(nn.Module):
    """Inverted-residual encoder to 8×8 with a top-down path back to 32×32 → ``(N, 96, 32, 32)``.

    Stem: 3×3/2 conv to 24 channels and a depthwise block to 16 at 64×64. Stages: 3 blocks of 32 channels
    at 32×32 (expansion 4), 5 of 64 at 16×16 and 6 of 160 at 8×8 (expansion 6, dilation alternating 1, 2,
    so the 8×8 stage sees the whole crop, which the 3D location maps need). Each stage is projected to 96
    channels by a 1×1 conv-BN; the coarser one is upsampled (bilinear) and added to the finer one (a
    feature pyramid's top-down path), and two inverted residuals at 32×32 mix the sum.
    """

    channels = 96

    def __init__(self) -> None:
        super().__init__()
        self.stem = nn.Sequential(conv_bn(3, 24, 3, stride=2, activation=nn.ReLU6), InvertedResidual(24, 16, 1))
        self.stage32 = inverted_stage(16, 32, blocks=3, expansion=4, stride=2)
        self.stage16 = inverted_stage(32, 64, blocks=5, expansion=6, stride=2)
        self.stage8 = inverted_stage(64, 160, blocks=6, expansion=6, stride=2, dilations=(1, 2))
        self.lateral32 = conv_bn(32, self.channels, 1, activation=None)
        self.lateral16 = conv_bn(64, self.channels, 1, activation=None)
        self.lateral8 = conv_bn(160, self.channels, 1, activation=None)
        self.upsample = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)
        self.fuse = inverted_stage(self.channels, self.channels, blocks=2, expansion=2, stride=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c32 = self.stage32(self.stem(x))
        c16 = self.stage16(c32)
        c8 = self.stage8(c16)
        p16 = self.lateral16(c16) + self.upsample(self.lateral8(c8))
        p32 = self.lateral32(c32) + self.upsample(p16)
        return self.fuse(p32)


@dataclass(frozen=True)
class DetNetVariant:
    """A named trunk with its output width and the width of the three heads' hidden layer."""

    build_trunk: Callable[[], nn.Module]
    feature_channels: int
    head_channels: int


VARIANTS: dict[str, DetNetVariant] = {
    "paper": DetNetVariant(PaperTrunk, feature_channels=256, head_channels=256),
    "lite": DetNetVariant(LiteTrunk, feature_channels=LiteTrunk.channels, head_channels=96),
}


# --- the network ----------------------------------------------------------------------------------


def head(in_channels: int, hidden: int, out_channels: int) -> nn.Sequential:
    """The paper's 2-layer map head: 3×3 conv-BN-ReLU, then a 1×1 conv with bias (no activation)."""
    return nn.Sequential(conv_bn(in_channels, hidden, 3), nn.Conv2d(hidden, out_channels, 1))


def coordinate_channels(size: int = MAP_SIZE) -> torch.Tensor:
    """``(1, 2, size, size)``: u (left → right) and v (top → bottom) of each cell, linearly in [−1, 1]."""
    ramp = torch.linspace(-1.0, 1.0, size)
    v, u = torch.meshgrid(ramp, ramp, indexing="ij")
    return torch.stack((u, v))[None]


class DetNet(nn.Module):
    """DetNet of the named variant; ``forward`` maps crops to ``DetNetMaps``."""

    def __init__(self, config: DetNetConfig | None = None) -> None:
        super().__init__()
        self.config = config or DetNetConfig()
        if self.config.variant not in VARIANTS:
            raise ValueError(f"unknown DetNet variant {self.config.variant!r}; expected one of {sorted(VARIANTS)}")
        variant = VARIANTS[self.config.variant]
        self.trunk = variant.build_trunk()
        joints, width = NUM_JOINTS, variant.head_channels
        channels = variant.feature_channels + 2
        self.heatmap_head = head(channels, width, joints)
        self.delta_head = head(channels + joints, width, joints * 3)
        self.location_head = head(channels + joints * 4, width, joints * 3)
        self.register_buffer("coordinates", coordinate_channels(), persistent=False)
        self._initialise()

    def _initialise(self) -> None:
        # Xavier-uniform convolutions as in the paper; small prediction layers as in the reference, and a
        # heatmap bias at the prior so the initial heatmaps are near the (mostly zero) targets.
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.xavier_uniform_(module.weight)
        for prediction in (self.heatmap_head[-1], self.delta_head[-1], self.location_head[-1]):
            nn.init.trunc_normal_(prediction.weight, std=0.01)
            nn.init.zeros_(prediction.bias)
        prior = torch.tensor(self.config.heatmap_prior)
        nn.init.constant_(self.heatmap_head[-1].bias, float(torch.log(prior / (1 - prior))))

    def features(self, images: torch.Tensor) -> torch.Tensor:
        """``(N, 128, 128, 3)`` RGB uint8 or float in [0, 255] → the trunk's ``(N, C, 32, 32)`` feature volume."""
        if images.dim() != 4 or tuple(images.shape[1:]) != (CROP_SIZE, CROP_SIZE, 3):
            raise ValueError(f"DetNet expects (N, {CROP_SIZE}, {CROP_SIZE}, 3) RGB crops, got {tuple(images.shape)}")
        x = images.to(torch.float32) / 255.0 - 0.5
        return self.trunk(x.permute(0, 3, 1, 2))

    def forward(self, images: torch.Tensor) -> DetNetMaps:
        """``(N, 128, 128, 3)`` RGB uint8 or float in [0, 255] → ``DetNetMaps`` (see there for shapes)."""
        features = self.features(images)
        batch = features.shape[0]
        coordinates = self.coordinates.to(features.dtype).expand(batch, -1, -1, -1)
        features = torch.cat((features, coordinates), dim=1)
        heatmaps = torch.sigmoid(self.heatmap_head(features))
        features = torch.cat((features, heatmaps), dim=1)
        deltas = self.delta_head(features)
        locations = self.location_head(torch.cat((features, deltas), dim=1))
        shape = (batch, NUM_JOINTS, 3, MAP_SIZE, MAP_SIZE)
        return DetNetMaps(heatmaps, deltas.reshape(shape), locations.reshape(shape))


# --- read-out --------------------------------------------------------------------------------------


def cell_to_crop_pixels(cell: torch.Tensor, stride: float = MAP_STRIDE) -> torch.Tensor:
    """Map coordinates (cells, cell ``k``'s centre at ``k``) → crop pixels (pixel ``p``'s centre at ``p``).

    With ``stride`` crop pixels per cell (4 here), cell ``k`` covers crop pixels ``4k … 4k + 3``, whose centre is
    ``4k + 1.5``: ``p = (k + 0.5) · 4 − 0.5``. The same formula places the heatmap targets
    (``training.losses.detnet_losses.heatmap_targets``).
    """
    return (cell + 0.5) * stride - 0.5


READOUT_RADIUS = 5
"""Half-side, in cells, of the window around each heatmap's peak that ``readout`` averages over (11×11 cells,
44 crop pixels: a finger's length at the evaluation crop's scale)."""


def _symmetric_radius(peak: torch.Tensor, size: int) -> torch.Tensor:
    """``READOUT_RADIUS`` cut to the distance of each peak cell from the nearer edge of a map ``size`` cells wide.

    Args:
        peak: int64 cell indices along one axis, any shape.

    Returns:
        int64 radii of ``peak``'s shape, 0 … ``READOUT_RADIUS``: a window of that half-side is centred on the
        peak cell and lies inside the map.
    """
    return torch.minimum(torch.minimum(peak, size - 1 - peak), torch.full_like(peak, READOUT_RADIUS))


def _normalised(weights: torch.Tensor) -> torch.Tensor:
    """``(N, J, H, W)`` weights divided by their sum over each map (all zero where the sum is zero)."""
    return weights / weights.sum(dim=(2, 3), keepdim=True).clamp_min(1e-30)


def readout(maps: DetNetMaps, stride: float = MAP_STRIDE) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Joints from DetNet's maps, in torch ops that export to ONNX.

    The argmax cell of each heatmap finds the joint, as in the paper (§4.4). Where the paper then reads uv at
    that cell and xyz from the location map there, both are local heatmap-weighted means around it (a windowed
    soft-argmax, applied to the trained maps): uv the mean cell position over a window of up to
    ``READOUT_RADIUS`` cells each side, shrunk at the map's edges to stay centred on the peak cell (a window cut
    by the edge would pull the mean inwards); xyz the mean of the location map over the window of that radius
    cut by the edges (xyz is not a position on the map, so nothing is pulled). A deviation, chosen because on
    the held-out renders it lowers the 2D and 3D errors of trained nets (the location maps are trained under the
    whole target peak, not at one cell). On a Gaussian peak of σ = 1 cell, as the training targets, uv is exact
    to within 0.02 px three or more cells from the edge, within 1 px one or two cells from it, and on the edge
    cell itself is that cell's centre (up to 2 px off).

    Args:
        maps: ``DetNetMaps`` of ``N`` crops (or any maps of that layout, ``landmark_detnet``'s at 28 × 28).
        stride: crop pixels per map cell.

    Returns:
        uv ``(N, 21, 2)`` float32 crop pixels (u right, v down, pixel centres at integers, 0 … 127 here);
        xyz ``(N, 21, 3)`` float32, DetNet's normalised frame; confidence ``(N, 21)`` float32, the peak
        heatmap value in (0, 1). A joint whose heatmap is all zero gets confidence 0, uv the centre of cell
        (0, 0) and xyz 0.
    """
    heatmaps = maps.heatmaps.float()
    _, _, height, width = heatmaps.shape
    confidence, index = heatmaps.flatten(2).max(dim=2)
    row = torch.div(index, width, rounding_mode="floor")
    row, col = row[..., None, None], (index - row * width)[..., None, None]
    rows = torch.arange(height, device=heatmaps.device)[:, None]
    cols = torch.arange(width, device=heatmaps.device)[None, :]
    row_offset, col_offset = (rows - row).abs(), (cols - col).abs()
    symmetric = (row_offset <= _symmetric_radius(row, height)) & (col_offset <= _symmetric_radius(col, width))
    cut = (row_offset <= READOUT_RADIUS) & (col_offset <= READOUT_RADIUS)
    position_weights = _normalised(heatmaps * symmetric.to(heatmaps.dtype))
    u = (position_weights * cols.to(heatmaps.dtype)).sum(dim=(2, 3))
    v = (position_weights * rows.to(heatmaps.dtype)).sum(dim=(2, 3))
    location_weights = _normalised(heatmaps * cut.to(heatmaps.dtype))
    xyz = (location_weights[:, :, None] * maps.location_maps.float()).sum(dim=(3, 4))
    return cell_to_crop_pixels(torch.stack((u, v), dim=-1), stride), xyz, confidence


class DetNetInference(nn.Module):
    """DetNet followed by ``readout``: the graph that is exported to ONNX.

    ``forward(images)`` takes ``(N, 128, 128, 3)`` RGB uint8 or float in [0, 255] and returns
    ``(uv (N, 21, 2), xyz (N, 21, 3), confidence (N, 21))`` as ``readout`` documents.
    """

    def __init__(self, detnet: DetNet) -> None:
        super().__init__()
        self.detnet = detnet

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return readout(self.detnet(images))
