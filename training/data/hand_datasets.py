"""FreiHAND and RHD as evaluation crops, in the sample format of ``render_dataset.RenderedHandDataset``.

For users who have the research datasets (neither is downloaded or shipped by this project). Layouts::

    FreiHAND ROOT/training/rgb/%08d.jpg, ROOT/training_xyz.json, ROOT/training_K.json
             ROOT/evaluation/rgb/%08d.jpg, ROOT/evaluation_xyz.json, ROOT/evaluation_K.json
    RHD      ROOT/{training,evaluation}/color/%05d.png, ROOT/{split}/anno_{split}.pickle

FreiHAND: 224 × 224 JPEGs of right hands; ``*_xyz.json`` is a list of 21 × 3 joints (metres, camera frame,
FreiHAND's joint order, which is ours), ``*_K.json`` a list of 3 × 3 intrinsics. Its training split holds each
annotation under several backgrounds: image ``i`` shows annotation ``i mod M``. 2D joints are the projection
of xyz by K. It has no occlusion labels, so ``occluded`` is all false.

RHD (Rendered Handpose Dataset, Zimmermann & Brox 2017): 320 × 320 PNGs; the annotation pickle maps each image
id to ``{"xyz": (42, 3) metres, camera frame; "uv_vis": (42, 3) [u, v, visible]; "K": (3, 3)}``, the left hand
in rows 0–20 and the right hand in 21–41, each as wrist, then per finger (thumb … little) tip, DIP, PIP, MCP
(``RHD_TO_JOINT`` reorders them). The hand with more visible keypoints is used (the right one on a tie); a left
hand is mirrored into a right one (image flipped, ``u → W − 1 − u``, ``x → −x``), as DESIGN.md's handedness
rule does before DetNet. ``occluded`` is RHD's ``visible`` flag negated. The pickle is read by an unpickler that
resolves only numpy's array reconstruction names: anything else in the file is refused, never run.

Every sample is the evaluation crop of the rendered set (``augment.crop_transform`` without augmentation):
the square 1.3 × the box of the 21 ground-truth 2D joints, its edges on the crop's outer pixel edges, resampled
to the model's crop (``crop_to_joints``; 128 × 128 for the renders-only variants).
"""

from __future__ import annotations

import codecs
import json
import pickle
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from addon.core import kinematics
from addon.core.crop_framing import CropFraming
from addon.core.errors import HandMocapError
from addon.core.mano_pickle import numpy_globals
from addon.core.skeleton import JOINTS, NUM_JOINTS
from addon.inference.placement import project

from .augment import crop_transform

SPLITS = ("training", "evaluation")

RHD_HAND_JOINTS = 21
"""Rows per hand in RHD's (42, ·) arrays: left hand 0–20, right hand 21–41."""

RHD_TO_JOINT: np.ndarray = np.array(
    [0 if joint.finger is None else joint.index - joint.segment + (5 - joint.segment) for joint in JOINTS]
)
"""(21,) RHD row of each of our joints. RHD lists each finger tip first (segment 4 → 1), we list it from the palm
(segment 1 → 4): our joint ``4f + s`` is RHD's ``4f + 5 − s``; the wrist is 0 in both."""


class HandDatasetError(HandMocapError, ValueError):
    """A dataset file is missing or malformed; the message names the file."""


# --- the evaluation crop ----------------------------------------------------------------------------------------


def crop_to_joints(
    image: np.ndarray,
    uv: np.ndarray,
    framing: CropFraming = CropFraming(),  # noqa: B008 (frozen, so a shared default is safe)
) -> tuple[np.ndarray, np.ndarray]:
    """The rendered set's evaluation crop of ``image``: the crop ``framing`` puts around the 2D joints (by default
    the square 1.3 × their box, 128 × 128).

    Args:
        image: ``(H, W, 3)`` uint8 RGB.
        uv: ``(21, 2)`` joint pixels of the image (pixel centres at integers).

    Returns:
        ``(S, S, 3)`` uint8 crop (bilinear, black outside the image), ``(21, 2)`` float64 joint pixels of the crop
        (the box's edges at −0.5 and S − 0.5 along its larger side), and the crop's ``(2, 2)`` turn ``R`` (the
        identity unless the framing is upright).
    """
    # Without augmentation nothing is drawn from the generator.
    rotation, matrix = crop_transform(uv, np.random.default_rng(0), None, framing)
    size = (framing.size, framing.size)
    crop = cv2.warpAffine(image, matrix, size, flags=cv2.INTER_LINEAR, borderValue=(0, 0, 0))
    return crop, uv @ matrix[:, :2].T + matrix[:, 2], rotation


