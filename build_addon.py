"""Build the HandMocap extension: one zip per platform and Blender line, with its wheels, by Blender's own tool.

    .venv/bin/python build_addon.py                          # every platform and line, into dist/
    .venv/bin/python build_addon.py --platform linux-x64     # one platform, both lines

A line is the Blenders that embed one Python (``PYTHON_LINES``): 4.4 to 5.0 run CPython 3.11, 5.1 on CPython 3.13,
and onnxruntime's wheels are built per Python, so each zip carries only its line's and says which Blenders it is
for through the manifest's version bounds (Blender refuses a zip outside them, and the extensions platform offers
each Blender its own). Steps, per line: stage ``addon/`` and the bundled ``assets/`` (hand model, ONNX models,
credits and model card) into a build folder; fetch each platform's wheels for the line's Python with pip into a
cache outside the checkout (``~/.cache/handmocap-wheels``); write ``platforms``, ``wheels`` and the line's Blender
bounds into the *staged* manifest (``addon/blender_manifest.toml`` is never edited); build with ``blender_ext.py
build --split-platforms`` (the tool inside the ``bpy`` package) and name each zip after its line
(``handmocap-0.1.0-blender-4.4-5.0-linux_x64.zip``); then validate each zip with ``blender_ext.py validate`` and
check that it carries exactly its wheels, bounds and the assets (the tool accepts a platform it does not know and
then silently leaves every wheel out).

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
    "models/detnet_int8.onnx",
    "models/iknet.onnx",
    "models/palm_detector.onnx",
    "NOTICE",
    "licences/mediapipe-LICENSE.txt",
)


@dataclass(frozen=True)
class PythonLine:
    """The Blender releases that embed one Python, and so install the same wheels.

    Attributes:
        python: the embedded CPython, ``"3.11"``.
        blender_min: the first Blender of the line (the manifest's ``blender_version_min``).
        blender_max: the first Blender after it (``blender_version_max``, which Blender excludes), or ``None``.
        label: the Blenders as the zip's name says them (``4.4-5.0``).
    """

    python: str
    blender_min: str
    blender_max: str | None
    label: str


PYTHON_LINES: tuple[PythonLine, ...] = (
    PythonLine("3.11", "4.4.0", "5.1.0", "4.4-5.0"),
    PythonLine("3.13", "5.1.0", None, "5.1"),
)
"""4.4 (the keyframes' slotted actions) to 5.0 embed CPython 3.11; 5.1 embeds CPython 3.13."""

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


def platform_wheels(platform: Platform, cache: Path, python: str) -> list[Path]:
    """Every wheel ``platform`` needs under ``python`` (an abi3 wheel is the same file for every Python)."""
    return [fetch_wheel(requirement, platform, python, cache) for requirement in platform.requirements]


def staged_manifest(text: str, platforms: Sequence[str], wheel_names: Sequence[str], line: PythonLine) -> str:
    """The committed manifest's text with ``platforms``, ``wheels`` and ``line``'s Blender bounds written in.

    ``blender_version_min`` is replaced by the line's, ``blender_version_max`` (the first Blender the zip is not for)
    added after it, and the generated fields go before the first table.
    """
    manifest = tomllib.loads(text)
    written = [field for field in ("platforms", "wheels", "blender_version_max") if field in manifest]
    if written:
        raise BuildError(f"addon/{MANIFEST} must not set {', '.join(written)}: the build writes them")
    wheels = [f"./wheels/{name}" for name in wheel_names]
    lines = text.splitlines(keepends=True)
    minimum = next(index for index, line_text in enumerate(lines) if line_text.startswith("blender_version_min"))
    bounds = [f'blender_version_min = "{line.blender_min}"\n']
    if line.blender_max is not None:
        bounds.append(f'blender_version_max = "{line.blender_max}"\n')
    lines[minimum : minimum + 1] = bounds
    first_table = next(index for index, line_text in enumerate(lines) if line_text.lstrip().startswith("["))
    generated = ["# Written by build_addon.py:\n", f"platforms = {json.dumps(list(platforms))}\n", "wheels = [\n"]
    generated += [f"    {json.dumps(wheel)},\n" for wheel in wheels] + ["]\n", "\n"]
    staged = "".join(lines[:first_table] + generated + lines[first_table:])
    parsed = tomllib.loads(staged)
    expected = (list(platforms), wheels, line.blender_min, line.blender_max)
    found = (parsed["platforms"], parsed["wheels"], parsed["blender_version_min"], parsed.get("blender_version_max"))
    if found != expected:
        raise BuildError("the staged manifest does not read back with the fields written into it")
    return staged


def stage(stage_dir: Path, wheels: dict[str, list[Path]], line: PythonLine) -> None:
    """Fill ``stage_dir`` (emptied first) with the add-on, its assets, ``line``'s wheels and the staged manifest."""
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
    staged = staged_manifest(manifest, list(wheels), sorted(every_wheel), line)
    (stage_dir / MANIFEST).write_text(staged, encoding="utf-8")


def run_blender_ext(blender_ext: Path, *args: str) -> str:
    """Run Blender's extension tool; its output, or ``BuildError`` with it when the tool fails."""
    completed = subprocess.run([sys.executable, str(blender_ext), *args], capture_output=True, text=True, check=False)
    if completed.returncode != 0:
        raise BuildError(f"blender_ext.py {args[0]} failed:\n{completed.stdout}{completed.stderr}".strip())
    return completed.stdout


def check_zip(path: Path, wheel_names: Sequence[str], line: PythonLine, blender_ext: Path) -> None:
    """Validate ``path`` with Blender's tool, then check that it holds exactly ``wheel_names``, lists them in its
    manifest with ``line``'s Blender bounds, and carries the add-on and its required assets."""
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
    bounds = (manifest.get("blender_version_min"), manifest.get("blender_version_max"))
    if bounds != (line.blender_min, line.blender_max):
        raise BuildError(
            f"{path}: its manifest is for Blender {bounds}, expected {(line.blender_min, line.blender_max)}"
        )
    required = ("__init__.py", "ui/__init__.py", *(f"assets/{asset}" for asset in REQUIRED_ASSETS))
    lacking = [name for name in required if name not in names]
    if lacking:
        raise BuildError(f"{path}: lacks {', '.join(lacking)}")


def zip_name(version: str, line: PythonLine, platform: str) -> str:
    """``handmocap-0.1.0-blender-4.4-5.0-linux_x64.zip``: the version, the Blenders and the platform."""
    return f"handmocap-{version}-blender-{line.label}-{platform.replace('-', '_')}.zip"


def build(
    platforms: Sequence[str] = PLATFORM_NAMES,
    output_dir: Path = ROOT / "dist",
    build_dir: Path = ROOT / "build",
    cache: Path | None = None,
    blender_ext: Path | None = None,
    skip_missing: bool = False,
    lines: Sequence[PythonLine] = PYTHON_LINES,
) -> dict[tuple[str, str], Path]:
    """Build and check one zip per platform and line.

    Args:
        platforms: Blender platform names of ``PLATFORMS``.
        output_dir: where the zips go (created).
        build_dir: where the add-on is staged (a ``handmocap`` folder per line, replaced).
        cache: the wheel cache (``default_wheel_cache()`` when omitted).
        blender_ext: Blender's extension tool (``find_blender_ext()`` when omitted).
        skip_missing: leave out a platform and line for which pip finds no wheel (with a warning) instead of failing.
        lines: the Python lines of ``PYTHON_LINES`` to build.

    Returns:
        The zip of each platform and line built, by ``(platform name, Python)``: ``("linux-x64", "3.11")``.
    """
    unknown = sorted(set(platforms) - set(PLATFORM_NAMES))
    if unknown:
        raise BuildError(f"unknown platform {', '.join(unknown)}; known: {', '.join(PLATFORM_NAMES)}")
    blender_ext = blender_ext or find_blender_ext()
    cache = cache or default_wheel_cache()
    output_dir.mkdir(parents=True, exist_ok=True)
    zips = {}
    for line in lines:
        wheels: dict[str, list[Path]] = {}
        for platform in PLATFORMS:
            if platform.name not in platforms:
                continue
            try:
                wheels[platform.name] = platform_wheels(platform, cache, line.python)
            except NoWheelError as error:
                if not skip_missing:
                    raise
                log.warning("leaving out %s for Blender %s: %s", platform.name, line.label, error)
        if not wheels:
            raise BuildError(f"no platform has its wheels for Blender {line.label}")
        stage_dir = build_dir / f"python{line.python}" / "handmocap"
        stage(stage_dir, wheels, line)
        built_dir = build_dir / f"python{line.python}" / "dist"
        shutil.rmtree(built_dir, ignore_errors=True)
        built_dir.mkdir(parents=True)
        args = ("--source-dir", str(stage_dir), "--output-dir", str(built_dir), "--split-platforms")
        run_blender_ext(blender_ext, "build", *args)
        version = tomllib.loads((stage_dir / MANIFEST).read_text(encoding="utf-8"))["version"]
        for name, platform_wheel_paths in wheels.items():
            built = built_dir / f"handmocap-{version}-{name.replace('-', '_')}.zip"
            if not built.is_file():
                raise BuildError(f"blender_ext.py build wrote no {built}")
            path = output_dir / zip_name(version, line, name)
            built.replace(path)
            check_zip(path, [wheel.name for wheel in platform_wheel_paths], line, blender_ext)
            zips[name, line.python] = path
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
    for (name, python), path in zips.items():
        with zipfile.ZipFile(path) as archive:
            wheels = sorted(Path(entry).name for entry in archive.namelist() if entry.startswith("wheels/"))
            unpacked = sum(entry.file_size for entry in archive.infolist())
        log.info(
            "%s, Python %s: %s (%.1f MB; %.1f MB unpacked) with %s",
            name,
            python,
            path,
            path.stat().st_size / 1e6,
            unpacked / 1e6,
            ", ".join(wheels),
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
