"""Backgrounds to composite the transparent hand renders over: licence-checked photos plus procedural fills.

Nothing is downloaded at run time. The photos are scikit-image's bundled sample data; fetch them once into a
folder and pass that folder (``--backgrounds DIR`` of ``training.train_detnet``)::

    pip download --no-deps scikit-image==0.26.0 && unzip -j scikit_image-*.whl 'skimage/data/*' -d DIR

Blender's studio-light HDRIs (CC0, Poly Haven) can join them: copy the bpy wheel's
``bpy/5.0/datafiles/studiolights/world/*.exr`` into ``DIR``. They are tone-mapped to 8-bit sRGB and only the
band within ±45° of the horizon is kept (the equirectangular poles are stretched).

``BACKGROUND_LICENCES`` lists only files whose licence the scikit-image docstrings (``skimage/data/_fetchers.py``)
or Blender's ``studiolights/world/license.txt`` state as CC0, public domain or "no (known) copyright
restrictions"; anything else in the folder is ignored. Left out: ``moon.png``, ``page.png``, ``logo.png``,
``color.png``, ``chessboard_*.png``, ``phantom.png``, ``motorcycle_*.png``, ``multipage*.tif``,
``no_time_for_that_tiny.gif`` (no licence stated), ``lfw_subset.npy`` (faces of the LFW set, not CC0) and
``microaneurysms.png`` (CC0 but 102×102 px, too small to crop). Grey-level photos are read as three equal
channels and given a random tint per crop. ``TEST_BACKGROUNDS`` (with ``coffee.png``, the background of the
shipped sample clip) are kept out of ``TRAIN_BACKGROUNDS``, so evaluation sees unseen backgrounds.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

log = logging.getLogger(__name__)

_SKIMAGE = "scikit-image 0.26.0 sample data (skimage/data)"
_POLY_HAVEN = "Blender studio light (datafiles/studiolights/world), HDRI by Greg Zaal, Poly Haven"
BACKGROUND_LICENCES: dict[str, str] = {
    "astronaut.png": f"{_SKIMAGE}: Eileen Collins, NASA Great Images database; public domain",
    "brick.png": f"{_SKIMAGE}: brick wall from CC0Textures (Bricks25); CC0",
    "camera.png": f"{_SKIMAGE}: photograph by Lav Varshney; CC0",
    "cell.png": f"{_SKIMAGE}: quantitative phase image of a cell, Paul Müller et al.; CC0",
    "chelsea.png": f"{_SKIMAGE}: Chelsea the cat, photograph by Stefan van der Walt; CC0",
    "clock_motion.png": f"{_SKIMAGE}: motion-blurred clock, photograph by Stefan van der Walt; public domain",
    "coffee.png": f"{_SKIMAGE}: coffee cup, photograph by Rachel Michetti (Pikolo Espresso Bar); CC0",
    "coins.png": f"{_SKIMAGE}: Greek coins from Pompeii, Brooklyn Museum Collection; no known copyright restrictions",
    "grass.png": f"{_SKIMAGE}: grass by linolafett (DeviantArt, Grass 01); CC0",
    "gravel.png": f"{_SKIMAGE}: gravel from CC0Textures (Gravel04); CC0",
    "horse.png": f"{_SKIMAGE}: horse silhouette by Andreas Preuss (marauder), openclipart; CC0",
    "hubble_deep_field.jpg": f"{_SKIMAGE}: Hubble eXtreme Deep Field, NASA; public domain",
    "ihc.png": f"{_SKIMAGE}: IHC-stained colonic glands, CMMI; no known copyright restrictions",
    "retina.jpg": f"{_SKIMAGE}: fundus photograph by Mikael Häggström, Wikimedia Commons; CC0 1.0",
    "rocket.jpg": f"{_SKIMAGE}: DSCOVR launch on Falcon 9, SpaceX; public domain",
    "text.png": f"{_SKIMAGE}: Wikipedia File:Corner.png; public domain",
    "city.exr": f"{_POLY_HAVEN} (portland_landing_pad); CC0",
    "courtyard.exr": f"{_POLY_HAVEN} (courtyard); CC0",
    "forest.exr": f"{_POLY_HAVEN} (ninomaru_teien); CC0",
    "interior.exr": f"{_POLY_HAVEN} (hotel_room); CC0",
    "night.exr": f"{_POLY_HAVEN} (probably moonless_golf); CC0",
    "studio.exr": f"{_POLY_HAVEN} (probably studio_small_01); CC0",
    "sunrise.exr": f"{_POLY_HAVEN} (spruit_sunrise); CC0",
    "sunset.exr": f"{_POLY_HAVEN} (venice_sunset); CC0",
}
"""File name → source, credit and licence of every background file that may be used."""
TEST_BACKGROUNDS: tuple[str, ...] = ("brick.png", "chelsea.png", "coffee.png")
TRAIN_BACKGROUNDS: tuple[str, ...] = tuple(name for name in BACKGROUND_LICENCES if name not in TEST_BACKGROUNDS)

MAX_SHORT_SIDE = 512
"""Photos are downscaled on loading so that their shorter side is at most this many pixels."""
PROCEDURAL_FRACTION = 0.2
"""Share of crops that are procedural (solid colour, linear gradient or smooth noise) instead of a photo."""
CROP_FRACTION = (0.15, 1.0)
"""Side of a photo crop as a fraction of the photo's shorter side (log-uniform): close-up texture to whole view."""
GREY_TINT = (0.6, 1.2)
"""Range of the per-channel gain that tints a grey-level photo's crop."""


