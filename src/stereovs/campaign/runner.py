"""Running a campaign: chunks of vectorised runs on a local process pool or a Dask cluster.

The pieces: :mod:`.chunks` (the work of one chunk, the chunk files, the plan of what is left),
:mod:`.engines` (in-process, local pool, Dask), :mod:`.folder` (the folder's lock and
manifest), :mod:`.provenance` (the code hash), :mod:`.progress` (the bar). This module puts
them together in :func:`run_campaign`.

Each finished chunk is written atomically to ``OUT/chunks/<law>/runs-<start>-<stop>.npz``
with the run fingerprint; a campaign started again on the same folder reuses every stored
chunk whose fingerprint matches and computes only the runs not on disk, so an interrupted
campaign loses at most the chunks that were running. A chunk that raises is retried once;
if it fails again it is reported (``failed_chunks`` in ``summary.json``, exit status 1 of
the command), never silently dropped, and a later start computes it again.

Faults: the campaign holds an exclusive lock on its folder (a second campaign into it fails
at once, naming the holder's PID); SIGTERM and SIGHUP are turned into :class:`Interrupted`
(like Ctrl-C's ``KeyboardInterrupt``) so the workers are terminated and joined before the
process ends, and the workers themselves die with the campaign if it is SIGKILLed
(:mod:`.engines`). A result with runs missing is never ``complete``.

Run ``i`` of law ``L`` depends only on the campaign, ``L`` and ``i`` (start pose and noise
come from ``numpy.random.SeedSequence`` keyed by ``i``), so the results do not depend on the
engine, the number of workers or the chunking.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stereovs.campaign import engines, folder, sampling
from stereovs.campaign.chunks import (  # noqa: F401  (the runner's public names)
    COLUMNS, FLOAT_COLUMNS, Chunk, chunk_path, collect, plan, read_chunk, run_chunk, stored_chunks, write_chunk,
)
from stereovs.campaign.progress import Progress
from stereovs.campaign.result import CampaignResult
from stereovs.campaign.provenance import code_hash
from stereovs.campaign.spec import CampaignSpec
from stereovs.errors import ConfigError

ENGINES = ("local", "dask")
#: most worker processes a campaign starts (each one a Python with numpy: ~100 MB)
MAX_WORKERS = 1024


class Interrupted(KeyboardInterrupt):
    """The campaign was stopped by a signal (``signum``: SIGTERM, SIGHUP; Ctrl-C stays a plain
    ``KeyboardInterrupt``). The chunks on disk stay; running the campaign again resumes."""

    def __init__(self, signum: int):
        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.signum = signum


@contextlib.contextmanager
def _signals_interrupt():
    """While computing: SIGTERM/SIGHUP raise :class:`Interrupted` in the main thread (so the
    ``finally`` blocks stop the workers); a second signal during the clean-up is ignored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    sigs = [s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)) if s is not None]

    def handler(signum, frame):
        for s in sigs:
            signal.signal(s, signal.SIG_IGN)
        raise Interrupted(signum)

    old = {s: signal.signal(s, handler) for s in sigs}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@dataclass(frozen=True)
class RunOptions:
    """How to run (never changes the results): engine, workers, Dask scheduler address,
    progress line on stderr, how many times a failing chunk is retried, and whether to
    discard a different campaign already stored in the output folder."""

    engine: str = "local"
    workers: int | None = None
    scheduler: str | None = None
    progress: bool = True
    retries: int = 1
    overwrite: bool = False

    def __post_init__(self):
        if self.engine not in ENGINES:
            raise ConfigError(f"--engine: must be one of {', '.join(ENGINES)}, got {self.engine!r}")
        if self.workers is not None and (isinstance(self.workers, bool) or not isinstance(self.workers, int)
                                         or not 1 <= self.workers <= MAX_WORKERS):
            raise ConfigError(f"--workers: must be an integer in 1..{MAX_WORKERS}, got {self.workers!r}")
        if self.scheduler is not None and self.engine != "dask":
            raise ConfigError("--scheduler: only with --engine dask")
        if self.scheduler is not None and not (isinstance(self.scheduler, str) and self.scheduler.strip()):
            raise ConfigError(f"--scheduler: must be an address such as tcp://127.0.0.1:8786, got {self.scheduler!r}")
        if isinstance(self.retries, bool) or not isinstance(self.retries, int) or self.retries < 0:
            raise ConfigError(f"retries: must be an integer ≥ 0, got {self.retries!r}")

    @property
    def n_workers(self) -> int:
        return self.workers or os.cpu_count() or 1


def run_fingerprint(spec: CampaignSpec) -> str:
    """What a stored chunk must carry to be reused: the campaign's fingerprint and the code's."""
    return f"{spec.fingerprint()}:{code_hash(spec)}"


def _why_other(spec: CampaignSpec):
    def why(old) -> str:
        if isinstance(old, str) and old.split(":")[0] == spec.fingerprint():
            return f"the same campaign computed by other stereovs sources (code {old.split(':')[-1]}, now {code_hash(spec)})"
        return f"another campaign (fingerprint {old}, this one {run_fingerprint(spec)})"
    return why


def _error_text(exc: BaseException) -> str:
    tb = "".join(traceback.format_exception(exc)).strip().splitlines()
    return "\n".join(tb[-12:])


def _make_engine(opts: RunOptions):
    return engines.make_engine(opts.engine, opts.n_workers, opts.scheduler)


