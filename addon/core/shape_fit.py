"""Hand shape β from bone-length ratios (Zhou et al. 2020, section "Shape estimation").

The paper minimises over β

    E(β) = Σ_b ( l_b(β) / l_ref(β) − l_b^pred )² + λ ‖β‖²

where ``l_b(β)`` is the length of bone ``b`` of the hand model at shape β, ``l_ref`` that of the
reference bone (wrist → middle MCP) and ``l_b^pred`` the predicted length of bone ``b`` in units of
the predicted reference bone (DetNet's xyz is already in those units). Over a sequence the predicted
ratios are the per-bone median over confident frames, which shrugs off outlier frames. Rest joints
are linear in β, so each residual is smooth and a few Levenberg–Marquardt steps converge.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .hand_model import HandModel
from .kinematics import bone_vectors
from .skeleton import BONES, PARENTS, REFERENCE_BONE

_FIT_BONES = np.array([bone for bone in BONES if bone != REFERENCE_BONE[1]])
"""The 19 bones whose ratio to the reference bone is fitted (the reference bone's own ratio is 1)."""


@dataclass(frozen=True)
class ShapeFitSettings:
    """Inputs of one shape fit.

    Attributes:
        regularization: λ, weight of ``‖β‖²`` against squared ratio errors.
        min_confidence: a bone's ratio is taken from frames where both its joints reach this confidence.
        iterations: most Levenberg–Marquardt steps.
        tolerance: stop once an accepted step changes β by less than this (β is in standard deviations).
        beta_limit: |β| bound. β is standardised, so real hands sit within about ±3; joints that fit
            beyond it (an untrained or confused DetNet) get the nearest plausible hand instead.
    """

    regularization: float = 1e-6
    min_confidence: float = 0.3
    iterations: int = 15
    tolerance: float = 1e-6
    beta_limit: float = 3.0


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
) -> np.ndarray:
    """Robust per-bone ratios of a sequence: the median over frames where the bone is confidently seen.

    Args:
        joints: ``(T, 21, 3)`` joints in any units (e.g. DetNet's normalised xyz).
        confidence: ``(T, 21)`` per-joint confidence, or ``None`` to use every frame.
        min_confidence: threshold on both ends of the bone and on the reference bone.

    Returns:
        ``(19,)`` ratios; a bone never seen confidently falls back to its median over all frames.
    """
    ratios = bone_length_ratios(joints)
    if confidence is None:
        return np.median(ratios, axis=0)
    confident = np.asarray(confidence) >= min_confidence
    reference_seen = confident[:, REFERENCE_BONE[0]] & confident[:, REFERENCE_BONE[1]]
    seen = confident[:, _FIT_BONES] & confident[:, PARENTS[_FIT_BONES]] & reference_seen[:, None]
    seen[:, ~seen.any(axis=0)] = True
    return _masked_median(ratios, seen)


def _masked_median(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per-column median of ``(T, B)`` values over the rows where ``mask`` is set (every column has one).

    Sorting with the masked-out entries pushed to the end is several times faster than ``np.nanmedian``.
    """
    ordered = np.sort(np.where(mask, values, np.inf), axis=0)
    counts = mask.sum(axis=0)
    lower = np.take_along_axis(ordered, ((counts - 1) // 2)[None], axis=0)[0]
    upper = np.take_along_axis(ordered, (counts // 2)[None], axis=0)[0]
    return 0.5 * (lower + upper)


def fit_shape(model: HandModel, target_ratios: np.ndarray, settings: ShapeFitSettings | None = None) -> np.ndarray:
    """β minimising the paper's energy for ``(19,)`` target bone ratios (see ``bone_length_ratios``).

    Returns:
        ``(S,)`` shape parameters (standardised: β ~ N(0, I) spans the model's shape space), each within
        ``±settings.beta_limit``: every step is projected onto that box.
    """
    settings = settings or ShapeFitSettings()
    template = bone_vectors(model.joint_template)
    # Bone vectors are linear in β too: d_b(β) = d_b + E_b β with E_b (3, S).
    directions = np.moveaxis(bone_vectors(np.moveaxis(model.joint_shapedirs, -1, 0)), 0, -1)
    beta = np.zeros(model.num_betas)
    damping = 1e-3
    regularization = settings.regularization
    energy = _energy(template, directions, beta, target_ratios, regularization)
    for _ in range(settings.iterations):
        residual, jacobian = _residual_and_jacobian(template, directions, beta, target_ratios)
        hessian = jacobian.T @ jacobian + regularization * np.eye(beta.size)
        gradient = jacobian.T @ residual + regularization * beta
        step = np.linalg.solve(hessian + damping * np.diag(np.diag(hessian)), -gradient)
        candidate = np.clip(beta + step, -settings.beta_limit, settings.beta_limit)
        candidate_energy = _energy(template, directions, candidate, target_ratios, regularization)
        if candidate_energy < energy:
            change = np.linalg.norm(candidate - beta)
            beta, energy, damping = candidate, candidate_energy, damping * 0.3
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
    """β for a whole sequence: ``(T, 21, 3)`` joints (+ ``(T, 21)`` confidence) → ``(S,)``."""
    settings = settings or ShapeFitSettings()
    ratios = sequence_bone_ratios(joints, confidence, settings.min_confidence)
    return fit_shape(model, ratios, settings)


def _bone_vectors_at(template: np.ndarray, directions: np.ndarray, beta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(21, 3)`` bone vectors of the model at ``beta`` and their ``(21,)`` lengths."""
    vectors = template + directions @ beta
    return vectors, np.linalg.norm(vectors, axis=-1)


def _residual_and_jacobian(
    template: np.ndarray, directions: np.ndarray, beta: np.ndarray, target_ratios: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Residuals ``(19,)`` of the ratios and their Jacobian ``(19, S)`` with respect to β.

    With ``ρ_b = l_b / l_ref`` and ``∂l/∂β = dᵀE / l``: ``∂ρ_b = (∂l_b − ρ_b ∂l_ref) / l_ref``.
    """
    vectors, lengths = _bone_vectors_at(template, directions, beta)
    length_gradient = np.einsum("bc,bcs->bs", vectors, directions) / np.maximum(lengths, 1e-12)[:, None]
    reference = REFERENCE_BONE[1]
    ratios = lengths[_FIT_BONES] / lengths[reference]
    jacobian = (length_gradient[_FIT_BONES] - ratios[:, None] * length_gradient[reference]) / lengths[reference]
    return ratios - target_ratios, jacobian


def _energy(
    template: np.ndarray, directions: np.ndarray, beta: np.ndarray, target_ratios: np.ndarray, regularization: float
) -> float:
    residual, _ = _residual_and_jacobian(template, directions, beta, target_ratios)
    return float(residual @ residual + regularization * beta @ beta)
