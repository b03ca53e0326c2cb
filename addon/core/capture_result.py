"""The result of one capture: per-frame joints, rotations and confidence, the fitted shape, and its ``.npz`` file.

Fields (DESIGN.md, CaptureResult), ``T`` frames, joints in DESIGN.md order (``skeleton.JOINT_NAMES``):

- ``joints_uv`` ``(T, 21, 2)``: joint pixels in the original frame (u right, v down, pixel centres at integers);
- ``joints_xyz`` ``(T, 21, 3)``: DetNet's frame: camera axes, relative to the middle MCP, divided by the
  wrist → middle-MCP length;
- ``quat_global`` ``(T, 21, 4)``: unit (w, x, y, z) global bone rotations, hand-model rest frame → camera axes;
- ``beta`` ``(10,)``: hand shape, fitted once per sequence;
- ``confidence`` ``(T, 21)``: DetNet's heatmap peak per joint, 0 for frames that could not be read;
- ``frame_index`` ``(T,)``: each entry's frame number in the source (0-based; increasing);
- ``fps``: frames per second of the source (``frame_index / fps`` is the time in seconds);
- ``image_size``: ``(width, height)`` of the source frames, pixels;
- ``hand``: ``"right"`` or ``"left"`` (a left hand's values are already mirrored back, DESIGN.md Handedness);
- ``root_cam`` ``(T, 3)`` or absent: the wrist's camera-space position, metres (OpenCV camera axes);
- ``focal`` or absent: the focal length, pixels, of the pinhole ``root_cam`` was placed with (principal point
  at the image centre), so a camera built later matches it;
- ``joint_names`` ``(21,)``: the joint order the arrays use;
- ``source`` or absent: the footage the capture came from (a path or name), for naming and messages;
- ``frame_time`` ``(T,)`` or absent: seconds of each entry from the container's timestamps, for a video whose
  frame rate varies (then ``fps`` is its average rate); absent, an entry's time is ``frame_index / fps``;
- ``present`` ``(T,)`` bool or absent: whether the hand was in view on each frame, for a hand of a two-hand capture
  (``take``), whose frames without it (out of the frame, hidden, not found) are ``False``; there its confidence
  is 0 and its other values are those of the nearest frame with the hand, so that every reader that skips frames of
  low confidence skips them too. Absent: the hand was followed on every frame (``presence`` then derives it from
  the confidence, as the keys do: ``key_plan.lost_frames``).

Every float array is float64 in memory (a capture's per-frame ones mapped from temporary files: ``disk_arrays``) and
in the file. A file holds one hand in this layout; ``take`` reads it and the two-hand layout alike.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import StagedFiles, joining
from .errors import HandMocapError
from .frame_blocks import frame_blocks
from .hand_model import NUM_BETAS
from .npz_file import read_npz, write_npz
from .skeleton import JOINT_NAMES, NUM_JOINTS

HANDS: tuple[str, ...] = ("right", "left")

MAX_FRAMES = 108_000
"""Most frames one capture holds: an hour at 30 fps, whose arrays take about 190 MB. The limit the ``.npz`` reader
checks each member's declared size against, before inflating it, so that a small file cannot fill the memory."""

MAX_SOURCE_CHARS = 4096
"""Longest ``source`` (a path) a capture file may hold."""

_FRAME_MEMBERS: dict[str, int] = {
    "joints_uv": NUM_JOINTS * 2,
    "joints_xyz": NUM_JOINTS * 3,
    "quat_global": NUM_JOINTS * 4,
    "confidence": NUM_JOINTS,
    "frame_index": 1,
    "root_cam": 3,
    "frame_time": 1,
    "present": 1,
}
"""Per-frame members of the file and the numbers each frame holds in it."""

MEMBER_LIMITS: dict[str, int] = {
    **{name: 8 * numbers * MAX_FRAMES for name, numbers in _FRAME_MEMBERS.items()},
    "beta": 8 * NUM_BETAS,
    "fps": 8,
    "focal": 8,
    "image_size": 8 * 2,
    "hand": 4 * max(map(len, HANDS)),
    "joint_names": 4 * NUM_JOINTS * max(map(len, JOINT_NAMES)),
    "source": 4 * MAX_SOURCE_CHARS,
}
"""Most bytes each member of a capture file may hold (8 per number, 4 per character); other members are not read."""

