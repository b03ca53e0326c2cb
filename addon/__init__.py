"""handmocap: monocular hand motion capture for Blender (DetNet → IKNet).

This folder is the extension's source. ``core`` is numpy-only and holds the skeleton, rotation maths,
kinematics, hand model and shape fit; the Blender layers come on top of it.
"""
