"""The shipped ONNX files: a trained model exported with its contract, and an exported DetNet read back for training.

``onnx_export`` traces a module to ONNX, writes its ``metadata_props`` and checks onnxruntime against torch in the
same call; ``export_model`` exports a DetNet or IKNet checkpoint with its contract and provenance,
``export_detector`` MediaPipe's palm detector, ``quantize_detnet`` an exported DetNet's int8 quantisation
(calibrated on rendered crops), and ``onnx_import`` rebuilds a training checkpoint from an exported DetNet, so that a
fine-tune can start from the shipped file.
May import: ``training.models``, ``training.convert`` and ``training.runs`` (checkpoints and their lineage),
``training.data`` (the rendered crops a quantisation is calibrated on), torch, onnx, onnxruntime and the add-on's
core and inference layers; never the evaluation stage.
"""
