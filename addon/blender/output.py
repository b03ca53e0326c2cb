"""Headless Blender output of a capture: ``.blend``, ``.fbx`` or ``.bvh``, from the ``bpy`` module or a Blender binary.

``save_capture_output`` starts from an empty factory scene, builds the rig, writes the Action
(``apply.apply_capture``; a rig and an Action per hand for a take of two, ``apply.apply_take``) and saves or
exports; a ``.blend`` and an ``.fbx`` then hold both rigs, each with its animation, and a ``.bvh`` one skeleton of
both hands (``joined_rig``: a root per hand). It is for headless use (the command line, ``blender -b``),
since it discards whatever the session held. Every file appears complete or not at all: it is written under
a temporary name in the target folder and renamed over the target. ``check_output_path`` says cheaply, without
touching Blender data, whether a path can take the output at all, so that a caller can refuse it before a capture.

From the ``bpy`` module (``bash scripts/setup.sh blender``)::

    python -m addon.blender.output capture.npz out.fbx [--root-motion] [--frame-offset 1] [--hand-model M.npz] \\
        [--reduce-keys [--rotation-tolerance 0.5] [--location-tolerance 1]]

From a Blender binary (4.4+), with the checkout on ``sys.path`` (Blender ignores ``PYTHONPATH`` unless started
with ``--python-use-system-env``)::

    blender -b --python-exit-code 1 --python-expr "import sys; sys.path.insert(0, '/path/to/handmocap'); \\
        from addon.blender.output import main; sys.exit(main())" -- capture.npz out.fbx

``handmocap capture VIDEO -o out.blend|out.fbx|out.bvh`` captures and calls ``save_capture_output`` in one go.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import bpy

from ..core.atomic import StagedFiles, check_can_write, joining
from ..core.capture_result import CaptureResult
from ..core.errors import HandMocapError
from ..core.hand_model import HandModel
from ..core.interrupts import interrupt_status, terminate_as_interrupt
from ..core.key_plan import KeySettings, add_key_arguments, key_settings
from ..core.take import Take
from .apply import apply_take, check_frame_offset
from .joined_rig import joined_rig
from .written import is_whole

log = logging.getLogger(__name__)

FORMATS: tuple[str, ...] = (".blend", ".fbx", ".bvh")


class OutputError(HandMocapError, ValueError):
    """A Blender output cannot be written: unknown suffix, missing or read-only folder, a folder in the file's place,
    a failed write, or an exporter that failed."""


def check_output_path(path: str | os.PathLike) -> Path:
    """Raise ``OutputError`` unless ``path`` can take Blender output; cheap: no Blender data touched, no file written.

    For callers that should refuse before a long capture what ``save_capture_output`` would refuse after it (it
    checks the same first): the suffix is one of ``FORMATS``, the folder exists, is a folder and takes a new entry
    (``atomic.check_can_write``, tried for real), and ``path`` is not itself a folder. A write can still fail later
    (a full disk); that is an ``OutputError`` too.

    Returns:
        ``path`` as a ``Path``.
    """
    path = Path(path)
    folder = path.parent
    if path.suffix.lower() not in FORMATS:
        raise OutputError(f"{path}: Blender output is one of {', '.join(FORMATS)}")
    if not folder.exists():
        raise OutputError(f"{path}: folder {folder} does not exist")
    if not folder.is_dir():
        raise OutputError(f"{path}: {folder} is not a folder")
    if path.is_dir():
        raise OutputError(f"{path} is a folder; name a file to write")
    try:
        check_can_write(path)
    except OSError as error:
        raise OutputError(f"{path}: folder {folder} is not writable ({error.strerror or error})") from None
    return path


def save_capture_output(
    result: CaptureResult | Take,
    path: str | os.PathLike,
    hand_model: HandModel | None = None,
    frame_offset: int = 1,
    root_motion: bool = False,
    focal: float | None = None,
    outputs: StagedFiles | None = None,
    keys: KeySettings | None = None,
) -> Path:
    """Build a rig for ``result`` (one per hand of a take) in a fresh empty scene and write it, animated, to ``path``.

    Args:
        result: the capture: one hand, or a take of one or two.
        path: ``.blend`` (the whole scene: rig, mesh, Action, camera with root motion), ``.fbx`` (armature and
            mesh with shape keys, the animation baked per frame) or ``.bvh`` (the armature's animation).
        hand_model: the model the rig is built from (the bundled one by default).
        frame_offset, root_motion, focal, keys: as for ``apply.apply_capture`` (``frame_offset`` 0 or later); the
            scene renders at the footage's size.
        outputs: a set of staged files to join (``atomic.StagedFiles``): the file is then renamed over ``path`` when
            the set's owner commits it with the others (the command line's preview).

    Returns:
        The path written.

    Raises:
        OutputError: before any work for what ``check_output_path`` refuses; for a write that fails (an
            ``OSError`` such as a full disk) or an exporter that fails, with ``path`` left as it was.
        KeyframeError: before any work for a frame offset below 0 or that ends past Blender's last frame
            (``apply.check_frame_offset``).
    """
    path = check_output_path(path)
    take = result if isinstance(result, Take) else Take((result,))
    check_frame_offset(take.hands[0], frame_offset)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    rigs = list(apply_take(scene, take, None, hand_model, frame_offset, root_motion, focal=focal, keys=keys))
    scene.render.resolution_x, scene.render.resolution_y = take.image_size
    for rig in rigs:  # a saved .blend opens with the rigs selected, the first active
        rig.select_set(True)
    bpy.context.view_layer.objects.active = rigs[0]
    writer = {".blend": write_blend, ".fbx": export_fbx, ".bvh": export_bvh}[path.suffix.lower()]
    try:
        with joining(outputs) as files:
            writer(rigs, files.stage(path))
    except OSError as error:
        raise OutputError(f"{path}: could not write ({error.strerror or error})") from None
    log.info("wrote %s (%d frames, %s)", path, take.num_frames, take.label)
    return path


def write_blend(rigs: list[bpy.types.Object], path: Path) -> None:
    """Save the open file's data, ``rigs`` among it, as ``path`` (a copy: the session keeps its own file name)."""
    _run(path, bpy.ops.wm.save_as_mainfile, filepath=str(path), check_existing=False, copy=True)


