"""The pinned ``mediapipe`` wheel and the hand models inside it, read as a zip (mediapipe is never imported).

The wheel is fetched once by pip into ``$HANDMOCAP_WHEEL_CACHE`` (else ``~/.cache/handmocap-wheels``, the extension
build's cache), always the same file whatever the machine (its platform and Python are named to pip), and every
model read from it is checked against the sha256 recorded here, so a converted model says exactly what it came
from (``MEDIAPIPE_WHEEL`` and the hash go into its metadata).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import zipfile
from pathlib import Path

MEDIAPIPE_VERSION = "0.10.21"
MEDIAPIPE_WHEEL = f"mediapipe-{MEDIAPIPE_VERSION}-cp311-cp311-manylinux_2_28_x86_64.whl"
MEDIAPIPE_LICENCE = "Apache-2.0"
LICENCE_MEMBER = f"mediapipe-{MEDIAPIPE_VERSION}.dist-info/LICENSE"

MODELS: dict[str, tuple[str, str]] = {
    "palm_detection_full": (
        "mediapipe/modules/palm_detection/palm_detection_full.tflite",
        "1b14e9422c6ad006cde6581a46c8b90dd573c07ab7f3934b5589e7cea3f89a54",
    ),
    "palm_detection_lite": (
        "mediapipe/modules/palm_detection/palm_detection_lite.tflite",
        "e9a4aaddf90dda56a87235303cf00e4c2d3fb28725f68fd88772997dac905c18",
    ),
    "hand_landmark_full": (
        "mediapipe/modules/hand_landmark/hand_landmark_full.tflite",
        "11c272b891e1a99ab034208e23937a8008388cf11ed2a9d776ed3d01d0ba00e3",
    ),
    "hand_landmark_lite": (
        "mediapipe/modules/hand_landmark/hand_landmark_lite.tflite",
        "048edd3645c9bf7397d19a9f6e3a42957d6e414c9bea6598030a2e9b624156e6",
    ),
}
"""Model name → (member of the wheel, sha256 of its bytes)."""


class MediaPipeWheelError(RuntimeError):
    """The wheel could not be fetched, or a model in it is missing or not the recorded file."""


def wheel_cache() -> Path:
    """``$HANDMOCAP_WHEEL_CACHE``, else ``handmocap-wheels`` in the user's cache folder."""
    if os.environ.get("HANDMOCAP_WHEEL_CACHE"):
        return Path(os.environ["HANDMOCAP_WHEEL_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "handmocap-wheels"


def mediapipe_wheel(cache: Path | None = None) -> Path:
    """The path of ``MEDIAPIPE_WHEEL``: from the cache, else downloaded into it by pip (no dependencies)."""
    folder = (cache or wheel_cache()) / "mediapipe"
    wheel = folder / MEDIAPIPE_WHEEL
    if wheel.is_file():
        return wheel
    command = [
        *(sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check", "--no-deps"),
        *("--only-binary=:all:", "--platform=manylinux_2_28_x86_64", "--python-version=3.11"),
        *(f"mediapipe=={MEDIAPIPE_VERSION}", "-d", str(folder)),
    ]
    completed = subprocess.run(command, capture_output=True, text=True, check=False)
    if completed.returncode != 0 or not wheel.is_file():
        problem = (completed.stderr.strip().splitlines() or ["no wheel written"])[-1]
        raise MediaPipeWheelError(f"pip download mediapipe=={MEDIAPIPE_VERSION} into {folder}: {problem}")
    return wheel


def read_member(member: str, wheel: Path | None = None) -> bytes:
    """The bytes of ``member`` of the wheel (``mediapipe_wheel()`` when ``wheel`` is omitted)."""
    wheel = wheel or mediapipe_wheel()
    try:
        with zipfile.ZipFile(wheel) as archive:
            return archive.read(member)
    except (KeyError, zipfile.BadZipFile) as error:
        raise MediaPipeWheelError(f"{wheel}: cannot read {member} ({error})") from None


def read_model(name: str, wheel: Path | None = None) -> bytes:
    """The ``.tflite`` bytes of model ``name`` (a key of ``MODELS``), checked against its recorded sha256."""
    if name not in MODELS:
        raise MediaPipeWheelError(f"unknown MediaPipe model {name!r}; expected one of {', '.join(MODELS)}")
    member, sha256 = MODELS[name]
    data = read_member(member, wheel)
    if hashlib.sha256(data).hexdigest() != sha256:
        raise MediaPipeWheelError(f"{member} in {wheel or mediapipe_wheel()} is not the recorded file (sha256 differs)")
    return data


def provenance(name: str) -> dict[str, str]:
    """What a model converted from ``name`` records of its source: wheel, member, sha256 and licence."""
    member, sha256 = MODELS[name]
    return {"wheel": MEDIAPIPE_WHEEL, "member": member, "sha256": sha256, "licence": MEDIAPIPE_LICENCE}
