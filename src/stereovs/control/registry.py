"""Registry of the control laws: every module of :mod:`stereovs.control` that defines
``LAW = <ControlLaw subclass>`` is discovered, so adding a law is adding one module."""

from __future__ import annotations

import importlib
import pkgutil
from functools import lru_cache

import stereovs.control as _pkg
from stereovs.control.base import ControlLaw
from stereovs.errors import ConfigError

_SKIP = {"base", "registry"}


@lru_cache(maxsize=1)
def _laws() -> dict[str, type[ControlLaw]]:
    out: dict[str, type[ControlLaw]] = {}
    for info in pkgutil.iter_modules(_pkg.__path__):
        if info.name in _SKIP or info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"stereovs.control.{info.name}")
        law = getattr(mod, "LAW", None)
        if law is None:
            continue
        if law.name in out:
            raise RuntimeError(f"two control laws are named {law.name!r}")
        out[law.name] = law
    return dict(sorted(out.items()))


def names() -> list[str]:
    """Names of all registered laws, sorted."""
    return list(_laws())


def get(name: str) -> type[ControlLaw]:
    """The law class registered under ``name``; ConfigError listing the known names otherwise."""
    laws = _laws()
    if name not in laws:
        raise ConfigError(f"unknown law {name!r}; known laws: {', '.join(laws)}")
    return laws[name]
