"""The local pool's start method: forked workers when the campaign process runs one thread
(spawned otherwise), each with one BLAS thread, the default SIGTERM handler and the parent
watch; the results the same bits as in the campaign process. The forked pool is checked in a
fresh interpreter (the test process may run threads of other tests)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

from stereovs.campaign import engines

SCRIPT = r'''
import json, os, signal, sys, tempfile, threading
import numpy as np
from stereovs.campaign import engines, runner, spec
from stereovs.campaign.chunks import Chunk, run_chunk
from stereovs.campaign.runner import RunOptions
sys.path.insert(0, sys.argv[1])
from tests.campaign.test_engines import worker_facts
from tests.campaign.helpers import small

if __name__ == "__main__":
    out = {"method": engines.start_method()}
    signal.signal(signal.SIGTERM, lambda *a: None)  # as the campaign's own handler
    pool = engines.LocalPool(2)
    out["mode"] = pool.info["mode"]
    jobs = [pool.submit(worker_facts, None, Chunk("x", i, i + 1)) for i in range(4)]
    out["facts"] = [pool.outcome(j)[0] for j in jobs]
    pool.close()
    out["pid"] = os.getpid()
    c = small(runs=16, chunk_runs=8, laws=["pbvs-euclidean"])
    ref = run_chunk(c, "pbvs-euclidean", 0, 16)
    with tempfile.TemporaryDirectory() as tmp:
        res = runner.run_campaign(c, tmp, RunOptions(workers=2, progress=False), write_report=False)
    got = res.columns["pbvs-euclidean"]
    out["campaign_mode"] = res.engine["mode"]
    out["chunks"] = res.chunks_computed
    out["same_bits"] = [k for k, v in ref.items()
                        if not np.array_equal(got[k], v, equal_nan=v.dtype.kind == "f")]
    out["threads_after"] = threading.active_count()
    print(json.dumps(out))
'''


def worker_facts(spec, law, start, stop):
    """What a worker sees (run in the pool in place of a chunk)."""
    from threadpoolctl import threadpool_info

    blas = [p["num_threads"] for p in threadpool_info() if p.get("user_api") == "blas"]
    return {"pid": os.getpid(), "ppid": os.getppid(), "blas_threads": blas,
            "sigterm_default": signal.getsignal(signal.SIGTERM) == signal.SIG_DFL,
            "sigint_ignored": signal.getsignal(signal.SIGINT) == signal.SIG_IGN,
            "watch": any(t.name == "stereovs-parent-watch" for t in threading.enumerate())}


def test_start_method_is_spawn_while_another_thread_runs():
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()
    try:
        assert engines.start_method() == "spawn"
    finally:
        stop.set()
        t.join()


def test_forked_workers_single_threaded_default_sigterm_and_the_same_bits(tmp_path):
    root = Path(__file__).resolve().parents[2]
    script = tmp_path / "pool.py"
    script.write_text(SCRIPT, encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if k not in engines.WORKER_ENV}  # BLAS with its default threads
    proc = subprocess.run([sys.executable, str(script), str(root)], capture_output=True, text=True, timeout=300,
                          env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["method"] == "fork" and out["mode"] == out["campaign_mode"] == "process pool (fork)"
    facts = out["facts"]
    assert {f["ppid"] for f in facts} == {out["pid"]} and len({f["pid"] for f in facts}) <= 2
    for f in facts:
        assert f["blas_threads"] and all(n == 1 for n in f["blas_threads"]), f
        assert f["sigterm_default"] and f["sigint_ignored"] and f["watch"], f
    assert out["chunks"] == 2 and out["same_bits"] == []
    assert out["threads_after"] == 1  # the progress bar started no monitor thread
