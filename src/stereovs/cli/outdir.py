"""Output-folder pre-flight of the commands that write files (``simulate``, ``campaign``,
``reproduce``, ``bench``): checked *before* any work, so a bad ``--out`` costs nothing.

:func:`prepare` creates the folder (and its parents) and proves it writable by creating and
removing a uniquely named file in it; every failure — the path or a parent is a file, a name
is too long, no permission, a file the command will write is a folder — is a
:class:`~stereovs.errors.ConfigError` naming the flag and the path (exit 2).
:func:`write_text` writes a file atomically through a uniquely named temporary file.
"""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path

from stereovs.errors import ConfigError
from stereovs.files import write_text_atomic


def _name_max(folder: Path) -> int:
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):
        return 255


def _existing_ancestor(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def prepare(path: str | os.PathLike, flag: str = "--out", files: tuple[str, ...] = ()) -> Path:
    """Create the output folder ``path`` and check it can take the ``files`` the command
    writes; returns it as a Path. ConfigError ``"<flag> <path>: <reason>"`` otherwise."""
    out = Path(path)
    where = f"{flag} {out}"
    if str(path) == "":
        raise ConfigError(f"{flag}: must be a folder path (got '')")
    limit = _name_max(Path.cwd() if not out.is_absolute() else Path(out.anchor))
    for part in out.parts:
        if len(os.fsencode(part)) > limit:
            raise ConfigError(f"{where[:120]}…: the name {part[:40]!r}… is longer than {limit} bytes")
    try:
        top = _existing_ancestor(out.absolute())
    except OSError as exc:
        raise ConfigError(f"{where}: {_reason(exc)}") from None
    if top.exists() and not top.is_dir():
        what = "is a file, not a folder" if top == out.absolute() else f"is below {top}, which is a file"
        raise ConfigError(f"{where}: {what}")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".stereovs-probe-", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(f"{where}: cannot write there: {_reason(exc)}") from None
    for name in files:
        f = out / name
        if f.exists() and not f.is_file():
            raise ConfigError(f"{where}: {f} exists and is not a file (a folder?); remove it or use another {flag}")
    return out


def check_file(path: str | os.PathLike, flag: str = "--out") -> Path:
    """Pre-flight of an output *file*: its folder as :func:`prepare` checks it, a name that
    fits, and not an existing folder. Returns it as a Path."""
    target = Path(path)
    if str(path) == "" or target.name == "":
        raise ConfigError(f"{flag}: must be a file path (got {str(path)!r})")
    prepare(target.parent, flag)
    limit = _name_max(target.parent)
    if len(os.fsencode(target.name)) > limit:
        raise ConfigError(f"{flag} {str(target)[:120]}…: the name is longer than {limit} bytes")
    if target.is_dir():
        raise ConfigError(f"{flag} {target}: is a folder; give a file name such as bench.json")
    return target


def _reason(exc: OSError) -> str:
    if exc.errno in (errno.EACCES, errno.EPERM):
        return "permission denied"
    if exc.errno == errno.EROFS:
        return "read-only file system"
    if exc.errno == errno.ENOSPC:
        return "no space left on the device"
    return exc.strerror or str(exc)


def os_error_message(exc: OSError) -> str:
    """One line for an OSError on an output path: ``"<path>: <reason>"``."""
    name = exc.filename if exc.filename is not None else "?"
    extra = f" → {exc.filename2}" if getattr(exc, "filename2", None) else ""
    return f"{name}{extra}: {_reason(exc)}"


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (:func:`stereovs.files.write_text_atomic`)."""
    return write_text_atomic(Path(path), text)
