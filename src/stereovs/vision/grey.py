"""Decoded stream images → the 8-bit grey images the line tracker reads.

Sources deliver images as decoded (:mod:`stereovs.vision.sources`): uint8 or uint16, grey or
BGR(A). :func:`grey` converts them without clipping 16-bit data: a uint16 image is scaled by
255/65535 (its full range), then colour is converted with OpenCV's BGR→grey weights.
"""

from __future__ import annotations

import numpy as np

from stereovs.errors import GeometryError
from stereovs.vision.detect import to_gray

__all__ = ["grey"]


def grey(image) -> np.ndarray:
    """A 2D uint8 image from a grey/BGR/BGRA uint8, uint16 or float (0–255) image."""
    img = np.asarray(image)
    if img.dtype == np.uint16:
        img = (img.astype(np.float32) * np.float32(255.0 / 65535.0))
    elif img.dtype.kind not in "uif" or img.dtype == np.bool_:
        raise GeometryError(f"image must be uint8, uint16 or float, got dtype {img.dtype}")
    if img.ndim == 3 and img.shape[2] in (3, 4) and img.dtype != np.uint8:
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return to_gray(img)