def export_fbx(rigs: list[bpy.types.Object], path: Path) -> None:
    """Export ``rigs`` and their meshes (shape keys kept, so modifiers are not applied), each rig's active Action
    baked on every frame of the scene's range (one take holding every rig's curves)."""
    meshes = [child for rig in rigs for child in rig.children if child.type == "MESH"]
    with _selected(rigs[0], [*rigs[1:], *meshes]):
        _run(
            path,
            bpy.ops.export_scene.fbx,
            filepath=str(path),
            check_existing=False,
            use_selection=True,
            object_types={"ARMATURE", "MESH"},
            use_mesh_modifiers=False,
            mesh_smooth_type="FACE",
            add_leaf_bones=False,
            bake_anim=True,
            bake_anim_use_all_actions=False,
            bake_anim_use_nla_strips=False,
            bake_anim_force_startend_keying=True,
            bake_anim_simplify_factor=0.0,
        )


def export_bvh(rigs: list[bpy.types.Object], path: Path) -> None:
    """Export the rigs' animation over the scene's range: armature axes (x right, y up, metres), with position
    channels on the hand bones only; two rigs as one skeleton (``joined_rig``), a root per hand."""
    scene = bpy.context.scene
    rig = rigs[0] if len(rigs) == 1 else joined_rig(rigs)
    with _selected(rig, []):
        _run(
            path,
            bpy.ops.export_anim.bvh,
            filepath=str(path),
            check_existing=False,
            frame_start=scene.frame_start,
            frame_end=scene.frame_end,
            root_transform_only=True,
        )


