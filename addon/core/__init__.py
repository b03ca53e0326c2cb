"""Array code shared by every layer: numpy only, no Blender."""
