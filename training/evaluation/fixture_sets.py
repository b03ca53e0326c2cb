"""Labelled real-photo sets for ``evaluate_real`` from public repositories' samples and test fixtures (evaluation only).

Each set is read from a bare or full git directory of its repository (a ``fetch`` snapshot, a clone) at the commit
it pins, so the same files and labels come out on any machine; ``training.evaluation.real_sets NAME --git-dir DIR
[DIR ...] --out FOLDER`` writes the photos and ``labels_21kp.json`` (``evaluate_real``'s format) into ``FOLDER``. Joint
order in every source is DESIGN.md's (wrist, then each finger from the thumb, base to tip): no set is reordered.
Coordinates are the image's pixels (x right, y down); a joint a source leaves unlabelled is ``[0, 0, 0]``.

- ``cmu-manual``: HowieMa/CPM_Pytorch ``dataset/CMUHand``: 368 px crops the repository made of CMU's hand database
  (manual annotations), labels ``{"hand_pts_crop": 21 × [x, y]}``; a point outside the crop is unlabelled, and a
  crop whose wrist or middle MCP is outside is left out; the side from the file name's ``_l`` / ``_r``.
- ``uci-hand``: the same repository's ``dataset/UCIHand`` sequence 001L0, 256 px frames ``L####.jpg`` and one label
  file keyed by frame number (a frame without a label is left out).
- ``panoptic-sample``: HowieMa/NSRMhand ``data_sample/cmuhand``, two CMU Panoptic crops and their labels.
- ``coco-wholebody-1000``: COCO-WholeBody's example ground truth (jin-s13/COCO-WholeBody
  ``evaluation/example_gt.json``), its image 1000 only (the other four are mmpose's test images, held out), on a
  clean copy of the photo at 0.75 × (PINTO0309/yolo-depthanythingv2-merge): the labels are scaled by 0.75; a hand
  counts where its box is valid and its wrist and middle MCP are labelled. Two ``--git-dir``, in that order.
- ``tfjs-hands``: tensorflow/tfjs-models' ``hands.jpg`` with the landmarks its test expects (MediaPipe's output).
- ``tfjs-asl-video``: tfjs-models' ASL clip, every ``ASL_FRAME_STEP``-th frame decoded by OpenCV (PNG) with the
  landmarks its test expects for that frame (MediaPipe's output).

The photos stay on the measuring machine: they are never committed and never trained on (``docs/real_photo_sets.md``
lists each set's licence).
"""

from __future__ import annotations

import json
import re
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

import cv2
import numpy as np

from addon.core.skeleton import NUM_JOINTS

Hand = dict[str, Any]
"""One labelled hand: ``{"kp": 21 × [x, y, v], "side": "left" | "right" | None}`` (``evaluate_real``'s format)."""

ASL_FRAME_STEP = 13
COCO_PHOTO_SCALE = 0.75
"""The clean copy of COCO image 1000 is 480 × 360, the original 640 × 480."""
MIDDLE_MCP = 9


@dataclass(frozen=True)
class GitTree:
    """A repository's files at one commit, read with ``git show`` from ``git_dir``."""

    git_dir: Path
    commit: str

    def _git(self, *arguments: str) -> bytes:
        command = ["git", "--git-dir", str(self.git_dir), *arguments]
        try:
            result = subprocess.run(command, capture_output=True, check=False)
        except FileNotFoundError:
            raise ValueError(f"{self.git_dir}: git is not on PATH (these sets are read with git show)") from None
        if result.returncode != 0:
            detail = result.stderr.decode(errors="replace").strip().splitlines()
            raise ValueError(f"{self.git_dir}: git {' '.join(arguments)}: {detail[-1] if detail else 'failed'}")
        return result.stdout

    def read(self, path: str) -> bytes:
        return self._git("show", f"{self.commit}:{path}")

    def json(self, path: str) -> Any:
        """The JSON file at ``path``; ``ValueError`` naming the repository and the file if it is not JSON."""
        try:
            return json.loads(self.read(path))
        except json.JSONDecodeError as error:
            raise ValueError(f"{self.git_dir} {path}: not JSON ({error})") from None

    def entries(self, folder: str) -> list[str]:
        """The paths of the files and folders directly inside ``folder``, sorted; ``ValueError`` if there are none."""
        listing = self._git("ls-tree", "-z", "--name-only", self.commit, folder.rstrip("/") + "/").decode()
        entries = sorted(name for name in listing.split("\0") if name)
        if not entries:
            raise ValueError(f"{self.git_dir}: {folder} is missing or empty at {self.commit}")
        return entries


@dataclass
class Assembled:
    """A set's photos (``name`` → bytes, relative to the set's folder) and their hands (``name`` → hands)."""

    photos: dict[str, bytes]
    hands: dict[str, list[Hand]]


