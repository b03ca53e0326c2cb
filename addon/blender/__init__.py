"""The Blender side: the hand rig (``rig``), keyframe writing (``keyframes``), applying a capture to a scene
(``apply``) and headless ``.blend``/``.fbx``/``.bvh`` output (``output``). The maths lives in ``core.bone_space``."""
