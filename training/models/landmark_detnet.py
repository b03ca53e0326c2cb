"""DetNet on MediaPipe's real-trained hand-landmark trunk: the paper's heads on its features, its own heads kept.

The trunk is ``hand_landmark_full`` from the pinned mediapipe wheel (Apache-2.0; ``training.convert``), an
EfficientNet-lite-like network that MediaPipe trained on real photographs: 224 × 224 RGB in [0, 1] → stages at
112, 56, 28, 14 and 7 cells → a global average → four heads (21 landmarks in input pixels with a relative depth,
hand presence, handedness, 21 world landmarks in metres). Here:

- its features at 28 × 28 (40 channels), 14 × 14 (112) and 7 × 7 (192) are each projected to ``FEATURE_CHANNELS``
  by a 1×1 conv-BN, summed top-down (bilinear upsampling, a feature pyramid's path) and mixed at 28 × 28 by two
  inverted residuals; DetNet's three heads (``training.models.detnet``: heatmaps, delta maps, location maps, with
  the two coordinate channels) read that 28 × 28 volume, one cell covering 8 × 8 crop pixels;
- its own heads stay, so the fine-tuned net still says whether a hand is there and which one, and its landmarks
  can be held to the frozen original's on every training image (learning without forgetting, ``training.losses.lwf``);
- the layers up to the stage ``DetNetConfig.frozen_until`` names (by default the stem and the stages to 28 × 28;
  or also the 14 × 14 stage, or the whole trunk to 7 × 7) keep MediaPipe's weights: they are not trained, which
  also makes a training step cheaper (no gradient through them) and lets the frozen original's forward pass start
  from the features this net computed there.

Contract: input ``(N, 224, 224, 3)`` RGB, NHWC, uint8 or float in [0, 255] (÷ 255 inside); the crop framed
upright at ``FRAMING`` (``addon.core.crop_framing``). Joints in DESIGN.md order; xyz as ``detnet``'s.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from addon.core.crop_framing import CropFraming
from addon.core.skeleton import NUM_JOINTS

from ..convert.mediapipe_wheel import read_model
from ..convert.tflite_graph import GraphSpec, read_tflite
from ..convert.torch_graph import TfliteModule
from .detnet import DetNetConfig, cell_to_crop_pixels, conv_bn, coordinate_channels, head, inverted_stage, readout

SOURCE_MODEL = "hand_landmark_full"
"""The MediaPipe model (``training.convert.mediapipe_wheel.MODELS``) the trunk is built from."""
FRAMING = CropFraming(size=224, box_scale=1.6, upright=True)
"""The crop this variant reads: MediaPipe's 224 px, upright; 1.6 × the joint box, where the original network is
most accurate on held-out renders (PCK@0.1 of the 1.3× box: 0.54 at 1.3, 0.58 at 1.6, 0.50 at 2.0, 0.36 at 2.4)."""
MAP_SIZE = 28
MAP_STRIDE = FRAMING.size // MAP_SIZE
TAPS = {28: "model_1/model/add_1/add", 14: "model_1/model/add_5/add", 7: "model_1/model/add_8/add"}
"""The trunk's feature tensors the heads read, by map side; the frozen part of the trunk ends at one of them
(``DetNetConfig.frozen_until``)."""
FROZEN_SIDES = (28, 14, 7)
FEATURE_CHANNELS = 64
HEAD_CHANNELS = 64
TRUNK_LEARNING_RATE_SCALE = 0.1
"""The trained part of the trunk learns at this fraction of the heads' learning rate."""


class LandmarkDetNetOutput(NamedTuple):
    """The net's raw output for ``N`` crops (``heatmaps``, ``delta_maps`` and ``location_maps`` as ``DetNetMaps``,
    28 × 28), then MediaPipe's heads: ``landmarks`` ``(N, 21, 3)`` (crop pixels x, y and a relative depth in the
    same scale), ``presence`` ``(N,)`` and ``handedness`` ``(N,)`` probabilities (a right hand, the crop
    unmirrored), ``world`` ``(N, 21, 3)`` metres; and ``frozen_features``, the trunk's features where its frozen
    part ends (``(N, 40, 28, 28)``, ``(N, 112, 14, 14)`` or ``(N, 192, 7, 7)``; the distillation starts there)."""

    heatmaps: torch.Tensor
    delta_maps: torch.Tensor
    location_maps: torch.Tensor
    landmarks: torch.Tensor
    presence: torch.Tensor
    handedness: torch.Tensor
    world: torch.Tensor
    frozen_features: torch.Tensor


