"""One take of footage: the hand or hands a capture holds, and the two ``.npz`` layouts every reader takes.

A take holds one ``CaptureResult`` per captured hand, right before left: one for ``--hand right|left|auto``, one or
two for ``--hand both`` (a hand never found in the footage is left out). The hands share the footage: their
``frame_index``, ``fps``, ``image_size``, ``source``, ``focal`` and ``frame_time`` are the same. A hand of a
two-hand capture carries ``present`` ``(T,)``: the frames it was in view (out of the frame, hidden behind the other
hand or not found: ``False``, with confidence 0 and the values of its nearest frame in view), so a reader that
skips frames of low confidence skips its absent ones too.

**File layouts** (``Take.load`` reads both; ``Take.save`` writes the first for one hand, so a one-hand file is what
it always was, and the second for two):

- *One hand*: ``capture_result``'s members at the top level (``joints_uv`` ``(T, 21, 2)``, ``hand``, …; ``present``
  where the capture set it).
- *Two hands*: ``hands`` ``(H,)`` text, the sides the file holds in order (``["right", "left"]``); the footage's
  members at the top level, once: ``frame_index`` ``(T,)``, ``fps``, ``image_size``, ``joint_names`` ``(21,)``, and
  ``source``, ``focal``, ``frame_time`` ``(T,)`` where known; each hand's members in a group named after its side:
  ``right/joints_uv`` ``(T, 21, 2)``, ``right/joints_xyz`` ``(T, 21, 3)``, ``right/quat_global`` ``(T, 21, 4)``,
  ``right/beta`` ``(10,)``, ``right/confidence`` ``(T, 21)``, ``right/present`` ``(T,)`` bool and, where placed,
  ``right/root_cam`` ``(T, 3)``; the same under ``left/``. Units, frames and joint order are ``capture_result``'s
  (a left hand's values mirrored back, in the true image and camera).

A reader of one hand (``CaptureResult.load``) refuses a two-hand file, naming its hands.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import StagedFiles
from .capture_result import (
    HANDS,
    HANDS_LIMIT,
    MEMBER_GROUPED,
    MEMBER_LIMITS,
    CaptureResult,
    CaptureResultError,
    save_capture_arrays,
)
from .npz_file import read_npz

SHARED_FIELDS: tuple[str, ...] = ("frame_index", "fps", "image_size", "source", "focal", "frame_time")
"""The ``CaptureResult`` fields every hand of a take has alike: they describe the footage."""


@dataclass(frozen=True, eq=False)
class Take:
    """The hands of one capture (module docstring).

    Attributes:
        hands: one ``CaptureResult`` per side, right first; one or two, of the same footage.
    """

    hands: tuple[CaptureResult, ...]

    def __post_init__(self) -> None:
        hands = tuple(self.hands)
        label = hands[0].source if hands and hands[0].source else "take"
        if not 1 <= len(hands) <= len(HANDS):
            raise CaptureResultError(label, f"a take holds one or two hands, not {len(hands)}")
        sides = [hand.hand for hand in hands]
        if len(set(sides)) != len(sides):
            raise CaptureResultError(label, f"a take holds each side once, not {', '.join(sides)}")
        hands = tuple(sorted(hands, key=lambda hand: HANDS.index(hand.hand)))
        first = hands[0]
        for other in hands[1:]:
            for name in SHARED_FIELDS:
                if not _same(getattr(first, name), getattr(other, name)):
                    raise CaptureResultError(label, f"the {first.hand} and {other.hand} hands differ in {name}")
        object.__setattr__(self, "hands", hands)

    @property
    def sides(self) -> tuple[str, ...]:
        """The hands held, ``"right"`` before ``"left"``."""
        return tuple(hand.hand for hand in self.hands)

    def __getitem__(self, side: str) -> CaptureResult:
        for hand in self.hands:
            if hand.hand == side:
                return hand
        raise KeyError(f"{self.source or 'take'} holds no {side} hand (it holds {', '.join(self.sides)})")

    def __iter__(self) -> Iterator[CaptureResult]:
        return iter(self.hands)

    def __len__(self) -> int:
        return len(self.hands)

    @property
    def num_frames(self) -> int:
        return self.hands[0].num_frames

    @property
    def frame_index(self) -> np.ndarray:
        return self.hands[0].frame_index

    @property
    def fps(self) -> float:
        return self.hands[0].fps

    @property
    def image_size(self) -> tuple[int, int]:
        return self.hands[0].image_size

    @property
    def source(self) -> str:
        return self.hands[0].source

    @property
    def focal(self) -> float | None:
        return self.hands[0].focal

    @property
    def label(self) -> str:
        """``"right hand"``, ``"left hand"`` or ``"right and left hands"``, for messages."""
        return f"{' and '.join(self.sides)} hand{'s' * (len(self) > 1)}"

    def arrays(self) -> dict[str, np.ndarray]:
        """The members of the take's file: the one-hand layout for one hand, else the two-hand layout."""
        if len(self.hands) == 1:
            return self.hands[0].arrays()
        arrays: dict[str, np.ndarray] = {"hands": np.array(self.sides)}
        for name, value in self.hands[0].arrays().items():
            if name not in MEMBER_GROUPED and name != "hand":
                arrays[name] = value
        for hand in self.hands:
            for name, value in hand.arrays().items():
                if name in MEMBER_GROUPED:
                    arrays[f"{hand.hand}/{name}"] = value
        return arrays

    def save(self, path: str | os.PathLike, files: StagedFiles | None = None) -> Path:
        """Write the take's ``.npz`` atomically, as ``CaptureResult.save`` does (``files``: a set of staged files
        to join, renamed together by their owner)."""
        if len(self.hands) == 1:
            return self.hands[0].save(path, files)
        return save_capture_arrays(path, self.arrays(), files)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Take:
        """Read a one-hand or two-hand ``.npz`` (module docstring); errors name the file and the member.

        Only the members of the layout are read, each size checked before it is inflated (``capture_result``).
        """
        path = Path(path)
        limits = {**MEMBER_LIMITS, "hands": HANDS_LIMIT}
        limits.update({f"{side}/{name}": MEMBER_LIMITS[name] for side in HANDS for name in MEMBER_GROUPED})
        arrays = read_npz(path, CaptureResultError, "capture", limits)
        if "hands" not in arrays:
            return cls((CaptureResult.from_arrays(arrays, path),))
        held = arrays["hands"]
        if held.dtype.kind not in "US":
            raise CaptureResultError(str(path), f"hands holds {held.dtype}, expected text")
        sides = [str(side) for side in held.reshape(-1)]
        unknown = [side for side in sides if side not in HANDS]
        if unknown or not sides or len(set(sides)) != len(sides):
            raise CaptureResultError(str(path), f"hands is {sides}, expected 'right', 'left' or both, once each")
        shared = {
            name: value
            for name, value in arrays.items()
            if "/" not in name and name not in MEMBER_GROUPED and name not in ("hands", "hand")
        }
        hands = []
        for side in sides:
            group = {name.partition("/")[2]: value for name, value in arrays.items() if name.startswith(f"{side}/")}
            group.update(shared, hand=np.str_(side))
            hands.append(CaptureResult.from_arrays(group, path, prefix=f"{side}/"))
        try:
            return cls(tuple(hands))
        except CaptureResultError as error:
            raise CaptureResultError(str(path), error.problem) from None


def _same(first: object, second: object) -> bool:
    """Whether two values of a shared field are equal (arrays element by element; ``None`` only to ``None``)."""
    if first is None or second is None:
        return first is second
    if isinstance(first, np.ndarray) or isinstance(second, np.ndarray):
        return np.shape(first) == np.shape(second) and bool(np.array_equal(first, second))
    return first == second
