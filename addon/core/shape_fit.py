"""Hand shape β from bone-length ratios (Zhou et al. 2020, section "Shape estimation"), with a prior.

The paper minimises over β

    E(β) = Σ_b ( l_b(β) / l_ref(β) − l_b^pred )² + λ ‖β‖²

where ``l_b(β)`` is the length of bone ``b`` of the hand model at shape β, ``l_ref`` that of the reference bone
(wrist → middle MCP) and ``l_b^pred`` the predicted length of bone ``b`` in units of the predicted reference bone
(DetNet's xyz is already in those units). Ratios barely see most shape directions (a unit of β moves the 19 ratios
by 0.05 along the best-seen direction and by under 0.001 along the last five), while DetNet's ratios of a sequence
are off by a few percent whatever its length; with a token λ the fit turns those errors into β at its limits: thin
fingers, a webbed thumb, a hand whose size depends on the crop views. So this fit is the maximum a posteriori β
of a model that says how far off each ratio may be:

    E(β) = Σ_b ( (log ρ_b(β) − log ρ̂_b) / σ_b )² + ‖β‖²

- ``‖β‖²`` is the shape space's own prior: β is standardised, ``β ~ N(0, I)``.
- ``ρ̂_b`` is bone b's ratio over the sequence: the confidence-weighted median of its per-frame ratios, from frames
  where its two joints and the reference bone's reach ``min_confidence`` (``sequence_bone_ratios``); a frame's weight
  is the least confidence of those four joints. The median shrugs off frames where DetNet is wrong.
- ``σ_b`` is the relative error of ``ρ̂_b``: ``settings.ratio_error``, the error no number of frames averages away
  (DetNet's bias on a hand), with the frames' own spread divided by the frames that saw the bone added in quadrature.
- Each bone's residual goes through a Cauchy loss (``outlier_scale``): one bone far off (DetNet reads fingertips
  short) cannot pull the whole shape after it.

``ratio_error`` and ``outlier_scale`` were chosen on held-out rendered sequences of known β for the least bone-length
error (``benchmarks/shape_fit_eval.py``; figures in ``assets/models/HISTORY.md``, "Hand shape"). With the
renders-only DetNet shipped then, whose sequence ratios were off by 5–25 % per bone while hands' ratios differ by
0.1–7 %, no fit came closer to the true bones than the average hand, so the choice is the strongest prior tried: the
fit moves β only where many bones agree. Run the benchmark again when DetNet changes.

Rest joints are linear in β, so the residuals are smooth and a few Levenberg–Marquardt steps converge.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .disk_arrays import disk_array, release
from .frame_blocks import frame_blocks
from .hand_model import HandModel
from .kinematics import bone_vectors
from .skeleton import BONES, PARENTS, REFERENCE_BONE

_FIT_BONES = np.array([bone for bone in BONES if bone != REFERENCE_BONE[1]])
"""The 19 bones whose ratio to the reference bone is fitted (the reference bone's own ratio is 1)."""
_MAD_TO_SIGMA = 1.4826
"""Median absolute deviation → standard deviation of a normal distribution."""
_MEDIAN_EFFICIENCY = 1.2533
"""Standard error of a median over that of a mean, for normal samples (√(π/2))."""


@dataclass(frozen=True)
class ShapeFitSettings:
    """Inputs of one shape fit.

    Attributes:
        ratio_error: relative error of a sequence's bone ratio that no number of frames averages away (0.5: 50 %);
            larger trusts the joints less and keeps β nearer the average hand. The default is the held-out renders'
            choice for the shipped DetNet (module docstring).
        outlier_scale: c of the Cauchy loss ``c² log(1 + (r/c)²)`` on each bone's residual r in units of σ_b: a
            bone off by c σ_b counts half as much as in least squares, by 3c a tenth (``inf``: least squares).
        min_confidence: a frame counts for a bone's ratio where both its joints and the reference bone's reach this.
        iterations: most Levenberg–Marquardt steps.
        tolerance: stop once an accepted step changes β by less than this (β is in standard deviations).
        beta_limit: |β| bound (every step is projected onto the box); real hands sit within about ±3.
    """

    ratio_error: float = 0.5
    outlier_scale: float = 1.0
    min_confidence: float = 0.3
    iterations: int = 20
    tolerance: float = 1e-6
    beta_limit: float = 3.0

    def __post_init__(self) -> None:
        if not self.ratio_error > 0.0:
            raise ValueError(f"ratio_error is {self.ratio_error}; expected a relative error above 0")
        if not self.outlier_scale > 0.0:
            raise ValueError(f"outlier_scale is {self.outlier_scale}; expected a scale above 0")


@dataclass(frozen=True)
class SequenceRatios:
    """A sequence's bone ratios and how well they are known.

    Attributes:
        ratios: ``(19,)`` confidence-weighted median ratio of each fitted bone (``bone_length_ratios`` order).
        spread: ``(19,)`` relative spread of the per-frame ratios about it (a robust standard deviation of their logs).
        frames: ``(19,)`` effective number of frames behind each ratio (``(Σw)² / Σw²``; 1 for a bone no frame saw
            confidently, whose ratio is then the median over every frame).
    """

    ratios: np.ndarray
    spread: np.ndarray
    frames: np.ndarray

    def relative_error(self, ratio_error: float) -> np.ndarray:
        """``(19,)`` σ_b: ``ratio_error`` and the standard error of each median, in quadrature."""
        standard_error = _MEDIAN_EFFICIENCY * self.spread / np.sqrt(self.frames)
        return np.sqrt(ratio_error**2 + standard_error**2)


def bone_length_ratios(joints: np.ndarray) -> np.ndarray:
    """``(..., 21, 3)`` joints → ``(..., 19)`` lengths of the fitted bones over the reference bone's."""
    joints = np.asarray(joints, dtype=np.float64)
    vectors = joints[..., _FIT_BONES, :] - joints[..., PARENTS[_FIT_BONES], :]
    reference = joints[..., REFERENCE_BONE[1], :] - joints[..., REFERENCE_BONE[0], :]
    lengths = np.sqrt(np.einsum("...bc,...bc->...b", vectors, vectors))
    reference_length = np.sqrt(np.einsum("...c,...c->...", reference, reference))
    return lengths / np.maximum(reference_length, 1e-12)[..., None]


def sequence_bone_ratios(
    joints: np.ndarray, confidence: np.ndarray | None = None, min_confidence: float = 0.3
) -> SequenceRatios:
    """Robust per-bone ratios of a sequence (module docstring).

    Args:
        joints: ``(T, 21, 3)`` joints in any units (e.g. DetNet's normalised xyz), T ≥ 1.
        confidence: ``(T, 21)`` per-joint confidence in [0, 1], or ``None`` to weigh every frame alike.
        min_confidence: a frame counts for a bone where its two joints and the reference bone's reach this.
    """
    count = len(joints)
    # Frames × bones, stored bone by bone on disk: each bone's median reads one row, a clip's length in memory.
    log_ratios, weights = disk_array((len(_FIT_BONES), count)), disk_array((len(_FIT_BONES), count))
    for part in frame_blocks(count, joints, log_ratios, weights, *(() if confidence is None else (confidence,))):
        log_ratios[:, part] = np.log(np.maximum(bone_length_ratios(joints[part]), 1e-12)).T
        weights[:, part] = 1.0 if confidence is None else _bone_weights(confidence[part], min_confidence).T
    centre, spread, frames = (np.empty(len(_FIT_BONES)) for _ in range(3))
    for bone in range(len(_FIT_BONES)):
        values, weight = np.array(log_ratios[bone]), np.array(weights[bone])
        release(log_ratios, weights)
        unseen = not (weight > 0.0).any()
        if unseen:
            weight[:] = 1.0
        centre[bone] = weighted_median(values[:, None], weight[:, None])[0]
        spread[bone] = _MAD_TO_SIGMA * weighted_median(np.abs(values - centre[bone])[:, None], weight[:, None])[0]
        frames[bone] = 1.0 if unseen else weight.sum() ** 2 / (weight**2).sum()
    return SequenceRatios(np.exp(centre), spread, frames)


def _bone_weights(confidence: np.ndarray, min_confidence: float) -> np.ndarray:
    """``(T, 19)`` each frame's weight for each fitted bone from ``(T, 21)`` joint confidences (module docstring)."""
    confidence = np.asarray(confidence, dtype=np.float64)
    reference = np.minimum(confidence[:, REFERENCE_BONE[0]], confidence[:, REFERENCE_BONE[1]])
    weights = np.minimum(np.minimum(confidence[:, _FIT_BONES], confidence[:, PARENTS[_FIT_BONES]]), reference[:, None])
    return np.where(weights >= min_confidence, weights, 0.0)


def weighted_median(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per-column weighted median of ``(T, B)`` values with ``(T, B)`` weights ≥ 0 (each column weighing above 0).

    The value where the cumulative weight of the sorted column reaches half its total; midway between two values
    where it lands exactly on half (so equal weights give the ordinary median).
    """
    order = np.argsort(values, axis=0)
    ordered = np.take_along_axis(values, order, axis=0)
    cumulative = np.cumsum(np.take_along_axis(weights, order, axis=0), axis=0)
    half = 0.5 * cumulative[-1]
    lower = np.argmax(cumulative >= half * (1.0 - 1e-12), axis=0)
    upper = np.argmax(cumulative > half * (1.0 + 1e-12), axis=0)
    columns = np.arange(values.shape[1])
    return 0.5 * (ordered[lower, columns] + ordered[upper, columns])


def fit_shape(
    model: HandModel,
    target_ratios: np.ndarray,
    settings: ShapeFitSettings | None = None,
    relative_error: np.ndarray | None = None,
) -> np.ndarray:
    """The MAP β for ``(19,)`` target bone ratios (see ``bone_length_ratios``) under the module's energy.

    Args:
        model: the hand model.
        target_ratios: ``(19,)`` ratios over the reference bone.
        settings: the fit's settings (defaults when omitted).
        relative_error: ``(19,)`` σ_b of each ratio (``SequenceRatios.relative_error``); ``settings.ratio_error``
            for every bone when omitted.

    Returns:
        ``(S,)`` shape parameters (standardised: β ~ N(0, I) spans the model's shape space), each within
        ``±settings.beta_limit``.
    """
    settings = settings or ShapeFitSettings()
    sigma = np.broadcast_to(settings.ratio_error if relative_error is None else relative_error, target_ratios.shape)
    log_target = np.log(np.maximum(target_ratios, 1e-12))
    template = bone_vectors(model.joint_template)
    # Bone vectors are linear in β too: d_b(β) = d_b + E_b β with E_b (3, S).
    directions = np.moveaxis(bone_vectors(np.moveaxis(model.joint_shapedirs, -1, 0)), 0, -1)

    def residuals(beta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        log_ratios, jacobian = _log_ratios_and_jacobian(template, directions, beta)
        return (log_ratios - log_target) / sigma, jacobian / sigma[:, None]

    scale = settings.outlier_scale

    def energy(beta: np.ndarray) -> float:
        residual, _ = residuals(beta)
        return float(np.sum(_cauchy(residual, scale)) + beta @ beta)

    beta = np.zeros(model.num_betas)
    damping = 1e-3
    current = energy(beta)
    for _ in range(settings.iterations):
        residual, jacobian = residuals(beta)
        # Iteratively reweighted Gauss–Newton: the Cauchy loss is least squares with weights 1 / (1 + (r/c)²).
        weights = 1.0 / (1.0 + (residual / scale) ** 2)
        hessian = jacobian.T @ (weights[:, None] * jacobian) + np.eye(beta.size)
        gradient = jacobian.T @ (weights * residual) + beta
        step = np.linalg.solve(hessian + damping * np.diag(np.diag(hessian)), -gradient)
        candidate = np.clip(beta + step, -settings.beta_limit, settings.beta_limit)
        candidate_energy = energy(candidate)
        if candidate_energy < current:
            change = np.linalg.norm(candidate - beta)
            beta, current, damping = candidate, candidate_energy, damping * 0.3
            if change < settings.tolerance:
                break
        else:
            damping *= 10.0
    return beta


def fit_shape_to_sequence(
    model: HandModel,
    joints: np.ndarray,
    confidence: np.ndarray | None = None,
    settings: ShapeFitSettings | None = None,
) -> np.ndarray:
    """β for a whole sequence: ``(T, 21, 3)`` joints (+ ``(T, 21)`` confidence) → ``(S,)``; β = 0 for T = 0."""
    settings = settings or ShapeFitSettings()
    if len(joints) == 0:
        return np.zeros(model.num_betas)
    ratios = sequence_bone_ratios(joints, confidence, settings.min_confidence)
    return fit_shape(model, ratios.ratios, settings, ratios.relative_error(settings.ratio_error))


def _cauchy(residual: np.ndarray, scale: float) -> np.ndarray:
    """``c² log(1 + (r/c)²)`` of each residual (``r²`` for ``c = inf``)."""
    if np.isinf(scale):
        return residual**2
    return scale**2 * np.log1p((residual / scale) ** 2)


def _log_ratios_and_jacobian(
    template: np.ndarray, directions: np.ndarray, beta: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(19,)`` log ratios of the model at ``beta`` and their ``(19, S)`` Jacobian with respect to β.

    With ``l_b = ‖d_b + E_b β‖`` and ``∂l_b/∂β = d_bᵀ E_b / l_b``: ``∂ log(l_b / l_ref) = ∂l_b / l_b − ∂l_ref / l_ref``.
    """
    vectors = template + directions @ beta
    lengths = np.maximum(np.linalg.norm(vectors, axis=-1), 1e-12)
    log_gradient = np.einsum("bc,bcs->bs", vectors, directions) / (lengths**2)[:, None]
    reference = REFERENCE_BONE[1]
    log_ratios = np.log(lengths[_FIT_BONES] / lengths[reference])
    return log_ratios, log_gradient[_FIT_BONES] - log_gradient[reference]