def landmark_graph() -> tuple[GraphSpec, dict[int, object]]:
    """``SOURCE_MODEL``'s spec and weights, from the wheel."""
    return read_tflite(read_model(SOURCE_MODEL))


def kept_heads(trunk: TfliteModule, values: dict[int, torch.Tensor]) -> tuple[torch.Tensor, ...]:
    """MediaPipe's four outputs among ``trunk.run``'s ``values`` as ``LandmarkDetNetOutput`` holds them."""
    landmarks, presence, handedness, world = (values[i] for i in trunk.spec.outputs)
    batch = landmarks.shape[0]
    return (
        landmarks.reshape(batch, NUM_JOINTS, 3),
        presence.reshape(batch),
        handedness.reshape(batch),
        world.reshape(batch, NUM_JOINTS, 3),
    )


class LandmarkDetNet(nn.Module):
    """DetNet's heads on the MediaPipe trunk (module docstring); ``forward`` → ``LandmarkDetNetOutput``.

    Built with MediaPipe's weights in the trunk and freshly initialised heads (``pretrained=False``: zeros in the
    trunk, for loading a checkpoint's ``state_dict`` without reading the wheel's weights twice).
    """

    def __init__(self, config: DetNetConfig | None = None, pretrained: bool = True) -> None:
        super().__init__()
        self.config = config or DetNetConfig(variant="mediapipe")
        if self.config.frozen_until not in FROZEN_SIDES:
            raise ValueError(f"frozen_until is {self.config.frozen_until}; expected one of {FROZEN_SIDES}")
        spec, constants = landmark_graph()
        self.trunk = TfliteModule(spec, constants if pretrained else None)
        self._taps = {side: spec.tensor(name) for side, name in TAPS.items()}
        self._frozen = self._taps[self.config.frozen_until]
        for parameter in self.frozen_parameters():
            parameter.requires_grad_(False)
        channels = {side: spec.shapes[index][3] for side, index in self._taps.items()}
        self.laterals = nn.ModuleDict(
            {str(side): conv_bn(channels[side], FEATURE_CHANNELS, 1, activation=None) for side in TAPS}
        )
        self.upsample = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)
        self.fuse = inverted_stage(FEATURE_CHANNELS, FEATURE_CHANNELS, blocks=2, expansion=2, stride=1)
        width, joints = FEATURE_CHANNELS + 2, NUM_JOINTS
        self.heatmap_head = head(width, HEAD_CHANNELS, joints)
        self.delta_head = head(width + joints, HEAD_CHANNELS, joints * 3)
        self.location_head = head(width + joints * 4, HEAD_CHANNELS, joints * 3)
        self.register_buffer("coordinates", coordinate_channels(MAP_SIZE), persistent=False)
        self._initialise_heads()

    def _initialise_heads(self) -> None:
        for module in (self.laterals, self.fuse, self.heatmap_head, self.delta_head, self.location_head):
            for layer in module.modules():
                if isinstance(layer, nn.Conv2d):
                    nn.init.xavier_uniform_(layer.weight)
        for prediction in (self.heatmap_head[-1], self.delta_head[-1], self.location_head[-1]):
            nn.init.trunc_normal_(prediction.weight, std=0.01)
            nn.init.zeros_(prediction.bias)
        prior = torch.tensor(self.config.heatmap_prior)
        nn.init.constant_(self.heatmap_head[-1].bias, float(torch.log(prior / (1 - prior))))

    @property
    def frozen_tensor(self) -> int:
        """The trunk tensor where its frozen part ends (``DetNetConfig.frozen_until``)."""
        return self._frozen

    def frozen_parameters(self) -> list[nn.Parameter]:
        """The trunk's parameters up to ``frozen_tensor`` (the ops before it in graph order, it included)."""
        last = next(k for k, op in enumerate(self.trunk.spec.ops) if self._frozen in op.outputs)
        frozen = [str(k) for k in range(last + 1)]
        return [p for name, p in self.trunk.named_parameters() if name.split(".")[1] in frozen]

    def parameter_groups(self, learning_rate: float) -> list[dict[str, object]]:
        """AdamW groups: the trained trunk at ``TRUNK_LEARNING_RATE_SCALE`` × ``learning_rate``, the rest at it."""
        trunk = [p for p in self.trunk.parameters() if p.requires_grad]
        known = {id(p) for p in self.trunk.parameters()}
        heads = [p for p in self.parameters() if id(p) not in known]
        return [
            {"params": trunk, "lr": learning_rate * TRUNK_LEARNING_RATE_SCALE},
            {"params": heads, "lr": learning_rate},
        ]

    def forward(self, images: torch.Tensor) -> LandmarkDetNetOutput:
        """``(N, 224, 224, 3)`` RGB uint8 or float in [0, 255] → ``LandmarkDetNetOutput``."""
        size = FRAMING.size
        if images.dim() != 4 or tuple(images.shape[1:]) != (size, size, 3):
            raise ValueError(f"DetNet expects (N, {size}, {size}, 3) RGB crops, got {tuple(images.shape)}")
        x = images.to(torch.float32) / 255.0
        spec = self.trunk.spec
        frozen_taps = [self._taps[side] for side in TAPS if side >= self.config.frozen_until]
        with torch.no_grad():
            early = self.trunk.run({spec.inputs[0]: x}, frozen_taps, nhwc_inputs=True)
        wanted = [i for i in (*self._taps.values(), *spec.outputs) if i not in early]
        values = {**self.trunk.run({self._frozen: early[self._frozen]}, wanted), **early}
        frozen = early[self._frozen]
        laterals = {side: self.laterals[str(side)](values[index]) for side, index in self._taps.items()}
        pyramid = laterals[7]
        for side in (14, 28):
            pyramid = laterals[side] + self.upsample(pyramid)
        features = self.fuse(pyramid)
        batch = features.shape[0]
        features = torch.cat((features, self.coordinates.to(features.dtype).expand(batch, -1, -1, -1)), dim=1)
        heatmaps = torch.sigmoid(self.heatmap_head(features))
        features = torch.cat((features, heatmaps), dim=1)
        deltas = self.delta_head(features)
        locations = self.location_head(torch.cat((features, deltas), dim=1))
        shape = (batch, NUM_JOINTS, 3, MAP_SIZE, MAP_SIZE)
        return LandmarkDetNetOutput(
            heatmaps, deltas.reshape(shape), locations.reshape(shape), *kept_heads(self.trunk, values), frozen
        )


