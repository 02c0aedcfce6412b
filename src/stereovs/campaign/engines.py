"""Where the chunks of a campaign run: in this process, on a local process pool, or on Dask.

Every engine has the same small interface: ``submit(fn, spec, chunk) -> job``,
``wait_any(jobs) -> done jobs``, ``outcome(job) -> (columns, exception)`` and
``close(abort)``. ``fn`` is the chunk function (:func:`stereovs.campaign.chunks.run_chunk`
unless a caller replaces it).

The local pool's workers never outlive the campaign: each worker asks the kernel to kill it
when its parent dies (``prctl(PR_SET_PDEATHSIG, SIGKILL)`` on Linux) and also watches its
parent's PID from a thread (every platform), so a SIGKILL of the campaign ends them too;
``close(abort=True)`` terminates and joins them.

Start method (:func:`start_method`): ``fork`` where the platform has it and this process runs
a single thread — the workers start within tens of milliseconds with everything already
imported and the campaign's scenarios already built, where a spawned worker first starts a
fresh interpreter that imports numpy and stereovs (about 0.9 s before its first chunk on the
2-core machine, the whole start-up of a campaign of a few seconds) — else ``spawn`` (a
process with other threads running is never forked: a lock held by one of them would stay
locked in the child). A forked worker restores the default SIGTERM/SIGHUP handlers (the campaign's own
handlers are inherited) and limits the numerical libraries' thread pools to one thread with
``threadpoolctl``, as :data:`WORKER_ENV` does for spawned workers.

A worker that dies (killed, out of memory) breaks the pool: the pool is started again at
most ``max_restarts`` times in all, never once per pending chunk, and the chunks it held
are resubmitted (:class:`WorkerDied`); after that every chunk still to run fails with a
clear error.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time

from stereovs.errors import ConfigError


class WorkerDied(RuntimeError):
    """A chunk lost because a worker process died (the pool broke): not the chunk's own failure,
    so it is resubmitted without using up its retry while the pool may still be restarted."""


class _Lazy:
    """A chunk to run in this process when waited for (so chunks are written one by one)."""

    def __init__(self, seq: int, fn, spec, chunk):
        self.seq, self.fn, self.spec, self.chunk = seq, fn, spec, chunk
        self.result = self.exc = None

    def run(self):
        try:
            self.result = self.fn(self.spec, self.chunk.law, self.chunk.start, self.chunk.stop)
        except Exception as exc:  # reported by the caller (retry, then failed_chunks)
            self.exc = exc


class InProcess:
    """``workers = 1``: chunks run one after the other in this process."""

    def __init__(self):
        self.info = {"engine": "local", "workers": 1, "mode": "in-process"}
        self._n = 0

    def submit(self, fn, spec, chunk):
        self._n += 1
        return _Lazy(self._n, fn, spec, chunk)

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
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
_PR_SET_PDEATHSIG = 1


@contextlib.contextmanager
def worker_environment():
    """Set :data:`WORKER_ENV` (where not already set) while worker processes are started:
    spawned processes inherit the environment when they start, before numpy loads."""
    added = {k: v for k, v in WORKER_ENV.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _watch_parent(parent_pid: int, period_s: float = 0.5) -> None:
    while True:
        time.sleep(period_s)
        if os.getppid() != parent_pid:
            os._exit(1)


def start_method() -> str:
    """``"fork"`` when the platform has it and only this thread runs, else ``"spawn"``."""
    if "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1:
        return "fork"
    return "spawn"


def worker_init(parent_pid: int, forked: bool = False) -> None:
    """Initializer of every local worker: die with the parent (PDEATHSIG on Linux, a thread
    polling the parent PID everywhere) and leave SIGINT to the parent (a Ctrl-C on the
    terminal reaches the whole process group; the parent stops the workers itself). A
    ``forked`` worker also drops the handlers it inherited from the campaign (SIGTERM and
    SIGHUP end it, as a spawned worker) and runs its BLAS single-threaded."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if forked:
        for name in ("SIGTERM", "SIGHUP"):
            if hasattr(signal, name):
                signal.signal(getattr(signal, name), signal.SIG_DFL)
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=int(WORKER_ENV["OPENBLAS_NUM_THREADS"]))
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before the line above
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="stereovs-parent-watch").start()


class LocalPool:
    """A ``ProcessPoolExecutor`` (:func:`start_method`) of ``workers`` single-threaded processes
    that die with their parent; broken pools are replaced at most ``max_restarts`` times."""

    def __init__(self, workers: int, max_restarts: int = 2):
        self.workers = workers
        self.max_restarts = max_restarts
        self.restarts = 0
        self.generation = 0
        self._gen_of: dict = {}
        self.pool = self._new()
        self.info = {"engine": "local", "workers": workers, "mode": f"process pool ({self.method})"}

    def _new(self):
        self.method = start_method()
        return cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context(self.method),
                                      initializer=worker_init, initargs=(os.getpid(), self.method == "fork"))

    def _restart(self, broken_generation: int) -> None:
        """Replace the broken pool once per break (not once per chunk it held)."""
        if broken_generation != self.generation or self.pool is None:
            return
        self._stop(self.pool)
        if self.restarts >= self.max_restarts:
            self.pool = None
            return
        self.restarts += 1
        self.generation += 1
        self.pool = self._new()

    def submit(self, fn, spec, chunk):
        if self.pool is None:
            fut: cf.Future = cf.Future()
            fut.set_exception(RuntimeError(
                f"the worker pool broke {self.restarts + 1} times (a worker process died each time); not restarted again"))
            return fut
        with worker_environment():
            try:
                fut = self.pool.submit(fn, spec, chunk.law, chunk.start, chunk.stop)
            except cf.process.BrokenProcessPool:
                self._restart(self.generation)
                return self.submit(fn, spec, chunk)
        self._gen_of[fut] = self.generation
        return fut

    def wait_any(self, pending):
        done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
        return done

    def outcome(self, fut):
        gen = self._gen_of.pop(fut, self.generation)
        exc = fut.exception()
        if isinstance(exc, cf.process.BrokenProcessPool):
            self._restart(gen)
            exc = WorkerDied(
                f"a worker process died ({exc}): out of memory, killed, or started from a script without the "
                "`if __name__ == '__main__':` guard that the spawn start method needs"
            )
        return (None, exc) if exc is not None else (fut.result(), None)

    @staticmethod
    def _stop(pool) -> None:
        """Terminate and join the workers of ``pool`` (running chunks are lost, written ones stay)."""
        procs = list((getattr(pool, "_processes", None) or {}).values())
        for proc in procs:
            with contextlib.suppress(Exception):
                proc.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            with contextlib.suppress(Exception):
                proc.join(5.0)
                if proc.is_alive():
                    proc.kill()
                    proc.join(1.0)

    def close(self, abort: bool = False):
        """Wait for the workers; on ``abort`` (an exception, Ctrl-C, SIGTERM) stop them at once."""
        if self.pool is None:
            return
        if abort:
            self._stop(self.pool)
        else:
            self.pool.shutdown(wait=True, cancel_futures=True)
        self.pool = None


class Dask:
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

    def submit(self, fn, spec, chunk):
        self._n += 1
        return self.client.submit(fn, spec, chunk.law, chunk.start, chunk.stop, pure=False,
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


def make_engine(engine: str, workers: int, scheduler: str | None = None):
    """The engine named ``engine`` (``"local"``: in this process for one worker, else a pool)."""
    if engine == "dask":
        return Dask(scheduler, workers)
    return InProcess() if workers == 1 else LocalPool(workers)
