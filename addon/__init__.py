"""handmocap: monocular hand motion capture for Blender (DetNet → IKNet).

This folder is the extension's source (its manifest is ``blender_manifest.toml``). ``core`` is numpy-only and
holds the skeleton, rotation maths, kinematics, hand model and shape fit; ``inference`` runs the capture;
``blender`` builds rigs and actions; ``ui`` is what Blender registers. The command line (``cli``) imports this
package too, so Blender's modules load only when Blender enables the extension.
"""

from __future__ import annotations


def register() -> None:
    """Blender enables the extension: register ``ui``."""
    from . import ui

    ui.register()


def unregister() -> None:
    """Blender disables the extension: unregister ``ui``."""
    from . import ui

    ui.unregister()
