"""Plücker lines: the public names of :mod:`stereovs.geometry.plucker`."""

from stereovs.geometry.plucker import (  # noqa: F401
    binormalize,
    closest_point_to_origin,
    closest_points,
    distance,
    dual_plucker_matrix,
    from_planes,
    from_point_direction,
    from_points,
    inverse_transform,
    is_valid,
    normalize,
    plucker_matrix,
    points_on_line,
    transform,
    virtual_third_line,
)
