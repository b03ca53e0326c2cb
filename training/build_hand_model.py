"""Build ``assets/hand_model.npz``, the project's open MANO-like right hand, from the ``anny`` package.

The mesh, skinning and shape space come from the CC0 MakeHuman/MPFB2-derived hand that ships in the
``anny`` wheel (rig ``anny-hand.R``, topology ``hand.R``); nothing is downloaded and nothing comes
from MANO. This script has its own dependencies, separate from the add-on's::

    pip install torch==2.13.0 anny==0.6.2
    python -m training.build_hand_model --out assets/hand_model.npz

What it does:

1. Samples ``--samples`` adult right hands (fixed seed): anny's WHO-calibrated phenotype
   distribution (gender, age, height, weight, muscle, proportions) restricted to morphological ages
   18–70, plus anny's local hand targets (hand scale, finger length, diameter, spacing, wrist
   circumference) drawn around 0.
2. Expresses each sample's rest vertices and joints in its own hand-model rest frame (origin at the
   wrist; +x wrist → middle MCP; +z index MCP → little MCP made orthogonal to x; +y = z × x, dorsal),
   so no rigid motion leaks into the shape space.
3. Runs a PCA over the stacked ``[vertices; joints]``: β = 0 is the sample mean, and each of the 10
   shape directions is scaled by the square root of its variance, so β ~ N(0, I). Joints and
   vertices are then both linear in β.

Keys of the npz (float32 metres in the hand-model rest frame, joints in ``skeleton.JOINT_NAMES``
order): ``vertices`` (V, 3), ``faces`` (F, 3) int32, ``face_uvs`` (F, 3, 2), ``skin_weights`` (V, 16)
over ``skeleton.ARTICULATED_JOINTS``, ``joint_template`` (21, 3), ``joint_shapedirs`` (21, 3, 10),
``shapedirs`` (V, 3, 10), ``fingertip_vertex_ids`` (5,) int32 thumb..little,
``shape_explained_variance`` (10,), ``source`` (0-d str).
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass
from pathlib import Path

import anny
import numpy as np
import torch
from anny.shape_distribution import SimpleShapeDistribution

from addon.core import kinematics, skeleton

log = logging.getLogger(__name__)

ANNY_RIG = "anny-hand.R"
ANNY_TOPOLOGY = "hand.R"
NUM_BETAS = 10
ADULT_AGE_YEARS = (18.0, 70.0)
"""Morphological ages (years) sampled uniformly; anny maps them to its own age parameter."""

LOCAL_CHANGE_STD: dict[str, float] = {
    "r-hand-scale-incr": 0.15,
    "r-hand-fingers-length-incr": 0.15,
    "r-hand-fingers-diameter-incr": 0.5,
    "r-hand-fingers-distance-incr": 0.5,
    "measure-wrist-circ-incr": 0.5,
}
"""Standard deviation of each of anny's local hand targets (MakeHuman slider units in [-1, 1]).
At ±1 the scale and finger-length targets change the hand or the middle phalanx by 17–45 %, a
caricature, so they vary little beyond what the phenotypes already give; the diameter, spacing
and wrist targets move vertices by at most 3–8 mm at ±1. Draws are clipped to [-1, 1]."""

BATCH = 256


@dataclass(frozen=True)
class RestHands:
    """Rest shapes of a batch of anny hands, each in its own hand-model rest frame (metres).

    Attributes:
        vertices: (N, V, 3) float64.
        joints: (N, 16, 3) float64, the articulated joints in ``skeleton.ARTICULATED_JOINTS`` order.
    """

    vertices: np.ndarray
    joints: np.ndarray


def anny_bone_name(joint: skeleton.Joint) -> str:
    """anny/MakeHuman bone that starts at an articulated joint.

    MakeHuman numbers the fingers 1 (thumb) to 5 (little) and each finger's bones ``-1`` to ``-3``
    from the palm: the thumb's ``finger1-1`` is its metacarpal (head at the CMC), the other
    fingers' ``fingerN-1`` their proximal phalanx (head at the MCP). Our segment numbering matches.
    """
    if joint.finger is None:
        return "wrist.R"
    return f"finger{skeleton.FINGERS.index(joint.finger) + 1}-{joint.segment}.R"


def articulated_bone_indices(model: anny.Anny) -> np.ndarray:
    """(16,) index into ``model.bone_labels`` of the bone starting at each articulated joint.

    Checks that anny's hierarchy matches ours, so that bone heads are the joints we think they are.
    """
    labels = list(model.bone_labels)
    indices = np.array([labels.index(anny_bone_name(skeleton.JOINTS[j])) for j in skeleton.ARTICULATED_JOINTS])
    for joint, bone in zip(skeleton.ARTICULATED_JOINTS, indices, strict=True):
        if skeleton.JOINTS[joint].segment > 1:
            expected = labels.index(anny_bone_name(skeleton.JOINTS[skeleton.PARENTS[joint]]))
            if model.bone_parents[bone] != expected:
                raise RuntimeError(f"anny bone {labels[bone]} does not hang from {labels[expected]}")
    return indices


def load_anny_hand() -> anny.Anny:
    """anny's right-hand submodel with the local hand targets of ``LOCAL_CHANGE_STD``."""
    return anny.Anny(
        rig=ANNY_RIG,
        topology=ANNY_TOPOLOGY,
        local_changes=list(LOCAL_CHANGE_STD),
        skinning_method="lbs",
    )


