"""MediaPipe's hand models (Apache-2.0, inside the ``mediapipe`` wheel) rebuilt as torch modules.

``mediapipe_wheel`` fetches the pinned wheel once (pip, into a cache outside the checkout) and reads its
``.tflite`` files as a zip (nothing imports mediapipe); ``tflite_graph`` turns a flatbuffer into a ``GraphSpec``
(ops, shapes and options: JSON) and its constants; ``torch_graph`` runs that spec as a trainable ``nn.Module``.
The palm detector's ONNX file is written from them by ``training.export.export_detector``.
May import: numpy, torch, the ``tflite`` flatbuffer package; nothing else of ``training``, never bpy or the add-on's
inference layer.
"""