def labelled_crop(
    image: np.ndarray,
    uv: np.ndarray,
    xyz: np.ndarray,
    occluded: np.ndarray,
    framing: CropFraming = CropFraming(),  # noqa: B008 (frozen, so a shared default is safe)
) -> dict[str, np.ndarray]:
    """One sample in ``RenderedHandDataset.sample``'s format from a labelled right-hand image, cropped as
    ``framing`` says (and the 3D label turned with the crop).

    Args:
        image: ``(H, W, 3)`` uint8 RGB; uv: ``(21, 2)`` its joint pixels; xyz: ``(21, 3)`` camera-frame joints,
            metres; occluded: ``(21,)`` bool. Joints in ``skeleton.JOINT_NAMES`` order.

    Returns:
        ``images`` (S, S, 3) uint8; ``uv`` (21, 2) float32 crop pixels; ``xyz`` (21, 3) float32 DetNet frame;
        ``visible`` (21,) joint inside the crop; ``has_3d`` () true; ``bone_m`` () float32 wrist → middle-MCP
        length in metres; ``occluded`` (21,) bool.
    """
    crop, crop_uv, rotation = crop_to_joints(image, uv, framing)
    about_optical_axis = np.eye(3)
    about_optical_axis[:2, :2] = rotation
    return {
        "images": crop,
        "uv": crop_uv.astype(np.float32),
        "xyz": (kinematics.normalize_joints(xyz) @ about_optical_axis.T).astype(np.float32),
        "visible": np.all((crop_uv >= -0.5) & (crop_uv <= framing.size - 0.5), axis=-1),
        "has_3d": np.array(True),
        "bone_m": np.array(kinematics.reference_length(xyz), dtype=np.float32),
        "occluded": np.asarray(occluded, dtype=bool),
    }


