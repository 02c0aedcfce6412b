"""The runner: same runs.csv whatever the engine, workers and chunking; a batch of one equals
its row in a batch; resume after a kill; a failing chunk retried once, then reported."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from stereovs.campaign import runner, spec
from stereovs.campaign.runner import RunOptions
from stereovs.errors import ConfigError

from .helpers import SMALL, small, toml_text

QUIET = dict(progress=False)


def _laws_part(summary_path):
    s = json.loads(summary_path.read_text())
    return s["laws"]


def test_same_results_for_any_engine_workers_and_chunking(tmp_path):
    base = small()
    a = runner.run_campaign(base, tmp_path / "a", RunOptions(workers=1, **QUIET))
    b = runner.run_campaign(spec.with_values(base, chunk_runs=5), tmp_path / "b", RunOptions(workers=2, **QUIET))
    c = runner.run_campaign(spec.with_values(base, chunk_runs=12), tmp_path / "c", RunOptions(engine="dask", workers=2, **QUIET))
    assert a.engine["mode"] == "in-process" and b.engine["mode"].startswith("process pool") and c.engine["engine"] == "dask"
    assert "127.0.0.1" in c.engine["scheduler"]
    assert (a.chunks_computed, b.chunks_computed, c.chunks_computed) == (6, 10, 4)
    csv_a = (tmp_path / "a" / "runs.csv").read_bytes()
    assert csv_a == (tmp_path / "b" / "runs.csv").read_bytes() == (tmp_path / "c" / "runs.csv").read_bytes()
    assert _laws_part(tmp_path / "a" / "summary.json") == _laws_part(tmp_path / "c" / "summary.json")
    lines = csv_a.decode().splitlines()
    assert len(lines) == 1 + 2 * 24 and lines[0].startswith("law,run,outcome,status,reached_goal")
    # the runs are real servo runs: most reach the goal from these starts
    assert sum(",converged_at_goal," in ln for ln in lines) > 24


def test_dask_engine_with_a_scheduler_address(tmp_path):
    import distributed

    c = small(runs=8, chunk_runs=4, laws=["pbvs-euclidean"])
    ref = runner.run_campaign(c, tmp_path / "ref", RunOptions(workers=1, **QUIET))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as cluster:  # a scheduler on loopback, worker threads
        addr = cluster.scheduler_address
        assert addr.startswith("tcp://127.0.0.1:")
        res = runner.run_campaign(c, tmp_path / "d", RunOptions(engine="dask", scheduler=addr, **QUIET))
    assert res.complete and res.engine["scheduler"] == addr and res.chunks_computed == 2
    assert (tmp_path / "d" / "runs.csv").read_bytes() == (tmp_path / "ref" / "runs.csv").read_bytes()
    assert ref.chunks_computed == 2


def test_a_batch_of_one_equals_its_row_in_a_batch():
    c = small(noise={"pixel": 0.5})
    for law in c.laws:
        full = runner.run_chunk(c, law, 0, 12)
        for i in (0, 5, 11):
            one = runner.run_chunk(c, law, i, i + 1)
            for k in runner.COLUMNS:
                np.testing.assert_array_equal(full[k][i:i + 1], one[k], err_msg=f"{law} run {i} column {k}")


def _file(tmp_path, **changes):
    p = tmp_path / "camp.toml"
    p.write_text(toml_text({**SMALL, **changes}), encoding="utf-8")
    return p


def test_resume_after_kill_loses_nothing(tmp_path):
    f = _file(tmp_path, runs=64, chunk_runs=4)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "stereovs", "campaign", str(f), "--out", str(out), "--workers", "1", "--quiet", "--no-plots"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    chunks = out / "chunks"
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120:
            if len(list(chunks.glob("*/runs-*.npz"))) >= 3 or proc.poll() is not None:
                break
            time.sleep(0.02)
    finally:
        proc.kill()
        proc.wait()
    on_disk = len(list(chunks.glob("*/runs-*.npz")))
    assert proc.returncode != 0, "the campaign finished before it was killed"
    assert 3 <= on_disk < 32 and not (out / "summary.json").exists()
    (chunks / "pbvs-euclidean" / "runs-00000060-00000064.npz").write_bytes(b"not a chunk")  # a damaged file is recomputed
    resumed = runner.run_campaign(spec.load(f), out, RunOptions(workers=1, **QUIET))
    assert resumed.chunks_resumed >= 3 and resumed.chunks_resumed + resumed.chunks_computed == 32
    assert not list(chunks.glob("*/.*.tmp"))
    ref = runner.run_campaign(spec.load(f, ["chunk_runs=64"]), tmp_path / "ref", RunOptions(workers=1, **QUIET))
    assert ref.chunks_computed == 2
    assert (out / "runs.csv").read_bytes() == (tmp_path / "ref" / "runs.csv").read_bytes()
    assert _laws_part(out / "summary.json") == _laws_part(tmp_path / "ref" / "summary.json")


def test_a_failing_chunk_is_retried_once(tmp_path, monkeypatch):
    c = small()
    runner.run_campaign(c, tmp_path / "ref", RunOptions(workers=1, **QUIET))
    real = runner.run_chunk
    calls = []

    def flaky(sp, law, start, stop):
        calls.append((law, start))
        if (law, start) == ("pbvs-two-lines", 8) and calls.count((law, start)) == 1:
            raise RuntimeError("transient failure")
        return real(sp, law, start, stop)

    monkeypatch.setattr(runner, "run_chunk", flaky)
    res = runner.run_campaign(c, tmp_path / "flaky", RunOptions(workers=1, **QUIET))
    assert calls.count(("pbvs-two-lines", 8)) == 2 and len(calls) == 7
    assert res.complete and len(res.retried_chunks) == 1 and "transient failure" in res.retried_chunks[0]["error"]
    assert (tmp_path / "flaky" / "runs.csv").read_bytes() == (tmp_path / "ref" / "runs.csv").read_bytes()
    s = json.loads((tmp_path / "flaky" / "summary.json").read_text())
    assert s["complete"] and s["retried_chunks"][0]["start"] == 8


def test_a_chunk_failing_twice_is_reported_then_recomputed(tmp_path, monkeypatch):
    c = small()
    real = runner.run_chunk
    calls = []

    def broken(sp, law, start, stop):
        calls.append((law, start))
        if (law, start) == ("pbvs-euclidean", 16):
            raise ValueError("law exploded")
        return real(sp, law, start, stop)

    monkeypatch.setattr(runner, "run_chunk", broken)
    out = tmp_path / "broken"
    res = runner.run_campaign(c, out, RunOptions(workers=1, **QUIET))
    assert calls.count(("pbvs-euclidean", 16)) == 2  # tried, retried once, then given up
    assert not res.complete and len(res.failed_chunks) == 1
    f = res.failed_chunks[0]
    assert (f["law"], f["start"], f["stop"], f["attempts"]) == ("pbvs-euclidean", 16, 24, 2)
    assert "ValueError: law exploded" in f["error"] and "law exploded" in f["traceback"]
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and s["failed_chunks"][0]["start"] == 16
    assert s["laws"]["pbvs-euclidean"]["runs_missing"] == 8 and s["laws"]["pbvs-euclidean"]["runs_on_disk"] == 16
    assert s["laws"]["pbvs-two-lines"]["runs_missing"] == 0
    assert "Incomplete" in (out / "index.md").read_text()
    monkeypatch.setattr(runner, "run_chunk", real)
    again = runner.run_campaign(c, out, RunOptions(workers=1, **QUIET))
    assert again.complete and again.chunks_resumed == 5 and again.chunks_computed == 1
    assert json.loads((out / "summary.json").read_text())["laws"]["pbvs-euclidean"]["runs"] == 24


def test_output_folder_of_another_campaign_and_extending_runs(tmp_path):
    out = tmp_path / "o"
    runner.run_campaign(small(runs=8), out, RunOptions(workers=1, **QUIET), write_report=False)
    with pytest.raises(ConfigError, match="holds another campaign"):
        runner.run_campaign(small(runs=8, seed=9), out, RunOptions(workers=1, **QUIET), write_report=False)
    more = runner.run_campaign(small(runs=16), out, RunOptions(workers=1, **QUIET), write_report=False)
    assert more.chunks_resumed == 2 and more.chunks_computed == 2  # runs 0–7 reused, 8–15 computed
    fresh = runner.run_campaign(small(runs=8, seed=9), out, RunOptions(workers=1, overwrite=True, **QUIET), write_report=False)
    assert fresh.chunks_resumed == 0 and fresh.chunks_computed == 2


def test_chunks_of_other_code_are_not_reused(tmp_path, monkeypatch):
    out = tmp_path / "o"
    runner.run_campaign(small(runs=8), out, RunOptions(workers=1, **QUIET), write_report=False)
    monkeypatch.setattr(runner, "code_hash", lambda spec=None: "edited-code")
    with pytest.raises(ConfigError, match="same campaign computed by other stereovs sources"):
        runner.run_campaign(small(runs=8), out, RunOptions(workers=1, **QUIET), write_report=False)
    again = runner.run_campaign(small(runs=8), out, RunOptions(workers=1, overwrite=True, **QUIET), write_report=False)
    assert again.chunks_resumed == 0 and again.chunks_computed == 2


def test_plan_cuts_missing_runs_at_chunk_multiples():
    c = small(runs=20, chunk_runs=8)
    have = {"pbvs-euclidean": [(runner.Chunk("pbvs-euclidean", 3, 10), {})], "pbvs-two-lines": []}
    todo = [(ch.law, ch.start, ch.stop) for ch in runner.plan(c, have)]
    assert todo == [("pbvs-euclidean", 0, 3), ("pbvs-euclidean", 10, 16), ("pbvs-euclidean", 16, 20),
                    ("pbvs-two-lines", 0, 8), ("pbvs-two-lines", 8, 16), ("pbvs-two-lines", 16, 20)]


def test_run_options_are_validated():
    with pytest.raises(ConfigError, match="--engine"):
        RunOptions(engine="spark")
    with pytest.raises(ConfigError, match="--workers"):
        RunOptions(workers=0)
    with pytest.raises(ConfigError, match="--scheduler"):
        RunOptions(scheduler="tcp://127.0.0.1:8786")
