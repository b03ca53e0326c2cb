"""The networks: DetNet (image → joint maps) and IKNet (joints → rotations), and the tensor maths they share.

``detnet`` holds the renders-only ``lite`` and ``paper`` DetNets, ``landmark_detnet`` DetNet's heads on MediaPipe's
real-trained landmark trunk, ``variants`` every DetNet by name; ``iknet`` the IK network; ``torch_kinematics`` the
differentiable, ONNX-exportable twins of the core's rotation and kinematics maths (IKNet's graph and the losses use
them). May import: ``training.convert`` (the converted MediaPipe trunk), torch and the add-on's core; nothing else of
``training``.
"""
