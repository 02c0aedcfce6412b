"""Kinematics of static lines seen from a moving rig, in stereovs's velocity convention.

With the rig moving at the body-frame screw ``τ = (V, Ω)`` (``docs/conventions.md``), a
static line's normalised Plücker coordinates in the rig frame evolve as::

    v̇ = −Ω × v = [v]× Ω
    ẇ = −Ω × w − V × v = [w]× Ω + [v]× V

The thesis's eq. 2.5–2.6 (``v̇ = Ω × v``, ``ẇ = Ω × w + V × v``) describe the scene moving
in front of a fixed rig: the opposite sign. Derived quantities (checked by finite
differences in ``tests/geometry/test_kinematics.py``):

* distance ``d = |w|``: ``ḋ = −(v × ŵ)·V`` with ``ŵ = w/d`` (rotation does not change d);
* ``½ d²``: ``d/dt (½|w|²) = −(v × w)·V``;
* unit moment ``ŵ``: ``ŵ̇ = −Ω × ŵ − (1/d) (I − ŵŵᵀ)(V × v)``.
"""

from __future__ import annotations

import numpy as np


def line_rates(v, w, twist) -> tuple[np.ndarray, np.ndarray]:
    """``(v̇, ẇ)`` of static lines ``(..., 3)`` for rig screws ``twist (..., 6) = (V, Ω)``."""
    V = np.asarray(twist, float)[..., :3]
    W = np.asarray(twist, float)[..., 3:]
    v = np.asarray(v, float)
    w = np.asarray(w, float)
    return -np.cross(W, v), -np.cross(W, w) - np.cross(V, v)


def plucker_interaction(v, w) -> np.ndarray:
    """6×6 matrix ``L`` with ``(v̇, ẇ) = L (V, Ω)`` for each line, ``(..., 6, 6)``.

    ``L = [[0, [v]×], [[v]×, [w]×]]``.
    """
    from stereovs.geometry.so3 import skew

    v = np.asarray(v, float)
    w = np.asarray(w, float)
    L = np.zeros(np.broadcast_shapes(v.shape, w.shape)[:-1] + (6, 6))
    Sv = skew(v)
    L[..., :3, 3:] = Sv
    L[..., 3:, :3] = Sv
    L[..., 3:, 3:] = skew(w)
    return L


def distance_rate_row(v, w) -> np.ndarray:
    """Row ``h`` with ``ḋ = h · V`` for ``d = |w|``: ``h = −v × w / |w|``, ``(..., 3)``."""
    v = np.asarray(v, float)
    w = np.asarray(w, float)
    d = np.linalg.norm(w, axis=-1, keepdims=True)
    return -np.cross(v, w) / d


def half_squared_distance_rate_row(v, w) -> np.ndarray:
    """Row ``h`` with ``d/dt(½|w|²) = h · V``: ``h = −v × w``, ``(..., 3)``."""
    return -np.cross(np.asarray(v, float), np.asarray(w, float))
