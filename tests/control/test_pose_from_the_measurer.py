"""The Euclidean-pose laws use the measurer's own pose (``Observation.T_des_cur``) when it gives one:
on exact lines it equals the law's own estimate, and the command is the PBVS law of that pose."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stereovs.control import registry
from stereovs.control.base import Gains
from stereovs.geometry import plucker as lines
from stereovs.geometry import se3, so3
from stereovs.geometry.stereo import StereoRig
from tests.helpers import observation, target

P0 = np.array([[-0.06, 0.06, 1.0], [0.07, 0.05, 1.02], [0.0, -0.07, 0.98]])
P1 = np.array([[0.07, 0.05, 1.02], [0.0, -0.07, 0.98], [-0.06, 0.06, 1.0]])


OPTIONS = {"pbvs-euclidean": {}, "pbvs-two-lines": {"pose_law": "euclidean"}}


def _law(name, n=3):
    v, w = lines.from_points(P0[:n], P1[:n])
    return registry.get(name)(target(v, w), StereoRig.thesis(), Gains(translation=0.3, rotation=0.2), OPTIONS[name]), v, w


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-20, 20), min_size=3, max_size=3), st.lists(st.floats(-0.2, 0.2), min_size=3, max_size=3))
@pytest.mark.parametrize("name, n", [("pbvs-euclidean", 3), ("pbvs-two-lines", 2)])
def test_a_given_true_pose_gives_the_command_of_the_law_own_estimate(name, n, rot, t):
    law, v_des, w_des = _law(name, n)
    T = se3.make(so3.from_rotvec_deg(rot), np.array(t))          # T_des_cur
    v, w = lines.transform(*_inv(T), v_des, w_des)                 # the desired lines in the current frame
    obs = observation(v, w)
    own, _ = law.step(obs, law.initial_state(1))
    given_, _ = law.step(replace(obs, T_des_cur=T[None]), law.initial_state(1))
    np.testing.assert_allclose(given_.twist, own.twist, atol=1e-9)
    np.testing.assert_allclose(given_.task, own.task, atol=1e-9)


def _inv(T):
    Ti = se3.inverse(T)
    return Ti[:3, :3], Ti[:3, 3]


@pytest.mark.parametrize("name, n", [("pbvs-euclidean", 3), ("pbvs-two-lines", 2)])
def test_the_command_follows_the_given_pose_and_a_missing_one_is_singular(name, n):
    law, v_des, w_des = _law(name, n)
    obs = observation(v_des, w_des)                                # at the goal by the lines...
    T = se3.make(so3.from_rotvec_deg([0.0, 0.0, 10.0]), np.array([0.05, 0.0, 0.0]))
    out, _ = law.step(replace(obs, T_des_cur=T[None]), law.initial_state(1))   # ...but the measurer says T
    R, t = T[:3, :3], T[:3, 3]
    np.testing.assert_allclose(out.twist[0, :3], -0.3 * R.T @ t, atol=1e-12)
    np.testing.assert_allclose(out.twist[0, 3:], -0.2 * so3.log(R), atol=1e-12)
    nan, _ = law.step(replace(obs, T_des_cur=np.full((1, 4, 4), np.nan)), law.initial_state(1))
    assert nan.singular[0]
