"""Anatomically plausible hand poses, standing in for hand MoCap (none can be downloaded here).

A pose is three angles per articulated finger joint (the 15 of ``ARTICULATED_JOINTS[1:]``), in
degrees, in each joint's anatomical axes:

- flexion: about ``n × d`` (``d`` the bone's rest direction, ``n`` the finger's dorsal normal), so a
  positive angle curls the finger towards the palm;
- abduction: about ``n``; positive moves the finger towards the thumb side (−z of the hand frame);
- twist: about ``d``.

Poses are drawn from named gestures (jittered, and sometimes blended two at a time) or uniformly
within per-joint limits, with the DIP following ⅔ of the PIP as real fingers do. A random global
rotation and a random shape β complete each sample. Everything is vectorised over the batch and
deterministic given the ``np.random.Generator``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from addon.core import bone_space, kinematics, rotations
from addon.core.hand_model import HandModel
from addon.core.skeleton import ARTICULATED_JOINTS, ARTICULATED_TAIL, FINGERS, JOINTS

FINGER_JOINTS: tuple[int, ...] = ARTICULATED_JOINTS[1:]
"""The 15 posed joints: thumb CMC, MCP, IP, then MCP, PIP, DIP of index, middle, ring, little."""

FLEX, ABDUCT, TWIST = 0, 1, 2

# Per-joint limits in degrees, (low, high) for flexion, abduction and twist, by joint kind.
JOINT_LIMITS_DEG: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "cmc": ((-20.0, 55.0), (-15.0, 45.0), (-20.0, 20.0)),
    "thumb_mcp": ((-10.0, 60.0), (-8.0, 8.0), (-8.0, 8.0)),
    "ip": ((-15.0, 85.0), (-3.0, 3.0), (-4.0, 4.0)),
    "mcp": ((-25.0, 90.0), (-22.0, 22.0), (-6.0, 6.0)),
    "pip": ((-5.0, 110.0), (-3.0, 3.0), (-4.0, 4.0)),
    "dip": ((-10.0, 85.0), (-3.0, 3.0), (-3.0, 3.0)),
}

SPREAD_SIGN: dict[str, float] = {"index": 1.0, "middle": 0.2, "ring": -0.8, "little": -1.4}
"""How a gesture's ``spread`` angle abducts each finger's MCP (fingers fan out from the middle one)."""


@dataclass(frozen=True)
class Gesture:
    """A named hand shape.

    Attributes:
        curl: per finger (index, middle, ring, little): (MCP, PIP) flexion in degrees; DIP is ⅔ PIP
            unless ``dip`` overrides it.
        spread: MCP abduction in degrees, fanned out by ``SPREAD_SIGN``.
        thumb: (CMC flexion, CMC abduction, MCP flexion, IP flexion) in degrees.
        dip: explicit DIP flexion per finger, or ``None``.
    """

    curl: tuple[tuple[float, float], tuple[float, float], tuple[float, float], tuple[float, float]]
    spread: float
    thumb: tuple[float, float, float, float]
    dip: tuple[float, float, float, float] | None = None


_FIST = (85.0, 100.0)
_STRAIGHT = (0.0, 0.0)

GESTURES: dict[str, Gesture] = {
    "flat": Gesture((_STRAIGHT,) * 4, 0.0, (0.0, 0.0, 0.0, 0.0)),
    "relaxed": Gesture(((15.0, 25.0), (20.0, 30.0), (25.0, 35.0), (30.0, 40.0)), 5.0, (10.0, 15.0, 10.0, 10.0)),
    "spread": Gesture((_STRAIGHT,) * 4, 18.0, (-10.0, 40.0, 0.0, 0.0)),
    "fist": Gesture((_FIST,) * 4, 0.0, (35.0, 25.0, 45.0, 45.0)),
    "point": Gesture((_STRAIGHT, _FIST, _FIST, _FIST), 0.0, (35.0, 20.0, 40.0, 40.0)),
    "victory": Gesture((_STRAIGHT, _STRAIGHT, _FIST, _FIST), 12.0, (40.0, 25.0, 45.0, 40.0)),
    "pinch": Gesture(((45.0, 50.0), (20.0, 25.0), (25.0, 30.0), (30.0, 35.0)), 3.0, (35.0, 35.0, 20.0, 30.0)),
    "ok": Gesture(((50.0, 70.0), _STRAIGHT, (5.0, 5.0), (10.0, 5.0)), 10.0, (40.0, 35.0, 25.0, 35.0)),
    "claw": Gesture(((-10.0, 80.0),) * 4, 8.0, (15.0, 30.0, 20.0, 60.0), dip=(70.0, 70.0, 70.0, 70.0)),
    "thumbs_up": Gesture((_FIST,) * 4, 0.0, (-10.0, 30.0, -5.0, -5.0)),
    "call": Gesture((_FIST, _FIST, _FIST, _STRAIGHT), 10.0, (-10.0, 40.0, 0.0, 0.0)),
    "rock": Gesture((_STRAIGHT, _FIST, _FIST, _STRAIGHT), 10.0, (35.0, 20.0, 40.0, 40.0)),
    "grasp": Gesture(((45.0, 50.0),) * 4, 2.0, (25.0, 40.0, 20.0, 25.0)),
}


@dataclass(frozen=True)
class PoseSamplerConfig:
    """Mixture of the pose distribution.

    Attributes:
        gesture_fraction: share of samples from one jittered gesture.
        blend_fraction: share from a random blend of two gestures; the rest are uniform within limits.
        jitter_deg: standard deviation of the jitter added to a gesture's flexion and abduction.
        dip_coupling: DIP flexion as a fraction of PIP flexion (uniform poses and gestures without ``dip``).
        dip_jitter_deg: standard deviation around that coupling.
        beta_std: standard deviation of β (β is standardised, so 1 spans the model's shape space).
        beta_clip: |β| limit.
    """

    gesture_fraction: float = 0.45
    blend_fraction: float = 0.25
    jitter_deg: float = 10.0
    dip_coupling: float = 2.0 / 3.0
    dip_jitter_deg: float = 6.0
    beta_std: float = 1.0
    beta_clip: float = 2.5


@dataclass(frozen=True)
class PoseBatch:
    """Sampled hands, right hands in camera-like axes (a random global rotation), wrist at the origin.

    Attributes:
        angles: ``(N, 15, 3)`` flexion, abduction, twist in degrees over ``FINGER_JOINTS``.
        quat_local: ``(N, 21, 4)`` parent-local rotations (palm bones identity).
        quat_global: ``(N, 21, 4)`` global rotations, ``w >= 0``.
        beta: ``(N, S)`` shape.
        rest_joints: ``(N, 21, 3)`` rest joints at β, metres, hand-model rest frame.
        joints: ``(N, 21, 3)`` posed joints, metres.
    """

    angles: np.ndarray
    quat_local: np.ndarray
    quat_global: np.ndarray
    beta: np.ndarray
    rest_joints: np.ndarray
    joints: np.ndarray


def _joint_kind(joint: int) -> str:
    kind = JOINTS[joint].kind
    return "thumb_mcp" if JOINTS[joint].finger == "thumb" and kind == "mcp" else kind


class PoseSampler:
    """Draws ``PoseBatch`` es for one hand model (its β = 0 rest pose fixes the anatomical axes)."""

    def __init__(self, model: HandModel, config: PoseSamplerConfig | None = None) -> None:
        self.model = model
        self.config = config or PoseSamplerConfig()
        self.axes = anatomical_axes(model.joint_template)
        self.limits = np.array([JOINT_LIMITS_DEG[_joint_kind(joint)] for joint in FINGER_JOINTS])
        self.gesture_angles = np.stack([gesture_angles(gesture) for gesture in GESTURES.values()])

    def sample(self, generator: np.random.Generator, count: int) -> PoseBatch:
        angles = self.sample_angles(generator, count)
        quat_local = self.angles_to_local(angles)
        quat_local[:, 0] = random_rotations(generator, count)
        quat_global = rotations.canonical(kinematics.local_to_global(quat_local))
        config = self.config
        beta = np.clip(
            generator.normal(scale=config.beta_std, size=(count, self.model.num_betas)),
            -config.beta_clip,
            config.beta_clip,
        )
        rest_joints = self.model.rest_joints(beta)
        joints = kinematics.forward_kinematics(quat_global, rest_joints)
        return PoseBatch(angles, quat_local, quat_global, beta, rest_joints, joints)

    def sample_angles(self, generator: np.random.Generator, count: int) -> np.ndarray:
        """``(count, 15, 3)`` joint angles in degrees, within the joint limits."""
        config = self.config
        low, high = self.limits[..., 0], self.limits[..., 1]
        uniform = generator.uniform(low, high, size=(count, *low.shape))
        uniform = self._couple_dips(uniform, generator)

        gestures = len(self.gesture_angles)
        first = self.gesture_angles[generator.integers(gestures, size=count)]
        second = self.gesture_angles[generator.integers(gestures, size=count)]
        blend = generator.uniform(size=(count, 1, 1))
        jitter = generator.normal(scale=config.jitter_deg, size=first.shape)
        jitter[..., TWIST] = 0.0
        jittered = first + jitter
        blended = blend * first + (1.0 - blend) * second + 0.5 * jitter

        choice = generator.uniform(size=(count, 1, 1))
        angles = np.where(
            choice < config.gesture_fraction,
            jittered,
            np.where(choice < config.gesture_fraction + config.blend_fraction, blended, uniform),
        )
        # Gestures leave twist at zero; every sample gets the uniform draw's twist.
        angles[..., TWIST] = uniform[..., TWIST]
        return np.clip(angles, low, high)

    def angles_to_local(self, angles: np.ndarray) -> np.ndarray:
        """``(N, 15, 3)`` degrees → ``(N, 21, 4)`` parent-local rotations (entry 0 and palm bones identity).

        Each joint's rotation is ``flex · abduct · twist`` about its anatomical axes, and it lands on the
        bone that starts at that joint (``ARTICULATED_TAIL``).
        """
        radians = np.radians(angles)
        flex = rotations.from_axis_angle(self.axes[:, FLEX] * radians[..., FLEX, None])
        abduct = rotations.from_axis_angle(self.axes[:, ABDUCT] * radians[..., ABDUCT, None])
        twist = rotations.from_axis_angle(self.axes[:, TWIST] * radians[..., TWIST, None])
        joint_rotations = rotations.multiply(flex, rotations.multiply(abduct, twist))
        quat_local = rotations.identity_quat((len(angles), 21))
        quat_local[:, ARTICULATED_TAIL[1:]] = joint_rotations
        return quat_local

    def _couple_dips(self, angles: np.ndarray, generator: np.random.Generator) -> np.ndarray:
        config = self.config
        for pip, dip in _pip_dip_pairs():
            coupled = config.dip_coupling * angles[:, pip, FLEX]
            angles[:, dip, FLEX] = coupled + generator.normal(scale=config.dip_jitter_deg, size=len(angles))
        return angles


def _pip_dip_pairs() -> list[tuple[int, int]]:
    """Positions in ``FINGER_JOINTS`` of each non-thumb finger's (PIP, DIP)."""
    position = {joint: k for k, joint in enumerate(FINGER_JOINTS)}
    return [(position[pip.index], position[pip.index + 1]) for pip in JOINTS if pip.kind == "pip"]


def gesture_angles(gesture: Gesture, dip_coupling: float = 2.0 / 3.0) -> np.ndarray:
    """``(15, 3)`` degrees of a gesture over ``FINGER_JOINTS``."""
    angles = np.zeros((len(FINGER_JOINTS), 3))
    cmc_flex, cmc_abduct, mcp_flex, ip_flex = gesture.thumb
    angles[0, [FLEX, ABDUCT]] = cmc_flex, cmc_abduct
    angles[1, FLEX] = mcp_flex
    angles[2, FLEX] = ip_flex
    for finger_number, finger in enumerate(FINGERS[1:]):
        base = 3 + 3 * finger_number
        mcp, pip = gesture.curl[finger_number]
        dip = gesture.dip[finger_number] if gesture.dip is not None else dip_coupling * pip
        angles[base : base + 3, FLEX] = mcp, pip, dip
        angles[base, ABDUCT] = gesture.spread * SPREAD_SIGN[finger]
    return angles


def anatomical_axes(rest_joints: np.ndarray) -> np.ndarray:
    """``(15, 3, 3)`` unit flexion, abduction and twist axes of each posed joint, hand-model rest frame.

    They are the hand rig's bone axes (``bone_space.bone_rest_axes``), so a sampled flexion is a turn about
    each Blender bone's local X: twist is the rest direction ``d`` of the bone starting at the joint (local
    Y), abduction the dorsal normal ``n`` made orthogonal to ``d`` (−local Z; tilted about the thumb), and
    flexion ``n × d`` (local X), so a positive flexion turns ``d`` towards −n, into the palm.
    """
    axes = bone_space.bone_rest_axes(rest_joints, "right")[1:]
    return np.stack((axes[..., 0], -axes[..., 2], axes[..., 1]), axis=1)


def random_rotations(generator: np.random.Generator, count: int) -> np.ndarray:
    """``(count, 4)`` rotations uniform over SO(3) (normalised 4-D Gaussians), ``w >= 0``."""
    return rotations.canonical(rotations.normalize(generator.normal(size=(count, 4))))