MEMBER_GROUPED: tuple[str, ...] = (
    "joints_uv",
    "joints_xyz",
    "quat_global",
    "beta",
    "confidence",
    "root_cam",
    "present",
)
"""The members that belong to one hand, in a group of their own in a two-hand file (``take``, where the group's name
is the hand's side); the others describe the footage and are shared."""

HANDS_LIMIT = 4 * len(HANDS) * max(map(len, HANDS))
"""Most bytes a two-hand file's ``hands`` member (its sides) may hold."""

_REQUIRED_FIELDS: tuple[str, ...] = (
    "joints_uv",
    "joints_xyz",
    "quat_global",
    "beta",
    "confidence",
    "frame_index",
    "fps",
    "image_size",
    "hand",
    "joint_names",
)
_TEXT_FIELDS: tuple[str, ...] = ("hand", "joint_names", "source")
_KIND_NAMES: dict[str, str] = {"iu": "integers", "US": "text", "biuf": "numbers", "b": "booleans"}
NO_HAND_CONFIDENCE = 0.3
"""A frame whose mean joint confidence is below this has no hand (``key_plan.LOST_CONFIDENCE``, the tracker's
``min_confidence``): how ``presence`` reads a capture that stores no ``present``."""


class CaptureResultError(HandMocapError, ValueError):
    """A capture result is inconsistent, or its file is missing or malformed; the message names the file.

    Attributes:
        problem: the message without the name in front (so that a file's reader can name the file instead).
    """

    def __init__(self, label: str, problem: str | None = None) -> None:
        super().__init__(label if problem is None else f"{label}: {problem}")
        self.problem = problem or label


