"""LBD binary line descriptors (OpenCV contrib ``line_descriptor``) and their Hamming distances.

:func:`lbd_descriptors` builds ``cv2.line_descriptor.KeyLine`` objects from given segments
(octave 0) and computes their 256-bit LBD descriptors with ``BinaryDescriptor``; each
descriptor depends on its segment and the image only. :func:`hamming_pairs` counts the
differing bits of chosen pairs with a byte popcount table (no ``L × R`` matrix, no Python loop).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["lbd_descriptors", "hamming_pairs"]

_BD = None


def _descriptor():
    global _BD
    if _BD is None:
        _BD = cv2.line_descriptor.BinaryDescriptor.createBinaryDescriptor()
    return _BD


def lbd_descriptors(gray, segments) -> np.ndarray:
    """LBD descriptors ``(N, 32)`` uint8 of segments ``(N, 2, 2)`` (pixels of ``gray``).

    ``KeyLine`` objects are built from the segments (octave 0); OpenCV returns them in the
    given order (checked by ``class_id``).
    """
    S = np.asarray(segments, np.float32).reshape(-1, 2, 2)
    if len(S) == 0:
        return np.zeros((0, 32), np.uint8)
    kls = []
    KeyLine = cv2.line_descriptor.KeyLine
    length = np.linalg.norm(S[:, 1] - S[:, 0], axis=-1)
    ang = np.arctan2(S[:, 1, 1] - S[:, 0, 1], S[:, 1, 0] - S[:, 0, 0])
    mid = S.mean(1)
    for i in range(len(S)):
        k = KeyLine()
        (x0, y0), (x1, y1) = S[i].tolist()
        k.startPointX, k.startPointY, k.endPointX, k.endPointY = x0, y0, x1, y1
        k.sPointInOctaveX, k.sPointInOctaveY, k.ePointInOctaveX, k.ePointInOctaveY = x0, y0, x1, y1
        k.lineLength = float(length[i])
        k.numOfPixels = int(length[i])
        k.angle = float(ang[i])
        k.octave = 0
        k.class_id = i
        k.pt = (float(mid[i, 0]), float(mid[i, 1]))
        k.size = float(abs(x1 - x0) * abs(y1 - y0))
        k.response = float(length[i] / max(gray.shape))
        kls.append(k)
    out_kl, desc = _descriptor().compute(np.ascontiguousarray(gray), kls)
    ids = np.array([k.class_id for k in out_kl], int)
    D = np.zeros((len(S), 32), np.uint8)
    if desc is not None and len(ids):
        D[ids] = desc
    return D


_POPCOUNT = np.array([bin(k).count("1") for k in range(256)], np.uint8)


def hamming_pairs(dl, dr, i, j) -> np.ndarray:
    """Hamming distances ``(C,)`` between descriptors ``dl[i]`` and ``dr[j]`` (byte popcount table)."""
    i = np.asarray(i, int)
    j = np.asarray(j, int)
    if len(i) == 0:
        return np.zeros(0)
    x = np.bitwise_xor(np.asarray(dl, np.uint8)[i], np.asarray(dr, np.uint8)[j])
    return _POPCOUNT[x].sum(-1, dtype=np.int32).astype(float)
