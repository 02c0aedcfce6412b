"""Files that readers never see half-written.

:func:`write_text_atomic` writes through a uniquely named temporary file in the target's folder
and ``os.replace``: a reader sees the old file or the new one, never a part, and two writers
never share a temporary name. Used by the campaign folder, the reports and the CLI outputs.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["write_text_atomic"]


def write_text_atomic(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a uniquely named temporary file in the same folder
    and ``os.replace`` (readers never see a partial file; two writers never share a name)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
