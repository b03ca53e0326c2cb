"""The extension's preferences: a model folder that overrides the bundled models, DetNet's precision, threads,
execution provider."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import bpy

from ..core.assets import DEFAULT_PRECISION
from ..core.errors import HandMocapError
from .properties import PATH_OPTIONS

ADDON_PACKAGE = __package__.rpartition(".")[0]
"""The extension's own package (``bl_ext.<repo>.handmocap`` when installed): preferences are stored under it."""

MODEL_FILES: dict[str, tuple[str, ...]] = {
    "detnet": ("detnet.onnx",),
    "iknet": ("iknet.onnx",),
    "hand_model": ("hand_model.npz", "MANO_RIGHT.pkl"),
    "detector": ("palm_detector.onnx",),
}
"""The files a model folder may hold, per model (the first one present is used)."""

PRECISION_ITEMS = (
    ("INT8", "int8", "DetNet quantised to int8: about 1.6 times as fast on a CPU, a little less accurate"),
    ("FP32", "fp32", "The float DetNet the int8 one is made from"),
)
PROVIDER_ITEMS = (
    ("CPU", "CPU", "Run the models on the CPU"),
    ("CUDA", "CUDA", "Run the models on an NVIDIA GPU (needs onnxruntime-gpu in place of the bundled onnxruntime)"),
)


class PreferencesError(HandMocapError):
    """The preferences name a model folder that does not exist or holds no model."""


@dataclass(frozen=True)
class ModelOptions:
    """Which models a capture loads and how: ``None`` picks the bundled file; ``threads`` 0 is one per core."""

    detnet: Path | None = None
    iknet: Path | None = None
    hand_model: Path | None = None
    detector: Path | None = None
    precision: str = DEFAULT_PRECISION
    threads: int = 0
    provider: str = "cpu"


class HandMocapPreferences(bpy.types.AddonPreferences):
    """Edit > Preferences > Add-ons > HandMocap."""

    bl_idname = ADDON_PACKAGE

    model_folder: bpy.props.StringProperty(
        name="Model Folder",
        description=(
            "A folder whose detnet.onnx, iknet.onnx, palm_detector.onnx and hand_model.npz (or MANO_RIGHT.pkl) "
            "replace the bundled ones; files it lacks stay bundled. Empty: the bundled models"
        ),
        subtype="DIR_PATH",
        options=PATH_OPTIONS,
    )
    precision: bpy.props.EnumProperty(name="DetNet Precision", items=PRECISION_ITEMS, default=DEFAULT_PRECISION.upper())
    threads: bpy.props.IntProperty(
        name="Threads", description="Threads per model (0: one per CPU core)", default=0, min=0, max=256
    )
    provider: bpy.props.EnumProperty(name="Execution Provider", items=PROVIDER_ITEMS, default="CPU")

    def draw(self, _context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "model_folder")
        layout.prop(self, "precision")
        layout.prop(self, "threads")
        layout.prop(self, "provider")

    def model_options(self) -> ModelOptions:
        """The models and run options these preferences choose.

        Raises:
            PreferencesError: the model folder is missing or holds none of ``MODEL_FILES``.
        """
        run_options = {"precision": self.precision.lower(), "threads": self.threads, "provider": self.provider.lower()}
        if not self.model_folder:
            return ModelOptions(**run_options)
        folder = Path(bpy.path.abspath(self.model_folder))
        if not folder.is_dir():
            raise PreferencesError(f"{folder}: the model folder set in the HandMocap preferences does not exist")
        found = {}
        for model, names in MODEL_FILES.items():
            present = [folder / name for name in names if (folder / name).is_file()]
            if present:
                found[model] = present[0]
        if not found:
            expected = ", ".join(name for names in MODEL_FILES.values() for name in names)
            raise PreferencesError(f"{folder}: the model folder holds none of {expected}")
        return ModelOptions(**found, **run_options)


def model_options(context: bpy.types.Context) -> ModelOptions:
    """The preferences' ``ModelOptions``; the defaults when the classes were registered without the add-on
    system (as the tests do), which keeps no preferences."""
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences.model_options() if addon is not None else ModelOptions()