@dataclass(frozen=True)
class FixtureSet:
    """A set: its repositories (``owner/name``, commit; in ``--git-dir`` order), its labels' kind, its assembler."""

    repositories: tuple[tuple[str, str], ...]
    label_kind: str
    assemble: Callable[[Sequence[GitTree]], Assembled]


def _hand(
    points: Sequence[Sequence[float]], side: str | None, where: str, labelled: Sequence[bool] | None = None
) -> Hand:
    """``points`` (21 × [x, y, …]) as a ``Hand``; ``where`` names the label file in the error if they are not 21."""
    if len(points) != NUM_JOINTS:
        raise ValueError(f"{where}: {len(points)} joints, expected {NUM_JOINTS}")
    flags = labelled if labelled is not None else [True] * NUM_JOINTS
    keypoints = [[float(x), float(y), 1] if ok else [0.0, 0.0, 0] for (x, y, *_), ok in zip(points, flags, strict=True)]
    return {"kp": keypoints, "side": side}


def cmu_manual(trees: Sequence[GitTree]) -> Assembled:
    (tree,) = trees
    photos, hands = {}, {}
    for label_path in tree.entries("dataset/CMUHand/label"):
        stem = PurePosixPath(label_path).stem
        where = f"{tree.git_dir} {label_path}"
        points = tree.json(label_path).get("hand_pts_crop")
        if points is None or stem[-2:] not in ("_l", "_r"):
            raise ValueError(f"{where}: expected hand_pts_crop in a file named *_l or *_r")
        photo = tree.read(f"dataset/CMUHand/data/{stem}.jpg")
        height, width = _image_size(photo, where)
        inside = [0 <= x < width and 0 <= y < height for x, y in points]
        if not (inside[0] and inside[MIDDLE_MCP]):
            continue
        name = f"images/{stem}.jpg"
        photos[name] = photo
        hands[name] = [_hand(points, {"l": "left", "r": "right"}[stem[-1]], where, inside)]
    return Assembled(photos, hands)


def uci_hand(trees: Sequence[GitTree]) -> Assembled:
    (tree,) = trees
    label_path = "dataset/UCIHand/label/001L0.json"
    labels = tree.json(label_path)
    photos, hands = {}, {}
    for path in tree.entries("dataset/UCIHand/data/001L0"):
        frame = PurePosixPath(path).name
        if frame[1:5] not in labels:
            continue
        name = f"images/001L0/{frame}"
        photos[name] = tree.read(path)
        hands[name] = [_hand(labels[frame[1:5]], None, f"{tree.git_dir} {label_path}")]
    return Assembled(photos, hands)


def panoptic_sample(trees: Sequence[GitTree]) -> Assembled:
    (tree,) = trees
    label_path = "data_sample/cmuhand/labels.json"
    labels = tree.json(label_path)
    photos = {f"images/{name}": tree.read(f"data_sample/cmuhand/imgs/{name}") for name in sorted(labels)}
    where = f"{tree.git_dir} {label_path}"
    return Assembled(
        photos, {f"images/{name}": [_hand(points, None, where)] for name, points in sorted(labels.items())}
    )


def coco_wholebody_1000(trees: Sequence[GitTree]) -> Assembled:
    labels_tree, photo_tree = trees
    label_path = "evaluation/example_gt.json"
    where = f"{labels_tree.git_dir} {label_path}"
    truth = labels_tree.json(label_path)
    images = [image for image in truth.get("images", []) if image.get("id") == 1000]
    if len(images) != 1:
        raise ValueError(f"{where}: expected one image of id 1000, found {len(images)}")
    hands = []
    for annotation in (a for a in truth.get("annotations", []) if a.get("image_id") == 1000):
        for part, side in (("lefthand", "left"), ("righthand", "right")):
            flat = np.asarray(annotation[f"{part}_kpts"], dtype=np.float64).reshape(NUM_JOINTS, 3)
            labelled = flat[:, 2] > 0
            if annotation[f"{part}_valid"] and labelled[0] and labelled[MIDDLE_MCP]:
                hands.append(_hand((flat[:, :2] * COCO_PHOTO_SCALE).tolist(), side, where, labelled.tolist()))
    name = f"images/{images[0]['file_name']}"
    return Assembled({name: photo_tree.read(name)}, {name: hands})


TFJS_HANDS_TEST = "hand-pose-detection/src/tfjs/tfjs_test.ts"


def tfjs_hands(trees: Sequence[GitTree]) -> Assembled:
    (tree,) = trees
    test = tree.read(TFJS_HANDS_TEST).decode()
    found = re.search(r"EXPECTED_HAND_KEYPOINTS_PREDICTION = (\[.*?\n\]);", test, re.S)
    if found is None:
        raise ValueError(f"{tree.git_dir} {TFJS_HANDS_TEST}: no EXPECTED_HAND_KEYPOINTS_PREDICTION")
    expected = json.loads(re.sub(r",\s*\]", "]", found.group(1)))
    name = "images/hands.jpg"
    photo = tree.read("hand-pose-detection/test_data/hands.jpg")
    where = f"{tree.git_dir} {TFJS_HANDS_TEST}"
    return Assembled({name: photo}, {name: [_hand(points, None, where) for points in expected]})


