"""The parametric hand: rest mesh, skinning weights, joints and shape space β.

The shipped model is ``assets/hand_model.npz``, built by ``training/build_hand_model.py`` from the CC0
hand of the ``anny`` package. A user's official MANO pickle loads into the same class through a
restricted unpickler (``mano_pickle``); nothing of MANO is shipped.

All arrays are in the hand-model rest frame (``kinematics.hand_frame``: origin at the wrist, ``+x``
towards the middle MCP, ``+z`` from the index MCP towards the little MCP, ``+y`` dorsal for a right
hand), in metres. Joints are in DESIGN.md order; skinning weights are over ``ARTICULATED_JOINTS``.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from . import kinematics
from .assets import HAND_MODEL, asset_path
from .atomic import replacing
from .errors import HandMocapError
from .mano_pickle import load_mano_pickle
from .npz_file import read_npz, write_npz
from .skeleton import (
    ARTICULATED_JOINTS,
    FINGERS,
    MANO_ARTICULATED_TO_JOINT,
    NUM_JOINTS,
    TIP_JOINTS,
)

NUM_BETAS = 10

MAX_VERTICES = 100_000
MAX_FACES = 200_000
MAX_SHAPE_DIRS = 32
"""Largest hand model accepted (MANO has 778 vertices, 1538 faces and 10 shape directions; the bundled hand about
twice that): limits a model file's members are checked against before they are inflated (under 120 MB in all)."""

_FLOAT_FIELDS: tuple[str, ...] = (
    "vertices",
    "skin_weights",
    "joint_template",
    "joint_shapedirs",
    "shapedirs",
    "face_uvs",
)
_MEMBER_LIMITS: dict[str, int] = {
    "vertices": 8 * 3 * MAX_VERTICES,
    "faces": 8 * 3 * MAX_FACES,
    "skin_weights": 8 * len(ARTICULATED_JOINTS) * MAX_VERTICES,
    "joint_template": 8 * 3 * NUM_JOINTS,
    "joint_shapedirs": 8 * 3 * NUM_JOINTS * MAX_SHAPE_DIRS,
    "shapedirs": 8 * 3 * MAX_VERTICES * MAX_SHAPE_DIRS,
    "fingertip_vertex_ids": 8 * len(FINGERS),
    "face_uvs": 8 * 6 * MAX_FACES,
    "hand": 4 * len("right"),
    "source": 4 * 4096,
}
"""Most bytes each member of a hand model ``.npz`` may hold (8 per number, 4 per character)."""

MANO_TIP_VERTICES: dict[str, int] = {"thumb": 744, "index": 333, "middle": 444, "ring": 555, "little": 672}
"""Fingertip vertices of MANO's 778-vertex mesh, as labelled by minimal-hand (CalciferZh/minimal-hand,
``kinematics.py``, ``MANOHandJoints.mesh_mapping``)."""


class HandModelError(HandMocapError, ValueError):
    """A hand-model file is missing, malformed, or inconsistent; the message names the file and field.

    Attributes:
        problem: the message without the name in front (so that a file's reader can name the file instead).
    """

    def __init__(self, label: str, problem: str | None = None) -> None:
        super().__init__(label if problem is None else f"{label}: {problem}")
        self.problem = problem or label