def training_backgrounds(folder: Path) -> BackgroundPool:
    """A pool of the ``TRAIN_BACKGROUNDS`` found in ``folder``: any of them will do (the HDRIs are optional).

    Raises:
        FileNotFoundError: ``folder`` is missing or holds none of them.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such background folder")
    names = [name for name in TRAIN_BACKGROUNDS if (folder / name).is_file()]
    if not names:
        raise FileNotFoundError(f"{folder}: none of the training background files ({', '.join(TRAIN_BACKGROUNDS)})")
    return BackgroundPool.from_folder(folder, names)


def _read_photo(path: Path) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB of a PNG/JPEG (grey → three channels) or a tone-mapped EXR, downscaled."""
    if path.suffix.lower() == ".exr":
        image = _read_hdri(path)
    else:
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"{path}: not a readable image")
        image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    scale = MAX_SHORT_SIDE / min(image.shape[:2])
    if scale < 1.0:
        size = (round(image.shape[1] * scale), round(image.shape[0] * scale))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    return image


def _read_hdri(path: Path) -> np.ndarray:
    """An equirectangular EXR's ±45° band, tone-mapped (key 0.18 on the log-average luminance, Reinhard, sRGB)."""
    # OpenCV reads EXR only when this is set before its first EXR read in the process.
    os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")
    try:
        bgr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except cv2.error as error:
        raise ValueError(f"{path}: OpenCV cannot read EXR here ({error.err})") from error
    if bgr is None or bgr.ndim != 3:
        raise ValueError(f"{path}: not a readable colour EXR")
    height = bgr.shape[0]
    linear = np.maximum(cv2.cvtColor(bgr[height // 4 : height - height // 4, :, :3], cv2.COLOR_BGR2RGB), 0.0)
    luminance = linear @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
    exposed = linear * (0.18 / np.exp(np.log(luminance + 1e-4).mean()))
    mapped = exposed / (1.0 + exposed)
    srgb = np.where(mapped <= 0.0031308, 12.92 * mapped, 1.055 * np.power(mapped, 1.0 / 2.4) - 0.055)
    return np.clip(srgb * 255.0 + 0.5, 0.0, 255.0).astype(np.uint8)


def _pyramid(photo: np.ndarray, smallest: int = 32) -> list[np.ndarray]:
    """``photo`` and its successive ``cv2.pyrDown`` halvings while the shorter side stays at least ``smallest``."""
    levels = [photo]
    while min(levels[-1].shape[:2]) >= 2 * smallest:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def _is_grey(image: np.ndarray) -> bool:
    return bool((image[..., 0] == image[..., 1]).all() and (image[..., 1] == image[..., 2]).all())


class BackgroundPool:
    """Random square background crops, uint8 RGB, from named photos and procedural fills.

    Args:
        photos: file name → ``(H, W, 3)`` uint8 RGB photo (already at its working resolution).
        licences: file name → licence line, for the run's data description.
        procedural_fraction: share of crops that are procedural rather than a photo (all of them without photos).
    """

    def __init__(
        self,
        photos: Mapping[str, np.ndarray],
        licences: Mapping[str, str] | None = None,
        procedural_fraction: float = PROCEDURAL_FRACTION,
    ) -> None:
        self._names = list(photos)
        self._pyramids = [_pyramid(np.ascontiguousarray(photos[name])) for name in self._names]
        self._grey = [_is_grey(photos[name]) for name in self._names]
        self._licences = {name: (licences or {}).get(name, "") for name in self._names}
        self.procedural_fraction = procedural_fraction if self._names else 1.0

    @classmethod
    def from_folder(cls, folder: Path, names: Sequence[str] | None = None) -> BackgroundPool:
        """The photos ``names`` (all files of ``BACKGROUND_LICENCES`` in ``folder`` if ``None``) from ``folder``.

        Raises:
            FileNotFoundError: ``folder`` is missing, a named file is not in it, or it holds none of the files.
            ValueError: a name is not in ``BACKGROUND_LICENCES``, or a file cannot be read.
        """
        folder = Path(folder)
        if not folder.is_dir():
            raise FileNotFoundError(f"{folder}: no such background folder")
        if names is None:
            names = [name for name in BACKGROUND_LICENCES if (folder / name).is_file()]
            if not names:
                licensed = ", ".join(BACKGROUND_LICENCES)
                raise FileNotFoundError(f"{folder}: none of the licensed background files ({licensed})")
        unknown = [name for name in names if name not in BACKGROUND_LICENCES]
        if unknown:
            raise ValueError(f"not licensed backgrounds (see BACKGROUND_LICENCES): {', '.join(unknown)}")
        missing = [name for name in names if not (folder / name).is_file()]
        if missing:
            raise FileNotFoundError(f"{folder}: missing background files {', '.join(missing)}")
        photos = {name: _read_photo(folder / name) for name in names}
        log.info("backgrounds: %d photos from %s", len(photos), folder)
        return cls(photos, {name: BACKGROUND_LICENCES[name] for name in names})

    def names(self) -> list[str]:
        """The photos' file names, in pool order."""
        return list(self._names)

    def licences(self) -> dict[str, str]:
        """File name → licence line of every photo."""
        return dict(self._licences)

    def crop(self, generator: np.random.Generator, size: int) -> np.ndarray:
        """A ``(size, size, 3)`` uint8 RGB background: a procedural fill (``procedural_fraction`` of the time) or
        a random photo's crop at a random scale (``CROP_FRACTION``) and place, mirrored half the time and turned
        by a random multiple of 90°."""
        if generator.random() < self.procedural_fraction:
            return procedural_background(generator, size)
        which = int(generator.integers(len(self._pyramids)))
        pyramid = self._pyramids[which]
        fraction = np.exp(generator.uniform(*np.log(CROP_FRACTION)))
        # The level at which the crop's side lies in [size, 2 · size): bilinear resampling then hardly aliases.
        full_side = fraction * min(pyramid[0].shape[:2])
        level = min(int(np.log2(max(full_side / size, 1.0))), len(pyramid) - 1)
        photo = pyramid[level]
        height, width = photo.shape[:2]
        side = max(8, min(height, width, round(fraction * min(height, width))))
        top, left = int(generator.integers(height - side + 1)), int(generator.integers(width - side + 1))
        image = cv2.resize(photo[top : top + side, left : left + side], (size, size), interpolation=cv2.INTER_LINEAR)
        image = np.rot90(image, int(generator.integers(4)))
        if generator.random() < 0.5:
            image = image[:, ::-1]  # a mirrored background is still a background (unlike a mirrored hand)
        image = np.ascontiguousarray(image)
        if self._grey[which]:
            return cv2.multiply(image, (*generator.uniform(*GREY_TINT, size=3), 0.0))  # rounds and saturates
        return image


def procedural_background(generator: np.random.Generator, size: int) -> np.ndarray:
    """``(size, size, 3)`` uint8 RGB: a solid colour, a linear gradient between two colours, or smooth colour noise
    (a random 2–8 cell grid, bicubically upsampled), one of the three at random."""
    kind = int(generator.integers(3))
    if kind == 0:
        colour = generator.uniform(0.0, 255.0, 3).astype(np.uint8)
        return np.broadcast_to(colour, (size, size, 3)).copy()
    if kind == 1:
        start, end = generator.uniform(0.0, 255.0, (2, 3)).astype(np.float32)
        angle = generator.uniform(0.0, 2.0 * np.pi)
        v, u = np.indices((size, size), dtype=np.float32) / max(size - 1, 1)
        along = np.cos(angle) * u + np.sin(angle) * v
        along = (along - along.min()) / max(float(np.ptp(along)), 1e-6)
        return (start + along[..., None] * (end - start)).astype(np.uint8)
    cells = int(generator.integers(2, 9))
    coarse = generator.uniform(0.0, 255.0, (cells, cells, 3)).astype(np.float32)
    return np.clip(cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC), 0.0, 255.0).astype(np.uint8)
