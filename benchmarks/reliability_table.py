"""The reliability table of ``docs/reliability.md``: bad inputs tried, clear errors, faults
survived, data lost — measured, never typed.

    .venv/bin/python benchmarks/reliability_table.py            # print the table
    .venv/bin/python benchmarks/reliability_table.py --write    # and put it into docs/reliability.md

Inputs: every case of ``tests/reliability/catalogue.py`` (command lines run in-process,
library calls). Faults: real ``stereovs campaign --workers 2`` processes signalled or with a
worker killed, two campaigns into one folder, a damaged chunk, Ctrl-C on ``simulate``; after
each, the processes the command started are counted (an environment marker every descendant
inherits) and the folder is resumed in-process and compared run by run with an uninterrupted
campaign (a run is lost when its ``runs.csv`` row differs or is missing). Runs on a copy of
``src/`` (edits made meanwhile do not disturb it). Takes a few minutes on two cores.
"""

from __future__ import annotations

import argparse
import collections
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_SNAPSHOT_VAR = "STEREOVS_RELIABILITY_SNAPSHOT"


def _run_on_a_snapshot() -> None:
    """Re-run this script on a copy of ``src/`` (through PYTHONPATH, which the campaign
    subprocesses inherit): stored chunks are reused only by the same code, so a source file
    edited while the script runs must not change the code hash between a fault and its resume."""
    import shutil

    snap = Path(tempfile.mkdtemp(prefix="stereovs-reliability-"))
    shutil.copytree(ROOT / "src", snap / "src", ignore=shutil.ignore_patterns("__pycache__"))
    env = {**os.environ, _SNAPSHOT_VAR: str(snap),
           "PYTHONPATH": os.pathsep.join([str(snap / "src"), str(ROOT)] + [p for p in [os.environ.get("PYTHONPATH")] if p])}
    import subprocess

    try:
        rc = subprocess.call([sys.executable, str(Path(__file__).resolve()), *sys.argv[1:]], env=env)
    finally:
        shutil.rmtree(snap, ignore_errors=True)
    sys.exit(rc)


if __name__ == "__main__" and _SNAPSHOT_VAR not in os.environ:
    _run_on_a_snapshot()
sys.path.insert(0, str(ROOT))

from stereovs.campaign import runner, spec  # noqa: E402
from stereovs.campaign.runner import RunOptions  # noqa: E402

from tests.campaign.helpers import SMALL, toml_text  # noqa: E402
from tests.reliability import catalogue as cat  # noqa: E402
from tests.reliability import procs  # noqa: E402

DOC = ROOT / "docs" / "reliability.md"
BEGIN, END = "<!-- reliability-table:begin -->", "<!-- reliability-table:end -->"
CAMPAIGN = {**SMALL, "runs": 40, "chunk_runs": 2, "overrides": {"iterations": 60}}
#: a simulation that runs for minutes (it never settles), to be interrupted
SLOW_SIMULATE = ("fig3_4_euclidean", "--no-figures", "--set", "iterations=1000000", "--set", "gain=1e-9",
                 "--set", "stop.settle_window=100000")


def inputs(tmp: Path) -> list[dict]:
    """One row per class: tried, clear errors, accepted good input, failures."""
    rows: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    failures = []
    for i, case in enumerate(cat.command_cases()):
        outcome, text = cat.run_command(case, cat.fresh_dir(tmp, i))
        rows[case.cls.split(":")[0]][outcome] += 1
        if outcome != cat.expected(case):
            failures.append(f"{case.cls}: {case.label} → {outcome}")
    for case in cat.library_cases():
        outcome, text = cat.run_library(case)
        rows[f"library ({case.cls})"][outcome] += 1
        if outcome != cat.expected(case):
            failures.append(f"{case.cls}: {case.label} → {outcome}")
    out = [{"class": k, "tried": sum(c.values()), "clear errors": c["clear error"], "accepted good input": c["ok"],
            "tracebacks": c["traceback"], "silent or unclear": c["silent"] + c["unclear error"] + c["bad output"]}
           for k, c in rows.items()]
    return out, failures