def sample_shapes(model: anny.Anny, count: int, seed: int) -> tuple[dict, dict]:
    """Draw ``count`` adult phenotypes and local hand changes.

    Returns:
        ``(phenotype_kwargs, local_changes_kwargs)``, dicts of (count,) float64 tensors keyed by
        anny's labels, ready for ``model(phenotype_kwargs=..., local_changes_kwargs=...)``.
    """
    torch.manual_seed(seed)
    low, high = (torch.tensor(age, dtype=model.dtype) for age in ADULT_AGE_YEARS)
    distribution = SimpleShapeDistribution(model, morphological_age_distribution=torch.distributions.Uniform(low, high))
    _, phenotypes = distribution.sample(count)
    local_changes = {
        label: (std * torch.randn(count, dtype=model.dtype)).clamp(-1.0, 1.0) for label, std in LOCAL_CHANGE_STD.items()
    }
    return phenotypes, local_changes


def rest_hands(model: anny.Anny, phenotypes: dict, local_changes: dict) -> RestHands:
    """Rest vertices and articulated joints of each sampled shape, each in its own hand frame."""
    bones = articulated_bone_indices(model)
    count = len(next(iter(phenotypes.values())))
    vertices, joints = [], []
    with torch.no_grad():
        for start in range(0, count, BATCH):
            chunk = slice(start, start + BATCH)
            output = model(
                phenotype_kwargs={k: v[chunk] for k, v in phenotypes.items()},
                local_changes_kwargs={k: v[chunk] for k, v in local_changes.items()},
            )
            vertices.append(output["rest_vertices"].numpy())
            joints.append(output["rest_bone_heads"].numpy()[:, bones])
    vertices, joints = np.concatenate(vertices), np.concatenate(joints)
    all_joints = np.zeros((len(joints), skeleton.NUM_JOINTS, 3))
    all_joints[:, list(skeleton.ARTICULATED_JOINTS)] = joints  # hand_frame reads only articulated joints
    wrist, rotations = kinematics.hand_frame(all_joints)
    return RestHands(
        vertices=np.einsum("nij,nvj->nvi", rotations, vertices - wrist[:, None]),
        joints=np.einsum("nij,nvj->nvi", rotations, joints - wrist[:, None]),
    )


def skin_weights(model: anny.Anny) -> np.ndarray:
    """(V, 16) MANO-like skinning weights over ``ARTICULATED_JOINTS``, rows summing to 1.

    Each articulated joint takes the weight of the anny bone starting at it; every other anny bone
    (``root``, the index..little metacarpals) is rigid with the palm and merges into the wrist.
    """
    indices = model.vertex_bone_indices.numpy()
    weights = model.vertex_bone_weights.numpy()
    dense = np.zeros((indices.shape[0], len(model.bone_labels)))
    np.add.at(dense, (np.arange(indices.shape[0])[:, None], indices), weights)
    bones = articulated_bone_indices(model)
    merged = dense[:, bones]
    merged[:, 0] += dense[:, np.setdiff1d(np.arange(dense.shape[1]), bones)].sum(axis=1)
    totals = merged.sum(axis=1, keepdims=True)
    if np.any(totals <= 0.0):
        raise RuntimeError(f"{int(np.sum(totals <= 0.0))} vertices have no skinning weight")
    return merged / totals


def triangles_and_uvs(model: anny.Anny) -> tuple[np.ndarray, np.ndarray | None]:
    """(F, 3) triangles and (F, 3, 2) per-corner UVs (``None`` when anny has no UVs).

    The ``hand.R`` topology is triangulated by anny itself (each quad split along one diagonal).
    """
    faces = model.faces.numpy()
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise RuntimeError(f"expected anny's triangulated faces, got shape {faces.shape}")
    if model.texture_coordinates is None or model.face_texture_coordinate_indices is None:
        return faces, None
    uvs = model.texture_coordinates.numpy()[model.face_texture_coordinate_indices.numpy()]
    return faces, uvs


