"""The campaign's progress bar on stderr (``tqdm``): runs done, chunks, failures, rate and ETA.

On a terminal the bar is redrawn in place; into a file or a pipe a line is written at most
every 10 s (and a last one at the end), so logs stay short.
"""

from __future__ import annotations

import sys

from tqdm import tqdm


class _Bar(tqdm):
    """tqdm without its monitor thread (which only tunes ``miniters`` of stalled loops): a
    campaign process stays single-threaded, so its local pool can fork its workers
    (:func:`stereovs.campaign.engines.start_method`)."""

    monitor_interval = 0


class Progress:
    """Runs done out of ``total_runs`` (``update(runs)`` per finished chunk)."""

    def __init__(self, total_runs: int, total_chunks: int, label: str, enabled: bool = True, stream=None):
        self.stream = stream or sys.stderr
        self.total_runs, self.total_chunks, self.label = total_runs, total_chunks, label
        self.runs = self.chunks = self.failed = 0
        tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.bar = _Bar(total=total_runs, desc=label, unit="run", file=self.stream, disable=not enabled,
                        mininterval=0.5 if tty else 10.0, dynamic_ncols=tty, ascii=not tty, leave=True)
        self._post()

    def _post(self) -> None:
        fail = f", {self.failed} failed" if self.failed else ""
        self.bar.set_postfix_str(f"{self.chunks}/{self.total_chunks} chunks{fail}", refresh=False)

    def update(self, runs: int = 0, failed: bool = False, final: bool = False) -> None:
        self.runs += runs
        self.chunks += 1 if (runs or failed) else 0
        self.failed += int(failed)
        self._post()
        self.bar.update(runs)
        if final:
            self.close()

    def close(self) -> None:
        self.bar.close()
