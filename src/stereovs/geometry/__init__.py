"""Geometry of stereo line servoing: SO(3)/SE(3), Plücker lines, cameras, stereo rig, pose.

All functions are batch-first: arrays carry leading batch dimensions and broadcast;
one line of shape ``(3,)`` is a batch of nothing.
"""