@dataclass(frozen=True, eq=False)
class CaptureResult:
    """One capture's arrays (see the module docstring for shapes, units and frames)."""

    joints_uv: np.ndarray
    joints_xyz: np.ndarray
    quat_global: np.ndarray
    beta: np.ndarray
    confidence: np.ndarray
    frame_index: np.ndarray
    fps: float
    image_size: tuple[int, int]
    hand: str
    root_cam: np.ndarray | None = None
    joint_names: tuple[str, ...] = JOINT_NAMES
    source: str = ""
    focal: float | None = None
    frame_time: np.ndarray | None = None
    present: np.ndarray | None = None

    def __post_init__(self) -> None:
        label = self.source or "capture result"
        set_field = object.__setattr__
        for name in ("joints_uv", "joints_xyz", "quat_global", "beta", "confidence"):
            set_field(self, name, np.asarray(getattr(self, name), dtype=np.float64))
        for name in ("root_cam", "frame_time"):
            if getattr(self, name) is not None:
                set_field(self, name, np.asarray(getattr(self, name), dtype=np.float64))
        set_field(self, "frame_index", np.asarray(self.frame_index, dtype=np.int64))
        if self.present is not None:
            if np.asarray(self.present).dtype.kind != "b":
                raise CaptureResultError(label, f"present holds {np.asarray(self.present).dtype}, expected booleans")
            set_field(self, "present", np.asarray(self.present, dtype=bool))
        set_field(self, "fps", float(self.fps))
        if self.focal is not None:
            set_field(self, "focal", float(self.focal))
        set_field(self, "image_size", tuple(int(v) for v in np.asarray(self.image_size).reshape(-1)))
        set_field(self, "joint_names", tuple(str(name) for name in self.joint_names))
        set_field(self, "hand", str(self.hand))

        frames = len(self.frame_index)
        expected = {
            "joints_uv": (frames, NUM_JOINTS, 2),
            "joints_xyz": (frames, NUM_JOINTS, 3),
            "quat_global": (frames, NUM_JOINTS, 4),
            "beta": (NUM_BETAS,),
            "confidence": (frames, NUM_JOINTS),
            "frame_index": (frames,),
        }
        if self.root_cam is not None:
            expected["root_cam"] = (frames, 3)
        if self.frame_time is not None:
            expected["frame_time"] = (frames,)
        if self.present is not None:
            expected["present"] = (frames,)
        for name, shape in expected.items():
            actual = np.shape(getattr(self, name))
            if actual != shape:
                raise CaptureResultError(label, f"{name} has shape {actual}, expected {shape}")
        if frames == 0:
            raise CaptureResultError(label, "holds no frames")
        if frames > MAX_FRAMES:
            raise CaptureResultError(label, f"holds {frames} frames, over the limit of {MAX_FRAMES} (1 h at 30 fps)")
        for name in ("joints_uv", "joints_xyz", "quat_global", "beta", "confidence", "root_cam", "frame_time"):
            value = getattr(self, name)
            if value is not None and not _every_block(value, lambda block: np.all(np.isfinite(block))):
                raise CaptureResultError(label, f"{name} has non-finite values")
        if not _every_block(self.quat_global, lambda q: np.allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-4)):
            raise CaptureResultError(label, "quat_global holds quaternions that are not unit")
        if frames > 1 and np.any(np.diff(self.frame_index) <= 0):
            raise CaptureResultError(label, "frame_index is not strictly increasing")
        if self.frame_time is not None and frames > 1 and np.any(np.diff(self.frame_time) <= 0.0):
            raise CaptureResultError(label, "frame_time is not strictly increasing")
        if not (np.isfinite(self.fps) and self.fps > 0.0):
            raise CaptureResultError(label, f"fps is {self.fps}, expected a positive number")
        if self.focal is not None and not (np.isfinite(self.focal) and self.focal > 0.0):
            raise CaptureResultError(label, f"focal is {self.focal}, expected a length in pixels > 0")
        if len(self.image_size) != 2 or min(self.image_size) <= 0:
            raise CaptureResultError(label, f"image_size is {self.image_size}, expected (width, height) > 0")
        if self.hand not in HANDS:
            raise CaptureResultError(label, f"hand is {self.hand!r}, expected 'right' or 'left'")
        if self.joint_names != JOINT_NAMES:
            raise CaptureResultError(label, f"joint_names differ from this version's order {JOINT_NAMES}")
        if self.present is not None and not all(
            np.all(self.confidence[part][~self.present[part]] == 0.0) for part in frame_blocks(frames, self.confidence)
        ):
            raise CaptureResultError(label, "confidence is not 0 on frames where present says the hand is absent")

    @property
    def num_frames(self) -> int:
        return len(self.frame_index)

    @property
    def presence(self) -> np.ndarray:
        """``(T,)`` bool: ``present`` where stored, else the frames whose mean joint confidence is at least
        ``NO_HAND_CONFIDENCE``."""
        if self.present is not None:
            return self.present
        return np.mean(self.confidence, axis=-1) >= NO_HAND_CONFIDENCE

    @property
    def times(self) -> np.ndarray:
        """``(T,)`` seconds of each entry: ``frame_time`` where the rate varies, else ``frame_index / fps`` (from the
        source's frame 0)."""
        return self.frame_index / self.fps if self.frame_time is None else self.frame_time

    def arrays(self) -> dict[str, np.ndarray]:
        """The fields as the ``.npz`` stores them (``root_cam``, ``focal``, ``source``, ``frame_time`` and ``present``
        only where set)."""
        arrays = {
            "joints_uv": self.joints_uv,
            "joints_xyz": self.joints_xyz,
            "quat_global": self.quat_global,
            "beta": self.beta,
            "confidence": self.confidence,
            "frame_index": self.frame_index,
            "fps": np.float64(self.fps),
            "image_size": np.array(self.image_size, dtype=np.int64),
            "hand": np.str_(self.hand),
            "joint_names": np.array(self.joint_names),
        }
        if self.root_cam is not None:
            arrays["root_cam"] = self.root_cam
        if self.focal is not None:
            arrays["focal"] = np.float64(self.focal)
        if self.source:
            arrays["source"] = np.str_(self.source)
        if self.frame_time is not None:
            arrays["frame_time"] = self.frame_time
        if self.present is not None:
            arrays["present"] = self.present
        return arrays

    def save(self, path: str | os.PathLike, files: StagedFiles | None = None) -> Path:
        """Write the ``.npz`` atomically: a temporary file in the same folder, then a rename.

        Args:
            path: the ``.npz`` to write.
            files: a set of staged files to join (``atomic.StagedFiles``): the file is then written under its
                temporary name only, and renamed over ``path`` when the set's owner commits it with the others.

        On any failure the temporary file is removed and an existing file at ``path`` is left as it was.

        Returns:
            The path written.
        """
        return save_capture_arrays(path, self.arrays(), files)

    @classmethod
    def load(cls, path: str | os.PathLike) -> CaptureResult:
        """Read a ``.npz`` written by ``save``; errors name the file and the missing or malformed field.

        Only the members a capture has are read, each refused before it is inflated when it declares more than
        ``MAX_FRAMES`` frames of data. A two-hand file is refused naming its hands (``take.Take.load`` reads it).
        """
        path = Path(path)
        arrays = read_npz(path, CaptureResultError, "capture", {**MEMBER_LIMITS, "hands": HANDS_LIMIT})
        if "hands" in arrays:
            sides = ", ".join(map(str, arrays["hands"].reshape(-1)))
            raise CaptureResultError(str(path), f"holds the hands {sides}; read it as a take (addon.core.take)")
        return cls.from_arrays(arrays, path)

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], path: Path, prefix: str = "") -> CaptureResult:
        """The capture that a file's members (name → array, as ``arrays()`` gives them) hold; errors name ``path``
        and the member (``prefix`` + its name: a two-hand file's group, ``"left/"``)."""

        def member(name: str) -> str:
            return prefix + name if name in MEMBER_GROUPED else name

        missing = [member(name) for name in _REQUIRED_FIELDS if name not in arrays]
        if missing:
            raise CaptureResultError(f"{path}: capture lacks {', '.join(missing)}")
        for name, value in arrays.items():
            kinds = _kinds(name)
            if value.dtype.kind not in kinds:
                raise CaptureResultError(
                    str(path), f"{member(name)} holds {value.dtype}, expected {_KIND_NAMES[kinds]}"
                )
        try:
            return cls(
                joints_uv=arrays["joints_uv"],
                joints_xyz=arrays["joints_xyz"],
                quat_global=arrays["quat_global"],
                beta=arrays["beta"],
                confidence=arrays["confidence"],
                frame_index=arrays["frame_index"],
                fps=_scalar(arrays, "fps", path),
                image_size=tuple(arrays["image_size"].reshape(-1)),
                hand=str(arrays["hand"]),
                root_cam=arrays.get("root_cam"),
                joint_names=tuple(arrays["joint_names"].reshape(-1)),
                source=str(arrays.get("source", path)),
                focal=_scalar(arrays, "focal", path) if "focal" in arrays else None,
                frame_time=arrays.get("frame_time"),
                present=arrays.get("present"),
            )
        except CaptureResultError as error:  # named after the footage inside; the file at fault is this one
            problem = error.problem
            if prefix:
                problem = f"{prefix.rstrip('/')} hand: {problem}"
            raise CaptureResultError(str(path), problem) from None


