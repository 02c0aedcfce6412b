"""Exception types of stereovs.

Every error raised on bad input derives from :class:`StereovsError` (and from
``ValueError``), so callers can catch one type, and the CLI turns them into an exit
code 2 with the message.
"""


class StereovsError(ValueError):
    """Base class of every stereovs input or configuration error."""


class GeometryError(StereovsError):
    """Bad or degenerate geometric input (wrong shape, non-finite, singular line...)."""


class ReconstructionError(GeometryError):
    """A 3D line cannot be reconstructed from its two image lines (coplanar with the centres)."""


class PoseError(GeometryError):
    """The pose cannot be estimated from the given lines (fewer than two non-parallel lines)."""


class ConfigError(StereovsError):
    """A scenario, campaign or calibration file is invalid: the message names file, key, value."""
