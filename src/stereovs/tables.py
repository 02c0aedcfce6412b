"""Typed access to TOML tables, shared by the scenario and campaign file readers.

Every failure raises :class:`~stereovs.errors.ConfigError` as ``"<file>: <key>: <reason>"``.
"""

from __future__ import annotations

from stereovs.errors import ConfigError


class TableReader:
    """Base of the file readers: ``fail`` and sub-table access with unknown-key checks."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, why: str):
        raise ConfigError(f"{self.source}: {key}: {why}")

    def top(self, data, what: str, allowed) -> dict:
        """The whole file's table: a dict (``what`` names the file's kind in the message) with
        no key outside ``allowed``."""
        if not isinstance(data, dict):
            raise ConfigError(f"{self.source}: a {what} must be a TOML table")
        unknown = sorted(set(data) - set(allowed))
        if unknown:
            self.fail(unknown[0], f"unknown key; allowed: {', '.join(sorted(allowed))}")
        return data

    def table(self, data: dict, key: str, path: str | None = None, allowed=None) -> dict:
        """The sub-table ``data[key]`` (``{}`` if absent), named ``path`` (default ``key``) in
        messages; with ``allowed``, any other key is rejected."""
        path = key if path is None else path
        tab = data.get(key, {})
        if not isinstance(tab, dict):
            self.fail(path, f"must be a table [{path}], got {tab!r}")
        if allowed is not None:
            unknown = sorted(set(tab) - set(allowed))
            if unknown:
                self.fail(f"{path}.{unknown[0]}", f"unknown key; allowed in [{path}]: {', '.join(sorted(allowed))}")
        return tab