def _every_block(values: np.ndarray, holds: Callable[[np.ndarray], bool]) -> bool:
    """Whether ``holds`` is true of every block of frames of ``values`` (``frame_blocks``: an array on disk is read
    a block at a time)."""
    return all(holds(values[part]) for part in frame_blocks(len(values), values))


def _kinds(name: str) -> str:
    """The dtype kinds member ``name`` may hold."""
    if name in ("frame_index", "image_size"):
        return "iu"
    if name == "present":
        return "b"
    return "US" if name in _TEXT_FIELDS else "biuf"


def _scalar(arrays: dict[str, np.ndarray], name: str, path: Path) -> float:
    """The one number a ``.npz`` field holds, or an error naming the file and the field."""
    value = arrays[name]
    if value.size != 1 or value.dtype.kind not in "iuf":
        raise CaptureResultError(f"{path}: {name} holds {value.dtype} of shape {value.shape}, expected one number")
    return float(value.reshape(()))


def save_capture_arrays(
    path: str | os.PathLike, arrays: dict[str, np.ndarray], files: StagedFiles | None = None
) -> Path:
    """Write a capture file's ``arrays`` (``CaptureResult.arrays``, ``Take.arrays``) to the ``.npz`` at ``path``
    atomically, as ``CaptureResult.save`` says; errors name the file."""
    path = Path(path)
    if path.suffix.lower() != ".npz":
        raise CaptureResultError(f"{path}: a capture result is saved as .npz")
    if not path.parent.is_dir():
        raise CaptureResultError(f"{path}: folder {path.parent} does not exist")
    try:
        with joining(files) as staged:
            write_npz(staged.stage(path), arrays)
    except OSError as error:
        raise CaptureResultError(f"{path}: could not write ({error.strerror or error})") from None
    return path
