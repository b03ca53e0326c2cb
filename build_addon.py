"""Build the HandMocap extension: one zip per platform, with its wheels, by Blender's own extension tool.

    .venv/bin/python build_addon.py                          # every platform, into dist/
    .venv/bin/python build_addon.py --platform linux-x64     # one platform

Steps: stage ``addon/`` and the bundled ``assets/`` (hand model, ONNX models, credits and model card) into a build
folder; fetch each platform's wheels with pip into a cache outside the checkout (``~/.cache/handmocap-wheels``);
write ``platforms`` and ``wheels`` into the *staged* manifest (``addon/blender_manifest.toml`` is never edited);
build with ``blender_ext.py build --split-platforms`` (the tool inside the ``bpy`` package); then validate each
zip with ``blender_ext.py validate`` and check that it carries exactly its platform's wheels and the assets (the
tool accepts a platform it does not know and then silently leaves every wheel out).

numpy is not bundled: Blender ships it (1.26 in 4.2–5.0; the wheels below work with it).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("build_addon")

ROOT = Path(__file__).resolve().parent
SOURCE_DIR = ROOT / "addon"
ASSETS_DIR = ROOT / "assets"
MANIFEST = "blender_manifest.toml"

ASSET_PATTERNS = ("*.md", "NOTICE", "licences/*", "hand_model.npz", "models/*.onnx", "models/*.md", "samples/*")
"""What of ``assets/`` ships: the hand model, the models and their card, credits, the NOTICE and licences of the
models converted from MediaPipe, and the sample clip to try."""
REQUIRED_ASSETS = (
    "hand_model.npz",
    "models/detnet.onnx",
    "models/iknet.onnx",
    "models/palm_detector.onnx",
    "NOTICE",
    "licences/mediapipe-LICENSE.txt",
)

PYTHON_VERSIONS = ("3.11", "3.13")
"""The Pythons of the supported Blenders: 4.4 to 5.0 embed CPython 3.11, 5.1 CPython 3.13 (each installs the
wheels of its own Python from the zip)."""

OPENCV = "opencv-contrib-python-headless==4.11.0.86"
"""The last OpenCV built against numpy 1.x, which Blender ships."""


@dataclass(frozen=True)
class Platform:
    """One of Blender's extension platforms and the wheels its zip carries.

    Attributes:
        name: Blender's name (``linux-x64``, …), as the manifest and the zip name use it.
        pip_tags: ``pip download --platform`` tags; pip widens ``manylinux2014`` and ``macosx_*`` tags to older
            compatible ones, but not ``manylinux_2_28``, hence both on Linux.
        requirements: pinned ``name==version`` wheels.
    """

    name: str
    pip_tags: tuple[str, ...]
    requirements: tuple[str, ...]


PLATFORMS: tuple[Platform, ...] = (
    # Blender 4.2+ on Linux needs glibc 2.28; opencv's wheel is manylinux2014 (glibc 2.17).
    Platform("linux-x64", ("manylinux_2_28_x86_64", "manylinux2014_x86_64"), ("onnxruntime==1.32.0", OPENCV)),
    Platform("windows-x64", ("win_amd64",), ("onnxruntime==1.32.0", OPENCV)),
    # opencv 4.11.0.86's macOS wheels need macOS 13; onnxruntime 1.23.2 is the last release with macOS x86_64
    # wheels, and is used on both macOS platforms so that they share one floor (macOS 13).
    Platform("macos-arm64", ("macosx_13_0_arm64",), ("onnxruntime==1.23.2", OPENCV)),
    Platform("macos-x64", ("macosx_13_0_x86_64",), ("onnxruntime==1.23.2", OPENCV)),
)
PLATFORM_NAMES = tuple(platform.name for platform in PLATFORMS)


class BuildError(RuntimeError):
    """A step of the build failed; the message says which and why."""


class NoWheelError(BuildError):
    """pip found no wheel of a requirement for a platform."""


def default_wheel_cache() -> Path:
    """``$HANDMOCAP_WHEEL_CACHE``, else ``handmocap-wheels`` in the user's cache folder."""
    if os.environ.get("HANDMOCAP_WHEEL_CACHE"):
        return Path(os.environ["HANDMOCAP_WHEEL_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "handmocap-wheels"


def find_blender_ext() -> Path:
    """``blender_ext.py`` of the installed ``bpy`` package (found without importing bpy)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("the bpy package is not installed (scripts/setup.sh blender), or pass --blender-ext")
    bpy_dir = Path(next(iter(spec.submodule_search_locations)))
    found = sorted(bpy_dir.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise BuildError(f"{bpy_dir}: holds no scripts/addons_core/bl_pkg/cli/blender_ext.py")
    return found[-1]


def fetch_wheel(requirement: str, platform: Platform, python: str, cache: Path) -> Path:
    """The wheel of ``requirement`` (``name==version``) for ``platform`` and ``python``: from the cache, else
    downloaded into it by pip.

    Raises:
        NoWheelError: pip found no such wheel; BuildError: pip failed otherwise (e.g. no network).
    """
    name, _, version = requirement.partition("==")
    folder = cache / platform.name / f"cp{python.replace('.', '')}"
    pattern = f"{name.replace('-', '_')}-{version}-*.whl"
    cached = sorted(folder.glob(pattern))
    if cached:
        return cached[0]
    folder.mkdir(parents=True, exist_ok=True)
    command = [
        *(sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check"),
        *("--no-deps", "--only-binary=:all:", "--implementation", "cp", "--python-version", python),
        *(f"--platform={tag}" for tag in platform.pip_tags),
        *("--dest", str(folder), requirement),
    ]
    log.info("downloading %s for %s (Python %s)", requirement, platform.name, python)
    completed = subprocess.run(command, capture_output=True, text=True, check=False)
    if completed.returncode != 0:
        error = NoWheelError if "No matching distribution" in completed.stderr else BuildError
        raise error(f"pip download {requirement} for {platform.name}: {completed.stderr.strip().splitlines()[-1]}")
    downloaded = sorted(folder.glob(pattern))
    if not downloaded:
        raise BuildError(f"pip download {requirement} for {platform.name} left no {pattern} in {folder}")
    return downloaded[0]


def platform_wheels(platform: Platform, cache: Path) -> list[Path]:
    """Every wheel ``platform`` needs, for every Python of ``PYTHON_VERSIONS`` (an abi3 wheel once)."""
    wheels = {}
    for python in PYTHON_VERSIONS:
        for requirement in platform.requirements:
            wheel = fetch_wheel(requirement, platform, python, cache)
            wheels[wheel.name] = wheel
    return list(wheels.values())


def staged_manifest(text: str, platforms: Sequence[str], wheel_names: Sequence[str]) -> str:
    """The committed manifest's text with ``platforms`` and ``wheels`` added before its first table."""
    manifest = tomllib.loads(text)
    if "platforms" in manifest or "wheels" in manifest:
        raise BuildError(f"addon/{MANIFEST} must not list platforms or wheels: the build writes them")
    wheels = [f"./wheels/{name}" for name in wheel_names]
    lines = text.splitlines(keepends=True)
    first_table = next(index for index, line in enumerate(lines) if line.lstrip().startswith("["))
    generated = ["# Written by build_addon.py:\n", f"platforms = {json.dumps(list(platforms))}\n", "wheels = [\n"]
    generated += [f"    {json.dumps(wheel)},\n" for wheel in wheels] + ["]\n", "\n"]
    staged = "".join(lines[:first_table] + generated + lines[first_table:])
    parsed = tomllib.loads(staged)
    if parsed["platforms"] != list(platforms) or parsed["wheels"] != wheels:
        raise BuildError("the staged manifest does not read back with the platforms and wheels written into it")
    return staged


def stage(stage_dir: Path, wheels: dict[str, list[Path]]) -> None:
    """Fill ``stage_dir`` (emptied first) with the add-on, its assets, the wheels and the staged manifest."""
    missing = [name for name in REQUIRED_ASSETS if not (ASSETS_DIR / name).is_file()]
    if missing:
        raise BuildError(f"{ASSETS_DIR} lacks {', '.join(missing)}")
    if stage_dir.exists():
        shutil.rmtree(stage_dir)
    shutil.copytree(SOURCE_DIR, stage_dir, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for pattern in ASSET_PATTERNS:
        for asset in ASSETS_DIR.glob(pattern):
            target = stage_dir / "assets" / asset.relative_to(ASSETS_DIR)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(asset, target)
    every_wheel = {wheel.name: wheel for platform_wheels in wheels.values() for wheel in platform_wheels}
    (stage_dir / "wheels").mkdir()
    for name, wheel in every_wheel.items():
        shutil.copy2(wheel, stage_dir / "wheels" / name)
    manifest = (SOURCE_DIR / MANIFEST).read_text(encoding="utf-8")
    (stage_dir / MANIFEST).write_text(staged_manifest(manifest, list(wheels), sorted(every_wheel)), encoding="utf-8")


def run_blender_ext(blender_ext: Path, *args: str) -> str:
    """Run Blender's extension tool; its output, or ``BuildError`` with it when the tool fails."""
    completed = subprocess.run([sys.executable, str(blender_ext), *args], capture_output=True, text=True, check=False)
    if completed.returncode != 0:
        raise BuildError(f"blender_ext.py {args[0]} failed:\n{completed.stdout}{completed.stderr}".strip())
    return completed.stdout


def check_zip(path: Path, wheel_names: Sequence[str], blender_ext: Path) -> None:
    """Validate ``path`` with Blender's tool, then check that it holds exactly ``wheel_names``, lists them in its
    manifest, and carries the add-on and its required assets."""
    run_blender_ext(blender_ext, "validate", str(path))
    with zipfile.ZipFile(path) as archive:
        names = set(archive.namelist())
        manifest = tomllib.loads(archive.read(MANIFEST).decode("utf-8"))
    expected = {f"wheels/{name}" for name in wheel_names}
    present = {name for name in names if name.startswith("wheels/") and name != "wheels/"}
    if present != expected:
        raise BuildError(f"{path}: holds wheels {sorted(present)}, expected {sorted(expected)}")
    listed = manifest.get("build", {}).get("generated", {}).get("wheels", [])
    if sorted(listed) != sorted(f"./{name}" for name in expected):
        raise BuildError(f"{path}: its manifest lists wheels {listed}, expected {sorted(expected)}")
    required = ("__init__.py", "ui/__init__.py", *(f"assets/{asset}" for asset in REQUIRED_ASSETS))
    lacking = [name for name in required if name not in names]
    if lacking:
        raise BuildError(f"{path}: lacks {', '.join(lacking)}")


def build(
    platforms: Sequence[str] = PLATFORM_NAMES,
    output_dir: Path = ROOT / "dist",
    build_dir: Path = ROOT / "build",
    cache: Path | None = None,
    blender_ext: Path | None = None,
    skip_missing: bool = False,
) -> dict[str, Path]:
    """Build and check one zip per platform.

    Args:
        platforms: Blender platform names of ``PLATFORMS``.
        output_dir: where the zips go (created).
        build_dir: where the add-on is staged (its ``handmocap`` folder is replaced).
        cache: the wheel cache (``default_wheel_cache()`` when omitted).
        blender_ext: Blender's extension tool (``find_blender_ext()`` when omitted).
        skip_missing: leave out a platform for which pip finds no wheel (with a warning) instead of failing.

    Returns:
        The zip of each platform built, by platform name.
    """
    unknown = sorted(set(platforms) - set(PLATFORM_NAMES))
    if unknown:
        raise BuildError(f"unknown platform {', '.join(unknown)}; known: {', '.join(PLATFORM_NAMES)}")
    blender_ext = blender_ext or find_blender_ext()
    cache = cache or default_wheel_cache()
    wheels: dict[str, list[Path]] = {}
    for platform in PLATFORMS:
        if platform.name not in platforms:
            continue
        try:
            wheels[platform.name] = platform_wheels(platform, cache)
        except NoWheelError as error:
            if not skip_missing:
                raise
            log.warning("leaving out %s: %s", platform.name, error)
    if not wheels:
        raise BuildError("no platform has its wheels")
    stage_dir = build_dir / "handmocap"
    stage(stage_dir, wheels)
    output_dir.mkdir(parents=True, exist_ok=True)
    args = ("--source-dir", str(stage_dir), "--output-dir", str(output_dir), "--split-platforms")
    run_blender_ext(blender_ext, "build", *args)
    version = tomllib.loads((stage_dir / MANIFEST).read_text(encoding="utf-8"))["version"]
    zips = {}
    for name, platform_wheel_paths in wheels.items():
        path = output_dir / f"handmocap-{version}-{name.replace('-', '_')}.zip"
        if not path.is_file():
            raise BuildError(f"blender_ext.py build wrote no {path}")
        check_zip(path, [wheel.name for wheel in platform_wheel_paths], blender_ext)
        zips[name] = path
    return zips


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: build, then log each zip with its size and wheels; exit status 1 on a failed step."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--platform", action="append", choices=PLATFORM_NAMES, help="build only these (repeatable; default: all)"
    )
    parser.add_argument("--output-dir", type=Path, default=ROOT / "dist", help="where the zips go (default dist/)")
    parser.add_argument("--build-dir", type=Path, default=ROOT / "build", help="staging folder (default build/)")
    parser.add_argument("--wheel-cache", type=Path, help=f"wheel cache (default {default_wheel_cache()})")
    parser.add_argument("--blender-ext", type=Path, help="Blender's blender_ext.py (default: the bpy package's)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")
    try:
        zips = build(
            platforms=args.platform or PLATFORM_NAMES,
            output_dir=args.output_dir,
            build_dir=args.build_dir,
            cache=args.wheel_cache,
            blender_ext=args.blender_ext,
            skip_missing=args.platform is None,
        )
    except BuildError as error:
        log.error("%s", error)
        return 1
    for name, path in zips.items():
        with zipfile.ZipFile(path) as archive:
            wheels = sorted(Path(entry).name for entry in archive.namelist() if entry.startswith("wheels/"))
        log.info("%s: %s (%.1f MB) with %s", name, path, path.stat().st_size / 1e6, ", ".join(wheels))
    return 0


if __name__ == "__main__":
    sys.exit(main())
