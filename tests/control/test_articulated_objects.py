"""Segments of an articulated object at joint angles (``ObjectModel.segments_at``, by components
per link) against the chain of 4×4 joint transforms composed here, run by run."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from stereovs.sim.objects import Joint, ObjectModel


def _chain(model: ObjectModel, q):
    """T_obj_link (k+1, 4, 4) for one vector of joint angles, composed with scipy's rotations."""
    out = [np.eye(4)]
    T = np.eye(4)
    for qi, j in zip(q, model.joints):
        A = np.eye(4)
        A[:3, :3] = Rotation.from_rotvec(qi * j.axis).as_matrix()
        A[:3, 3] = j.point - A[:3, :3] @ j.point
        T = T @ A
        out.append(T)
    return np.stack(out)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 3), st.integers(1, 6))
def test_segments_at_follow_the_joint_chain(seed, k, B):
    rng = np.random.default_rng(seed)
    n = k + 1 + int(rng.integers(0, 3))
    links = np.concatenate([np.arange(k + 1), rng.integers(0, k + 1, n - k - 1)])
    rng.shuffle(links)
    model = ObjectModel(rng.normal(size=(n, 2, 3)), links,
                        tuple(Joint(rng.normal(size=3), rng.normal(size=3)) for _ in range(k)))
    q = rng.uniform(-3.0, 3.0, size=(B, k))
    seg = model.segments_at(q)
    T = model.link_transforms(q)
    assert seg.shape == (B, n, 2, 3) and T.shape == (B, k + 1, 4, 4)
    for b in range(B):
        Tb = _chain(model, q[b])
        np.testing.assert_allclose(T[b], Tb, atol=1e-12)
        Xh = np.concatenate([model.segments, np.ones((n, 2, 1))], axis=-1)
        want = np.einsum("nij,nej->nei", Tb[links], Xh)[..., :3]
        np.testing.assert_allclose(seg[b], want, atol=1e-12)
    # link 0 does not move; a run alone gets the bits it gets in the batch
    np.testing.assert_array_equal(seg[:, links == 0], np.broadcast_to(model.segments[links == 0], seg[:, links == 0].shape))
    np.testing.assert_array_equal(model.segments_at(q[-1:])[0], seg[-1])


def test_rigid_object_segments_are_the_model():
    m = ObjectModel(np.array([[[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]]]), [0])
    np.testing.assert_array_equal(m.segments_at(), m.segments[None])
