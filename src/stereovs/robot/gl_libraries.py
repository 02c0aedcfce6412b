"""The system libraries behind MuJoCo's off-screen GL back-ends, checked before MuJoCo is imported.

MuJoCo loads its GL back-end (``MUJOCO_GL``) at its first import, through PyOpenGL; without the
system library that import fails deep inside PyOpenGL (``NullFunctionError: Attempt to call an
undefined function OSMesaCreateContextExt``, or an EGL error at the first render). This module
says instead which library is missing and the Debian package that provides it:

* ``egl`` needs ``libEGL.so.1`` (Debian ``libegl1``, the GLVND dispatcher) and a vendor driver
  registered in an ``egl_vendor.d`` folder (Debian ``libegl-mesa0``; a GPU driver registers its own);
* ``osmesa`` needs ``libOSMesa.so`` (Debian ``libosmesa6``).

``make system-deps`` (called by ``make test`` and ``make demo``) installs them on Debian.
"""

from __future__ import annotations

import ctypes.util
import os
import sys
from pathlib import Path

from stereovs.errors import ConfigError

#: back-end → ((library name for ctypes.util.find_library, Debian package), ...)
LIBRARIES = {"egl": (("EGL", "libegl1"),), "osmesa": (("OSMesa", "libosmesa6"),)}
#: folders where GLVND looks for EGL vendor files (libegl-mesa0 installs 50_mesa.json there)
EGL_VENDOR_DIRS = ("/usr/share/glvnd/egl_vendor.d", "/etc/glvnd/egl_vendor.d", "/usr/local/share/glvnd/egl_vendor.d")


def missing_packages(gl: str, *, find_library=ctypes.util.find_library,
                     vendor_dirs: tuple[str, ...] = EGL_VENDOR_DIRS) -> list[str]:
    """The Debian packages whose library the GL back-end ``gl`` needs and this machine lacks
    (empty when everything is there, and on systems other than Linux, where MuJoCo uses its own)."""
    if not sys.platform.startswith("linux"):
        return []
    if gl not in LIBRARIES:
        raise ConfigError(f"measurement.gl: must be one of {', '.join(map(repr, LIBRARIES))} (got {gl!r})")
    out = [pkg for lib, pkg in LIBRARIES[gl] if find_library(lib) is None]
    if gl == "egl" and not out and "__EGL_VENDOR_LIBRARY_FILENAMES" not in os.environ:
        if not any(Path(d).is_dir() and any(Path(d).glob("*.json")) for d in vendor_dirs):
            out.append("libegl-mesa0")
    return out


def require(gl: str, **kw) -> None:
    """Raise :class:`ConfigError` naming the missing library, its package and the command that
    installs it, when the GL back-end ``gl`` cannot work on this machine."""
    pkgs = missing_packages(gl, **kw)
    if pkgs:
        raise ConfigError(
            f"measurement.gl: MuJoCo's {gl!r} back-end needs the system package(s) {', '.join(pkgs)}, "
            f"not installed on this machine; install with: sudo apt-get install -y {' '.join(pkgs)} "
            f"(or `make system-deps` in the repository)")
