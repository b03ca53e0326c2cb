"""DetNet's training targets and losses (Zhou et al. 2020, §5).

For the heatmaps H, location maps L and delta maps D of a crop, with ground-truth heatmaps H^GT::

    heatmap  = ‖H^GT − H‖²_F        (or its cross-entropy form: ``DetNetLossWeights.heatmap_bce``)
    location = ‖H^GT ⊙ (L^GT − L)‖²_F
    delta    = ‖H^GT ⊙ (D^GT − D)‖²_F

each summed over joints, coordinates and cells and averaged over the samples of the batch. The 3D terms
count only samples with 3D labels (``has_3d``); 2D-only samples (internet images with keypoints) still
train the heatmaps. Joints that are not visible have a zero target heatmap, so they drop out of the 3D
terms too. The paper's weight regulariser is the optimiser's decoupled weight decay
(``training.runs.loop.LoopConfig.weight_decay``), not a term here.

Targets: H^GT_j is a Gaussian of σ = 1 map cell centred at joint j's 2D annotation; L^GT_j is joint j's
xyz and D^GT_b the unit direction of bone b, the same at every cell (only the cells near the joint, where
H^GT is large, are weighted, so there is no need to restrict them further). Shapes and frames follow
``training.models.detnet``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..models.detnet import CROP_SIZE, MAP_SIZE, DetNetMaps, cell_to_crop_pixels
from ..models.torch_kinematics import bone_vectors

HEATMAP_SIGMA_CELLS = 1.0
"""Standard deviation of the target Gaussians, in map cells (the paper's σ = 1; 4 crop pixels)."""


@dataclass(frozen=True)
class DetNetLossWeights:
    """Weights of the terms in ``total`` (the paper sums them unweighted), and the heatmap term's form.

    ``heatmap_bce`` replaces the paper's squared error by the binary cross-entropy of each cell against its
    Gaussian target, summed like it (minimal at the same maps). Through the sigmoid, the squared error's
    gradient carries the sigmoid's slope h(1 − h), about 0.01 on the flat maps of a fresh net, so heatmaps
    start learning slowly; the cross-entropy's gradient with respect to the logit is h − t.
    """

    heatmap: float = 1.0
    location: float = 1.0
    delta: float = 1.0
    heatmap_bce: bool = False


HEATMAP_EPSILON = 1e-6
"""Heatmap values are clamped to [ε, 1 − ε] inside the cross-entropy's logarithms."""


def heatmap_loss(target_heatmaps: torch.Tensor, heatmaps: torch.Tensor, cross_entropy: bool) -> torch.Tensor:
    """``(N, 21, 32, 32)`` targets and predictions → the heatmap term, summed over joints and cells, averaged over
    ``N``: the squared error, or the binary cross-entropy when ``cross_entropy`` (``DetNetLossWeights``)."""
    heatmaps = heatmaps.float()
    if cross_entropy:
        clamped = heatmaps.clamp(HEATMAP_EPSILON, 1.0 - HEATMAP_EPSILON)
        per_cell = -(target_heatmaps * clamped.log() + (1.0 - target_heatmaps) * (1.0 - clamped).log())
    else:
        per_cell = (target_heatmaps - heatmaps).square()
    return per_cell.flatten(1).sum(dim=1).mean()


def heatmap_targets(
    uv: torch.Tensor,
    visible: torch.Tensor,
    sigma: float = HEATMAP_SIGMA_CELLS,
    crop_size: int = CROP_SIZE,
    map_size: int = MAP_SIZE,
) -> torch.Tensor:
    """Target heatmaps: a unit-height Gaussian of ``sigma`` cells at each visible joint's 2D annotation.

    Args:
        uv: ``(N, 21, 2)`` float crop pixels (u right, v down, pixel centres at integers).
        visible: ``(N, 21)`` bool; the 2D annotation is known (occluded but labelled joints count as visible).
        crop_size, map_size: sides of the crop (pixels) and of the maps (cells): 128 and 32 here.

    Returns:
        ``(N, 21, map_size, map_size)`` float32, zero for joints that are not visible or lie outside the crop.
    """
    uv = uv.float()
    stride = crop_size / map_size
    centres = cell_to_crop_pixels(torch.arange(map_size, dtype=torch.float32, device=uv.device), stride)
    sigma_pixels = sigma * stride
    du = (centres - uv[..., 0, None]) ** 2  # (N, 21, map_size) along u
    dv = (centres - uv[..., 1, None]) ** 2  # (N, 21, map_size) along v
    gaussians = torch.exp(-(dv[..., :, None] + du[..., None, :]) / (2.0 * sigma_pixels**2))
    inside = ((uv >= -0.5) & (uv <= crop_size - 0.5)).all(dim=-1)
    return gaussians * (visible & inside)[..., None, None].to(gaussians.dtype)


def delta_targets(xyz: torch.Tensor) -> torch.Tensor:
    """``(N, 21, 3)`` joints → ``(N, 21, 3)`` unit bone directions (parent(b) → b), zero for the wrist."""
    vectors = bone_vectors(xyz.float())
    lengths = vectors.norm(dim=-1, keepdim=True)
    return torch.where(lengths > 1e-8, vectors / lengths.clamp_min(1e-8), torch.zeros_like(vectors))


def weighted_map_loss(
    target_heatmaps: torch.Tensor, target: torch.Tensor, maps: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    """``‖H^GT ⊙ (target − maps)‖²_F`` summed over the joints where ``mask`` is set, averaged over ``N``.

    Args:
        target_heatmaps: ``(N, 21, 32, 32)``.
        target: ``(N, 21, 3)`` per-joint values, broadcast over the map (anything, even NaN, where masked).
        maps: ``(N, 21, 3, 32, 32)`` predictions.
        mask: ``(N, 21)`` bool, the joints whose ``target`` is known.
    """
    residual = target_heatmaps[:, :, None] * (target[..., None, None] - maps.float())
    residual = torch.where(mask[:, :, None, None, None], residual, torch.zeros_like(residual))
    return residual.square().sum() / residual.shape[0]


def detnet_losses(
    maps: DetNetMaps, batch: dict[str, torch.Tensor], weights: DetNetLossWeights | None = None
) -> dict[str, torch.Tensor]:
    """The paper's loss terms for a batch in the format of ``training.data.detnet_data``.

    Args:
        maps: DetNet's output for ``batch["images"]`` (the crop and map sides are read off the two).
        batch: ``uv`` (N, 21, 2) crop px, ``xyz`` (N, 21, 3) normalised, ``visible`` (N, 21) bool,
            ``has_3d`` (N,) bool (``xyz`` is ignored where it is false, so it may hold zeros or NaN there).

    Returns:
        Scalar float32 tensors ``heatmap``, ``location``, ``delta`` and their weighted sum ``total``.
    """
    weights = weights or DetNetLossWeights()
    crop_size, map_size = batch["images"].shape[1], maps.heatmaps.shape[-1]
    target_heatmaps = heatmap_targets(batch["uv"], batch["visible"], crop_size=crop_size, map_size=map_size)
    heatmap = heatmap_loss(target_heatmaps, maps.heatmaps, weights.heatmap_bce)
    known_3d = batch["has_3d"][:, None].expand_as(batch["visible"])
    location = weighted_map_loss(target_heatmaps, batch["xyz"].float(), maps.location_maps, known_3d)
    delta = weighted_map_loss(target_heatmaps, delta_targets(batch["xyz"]), maps.delta_maps, known_3d)
    total = weights.heatmap * heatmap + weights.location * location + weights.delta * delta
    return {"heatmap": heatmap, "location": location, "delta": delta, "total": total}