@dataclass(frozen=True, eq=False)
class HandModel:
    """A skinned, shape-parametrised hand (right unless ``hand`` says otherwise).

    Attributes:
        vertices: ``(V, 3)`` rest vertices at β = 0, metres.
        faces: ``(F, 3)`` int triangle vertex indices.
        skin_weights: ``(V, 16)`` weights over ``ARTICULATED_JOINTS``, rows summing to 1.
        joint_template: ``(21, 3)`` rest joints at β = 0 (tips are the fingertip vertices).
        joint_shapedirs: ``(21, 3, S)``: rest joints(β) = template + joint_shapedirs · β.
        shapedirs: ``(V, 3, S)``: rest vertices(β) = vertices + shapedirs · β.
        fingertip_vertex_ids: ``(5,)`` vertex of each fingertip, thumb to little.
        face_uvs: ``(F, 3, 2)`` per-corner UVs, or ``None``.
        hand: ``"right"`` or ``"left"``.
        source: one line of provenance.
    """

    vertices: np.ndarray
    faces: np.ndarray
    skin_weights: np.ndarray
    joint_template: np.ndarray
    joint_shapedirs: np.ndarray
    shapedirs: np.ndarray
    fingertip_vertex_ids: np.ndarray
    face_uvs: np.ndarray | None = None
    hand: str = "right"
    source: str = ""

    def __post_init__(self) -> None:
        num_vertices = len(self.vertices)
        label = self.source or "unnamed hand model"
        expected = {
            "vertices": (num_vertices, 3),
            "faces": (len(self.faces), 3),
            "skin_weights": (num_vertices, len(ARTICULATED_JOINTS)),
            "joint_template": (NUM_JOINTS, 3),
            "joint_shapedirs": (NUM_JOINTS, 3, self.num_betas),
            "shapedirs": (num_vertices, 3, self.num_betas),
            "fingertip_vertex_ids": (len(FINGERS),),
        }
        if self.face_uvs is not None:
            expected["face_uvs"] = (len(self.faces), 3, 2)
        for name, shape in expected.items():
            actual = np.shape(getattr(self, name))
            if actual != shape:
                raise HandModelError(label, f"{name} has shape {actual}, expected {shape}")
        if num_vertices > MAX_VERTICES or len(self.faces) > MAX_FACES or self.num_betas > MAX_SHAPE_DIRS:
            raise HandModelError(
                label,
                f"{num_vertices} vertices, {len(self.faces)} faces, {self.num_betas} shape directions: over the limits "
                f"of {MAX_VERTICES}, {MAX_FACES} and {MAX_SHAPE_DIRS}",
            )
        for name in _FLOAT_FIELDS:
            value = getattr(self, name)
            if value is not None and not np.all(np.isfinite(value)):
                raise HandModelError(label, f"{name} has non-finite values")
        for name in ("faces", "fingertip_vertex_ids"):
            ids = np.asarray(getattr(self, name))
            if ids.dtype.kind not in "iu" or (ids.size and not 0 <= ids.min() <= ids.max() < num_vertices):
                raise HandModelError(label, f"{name} holds values that are not vertex ids below {num_vertices}")
        if self.hand not in ("right", "left"):
            raise HandModelError(label, f"hand is {self.hand!r}, expected 'right' or 'left'")

    @property
    def num_betas(self) -> int:
        return int(np.shape(self.shapedirs)[-1])

    def rest_joints(self, beta: np.ndarray | None = None) -> np.ndarray:
        """``(..., 21, 3)`` rest joints for ``(..., S)`` shape parameters (β = 0 if omitted)."""
        if beta is None:
            return self.joint_template.astype(np.float64)
        return self.joint_template + np.einsum("jcs,...s->...jc", self.joint_shapedirs, beta)

    def rest_vertices(self, beta: np.ndarray | None = None) -> np.ndarray:
        """``(..., V, 3)`` rest vertices for ``(..., S)`` shape parameters."""
        if beta is None:
            return self.vertices.astype(np.float64)
        return self.vertices + np.einsum("vcs,...s->...vc", self.shapedirs, beta)

    def pose(
        self, quat_global: np.ndarray, beta: np.ndarray | None = None, root_position: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Posed mesh and joints: FK of ``(..., 21, 4)`` global rotations, then linear blend skinning.

        Returns:
            ``(..., V, 3)`` vertices and ``(..., 21, 3)`` joints in the rotations' target frame.
        """
        rest_joints = self.rest_joints(beta)
        joints = kinematics.forward_kinematics(quat_global, rest_joints, root_position)
        rest_vertices = self.rest_vertices(beta)
        vertices = kinematics.skin_vertices(rest_vertices, self.skin_weights, quat_global, rest_joints, joints)
        return vertices, joints

    def save(self, path: str | os.PathLike) -> None:
        """Write the model as ``.npz`` in the layout ``from_npz`` reads."""
        arrays = {field.name: getattr(self, field.name) for field in fields(self)}
        arrays = {name: np.asarray(value) for name, value in arrays.items() if value is not None}
        with replacing(Path(path)) as temporary:
            write_npz(temporary, arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> HandModel:
        """Load ``.npz`` (this project's layout) or ``.pkl`` (an official MANO model)."""
        path = Path(path)
        if path.suffix.lower() == ".pkl":
            return cls.from_mano_pickle(path)
        return cls.from_npz(path)

    @classmethod
    def from_npz(cls, path: str | os.PathLike) -> HandModel:
        path = Path(path)
        values = read_npz(path, HandModelError, "hand model", _MEMBER_LIMITS)
        required = _MEMBER_LIMITS.keys() - {"face_uvs", "hand", "source"}
        missing = sorted(required - values.keys())
        if missing:
            raise HandModelError(f"{path}: hand model lacks {', '.join(missing)}")
        for name, value in values.items():
            text = name in ("hand", "source")
            if value.dtype.kind not in ("US" if text else "biuf"):
                raise HandModelError(str(path), f"{name} holds {value.dtype}, expected {'text' if text else 'numbers'}")
        for text_field in ("hand", "source"):
            if text_field in values:
                values[text_field] = str(values[text_field])
        values.setdefault("source", str(path))
        try:
            return cls(**values)
        except HandModelError as error:  # named after the provenance inside; the file at fault is this one
            raise HandModelError(str(path), error.problem) from None

    @classmethod
    def from_mano_pickle(cls, path: str | os.PathLike) -> HandModel:
        """An official ``MANO_RIGHT.pkl``/``MANO_LEFT.pkl``, moved into the hand-model rest frame.

        MANO's 16 joints come from its ``J_regressor``, the tips from ``MANO_TIP_VERTICES``; its first
        10 shape directions are kept; pose blend shapes (``posedirs``) are not used.
        """
        mano = load_mano_pickle(path)
        vertices = np.asarray(mano["v_template"], dtype=np.float64)
        regressor = np.asarray(mano["J_regressor"], dtype=np.float64)
        shapedirs = np.asarray(mano["shapedirs"], dtype=np.float64)[..., :NUM_BETAS]
        tip_ids = np.array([MANO_TIP_VERTICES[finger] for finger in FINGERS])

        joints = np.zeros((NUM_JOINTS, 3))
        joints[MANO_ARTICULATED_TO_JOINT] = regressor @ vertices
        joints[list(TIP_JOINTS)] = vertices[tip_ids]
        joint_shapedirs = np.zeros((NUM_JOINTS, 3, shapedirs.shape[-1]))
        joint_shapedirs[MANO_ARTICULATED_TO_JOINT] = np.einsum("jv,vcs->jcs", regressor, shapedirs)
        joint_shapedirs[list(TIP_JOINTS)] = shapedirs[tip_ids]

        column_of_joint = {joint: column for column, joint in enumerate(MANO_ARTICULATED_TO_JOINT)}
        weights = np.asarray(mano["weights"], dtype=np.float64)[:, [column_of_joint[j] for j in ARTICULATED_JOINTS]]

        origin, axes = kinematics.hand_frame(joints)
        hand = "left" if "LEFT" in Path(path).name.upper() else "right"
        try:
            return cls(
                vertices=(vertices - origin) @ axes.T,
                faces=np.asarray(mano["f"], dtype=np.int64),
                skin_weights=weights,
                joint_template=(joints - origin) @ axes.T,
                joint_shapedirs=np.einsum("ij,kjs->kis", axes, joint_shapedirs),
                shapedirs=np.einsum("ij,kjs->kis", axes, shapedirs),
                fingertip_vertex_ids=tip_ids,
                hand=hand,
                source=f"MANO pickle {Path(path).name}",
            )
        except HandModelError as error:
            raise HandModelError(str(path), error.problem) from None


@functools.cache
def default_hand_model() -> HandModel:
    """The bundled open hand model (``assets/hand_model.npz``), loaded once."""
    return HandModel.from_npz(asset_path(HAND_MODEL))