def _rows(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").splitlines()[1:] if path.exists() else []


def _lost(out: Path, reference: list[str]) -> int:
    got = set(_rows(out / "runs.csv"))
    return sum(1 for r in reference if r not in got)


def _resume(camp_file: Path, out: Path) -> None:
    runner.run_campaign(spec.load(camp_file), out, RunOptions(workers=1, progress=False), figures=False)


def faults(tmp: Path) -> list[dict]:
    camp_file = tmp / "camp.toml"
    camp_file.write_text(toml_text(CAMPAIGN), encoding="utf-8")
    ref_out = tmp / "reference"
    runner.run_campaign(spec.load(camp_file), ref_out, RunOptions(workers=1, progress=False), figures=False)
    reference = _rows(ref_out / "runs.csv")
    results = []

    def campaign(out, workers="2", *extra):
        return procs.start(["campaign", str(camp_file), "--out", str(out), "--workers", workers, "--quiet", "--no-plots", *extra])

    def started(proc, out, n=1):
        return procs.wait_for(lambda: procs.chunks_on_disk(out) >= n and len(procs.workers_of(proc)) == 2, proc)

    def record(name, rc, want_rc, err, mark, out, resume=True):
        left = procs.wait_gone(mark)
        if resume:
            _resume(camp_file, out)
        lost = _lost(out, reference) if out is not None else 0
        ok = rc in want_rc and not left and "Traceback" not in err and lost == 0
        results.append({"fault": name, "exit": rc, "processes left": len(left), "runs lost": lost, "survived": ok})

    for i, (sig, want) in enumerate(((signal.SIGTERM, 143), (signal.SIGINT, 130), (signal.SIGHUP, 129), (signal.SIGKILL, -9))):
        out = tmp / f"sig{i}"
        proc, mark = campaign(out)
        started(proc, out)
        rc, err = procs.stop(proc, sig)
        record(f"{signal.Signals(sig).name} to `campaign --workers 2`", rc, (want,), err, mark, out)
    # one worker killed: the pool is replaced once, the campaign completes
    out = tmp / "worker"
    proc, mark = campaign(out)
    started(proc, out)
    os.kill(procs.workers_of(proc)[0], signal.SIGKILL)
    peak = 0
    while proc.poll() is None:
        peak = max(peak, len(procs.marked(mark)))
        time.sleep(0.05)
    err = proc.stderr.read().decode()
    record(f"SIGKILL of one worker (peak {peak} processes)", proc.returncode, (0,), err, mark, out, resume=False)
    # a worker killed after each restart: the restarts are bounded, the rest is reported failed (exit 1), resumed later
    out = tmp / "workers"
    proc, mark = campaign(out)
    started(proc, out)
    kills, seen = 0, set()
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < 120:
        ws = [w for w in procs.workers_of(proc) if w not in seen]
        if ws:
            seen.update(procs.workers_of(proc))
            os.kill(ws[0], signal.SIGKILL)
            kills += 1
        time.sleep(0.2)
    proc.wait()
    err = proc.stderr.read().decode()
    record(f"a worker SIGKILLed again after each pool restart ({kills} kills): chunks reported failed (exit 1), then resumed",
           proc.returncode, (0, 1), err, mark, out)
    # two campaigns into one folder
    for extra in ((), ("--overwrite",)):
        out = tmp / f"lock{len(extra)}"
        proc, mark = campaign(out, "1", "--runs", "200")  # long enough for the second to meet it running
        procs.wait_for(lambda: procs.chunks_on_disk(out) >= 1, proc)
        second, mark2 = campaign(out, "1", *extra)
        rc2 = second.wait(120)
        err2 = second.stderr.read().decode()
        proc.wait(300)
        err = proc.stderr.read().decode()
        refused = rc2 == 2 and "another campaign" in err2
        record("second campaign into the same --out" + (" with --overwrite" if extra else ""), proc.returncode if refused else -1,
               (0,), err + err2, mark, out, resume=False)
        procs.wait_gone(mark2)
    # a damaged chunk and stale temporary files are recomputed / removed
    out = tmp / "damaged"
    _resume(camp_file, out)
    victim = sorted((out / "chunks").glob("*/runs-*.npz"))[3]
    victim.write_bytes(victim.read_bytes()[:100])
    (victim.parent / ".runs-x.npz.123.tmp").write_bytes(b"partial")
    _resume(camp_file, out)
    stale = list(out.glob("**/.*.tmp"))
    results.append({"fault": "a truncated chunk file and a stale temporary file", "exit": 0, "processes left": 0,
                    "runs lost": _lost(out, reference), "survived": not stale and _lost(out, reference) == 0})
    # Ctrl-C on simulate
    out = tmp / "sim"
    proc, mark = procs.start(["simulate", *SLOW_SIMULATE, "--out", str(out)])
    procs.wait_for(lambda: out.is_dir(), proc)
    time.sleep(0.5)
    rc, err = procs.stop(proc, signal.SIGINT)
    left = procs.wait_gone(mark)
    results.append({"fault": "Ctrl-C (SIGINT) on `simulate`", "exit": rc, "processes left": len(left), "runs lost": 0,
                    "survived": rc == 130 and "Traceback" not in err and not left})
    return results


def markdown(rows: list[dict], fault_rows: list[dict], failures: list[str]) -> str:
    lines = ["| class of input | tried | clear errors | accepted good input | tracebacks | silent or unclear |",
             "|---|---:|---:|---:|---:|---:|"]
    tot = collections.Counter()
    for r in rows:
        lines.append(f"| {r['class']} | {r['tried']} | {r['clear errors']} | {r['accepted good input']} | {r['tracebacks']} | "
                     f"{r['silent or unclear']} |")
        tot.update({k: v for k, v in r.items() if k != "class"})
    lines.append(f"| **all** | **{tot['tried']}** | **{tot['clear errors']}** | **{tot['accepted good input']}** | "
                 f"**{tot['tracebacks']}** | **{tot['silent or unclear']}** |")
    lines += ["", "| fault | exit code | processes left | runs lost | survived |", "|---|---:|---:|---:|---|"]
    for f in fault_rows:
        lines.append(f"| {f['fault']} | {f['exit']} | {f['processes left']} | {f['runs lost']} | {'yes' if f['survived'] else '**no**'} |")
    n_ok = sum(f["survived"] for f in fault_rows)
    lines.append(f"| **all** | | **{sum(f['processes left'] for f in fault_rows)}** | **{sum(f['runs lost'] for f in fault_rows)}** | "
                 f"**{n_ok} of {len(fault_rows)}** |")
    if failures:
        lines += ["", "Failures:", ""] + [f"- {x}" for x in failures]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--write", action="store_true", help=f"replace the table in {DOC.relative_to(ROOT)}")
    ap.add_argument("--no-faults", action="store_true", help="inputs only (seconds instead of minutes)")
    args = ap.parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")
    with tempfile.TemporaryDirectory() as d:
        rows, failures = inputs(Path(d) / "inputs")
        fault_rows = [] if args.no_faults else faults(Path(d))
    table = markdown(rows, fault_rows, failures)
    print(table)
    if args.write:
        text = DOC.read_text(encoding="utf-8")
        a, b = text.index(BEGIN) + len(BEGIN), text.index(END)
        DOC.write_text(text[:a] + "\n" + table + "\n" + text[b:], encoding="utf-8")
        print(f"wrote {DOC}")
    return 0 if not failures and all(f["survived"] for f in fault_rows) else 1


if __name__ == "__main__":
    sys.exit(main())
