"""Hypothesis strategies shared by the geometry tests."""

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
vec3 = arrays(float, 3, elements=finite)


@st.composite
def rotvecs(draw, max_angle=np.pi - 1e-3):
    axis = draw(vec3)
    n = np.linalg.norm(axis)
    if n < 1e-3:
        axis = np.array([0.0, 0.0, 1.0])
        n = 1.0
    ang = draw(st.floats(0.0, max_angle))
    return axis / n * ang


@st.composite
def segments_in_front(draw, n=1):
    """``(n, 2, 3)`` segments of 5–40 cm at 0.6–1.6 m in front of the thesis rig, not parallel to the baseline."""
    out = []
    while len(out) < n:
        c = np.array([draw(st.floats(-0.15, 0.15)), draw(st.floats(-0.1, 0.1)), draw(st.floats(0.6, 1.6))])
        d = draw(vec3)
        if np.linalg.norm(d) < 1e-2:
            continue
        d = d / np.linalg.norm(d)
        if abs(d[0]) > 0.95:  # nearly parallel to the baseline: badly conditioned
            continue
        L = draw(st.floats(0.05, 0.4))
        a, b = c - d * L / 2, c + d * L / 2
        # reject lines (nearly) coplanar with the two centres (±0.1, 0, 0): singular (§2.3.6)
        cl = np.array([-0.1, 0.0, 0.0])
        nrm = np.cross(a - cl, b - cl)
        if abs(nrm @ np.array([0.2, 0.0, 0.0])) < 0.05 * 0.2 * np.linalg.norm(nrm):
            continue
        # reject lines through (or within 1 mm of) an optical centre: they project to a point
        if min(np.linalg.norm(np.cross(np.array([cx, 0.0, 0.0]) - a, d)) for cx in (-0.1, 0.1)) < 1e-3:
            continue
        out.append([a, b])
    return np.array(out)