def mirror_hand(image: np.ndarray, uv: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A left hand's ``(H, W, 3)`` image, ``(21, 2)`` pixels and ``(21, 3)`` camera joints, mirrored left ↔ right."""
    width = image.shape[1]
    uv = np.asarray(uv, dtype=np.float64) * [-1.0, 1.0] + [width - 1.0, 0.0]
    xyz = np.asarray(xyz, dtype=np.float64) * [-1.0, 1.0, 1.0]
    return np.ascontiguousarray(image[:, ::-1]), uv, xyz


# --- files ------------------------------------------------------------------------------------------------------


def read_rgb(path: Path) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB image at ``path``."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise HandDatasetError(f"{path}: missing or not a readable image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_array(path: Path, shape: tuple[int, ...]) -> np.ndarray:
    """A JSON file holding a list of arrays of ``shape``, as one ``(M, *shape)`` float64 array."""
    try:
        array = np.asarray(json.loads(path.read_text()), dtype=np.float64)
    except FileNotFoundError:
        raise HandDatasetError(f"{path}: no such file") from None
    except (OSError, ValueError, TypeError) as error:
        raise HandDatasetError(f"{path}: not a JSON list of {shape} arrays ({error})") from None
    if array.ndim != len(shape) + 1 or array.shape[1:] != shape or len(array) == 0:
        raise HandDatasetError(
            f"{path}: holds an array of shape {array.shape}, expected (M, {', '.join(map(str, shape))})"
        )
    return array


def _latin1_bytes(text: str, encoding: str) -> bytes:
    """``_codecs.encode`` as Python 3 writes bytes (an array's buffer) at protocol 2; other codecs are refused."""
    if codecs.lookup(encoding).name != "iso8859-1":
        raise pickle.UnpicklingError(f"_codecs.encode with codec {encoding!r} is not part of an RHD annotation")
    return text.encode("latin1")


_RHD_GLOBALS: dict[tuple[str, str], object] = {**numpy_globals(), ("_codecs", "encode"): _latin1_bytes}
"""Every global an RHD annotation pickle may name (numpy arrays in dicts) and what it resolves to."""


class _AnnotationUnpickler(pickle.Unpickler):
    """Resolves only ``_RHD_GLOBALS``; any other global is refused before it is imported."""

    def __init__(self, file: Any, path: Path) -> None:
        super().__init__(file, encoding="latin1")
        self._path = path

    def find_class(self, module: str, name: str) -> object:
        try:
            return _RHD_GLOBALS[module, name]
        except KeyError:
            raise HandDatasetError(
                f"{self._path}: refusing to load global {module}.{name}: an RHD annotation holds only numpy arrays"
            ) from None


def load_rhd_annotations(path: Path) -> dict[int, dict[str, np.ndarray]]:
    """RHD's ``anno_{split}.pickle``: image id → ``xyz`` (42, 3), ``uv_vis`` (42, 3), ``K`` (3, 3), float64.

    Raises:
        HandDatasetError: the file is missing, not a pickle, names a global other than numpy's array
            reconstruction (nothing it names is imported or run), or an entry lacks a key or has the wrong shape.
    """
    try:
        with open(path, "rb") as file:
            data = _AnnotationUnpickler(file, path).load()
    except FileNotFoundError:
        raise HandDatasetError(f"{path}: no such file") from None
    except HandDatasetError:
        raise
    except (OSError, pickle.UnpicklingError, EOFError, ValueError, TypeError, LookupError, AttributeError) as error:
        raise HandDatasetError(
            f"{path}: not a readable RHD annotation pickle ({type(error).__name__}: {error})"
        ) from None
    if not isinstance(data, dict) or not data:
        held = "no annotation" if isinstance(data, dict) else f"a {type(data).__name__}"
        raise HandDatasetError(f"{path}: holds {held}, not RHD's dict of image id → annotation")
    shapes = {"xyz": (2 * RHD_HAND_JOINTS, 3), "uv_vis": (2 * RHD_HAND_JOINTS, 3), "K": (3, 3)}
    annotations: dict[int, dict[str, np.ndarray]] = {}
    for key, entry in data.items():
        arrays = (
            {name: np.asarray(entry.get(name), dtype=np.float64) for name in shapes} if isinstance(entry, dict) else {}
        )
        if not arrays or any(arrays[name].shape != shape for name, shape in shapes.items()):
            raise HandDatasetError(f"{path}: entry {key!r} is not {{'xyz': (42, 3), 'uv_vis': (42, 3), 'K': (3, 3)}}")
        try:
            annotations[int(key)] = arrays
        except (TypeError, ValueError):
            raise HandDatasetError(f"{path}: key {key!r} is not an image id (an integer)") from None
    return annotations


# --- the datasets -----------------------------------------------------------------------------------------------


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")


class FreiHandDataset:
    """FreiHAND's ``split`` (``"training"`` or ``"evaluation"``) under ``root``, as evaluation crops of ``framing``."""

    def __init__(
        self,
        root: Path,
        split: str = "evaluation",
        framing: CropFraming = CropFraming(),  # noqa: B008 (frozen, so a shared default is safe)
    ) -> None:
        _check_split(split)
        self.framing = framing
        self.images = Path(root) / split / "rgb"
        self.xyz = read_array(Path(root) / f"{split}_xyz.json", (NUM_JOINTS, 3))
        self.intrinsics = read_array(Path(root) / f"{split}_K.json", (3, 3))
        if len(self.intrinsics) != len(self.xyz):
            raise HandDatasetError(
                f"{root}: {split}_xyz.json has {len(self.xyz)} entries, {split}_K.json {len(self.intrinsics)}"
            )
        if not self.images.is_dir():
            raise HandDatasetError(f"{self.images}: no such folder")
        self.count = sum(1 for _ in self.images.glob("*.jpg"))
        if self.count == 0 or self.count % len(self.xyz):
            raise HandDatasetError(
                f"{self.images}: {self.count} images, not a multiple of the {len(self.xyz)} annotations"
            )
        if split == "evaluation" and self.count != len(self.xyz):  # one background per annotation there
            raise HandDatasetError(f"{self.images}: {self.count} images for {len(self.xyz)} evaluation annotations")
        if not (np.all(np.isfinite(self.xyz)) and np.all(self.xyz[..., 2] > 0.0)):
            raise HandDatasetError(f"{root}: {split}_xyz.json holds joints that are not finite or not in front")

    def __len__(self) -> int:
        return self.count

    def sample(self, index: int, generator: np.random.Generator) -> dict[str, np.ndarray]:
        """Image ``index``'s evaluation crop (see ``labelled_crop``); ``generator`` is unused (nothing is random)."""
        if not 0 <= index < self.count:
            raise IndexError(f"FreiHAND sample {index} out of range 0 … {self.count - 1}")
        label = index % len(self.xyz)
        image = read_rgb(self.images / f"{index:08d}.jpg")
        xyz = self.xyz[label]
        uv = project(xyz, self.intrinsics[label])
        return labelled_crop(image, uv, xyz, np.zeros(NUM_JOINTS, dtype=bool), self.framing)


class RhdDataset:
    """RHD's ``split`` (``"training"`` or ``"evaluation"``) under ``root``, as right-hand evaluation crops of
    ``framing``."""

    def __init__(
        self,
        root: Path,
        split: str = "evaluation",
        framing: CropFraming = CropFraming(),  # noqa: B008 (frozen, so a shared default is safe)
    ) -> None:
        _check_split(split)
        self.framing = framing
        self.images = Path(root) / split / "color"
        self.annotations = load_rhd_annotations(Path(root) / split / f"anno_{split}.pickle")
        self.ids = sorted(self.annotations)

    def __len__(self) -> int:
        return len(self.ids)

    def sample(self, index: int, generator: np.random.Generator) -> dict[str, np.ndarray]:
        """The ``index``-th image id's evaluation crop of its better-visible hand, mirrored if it is the left one.

        ``generator`` is unused (nothing is random).
        """
        image_id = self.ids[index]
        annotation = self.annotations[image_id]
        visible = annotation["uv_vis"][:, 2] > 0.5
        left = visible[:RHD_HAND_JOINTS].sum() > visible[RHD_HAND_JOINTS:].sum()
        rows = RHD_TO_JOINT + (0 if left else RHD_HAND_JOINTS)
        image = read_rgb(self.images / f"{image_id:05d}.png")
        uv, xyz = annotation["uv_vis"][rows, :2], annotation["xyz"][rows]
        if left:
            image, uv, xyz = mirror_hand(image, uv, xyz)
        return labelled_crop(image, uv, xyz, ~visible[rows], self.framing)