def fingertip_vertex_ids(vertices: np.ndarray, joints: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(5,) vertex at the end of each finger, thumb first.

    Among the vertices skinned mostly to a finger's distal bone, the one furthest from the distal
    joint (thumb IP or DIP) along the direction to those vertices' centroid (the bone's axis).

    Args:
        vertices: (V, 3) rest vertices.
        joints: (16, 3) articulated joints in ``ARTICULATED_JOINTS`` order.
        weights: (V, 16) skinning weights in the same order.
    """
    dominant = weights.argmax(axis=1)
    tips = []
    for tip in skeleton.TIP_JOINTS:
        slot = skeleton.ARTICULATED_JOINTS.index(skeleton.PARENTS[tip])
        ids = np.flatnonzero(dominant == slot)
        offsets = vertices[ids] - joints[slot]
        axis = offsets.mean(axis=0)
        tips.append(ids[np.argmax(offsets @ (axis / np.linalg.norm(axis)))])
    return np.array(tips, dtype=np.int32)


def shape_pca(samples: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PCA of flattened shapes.

    Args:
        samples: (N, D) one shape per row.
        count: number of components kept.
    Returns:
        mean (D,); directions (D, count), each scaled by the square root of its variance and signed
        so that +β grows the mean shape; explained variance fraction (count,).
    """
    mean = samples.mean(axis=0)
    _, singular, vt = np.linalg.svd(samples - mean, full_matrices=False)
    variance = singular**2 / (samples.shape[0] - 1)
    directions = vt[:count].T * np.sqrt(variance[:count])
    directions *= np.where(mean @ directions < 0.0, -1.0, 1.0)
    return mean, directions, variance[:count] / variance.sum()


def build(samples: int, seed: int) -> dict[str, np.ndarray]:
    """Every key of the hand-model npz (see the module docstring)."""
    model = load_anny_hand()
    phenotypes, local_changes = sample_shapes(model, samples, seed)
    hands = rest_hands(model, phenotypes, local_changes)
    weights = skin_weights(model)
    faces, uvs = triangles_and_uvs(model)
    tip_ids = fingertip_vertex_ids(hands.vertices.mean(axis=0), hands.joints.mean(axis=0), weights)

    joints = np.zeros((samples, skeleton.NUM_JOINTS, 3))
    joints[:, list(skeleton.ARTICULATED_JOINTS)] = hands.joints
    joints[:, list(skeleton.TIP_JOINTS)] = hands.vertices[:, tip_ids]
    stacked = np.concatenate([hands.vertices, joints], axis=1)
    mean, directions, explained = shape_pca(stacked.reshape(samples, -1), NUM_BETAS)
    mean = mean.reshape(-1, 3)
    directions = directions.reshape(-1, 3, NUM_BETAS)
    num_vertices = hands.vertices.shape[1]

    source = (
        f"anny {anny.__version__} rig={ANNY_RIG} topology={ANNY_TOPOLOGY}; {samples} shapes: "
        f"SimpleShapeDistribution with morphological age U{ADULT_AGE_YEARS} years and gender U(0, 1), "
        f"local changes N(0, std) clipped to [-1, 1] with std {LOCAL_CHANGE_STD}; "
        f"PCA over [vertices; joints] in the hand rest frame, {NUM_BETAS} components; seed={seed}"
    )
    arrays = {
        "vertices": mean[:num_vertices],
        "faces": faces.astype(np.int32),
        "skin_weights": weights,
        "joint_template": mean[num_vertices:],
        "joint_shapedirs": directions[num_vertices:],
        "shapedirs": directions[:num_vertices],
        "fingertip_vertex_ids": tip_ids,
        "shape_explained_variance": explained,
    }
    if uvs is None:
        log.warning("anny has no UVs for topology %s; face_uvs left out", ANNY_TOPOLOGY)
    else:
        arrays["face_uvs"] = uvs
    result = {key: value.astype(np.float32) if value.dtype.kind == "f" else value for key, value in arrays.items()}
    result["source"] = np.array(source)
    return result


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("assets/hand_model.npz"))
    parser.add_argument("--samples", type=int, default=4000, help="anny shapes sampled for the PCA")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    arrays = build(args.samples, args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **arrays)
    wrist, middle = arrays["joint_template"][[0, skeleton.ROOT_JOINT]]
    print(
        f"wrote {args.out}: V={len(arrays['vertices'])} F={len(arrays['faces'])}, "
        f"wrist→middle MCP {np.linalg.norm(middle - wrist) * 100:.2f} cm, "
        f"explained variance {[round(float(x), 4) for x in arrays['shape_explained_variance']]}"
    )


if __name__ == "__main__":
    main()
