"""Frame sources, tracking, and the ONNX Runtime sessions of DetNet and IKNet."""