def _run(path: Path, operator: Callable[..., set[str]], **options: object) -> None:
    """Call an export operator and turn its failure (a return value, an exception, or a file cut short) into a
    one-line ``OutputError``; what Blender prints meanwhile (its own trace of a failed exporter, notes naming the
    temporary file) goes to the debug log instead of the terminal."""
    with _captured_output() as printed:
        try:
            outcome = operator(**options)
        except RuntimeError as error:  # Blender's text: the exporter's whole traceback; its last line says why
            reason = next((line.strip() for line in reversed(str(error).splitlines()) if "Error" in line), "")
            raise OutputError(f"{path.name}: Blender could not write it ({reason or 'no reason given'})") from None
        finally:
            log.debug("%s: Blender printed: %s", path.name, printed())
    if outcome != {"FINISHED"} or not path.is_file():
        raise OutputError(f"{path.name}: Blender's exporter returned {sorted(outcome)} and wrote nothing")
    if not is_whole(path):
        raise OutputError(f"{path.name}: Blender's file was cut short (a full disk?); nothing written")


@contextlib.contextmanager
def _captured_output() -> Iterator[Callable[[], str]]:
    """Standard output and error, at the descriptor level (Blender's C code writes there too), into a temporary file
    for the block; yields a function giving what was printed so far."""
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    saved = [os.dup(1), os.dup(2)]
    with tempfile.TemporaryFile() as sink:

        def printed() -> str:
            for stream in (sys.stdout, sys.stderr):
                stream.flush()
            sink.seek(0)
            return sink.read().decode("utf-8", errors="replace").strip()

        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        try:
            yield printed
        finally:
            for stream in (sys.stdout, sys.stderr):
                stream.flush()
            for descriptor, copy in zip((1, 2), saved, strict=True):
                os.dup2(copy, descriptor)
                os.close(copy)


@contextlib.contextmanager
def _selected(active: bpy.types.Object, others: list[bpy.types.Object]) -> Iterator[None]:
    """Select exactly ``active`` and ``others`` (``active`` active) for an operator, then restore the selection."""
    view_layer = bpy.context.view_layer
    previous_active = view_layer.objects.active
    previous = [obj for obj in view_layer.objects if obj.select_get()]
    for obj in previous:
        obj.select_set(False)
    for obj in (active, *others):
        obj.select_set(True)
    view_layer.objects.active = active
    try:
        yield
    finally:
        for obj in (active, *others):
            obj.select_set(False)
        for obj in previous:
            obj.select_set(True)
        view_layer.objects.active = previous_active


def main(argv: Sequence[str] | None = None) -> int:
    """``CAPTURE.npz OUT.blend|OUT.fbx|OUT.bvh [options]``; inside Blender, the arguments after ``--``."""
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(prog="addon.blender.output", description="Write a capture .npz as Blender output.")
    parser.add_argument("capture", type=Path, help="a capture .npz of one or two hands (handmocap capture -o take.npz)")
    parser.add_argument("output", type=Path, help="the file to write: .blend, .fbx or .bvh")
    parser.add_argument("--hand-model", type=Path, help="a hand model .npz or MANO .pkl instead of the bundled one")
    parser.add_argument(
        "--frame-offset", type=int, default=1, help="Blender frame of the first capture frame (0 or later)"
    )
    parser.add_argument("--root-motion", action="store_true", help="key the wrist position from root_cam")
    add_key_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")
    try:
        with terminate_as_interrupt():
            result = Take.load(args.capture)
            model = HandModel.load(args.hand_model) if args.hand_model else None
            keys = key_settings(args)
            save_capture_output(result, args.output, model, args.frame_offset, args.root_motion, keys=keys)
    except HandMocapError as error:
        log.error("%s", error)
        return 1
    except KeyboardInterrupt as interrupt:  # Ctrl-C or SIGTERM: the temporary file is gone, an earlier one kept
        status, word = interrupt_status(interrupt)
        log.error("%s; %s not written", word, args.output)
        return status
    return 0


if __name__ == "__main__":
    sys.exit(main())
