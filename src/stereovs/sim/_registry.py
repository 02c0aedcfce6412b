"""Lazy registries of pluggable parts (plants, measurers): name → ``"module:Class"``."""

from __future__ import annotations

import importlib

from stereovs.errors import ConfigError


def load_registered(registry: dict[str, str], name: str, key: str, source: str):
    """Import the class registered under ``name``; ConfigError naming ``key`` otherwise."""
    if name not in registry:
        raise ConfigError(f"{source}: {key}: unknown value {name!r}; available: {', '.join(registry)}")
    mod, _, cls = registry[name].partition(":")
    try:
        return getattr(importlib.import_module(mod), cls)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"{source}: {key}: {name!r} is not available in this installation ({exc})") from None