def tfjs_asl_video(trees: Sequence[GitTree]) -> Assembled:
    (tree,) = trees
    label_path = "hand-pose-detection/test_data/asl_hand.full.json"
    expected = tree.json(label_path)
    with tempfile.TemporaryDirectory() as folder:
        clip = Path(folder) / "asl_hand.25fps.mp4"
        clip.write_bytes(tree.read("hand-pose-detection/test_data/asl_hand.25fps.mp4"))
        capture = cv2.VideoCapture(str(clip))
        photos, hands, index = {}, {}, 0
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            if index % ASL_FRAME_STEP == 0 and index < len(expected):
                name = f"frames/frame_{index:04d}.png"
                photos[name] = cv2.imencode(".png", frame)[1].tobytes()
                hands[name] = [_hand(expected[index], None, f"{tree.git_dir} {label_path} frame {index}")]
            index += 1
        capture.release()
    if index != len(expected):
        raise ValueError(f"{tree.git_dir}: the ASL clip has {index} frames, its expected landmarks {len(expected)}")
    return Assembled(photos, hands)


def _image_size(data: bytes, where: str) -> tuple[int, int]:
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"{where}: its photo is not a readable image")
    return image.shape[0], image.shape[1]


PEOPLE = "human-labelled dataset"
MEDIAPIPE_OUTPUT = "model output (MediaPipe Hands, the landmarks tfjs-models' tests expect)"
CPM_PYTORCH = ("HowieMa/CPM_Pytorch", "c5f887d21ddfac8c5bb0cc961e2c4b8bce265292")
TFJS_MODELS = ("tensorflow/tfjs-models", "18a73420e555a3c1948209ebfa807c7086c7ff0c")
FIXTURE_SETS = {
    "cmu-manual": FixtureSet((CPM_PYTORCH,), PEOPLE, cmu_manual),
    "uci-hand": FixtureSet((CPM_PYTORCH,), PEOPLE, uci_hand),
    "panoptic-sample": FixtureSet(
        (("HowieMa/NSRMhand", "f4640d1a7b0e2b9483caa6ec4e95b5340d6e6d88"),), PEOPLE, panoptic_sample
    ),
    "coco-wholebody-1000": FixtureSet(
        (
            ("jin-s13/COCO-WholeBody", "76f3b6331b6e15553fbee05951dbf49f1fad029c"),
            ("PINTO0309/yolo-depthanythingv2-merge", "92187e8d7f91890d75fc149cf29ce6b6e993d647"),
        ),
        PEOPLE,
        coco_wholebody_1000,
    ),
    "tfjs-hands": FixtureSet((TFJS_MODELS,), MEDIAPIPE_OUTPUT, tfjs_hands),
    "tfjs-asl-video": FixtureSet((TFJS_MODELS,), MEDIAPIPE_OUTPUT, tfjs_asl_video),
}
"""The sets by name (module docstring)."""


def write_fixture_set(name: str, git_dirs: Sequence[Path], out: Path, commits: Sequence[str] | None = None) -> int:
    """Assemble set ``name`` from ``git_dirs`` (its repositories in order) into ``out``; returns its hand count.

    ``commits`` overrides the pinned ones (for tests on repositories built to the same layout).
    Raises ``ValueError`` naming the directory and the problem (a missing commit or file, a wrong count of dirs).
    """
    fixture = FIXTURE_SETS[name]
    if len(git_dirs) != len(fixture.repositories):
        wanted = ", ".join(repository for repository, _ in fixture.repositories)
        raise ValueError(f"{name} reads {len(fixture.repositories)} repositories ({wanted}); got {len(git_dirs)}")
    pinned = commits or [commit for _, commit in fixture.repositories]
    trees = [GitTree(Path(folder), commit) for folder, commit in zip(git_dirs, pinned, strict=True)]
    assembled = fixture.assemble(trees)
    out.mkdir(parents=True, exist_ok=True)
    for photo, data in assembled.photos.items():
        (out / photo).parent.mkdir(parents=True, exist_ok=True)
        (out / photo).write_bytes(data)
    source = "; ".join(
        f"github:{repository} @{tree.commit}" for (repository, _), tree in zip(fixture.repositories, trees, strict=True)
    )
    images = {photo: {"hands": hands} for photo, hands in assembled.hands.items()}
    labels = {"label_kind": fixture.label_kind, "source": source, "images": images}
    (out / "labels_21kp.json").write_text(json.dumps(labels) + "\n")
    return sum(len(hands) for hands in assembled.hands.values())
