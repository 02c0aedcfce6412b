"""Process bookkeeping for the fault-injection tests (Linux ``/proc``): a marker in the
environment, which every descendant inherits — even one reparented to PID 1 — finds every
process a command started."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

MARK_VAR = "STEREOVS_FAULT_MARK"


def marked(mark: str) -> list[int]:
    """PIDs of live (not zombie) processes whose environment holds ``MARK_VAR=<mark>``."""
    needle = f"{MARK_VAR}={mark}".encode()
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if needle not in (d / "environ").read_bytes().split(b"\0"):
                continue
            state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            pids.append(int(d.name))
    return pids


def wait_gone(mark: str, timeout_s: float = 15.0) -> list[int]:
    """The marked processes still alive after up to ``timeout_s`` (``[]``: none left)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if not marked(mark):
            return []
        time.sleep(0.1)
    return marked(mark)


def children(pid: int) -> list[int]:
    try:
        return [int(x) for x in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def workers_of(proc) -> list[int]:
    """The pool workers of a campaign process: its children that are spawned workers or forks
    of it (the same command line; not the resource tracker)."""
    own = cmdline(proc.pid)
    return [c for c in children(proc.pid) if "spawn_main" in cmdline(c) or cmdline(c) == own]


def start(argv: list[str]) -> tuple[subprocess.Popen, str]:
    """``python -m stereovs <argv>`` with a fresh marker; returns the process and the marker."""
    mark = uuid.uuid4().hex
    env = {**os.environ, MARK_VAR: mark}
    proc = subprocess.Popen([sys.executable, "-m", "stereovs", *argv], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, preexec_fn=default_signals)
    return proc, mark


def default_signals() -> None:
    """In the child before exec: SIGINT, SIGTERM and SIGHUP back to their defaults. A test runner
    started in the background of a non-interactive shell (``cmd &``, under ``make``) has SIGINT
    ignored, one under ``nohup`` SIGHUP; every child inherits that, and the signal being tested
    would never arrive (Python installs no KeyboardInterrupt handler for an ignored SIGINT, and
    the commands keep an ignored signal ignored on purpose)."""
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        signal.signal(getattr(signal, name), signal.SIG_DFL)


def wait_for(cond, proc, timeout_s: float = 120.0) -> bool:
    """Poll ``cond()`` until true (True) or the process ended / the time is up (False)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if cond():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.02)
    return False


def stop(proc, sig) -> tuple[int, str]:
    """Send ``sig``, wait for the end; ``(exit code, stderr)`` (killed if it does not end)."""
    try:
        proc.send_signal(sig)
        rc = proc.wait(30)
        return rc, proc.stderr.read().decode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def chunks_on_disk(out: Path) -> int:
    return len(list((out / "chunks").glob("*/runs-*.npz")))