def check_starts(spec: CampaignSpec) -> dict[str, float]:
    """Pilot acceptance of first candidates per law; ConfigError if a law has none at all."""
    ratios = {}
    for case in spec.cases:
        r = sampling.pilot_acceptance(case.scenario(), spec.start, case.rotation_center_m, spec.seed)
        if r == 0.0:
            trial = sampling.sample_starts(case.scenario(), spec.start, case.rotation_center_m, spec.seed,
                                           np.arange(min(64, spec.runs)))
            if not trial.found.any():
                raise ConfigError(
                    f"{spec.source}: start: no start pose of law {case.law!r} has every line visible in both images and "
                    f"reconstructable (ranges rotation_deg={list(spec.start.rotation_deg)}, "
                    f"translation_m={list(spec.start.translation_m)}, rotation_center={spec.start.rotation_center!r})"
                )
        ratios[case.law] = r
    return ratios


def _compute(spec, out, todo, options, result, fp) -> dict[str, list]:
    """Run the chunks ``todo`` on the engine of ``options``, writing each as it finishes;
    returns the chunks written, with their columns, per law (as :func:`stored_chunks` would
    read them back)."""
    written: dict[str, list] = {law: [] for law in spec.laws}
    prepare_workers(spec)
    # the engine and its first submissions before the progress bar: a local pool may then fork
    # its workers while this process still runs a single thread (tqdm starts a monitor thread)
    eng = _make_engine(options)
    result.engine = dict(eng.info)
    ok = False
    prog = None
    try:
        pending = {eng.submit(run_chunk, spec, c): (c, 1) for c in todo}
        prog = Progress(sum(c.n for c in todo), len(todo), f"campaign {spec.name}", options.progress)
        while pending:
            for fut in eng.wait_any(set(pending)):
                chunk, attempt = pending.pop(fut)
                cols, exc = eng.outcome(fut)
                if exc is None:
                    write_chunk(out, chunk, cols, fp)
                    written[chunk.law].append((chunk, cols))
                    result.chunks_computed += 1
                    result.run_steps_computed += int(cols["iterations"].sum())
                    prog.update(chunk.n)
                elif isinstance(exc, engines.WorkerDied):  # lost with a broken pool; the restarts are bounded
                    result.retried_chunks.append({"law": chunk.law, "start": chunk.start, "stop": chunk.stop,
                                                  "attempt": attempt, "error": f"{type(exc).__name__}: {exc}"})
                    pending[eng.submit(run_chunk, spec, chunk)] = (chunk, attempt)
                elif attempt <= options.retries:
                    result.retried_chunks.append({"law": chunk.law, "start": chunk.start, "stop": chunk.stop,
                                                  "attempt": attempt, "error": f"{type(exc).__name__}: {exc}"})
                    pending[eng.submit(run_chunk, spec, chunk)] = (chunk, attempt + 1)
                else:
                    result.failed_chunks.append({"law": chunk.law, "start": chunk.start, "stop": chunk.stop,
                                                 "attempts": attempt, "error": f"{type(exc).__name__}: {exc}",
                                                 "traceback": _error_text(exc)})
                    prog.update(0, failed=True)
        ok = True
    finally:
        eng.close(abort=not ok)
        if prog is not None:
            prog.close()
    return written


def prepare_workers(spec: CampaignSpec) -> None:
    """Build, in this process, what every chunk of ``spec`` needs before its first run — each
    law's scenario (cached per process) and control-law class, the simulation engine — so that
    workers forked from this process (:mod:`.engines`) start with them instead of each building
    them again."""
    from stereovs.control import registry
    from stereovs.sim import engine  # noqa: F401  (imported for the workers)

    for case in spec.cases:
        registry.get(case.scenario().law)


def run_campaign(spec: CampaignSpec, out: str | Path, options: RunOptions = RunOptions(), write_report: bool = True,
                 figures: bool = True) -> CampaignResult:
    """Run (or resume) ``spec`` into ``out``, holding the folder's lock; returns the
    :class:`CampaignResult` and, unless ``write_report`` is false, writes ``summary.json``, the
    runs table, plots (unless ``figures`` is false) and index pages (``result.summary``).

    Raises ConfigError when another campaign holds the folder or a different campaign is
    stored there, :class:`Interrupted` on SIGTERM/SIGHUP and ``KeyboardInterrupt`` on Ctrl-C
    (the workers stopped, the chunks on disk kept)."""
    out = Path(out)
    check_starts(spec)
    out.mkdir(parents=True, exist_ok=True)
    fp = run_fingerprint(spec)
    with folder.FolderLock(out), _signals_interrupt():
        folder.prepare(out, fp, spec.describe(), options.overwrite, _why_other(spec))
        stored = stored_chunks(out, spec, fp)
        todo = plan(spec, stored)
        resumed = sum(len(v) for v in stored.values())
        result = CampaignResult(spec, out, {}, chunks_total=resumed + len(todo), chunks_resumed=resumed)
        t0 = time.perf_counter()
        written: dict[str, list] = {}
        if todo:
            written = _compute(spec, out, todo, options, result, fp)
        else:
            result.engine = {"engine": options.engine, "workers": 0, "mode": "nothing to compute (all chunks on disk)"}
        result.elapsed_s = time.perf_counter() - t0
        # the chunks found at the start and those just written (the same columns as read back
        # from their files, without reading every chunk again) — only those still on disk: a
        # chunk removed meanwhile (another process, a full disk) counts as runs missing
        result.columns = collect(spec, {law: [(c, cols) for c, cols in stored.get(law, []) + written.get(law, [])
                                              if chunk_path(out, c).is_file()] for law in spec.laws})
        if write_report:
            from stereovs.campaign import report

            result.summary = report.write_all(result, figures=figures)
    return result
