"""Every DetNet variant by name: the model to build and the crop it reads.

``lite`` and ``paper`` (``detnet``) learn from renders alone and read 128 px crops of 1.3 × the joint box, turned
any way; ``mediapipe`` (``landmark_detnet``) is DetNet's heads on MediaPipe's real-trained landmark trunk and
reads its 224 px upright crops.
"""

from __future__ import annotations

from torch import nn

from addon.core.crop_framing import CropFraming

from . import landmark_detnet
from .detnet import VARIANTS, DetNet, DetNetConfig

DETNET_VARIANTS: tuple[str, ...] = (*VARIANTS, "mediapipe")


def build_detnet(config: DetNetConfig) -> nn.Module:
    """A fresh DetNet of ``config.variant`` (the MediaPipe one with the converted trunk weights)."""
    if config.variant == "mediapipe":
        return landmark_detnet.LandmarkDetNet(config)
    return DetNet(config)


def variant_framing(variant: str) -> CropFraming:
    """The crop ``variant`` reads."""
    if variant not in DETNET_VARIANTS:
        raise ValueError(f"unknown DetNet variant {variant!r}; expected one of {', '.join(DETNET_VARIANTS)}")
    return landmark_detnet.FRAMING if variant == "mediapipe" else CropFraming()
