"""MediaPipe's hand models (Apache-2.0, inside the ``mediapipe`` wheel) rebuilt as torch modules and ONNX files.

``mediapipe_wheel`` fetches the pinned wheel once (pip, into a cache outside the checkout) and reads its
``.tflite`` files as a zip (nothing imports mediapipe); ``tflite_graph`` turns a flatbuffer into a ``GraphSpec``
(ops, shapes and options: JSON) and its constants; ``torch_graph`` runs that spec as a trainable ``nn.Module``.
May import: numpy, torch, the ``tflite`` flatbuffer package; never bpy or the add-on's inference layer.
"""
