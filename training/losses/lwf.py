"""Learning without forgetting for DetNet on MediaPipe's trunk: the frozen original's outputs as targets.

While ``training.models.landmark_detnet`` learns DetNet's heads on renders, its kept MediaPipe heads (landmarks,
presence, handedness, world landmarks) are held to what the original, frozen network says on the same training
image, so what MediaPipe learnt from real photographs is not trained away by renders (Li & Hoiem, 2016). The
original runs from the fine-tuned net's own features where its frozen part ends, which the two share, so only the
trained part is run twice.

Terms, each averaged over the batch (and joints), all unit weight by default (``DistillationWeights``):

- ``lwf_landmarks``: smooth L1 of the landmarks' x, y and depth, in map cells (8 crop pixels);
- ``lwf_world``: smooth L1 of the world landmarks, in centimetres;
- ``lwf_presence``, ``lwf_handedness``: the Kullback-Leibler divergence of the net's two-class probabilities from
  the original's (their binary cross-entropy less the original's entropy, so 0 where they agree).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812 (torch's own idiom)

from ..convert.torch_graph import TfliteModule
from ..models.landmark_detnet import MAP_STRIDE, TAPS, LandmarkDetNetOutput, kept_heads, landmark_graph


@dataclass(frozen=True)
class DistillationWeights:
    """Weights of the distillation terms added to DetNet's loss (0 leaves a term out)."""

    landmarks: float = 1.0
    world: float = 1.0
    presence: float = 1.0
    handedness: float = 1.0


class FrozenOriginal:
    """MediaPipe's landmark network as converted, never trained: the targets of ``distillation_losses``."""

    def __init__(self) -> None:
        spec, constants = landmark_graph()
        self.network = TfliteModule(spec, constants).eval().requires_grad_(False)
        self._starts = {spec.shapes[spec.tensor(name)][1]: spec.tensor(name) for name in TAPS.values()}

    @torch.no_grad()
    def outputs(self, frozen_features: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Trunk features where the fine-tuned net's frozen part ends (``(N, 40, 28, 28)``, ``(N, 112, 14, 14)`` or
        ``(N, 192, 7, 7)``) → landmarks, presence, handedness, world, shaped as ``LandmarkDetNetOutput`` holds them."""
        self.network.to(frozen_features.device)
        start = self._starts[frozen_features.shape[-1]]
        values = self.network.run({start: frozen_features.float()}, self.network.spec.outputs)
        return kept_heads(self.network, values)


def _binary_divergence(probability: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean KL(target ‖ probability) of ``(N,)`` two-class probabilities."""
    eps = 1e-6
    probability = probability.float().clamp(eps, 1.0 - eps)
    target = target.float().clamp(eps, 1.0 - eps)
    entropy = F.binary_cross_entropy(target, target)
    return F.binary_cross_entropy(probability, target) - entropy


def distillation_losses(
    output: LandmarkDetNetOutput, original: FrozenOriginal, weights: DistillationWeights
) -> dict[str, torch.Tensor]:
    """The distillation terms (module docstring) and their weighted sum ``lwf``, scalar float32 tensors."""
    landmarks, presence, handedness, world = original.outputs(output.frozen_features)
    terms = {
        "lwf_landmarks": F.smooth_l1_loss(output.landmarks.float() / MAP_STRIDE, landmarks / MAP_STRIDE),
        "lwf_world": F.smooth_l1_loss(output.world.float() * 100.0, world * 100.0),
        "lwf_presence": _binary_divergence(output.presence, presence),
        "lwf_handedness": _binary_divergence(output.handedness, handedness),
    }
    terms["lwf"] = (
        weights.landmarks * terms["lwf_landmarks"]
        + weights.world * terms["lwf_world"]
        + weights.presence * terms["lwf_presence"]
        + weights.handedness * terms["lwf_handedness"]
    )
    return terms
