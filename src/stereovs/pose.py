"""Pose from lines: the public names of :mod:`stereovs.geometry.pose` and its refinement."""

from stereovs.geometry.pose import MIN_DIRECTION_SPREAD, PoseEstimate, estimate, from_lines  # noqa: F401
from stereovs.geometry.pose_refine import RefinedPose, refine  # noqa: F401
