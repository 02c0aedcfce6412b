"""A campaign's output folder: one campaign at a time (an exclusive lock), one campaign per
folder (a manifest with the run fingerprint), atomic and uniquely named writes.

The lock is ``fcntl.flock`` on ``OUT/.campaign.lock``, which holds the PID of its holder; the
kernel releases it when the holder dies, whatever the signal, so a killed campaign never
leaves a stale lock. A second campaign into a locked folder fails at once with a
:class:`~stereovs.errors.ConfigError` naming the folder and the holder's PID.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from stereovs.errors import ConfigError
from stereovs.files import write_text_atomic
from stereovs.jsonio import dumps

try:  # POSIX; elsewhere the folder is not locked
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

LOCK_NAME = ".campaign.lock"


class FolderLock:
    """Exclusive lock of a campaign folder (context manager); :meth:`acquire` raises
    ConfigError when another process holds it."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.path = self.out / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> "FolderLock":
        if fcntl is None:  # pragma: no cover
            return self
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.pread(fd, 64, 0).decode("ascii", "replace").strip() or "unknown"
            finally:
                os.close(fd)
            raise ConfigError(f"{self.out}: another campaign (PID {holder}) is running into this folder; "
                              "wait for it to end or use another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            try:
                os.ftruncate(self._fd, 0)
                # unlocked explicitly: a forked worker still holding a copy of the descriptor
                # would otherwise keep the lock after this close
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def prepare(out: Path, fingerprint: str, describe: dict, overwrite: bool, why_other) -> None:
    """Refuse to mix with a different campaign (``why_other(old_fingerprint)`` says which)
    unless ``overwrite``; remove temporary files left by a killed campaign; write the
    manifest ``campaign.json``. The caller holds the folder's lock."""
    manifest = out / "campaign.json"
    if manifest.exists():
        try:
            old = json.loads(manifest.read_text(encoding="utf-8")).get("fingerprint")
        except (OSError, ValueError, AttributeError):
            old = None
        if old != fingerprint:
            if not overwrite:
                raise ConfigError(f"{out}: holds {why_other(old)}; use --overwrite to discard it, or another --out")
            shutil.rmtree(out / "chunks", ignore_errors=True)
    chunks = out / "chunks"
    for tmp in chunks.glob("*/.*.tmp") if chunks.is_dir() else []:
        tmp.unlink(missing_ok=True)  # left by a killed campaign (the lock says none is running)
    for tmp in out.glob(".*.tmp"):
        tmp.unlink(missing_ok=True)
    write_text_atomic(manifest, dumps({"fingerprint": fingerprint, "campaign": describe}, indent=2))
