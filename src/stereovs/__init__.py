"""stereovs — stereo visual servoing from straight lines (after F. Alkhalil, 2012).

Public entry points: :mod:`stereovs.geometry` (Plücker lines, pose from lines), :class:`StereoRig`,
:class:`Camera`; control laws in :mod:`stereovs.control`, the simulator in
:mod:`stereovs.sim`, the command line in :mod:`stereovs.cli`.
"""

from stereovs.errors import ConfigError, GeometryError, PoseError, ReconstructionError, StereovsError
from stereovs.geometry.camera import Camera
from stereovs.geometry.stereo import LineReconstruction, StereoRig

__version__ = "0.1.0"

__all__ = [
    "Camera",
    "ConfigError",
    "GeometryError",
    "LineReconstruction",
    "PoseError",
    "ReconstructionError",
    "StereoRig",
    "StereovsError",
    "__version__",
]
