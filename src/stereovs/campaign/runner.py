"""Running a campaign: chunks of vectorised runs on a local process pool or a Dask cluster.

A *chunk* is a contiguous range of run indices of one law, simulated as one batch in
lockstep (:func:`stereovs.sim.engine.simulate`, ``record=False``). Chunk boundaries are
multiples of ``chunk_runs``. Each finished chunk is written atomically to
``OUT/chunks/<law>/runs-<start>-<stop>.npz`` (temporary file + ``os.replace``) together with
the campaign's fingerprint; a campaign started again on the same folder reuses every stored
chunk whose fingerprint matches and computes only the runs not on disk, so an interrupted
campaign loses at most the chunks that were running. A chunk that raises is retried once;
if it fails again it is reported (``failed_chunks`` in ``summary.json``, exit status 1 of
the command), never silently dropped, and a later start computes it again.

Run ``i`` of law ``L`` depends only on the campaign, ``L`` and ``i`` (start pose and noise
come from ``numpy.random.SeedSequence`` keyed by ``i``), so the results do not depend on the
engine, the number of workers or the chunking.

Engines: ``local`` (``workers = 1`` runs in this process; more use a
``ProcessPoolExecutor`` with the ``spawn`` start method) and ``dask`` (a
``distributed.Client`` on ``scheduler``, or a ``LocalCluster`` on 127.0.0.1 with ``workers``
single-threaded worker processes when no address is given).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import functools
import hashlib
import json
import multiprocessing
import os
import re
import shutil
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stereovs.campaign import sampling
from stereovs.campaign.spec import CampaignSpec
from stereovs.campaign.stats import outcome
from stereovs.errors import ConfigError

#: per-run columns of a chunk, in the order of ``runs.csv`` (after ``law``)
FLOAT_COLUMNS = (
    "start_rotation_deg", "start_axis_x", "start_axis_y", "start_axis_z", "start_translation_m",
    "start_tx_m", "start_ty_m", "start_tz_m",
    "initial_obj_x_m", "initial_obj_y_m", "initial_obj_z_m", "initial_obj_rx_deg", "initial_obj_ry_deg", "initial_obj_rz_deg",
    "initial_rotation_error_deg", "initial_translation_error_m",
    "final_rotation_error_deg", "final_translation_error_m", "final_task_norm", "path_length_m",
)
COLUMNS = ("run", "outcome", "status", "reached_goal", "iterations", "attempts") + FLOAT_COLUMNS
ENGINES = ("local", "dask")


@dataclass(frozen=True)
class Chunk:
    """Runs ``start … stop − 1`` of ``law``."""

    law: str
    start: int
    stop: int

    @property
    def n(self) -> int:
        return self.stop - self.start

    @property
    def label(self) -> str:
        return f"{self.law}[{self.start}:{self.stop}]"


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
        if self.workers is not None and (isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1):
            raise ConfigError(f"--workers: must be an integer ≥ 1, got {self.workers!r}")
        if self.scheduler is not None and self.engine != "dask":
            raise ConfigError("--scheduler: only with --engine dask")
        if self.scheduler is not None and not (isinstance(self.scheduler, str) and self.scheduler.strip()):
            raise ConfigError(f"--scheduler: must be an address such as tcp://127.0.0.1:8786, got {self.scheduler!r}")
        if isinstance(self.retries, bool) or not isinstance(self.retries, int) or self.retries < 0:
            raise ConfigError(f"retries: must be an integer ≥ 0, got {self.retries!r}")

    @property
    def n_workers(self) -> int:
        return self.workers or os.cpu_count() or 1


@dataclass
class CampaignResult:
    """What :func:`run_campaign` did: per-law columns (runs on disk, sorted by run), failures,
    and how the chunks were obtained."""

    spec: CampaignSpec
    out: Path
    columns: dict[str, dict[str, np.ndarray]]
    failed_chunks: list[dict] = field(default_factory=list)
    retried_chunks: list[dict] = field(default_factory=list)
    chunks_total: int = 0
    chunks_resumed: int = 0
    chunks_computed: int = 0
    run_steps_computed: int = 0
    elapsed_s: float = 0.0
    engine: dict = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return not self.failed_chunks

    @property
    def run_steps_per_s(self) -> float:
        return self.run_steps_computed / self.elapsed_s if self.elapsed_s > 0 else float("nan")


# --- the work of one chunk (top level: picklable for spawn and Dask) ------------------------
def run_chunk(spec: CampaignSpec, law: str, start: int, stop: int) -> dict[str, np.ndarray]:
    """Sample the starts of runs ``start … stop − 1`` of ``law`` and simulate them as one batch."""
    from stereovs.geometry import so3
    from stereovs.sim import engine

    case = spec.case(law)
    sc = case.scenario()
    ids = np.arange(start, stop, dtype=np.int64)
    B = ids.size
    st = sampling.sample_starts(sc, spec.start, case.rotation_center_m, spec.seed, ids)
    ok = st.found
    cols: dict[str, np.ndarray] = {
        "run": ids,
        "attempts": st.attempts.astype(np.int64),
        "start_rotation_deg": st.rotation_deg,
        "start_axis_x": st.axis[:, 0], "start_axis_y": st.axis[:, 1], "start_axis_z": st.axis[:, 2],
        "start_translation_m": st.translation_m,
        "start_tx_m": st.translation[:, 0], "start_ty_m": st.translation[:, 1], "start_tz_m": st.translation[:, 2],
    }
    T = st.T_rig_obj_initial
    rv = np.degrees(so3.log(T[:, :3, :3]))
    for j, ax in enumerate("xyz"):
        cols[f"initial_obj_{ax}_m"] = T[:, j, 3].copy()
        cols[f"initial_obj_r{ax}_deg"] = rv[:, j].copy()
    status = np.full(B, "no_start", dtype="<U32")
    reached = np.zeros(B, bool)
    iters = np.zeros(B, np.int64)
    res_cols = {k: np.full(B, np.nan) for k in (
        "initial_rotation_error_deg", "initial_translation_error_m", "final_rotation_error_deg",
        "final_translation_error_m", "final_task_norm", "path_length_m")}
    if ok.any():
        res = engine.simulate(sc, T[ok], run_ids=ids[ok], record=False)
        status[ok] = np.asarray(res.status).astype(str)
        reached[ok] = res.reached_goal
        iters[ok] = res.iterations
        for key in res_cols:
            res_cols[key][ok] = getattr(res, key)
    cols.update(res_cols)
    cols["status"] = status
    cols["reached_goal"] = reached
    cols["iterations"] = iters
    oc = outcome(status, reached)
    cols["outcome"] = np.where(ok, oc, "no_start").astype("<U32")
    return {k: np.asarray(cols[k]) for k in COLUMNS}


# --- chunk files ------------------------------------------------------------------------------
_CHUNK_RE = re.compile(r"^runs-(\d+)-(\d+)\.npz$")


def _law_dir(out: Path, law: str) -> Path:
    return out / "chunks" / re.sub(r"[^A-Za-z0-9_.-]", "_", law)


def chunk_path(out: Path, chunk: Chunk) -> Path:
    return _law_dir(out, chunk.law) / f"runs-{chunk.start:08d}-{chunk.stop:08d}.npz"


def write_chunk(out: Path, chunk: Chunk, cols: dict, fingerprint: str) -> Path:
    """Write a chunk atomically (temporary file in the same folder, then ``os.replace``)."""
    path = chunk_path(out, chunk)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        np.savez(f, __fingerprint__=np.array(fingerprint), __law__=np.array(chunk.law), **cols)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def read_chunk(path: Path, law: str, fingerprint: str) -> tuple[Chunk, dict] | None:
    """A stored chunk if it is complete and belongs to this campaign, else None."""
    m = _CHUNK_RE.match(path.name)
    if not m:
        return None
    chunk = Chunk(law, int(m.group(1)), int(m.group(2)))
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["__fingerprint__"]) != fingerprint or str(z["__law__"]) != law:
                return None
            cols = {k: z[k] for k in COLUMNS}
    except Exception:  # unreadable or partial file: recompute it
        return None
    if not np.array_equal(cols["run"], np.arange(chunk.start, chunk.stop)) or any(len(v) != chunk.n for v in cols.values()):
        return None
    return chunk, cols


def stored_chunks(out: Path, spec: CampaignSpec) -> dict[str, list[tuple[Chunk, dict]]]:
    """Valid stored chunks of each law of ``spec``."""
    fp = run_fingerprint(spec)
    found: dict[str, list] = {}
    for law in spec.laws:
        d = _law_dir(out, law)
        items = []
        if d.is_dir():
            for p in sorted(d.iterdir()):
                got = read_chunk(p, law, fp)
                if got is not None:
                    items.append(got)
        found[law] = items
    return found


def plan(spec: CampaignSpec, stored: dict[str, list[tuple[Chunk, dict]]]) -> list[Chunk]:
    """Chunks still to compute: the runs ``0 … runs − 1`` of each law not covered on disk,
    cut at multiples of ``chunk_runs``."""
    todo = []
    for law in spec.laws:
        covered = np.zeros(spec.runs, bool)
        for ch, _ in stored.get(law, []):
            covered[ch.start:min(ch.stop, spec.runs)] = True
        i = 0
        while i < spec.runs:
            if covered[i]:
                i += 1
                continue
            j = i
            while j < spec.runs and not covered[j]:
                j += 1
            a = i
            while a < j:
                b = min(j, (a // spec.chunk_runs + 1) * spec.chunk_runs)
                todo.append(Chunk(law, a, b))
                a = b
            i = j
    return todo


def collect(spec: CampaignSpec, stored: dict[str, list[tuple[Chunk, dict]]]) -> dict[str, dict[str, np.ndarray]]:
    """Per-law columns of runs ``0 … runs − 1`` found on disk, sorted by run, each run once."""
    out = {}
    for law in spec.laws:
        parts = [cols for _, cols in stored.get(law, [])]
        if not parts:
            out[law] = {k: _empty(k) for k in COLUMNS}
            continue
        cat = {k: np.concatenate([p[k] for p in parts]) for k in COLUMNS}
        run = cat["run"]
        keep = run < spec.runs
        _, first = np.unique(run[keep], return_index=True)
        idx = np.flatnonzero(keep)[first]
        out[law] = {k: v[idx] for k, v in cat.items()}
    return out


def _empty(key: str) -> np.ndarray:
    if key in FLOAT_COLUMNS:
        return np.zeros(0)
    if key in ("outcome", "status"):
        return np.zeros(0, dtype="<U32")
    if key == "reached_goal":
        return np.zeros(0, bool)
    return np.zeros(0, np.int64)


@functools.lru_cache(maxsize=8)
def _sources_hash(extra: tuple[str, ...]) -> str:
    import stereovs

    root = Path(stereovs.__file__).resolve().parent
    h = hashlib.sha256(getattr(stereovs, "__version__", "").encode())
    for p in sorted(root.rglob("*.py")):
        rel = p.relative_to(root)
        top = rel.parts[0] if len(rel.parts) > 1 else ""
        if top in _OPTIONAL_PACKAGES and top not in extra or top == "cli":
            continue
        if rel.as_posix() in ("campaign/report.py", "campaign/stats.py"):
            continue
        h.update(rel.as_posix().encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


#: sub-packages that compute runs only when a scenario uses them (robot plants, rendered images)
_OPTIONAL_PACKAGES = ("robot", "vision")


def code_hash(spec: CampaignSpec | None = None) -> str:
    """Hash of the stereovs sources that compute the runs of ``spec``: every module but the CLI
    and the campaign's statistics and report, plus ``robot/`` or ``vision/`` when a case uses a
    robot plant or another measurement mode than ideal lines. Stored chunks are reused only
    by the same code."""
    extra = set()
    for case in spec.cases if spec is not None else ():
        sc = case.scenario()
        if sc.robot.get("model", "none") != "none":
            extra.add("robot")
        if sc.measurement.get("mode", "lines") != "lines":
            extra.update(("robot", "vision"))
    return _sources_hash(tuple(sorted(extra)))


def run_fingerprint(spec: CampaignSpec) -> str:
    """What a stored chunk must carry to be reused: the campaign's fingerprint and the code's."""
    return f"{spec.fingerprint()}:{code_hash(spec)}"


def _prepare_out(out: Path, spec: CampaignSpec, overwrite: bool) -> None:
    """Create the folder; refuse to mix with a different campaign (or the same campaign computed
    by other stereovs sources) unless ``overwrite``."""
    out.mkdir(parents=True, exist_ok=True)
    manifest = out / "campaign.json"
    fp = run_fingerprint(spec)
    if manifest.exists():
        try:
            old = json.loads(manifest.read_text(encoding="utf-8")).get("fingerprint")
        except (OSError, ValueError):
            old = None
        if old != fp:
            if not overwrite:
                same = isinstance(old, str) and old.split(":")[0] == spec.fingerprint()
                why = (f"the same campaign computed by other stereovs sources (code {old.split(':')[-1]}, now {code_hash(spec)})"
                       if same else f"another campaign (fingerprint {old}, this one {fp})")
                raise ConfigError(f"{out}: holds {why}; use --overwrite to discard it, or another --out")
            shutil.rmtree(out / "chunks", ignore_errors=True)
    for tmp in (out / "chunks").glob("*/.*.tmp") if (out / "chunks").is_dir() else []:
        tmp.unlink(missing_ok=True)  # left by a killed campaign
    tmp = manifest.with_name(".campaign.json.tmp")
    tmp.write_text(json.dumps({"fingerprint": fp, "campaign": spec.describe()}, indent=2), encoding="utf-8")
    os.replace(tmp, manifest)


# --- progress ---------------------------------------------------------------------------------
class Progress:
    """A one-line progress report on stderr (rewritten in place on a terminal, a line every
    ~10 s otherwise)."""

    def __init__(self, total_runs: int, total_chunks: int, label: str, enabled: bool = True, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.total_runs, self.total_chunks, self.label = total_runs, total_chunks, label
        self.runs = self.chunks = self.failed = 0
        self.t0 = time.perf_counter()
        self._last = -1e9

    def update(self, runs: int = 0, failed: bool = False, final: bool = False) -> None:
        self.runs += runs
        self.chunks += 1 if (runs or failed) else 0
        self.failed += int(failed)
        if not self.enabled:
            return
        now = time.perf_counter()
        if not final and not self.tty and now - self._last < 10.0:
            return
        self._last = now
        el = now - self.t0
        frac = self.runs / self.total_runs if self.total_runs else 1.0
        eta = el / frac * (1 - frac) if frac > 0 else float("nan")
        eta_s = f"ETA {_fmt_s(eta)}" if frac < 1 and np.isfinite(eta) else ""
        fail = f" · {self.failed} failed" if self.failed else ""
        msg = (f"{self.label}: {self.runs:,}/{self.total_runs:,} runs ({100 * frac:.0f}%) · "
               f"{self.chunks}/{self.total_chunks} chunks{fail} · {_fmt_s(el)} {eta_s}").rstrip()
        if self.tty:
            self.stream.write("\r" + msg.ljust(100) + ("\n" if final else ""))
        else:
            self.stream.write(msg + "\n")
        self.stream.flush()


def _fmt_s(s: float) -> str:
    if not np.isfinite(s):
        return "?"
    s = round(s)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def _error_text(exc: BaseException) -> str:
    tb = "".join(traceback.format_exception(exc)).strip().splitlines()
    return "\n".join(tb[-12:])


# --- engines ----------------------------------------------------------------------------------
class _Lazy:
    """A chunk to run in this process when waited for (so chunks are written one by one)."""

    def __init__(self, seq: int, spec, chunk):
        self.seq, self.spec, self.chunk = seq, spec, chunk
        self.result = self.exc = None

    def run(self):
        try:
            self.result = run_chunk(self.spec, self.chunk.law, self.chunk.start, self.chunk.stop)
        except Exception as exc:  # reported by the caller (retry, then failed_chunks)
            self.exc = exc


class _InProcess:
    """``workers = 1``: chunks run one after the other in this process."""

    def __init__(self):
        self.info = {"engine": "local", "workers": 1, "mode": "in-process"}
        self._n = 0

    def submit(self, spec, chunk):
        self._n += 1
        return _Lazy(self._n, spec, chunk)

    def wait_any(self, pending):
        job = min(pending, key=lambda j: j.seq)
        job.run()
        return {job}

    @staticmethod
    def outcome(job):
        return job.result, job.exc

    def close(self, abort: bool = False):
        pass


#: thread counts of the numerical libraries in local worker processes (unless set by the user):
#: one process per core, each single-threaded — two-thread OpenBLAS in each of two workers
#: oversubscribes the cores (measured: ~1.5× slower on the 2-core machine)
_WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@contextlib.contextmanager
def _worker_environment():
    """Set :data:`_WORKER_ENV` (where not already set) while worker processes are started:
    spawned processes inherit the environment when they start, before numpy loads."""
    added = {k: v for k, v in _WORKER_ENV.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


class _LocalPool:
    """A ``ProcessPoolExecutor`` (spawn start method) of ``workers`` single-threaded processes
    (processes start on the first submissions, with :data:`_WORKER_ENV`)."""

    def __init__(self, workers: int):
        self.workers = workers
        self.pool = self._new()
        self.info = {"engine": "local", "workers": workers, "mode": "process pool (spawn)"}

    def _new(self):
        return cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"))

    def submit(self, spec, chunk):
        with _worker_environment():
            try:
                return self.pool.submit(run_chunk, spec, chunk.law, chunk.start, chunk.stop)
            except cf.process.BrokenProcessPool:
                self.pool.shutdown(wait=False, cancel_futures=True)
                self.pool = self._new()
                return self.pool.submit(run_chunk, spec, chunk.law, chunk.start, chunk.stop)

    def wait_any(self, pending):
        done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
        return done

    def outcome(self, fut):
        exc = fut.exception()
        if isinstance(exc, cf.process.BrokenProcessPool):
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.pool = self._new()
            exc = RuntimeError(
                f"a worker process died ({exc}): out of memory, killed, or started from a script without the "
                "`if __name__ == '__main__':` guard that the spawn start method needs"
            )
        return (None, exc) if exc is not None else (fut.result(), None)

    def close(self, abort: bool = False):
        """Wait for the workers; on ``abort`` (an exception or Ctrl-C) stop them at once — the
        chunks still running are lost, the written ones stay."""
        if abort:
            terminate = getattr(self.pool, "terminate_workers", None)  # Python ≥ 3.14
            if terminate is not None:
                terminate()
            else:
                for proc in list((getattr(self.pool, "_processes", None) or {}).values()):
                    proc.terminate()
        self.pool.shutdown(wait=not abort, cancel_futures=True)


class _Dask:
    """A ``distributed.Client`` on ``scheduler`` or on a new loopback ``LocalCluster``."""

    def __init__(self, scheduler: str | None, workers: int):
        try:
            import distributed
        except ImportError:
            raise ConfigError("--engine dask needs Dask distributed: pip install 'stereovs[cluster]'") from None
        self.distributed = distributed
        self.cluster = None
        try:
            if scheduler:
                self.client = distributed.Client(scheduler, timeout="20s")
            else:
                self.cluster = distributed.LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                    dashboard_address=None, silence_logs=40,
                )
                self.client = distributed.Client(self.cluster)
        except (OSError, TimeoutError) as exc:
            if self.cluster is not None:
                self.cluster.close()
            raise ConfigError(f"--scheduler: cannot reach the Dask scheduler at {scheduler or 'a local cluster'}: {exc}") from None
        self.info = {
            "engine": "dask",
            "scheduler": scheduler or f"LocalCluster {self.client.scheduler.address}",
            "workers": len(self.client.scheduler_info().get("workers", {})),
        }
        self._n = 0

    def submit(self, spec, chunk):
        self._n += 1
        return self.client.submit(run_chunk, spec, chunk.law, chunk.start, chunk.stop, pure=False,
                                  key=f"stereovs-chunk-{chunk.law}-{chunk.start}-{chunk.stop}-{self._n}")

    def wait_any(self, pending):
        done, _ = self.distributed.wait(list(pending), return_when="FIRST_COMPLETED")
        return set(done)

    @staticmethod
    def outcome(fut):
        if fut.status == "error":
            return None, fut.exception()
        if fut.status == "cancelled":
            return None, RuntimeError("the Dask task was cancelled (worker lost?)")
        return fut.result(), None

    def close(self, abort: bool = False):
        self.client.close()  # releases the pending tasks (on abort too)
        if self.cluster is not None:
            self.cluster.close()


def _make_engine(opts: RunOptions):
    if opts.engine == "dask":
        return _Dask(opts.scheduler, opts.n_workers)
    return _InProcess() if opts.n_workers == 1 else _LocalPool(opts.n_workers)


# --- the campaign ---------------------------------------------------------------------------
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


def run_campaign(spec: CampaignSpec, out: str | Path, options: RunOptions = RunOptions(), write_report: bool = True) -> CampaignResult:
    """Run (or resume) ``spec`` into ``out``; returns the :class:`CampaignResult` and, unless
    ``write_report`` is false, writes ``summary.json``, the runs table, plots and index pages."""
    out = Path(out)
    check_starts(spec)
    _prepare_out(out, spec, options.overwrite)
    stored = stored_chunks(out, spec)
    todo = plan(spec, stored)
    resumed = sum(len(v) for v in stored.values())
    result = CampaignResult(spec, out, {}, chunks_total=resumed + len(todo), chunks_resumed=resumed)
    fp = run_fingerprint(spec)
    t0 = time.perf_counter()
    if todo:
        prog = Progress(sum(c.n for c in todo), len(todo), f"campaign {spec.name}", options.progress)
        eng = _make_engine(options)
        result.engine = dict(eng.info)
        ok = False
        try:
            pending = {eng.submit(spec, c): (c, 1) for c in todo}
            while pending:
                for fut in eng.wait_any(set(pending)):
                    chunk, attempt = pending.pop(fut)
                    cols, exc = eng.outcome(fut)
                    if exc is None:
                        write_chunk(out, chunk, cols, fp)
                        result.chunks_computed += 1
                        result.run_steps_computed += int(cols["iterations"].sum())
                        prog.update(chunk.n)
                    elif attempt <= options.retries:
                        result.retried_chunks.append({"law": chunk.law, "start": chunk.start, "stop": chunk.stop,
                                                      "attempt": attempt, "error": f"{type(exc).__name__}: {exc}"})
                        pending[eng.submit(spec, chunk)] = (chunk, attempt + 1)
                    else:
                        result.failed_chunks.append({"law": chunk.law, "start": chunk.start, "stop": chunk.stop,
                                                     "attempts": attempt, "error": f"{type(exc).__name__}: {exc}",
                                                     "traceback": _error_text(exc)})
                        prog.update(0, failed=True)
            ok = True
        finally:
            eng.close(abort=not ok)
        prog.update(0, final=True)
    else:
        result.engine = {"engine": options.engine, "workers": 0, "mode": "nothing to compute (all chunks on disk)"}
    result.elapsed_s = time.perf_counter() - t0
    result.columns = collect(spec, stored_chunks(out, spec))
    if write_report:
        from stereovs.campaign import report

        report.write_all(result)
    return result
