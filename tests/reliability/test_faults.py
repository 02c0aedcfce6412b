"""Fault injection on `stereovs campaign --workers 2`: SIGTERM, SIGKILL of the campaign, SIGKILL
of one worker, two campaigns into one folder. Afterwards no process started by the campaign
is left (counted through a marker in their environment, which every descendant inherits —
even one reparented to PID 1), and the folder is complete or resumes to the same runs.csv as
an uninterrupted campaign: no data lost."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from stereovs.campaign import runner, spec
from stereovs.campaign.runner import RunOptions

from tests.campaign.helpers import SMALL, toml_text
from tests.reliability import procs
from tests.reliability.procs import chunks_on_disk, marked, stop, wait_for, wait_gone, workers_of

#: 2 × 16 chunks of 2 short runs: a fault always lands mid-campaign (Linux: processes are counted in /proc)
CAMPAIGN = {**SMALL, "runs": 32, "chunk_runs": 2, "overrides": {"iterations": 60}}


def start(tmp_path, out: Path, *extra: str):
    f = tmp_path / "camp.toml"
    if not f.exists():
        f.write_text(toml_text(CAMPAIGN), encoding="utf-8")
    return procs.start(["campaign", str(f), "--out", str(out), "--workers", "2", "--quiet", "--no-plots", *extra])


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """runs.csv of the same campaign, uninterrupted, in this process."""
    out = tmp_path_factory.mktemp("ref")
    batched = {**CAMPAIGN, "chunk_runs": CAMPAIGN["runs"]}  # the same runs.csv whatever the chunking, faster
    runner.run_campaign(spec.from_dict(batched, source="<ref>", name="camp"), out,
                        RunOptions(workers=1, progress=False), figures=False)
    return (out / "runs.csv").read_bytes()


def resume(tmp_path, out: Path) -> bytes:
    res = runner.run_campaign(spec.load(tmp_path / "camp.toml", [f"chunk_runs={CAMPAIGN['runs']}"]), out,
                              RunOptions(workers=1, progress=False), figures=False)
    assert res.complete and res.chunks_resumed >= 1
    assert not list(out.glob("**/.*.tmp")), "temporary files left behind"
    return (out / "runs.csv").read_bytes()


def test_faults_leave_no_process_and_lose_no_run(tmp_path, reference):
    """One folder through three faults: a worker SIGKILLed (the pool is replaced once, the
    campaign goes on), the campaign SIGTERMed (exit 143, workers joined), started again and
    SIGKILLed (its workers die with it); then resumed: the same runs.csv as without faults."""
    out = tmp_path / "out"
    # 1. SIGKILL of one worker, then SIGTERM of the campaign
    proc, mark = start(tmp_path, out)
    assert wait_for(lambda: chunks_on_disk(out) >= 1 and len(workers_of(proc)) == 2, proc), proc.stderr.read().decode()
    assert len(marked(mark)) >= 3  # the campaign, its two workers (and the resource tracker)
    before = chunks_on_disk(out)
    os.kill(workers_of(proc)[0], signal.SIGKILL)
    peak = 0
    t0 = time.monotonic()
    while proc.poll() is None and chunks_on_disk(out) < before + 3 and time.monotonic() - t0 < 60:
        peak = max(peak, len(marked(mark)))
        time.sleep(0.05)
    assert proc.poll() is None, "the campaign ended before the SIGTERM"
    # the campaign, its resource tracker and two workers; while a broken pool is replaced its
    # dying workers may overlap the new ones — never a pool per pending chunk (32 here)
    assert peak <= 6, peak
    rc, err = stop(proc, signal.SIGTERM)
    assert rc == 128 + signal.SIGTERM, err
    assert "stopped by SIGTERM" in err and "Traceback" not in err, err
    assert wait_gone(mark) == [], "processes of the campaign outlived its SIGTERM"
    # 2. started again, SIGKILLed
    done = chunks_on_disk(out)
    proc, mark = start(tmp_path, out)
    assert wait_for(lambda: chunks_on_disk(out) > done and len(workers_of(proc)) == 2, proc), proc.stderr.read().decode()
    rc, err = stop(proc, signal.SIGKILL)
    assert rc == -signal.SIGKILL
    assert wait_gone(mark) == [], "processes of the campaign outlived its SIGKILL"
    assert not (out / "summary.json").exists()
    # 3. resumed: nothing lost, nothing left over
    assert resume(tmp_path, out) == reference


def test_a_second_campaign_into_a_locked_folder_fails_at_once(tmp_path, capsys):
    from stereovs.campaign.folder import FolderLock
    from stereovs.cli.main import main

    out = tmp_path / "out"
    out.mkdir()
    (tmp_path / "camp.toml").write_text(toml_text(CAMPAIGN), encoding="utf-8")
    with FolderLock(out):  # as a running campaign holds it
        for extra in ([], ["--overwrite"]):
            t0 = time.monotonic()
            rc = main(["campaign", str(tmp_path / "camp.toml"), "--out", str(out), "--workers", "1", "--quiet", "--no-plots", *extra])
            err = capsys.readouterr().err
            assert rc == 2 and time.monotonic() - t0 < 30
            assert f"{out}: another campaign (PID {os.getpid()}) is running into this folder" in err
            assert not (out / "chunks").exists() and not (out / "runs.csv").exists()
    rc = main(["campaign", str(tmp_path / "camp.toml"), "--out", str(out), "--workers", "1", "--quiet", "--no-plots", "--runs", "4"])
    assert rc == 0 and (out / "runs.csv").exists()


def test_ctrl_c_on_simulate_is_one_line_and_exit_130(tmp_path):
    out = tmp_path / "sim"
    proc, mark = procs.start(["simulate", "fig3_4_euclidean", "--no-figures", "--out", str(out), "--set", "iterations=1000000",
                              "--set", "gain=1e-9", "--set", "stop.settle_window=100000"])
    assert wait_for(lambda: out.is_dir(), proc), proc.stderr.read().decode()  # --out is created before the run
    time.sleep(0.3)
    rc, err = stop(proc, signal.SIGINT)
    assert rc == 130, err
    assert err.strip() == "stereovs: interrupted"
    assert wait_gone(mark) == []
