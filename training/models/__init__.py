"""The networks: DetNet (image → joint maps) and IKNet (joints → rotations)."""