ANCHOR_RADIUS = 2
"""Half-side, in cells, of the window about MediaPipe's landmark that ``anchored_readout`` reads the maps in (5 × 5
cells, 40 crop pixels: about a finger bone's length)."""


def anchored_readout(
    output: LandmarkDetNetOutput, radius: int = ANCHOR_RADIUS
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Joints read from DetNet's maps near MediaPipe's own landmarks: for each joint, the heatmap's peak among the
    cells within ``radius`` of the kept landmark head's x, y (MediaPipe's global regression says where the joint
    is; DetNet's maps, trained on renders, say precisely where), then the heatmap-weighted mean cell and location
    over the cells within ``radius`` of that peak (centred on it, so not pulled towards the landmark). A joint whose
    heatmap holds nothing near its landmark keeps the landmark, with the plain ``readout``'s xyz.

    Returns uv ``(N, 21, 2)`` crop pixels, xyz ``(N, 21, 3)`` and confidence ``(N, 21)`` (the peak's value), float32,
    as ``readout``.
    """
    heatmaps = output.heatmaps.float()
    _, _, height, width = heatmaps.shape
    anchor = (output.landmarks[..., :2].float() + 0.5) / MAP_STRIDE - 0.5  # crop pixels → cells
    rows = torch.arange(height, device=heatmaps.device, dtype=heatmaps.dtype)[:, None]
    cols = torch.arange(width, device=heatmaps.device, dtype=heatmaps.dtype)[None, :]

    def window(centre: torch.Tensor) -> torch.Tensor:
        """``(N, 21, H, W)`` of the cells within ``radius`` of ``(N, 21, 2)`` cell positions (x, y)."""
        near_rows = (rows - centre[..., 1, None, None]).abs() <= radius + 0.5
        return (near_rows & ((cols - centre[..., 0, None, None]).abs() <= radius + 0.5)).to(heatmaps.dtype)

    confidence, index = (heatmaps * window(anchor)).flatten(2).max(dim=2)
    row = torch.div(index, width, rounding_mode="floor")
    peak = torch.stack(((index % width).to(heatmaps.dtype), row.to(heatmaps.dtype)), -1)
    weights = heatmaps * window(peak)
    total = weights.sum(dim=(2, 3))
    found = confidence > 1e-6
    normalised = weights / total.clamp_min(1e-30)[..., None, None]
    cells = torch.stack(((normalised * cols).sum(dim=(2, 3)), (normalised * rows).sum(dim=(2, 3))), dim=-1)
    uv = cell_to_crop_pixels(torch.where(found[..., None], cells, anchor), MAP_STRIDE)
    xyz_near = (normalised[:, :, None] * output.location_maps.float()).sum(dim=(3, 4))
    _, xyz_peak, _ = readout(output, MAP_STRIDE)
    return uv, torch.where(found[..., None], xyz_near, xyz_peak), confidence


GATE_CONFIDENCE = 0.5
"""``gated_readout`` trusts DetNet's own peak for a joint whose heatmap peaks at least this high."""


def gated_readout(
    output: LandmarkDetNetOutput, threshold: float = GATE_CONFIDENCE
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per joint, DetNet's ``readout`` where its heatmap is sure (peak ≥ ``threshold``: a hand like those it was
    trained on), else ``anchored_readout`` (the maps near MediaPipe's landmark, or the landmark itself)."""
    uv, xyz, confidence = readout(output, MAP_STRIDE)
    uv_near, xyz_near, confidence_near = anchored_readout(output)
    sure = confidence >= threshold
    return (
        torch.where(sure[..., None], uv, uv_near),
        torch.where(sure[..., None], xyz, xyz_near),
        torch.where(sure, confidence, confidence_near),
    )


UV_SOURCES = ("heatmaps", "anchored", "gated", "landmarks")
"""Where an exported ``mediapipe`` DetNet reads its joints: DetNet's maps alone (``readout``), its maps near
MediaPipe's landmarks (``anchored_readout``), the first where its heatmaps are sure and the second elsewhere
(``gated_readout``), or MediaPipe's landmark head for uv with xyz and confidence as ``anchored_readout``'s."""


class LandmarkDetNetInference(nn.Module):
    """The exported graph: ``LandmarkDetNet`` followed by a read-out of its joints (``UV_SOURCES``).

    ``forward(images)`` takes ``(N, 224, 224, 3)`` RGB uint8 or float in [0, 255] and returns uv ``(N, 21, 2)``
    crop pixels, xyz ``(N, 21, 3)`` and confidence ``(N, 21)`` as ``readout`` documents, then MediaPipe's presence
    and handedness ``(N,)``.
    """

    def __init__(self, detnet: LandmarkDetNet, uv_source: str = "heatmaps") -> None:
        super().__init__()
        if uv_source not in UV_SOURCES:
            raise ValueError(f"uv source {uv_source!r}; expected one of {', '.join(UV_SOURCES)}")
        self.detnet, self.uv_source = detnet, uv_source

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, ...]:
        output = self.detnet(images)
        if self.uv_source == "heatmaps":
            uv, xyz, confidence = readout(output, MAP_STRIDE)
        elif self.uv_source == "gated":
            uv, xyz, confidence = gated_readout(output)
        else:
            uv, xyz, confidence = anchored_readout(output)
            if self.uv_source == "landmarks":
                uv = output.landmarks[..., :2].float()
        return uv, xyz, confidence, output.presence, output.handedness
