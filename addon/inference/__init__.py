"""Frame sources, tracking, and the ONNX Runtime sessions of DetNet and IKNet."""

import os

from .image_header import MAX_PIXELS

# OpenCV reads its decode limit once, when it is imported (every module here that needs it imports this package
# first): a format whose header ``image_header`` does not read is then refused before it is decoded, too.
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(MAX_PIXELS))
