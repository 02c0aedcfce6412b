"""Campaign throughput: run-steps per second of every registered law, batched against one run
at a time, measured in the same process.

A *run-step* is one control iteration of one run (a measurement, the law, the integration);
only the steps of runs still active count (the engine keeps finished runs masked in the
batch, and that cost is charged to the batched figure).

For each law ``run()`` samples start poses with the campaign sampler (rotation 0–20° about
the object centroid, translation 0–0.05 m, noise-free, no calibration error) on the law's
scenario: ``fig3_4_euclidean`` (3 lines) for ``pbvs-euclidean``; for the others the law's own
built-in perfect-integrator scenario (its thesis configuration; noise-free and
calibration-error-free ones preferred, and noise and calibration errors are switched off
anyway), or ``fig3_4_euclidean`` (with as many of its lines as the law takes) when the law has
none. ``per_law`` says which scenario and how many lines. Then, timing only the simulation:

* ``batched`` — :func:`stereovs.sim.engine.simulate` on ``batch`` runs at once in this
  process, ``record=False`` (this process runs one BLAS thread, as each runner worker does);
* ``naive`` — the baseline: the *same* engine and law called with ``B = 1``, one run after
  the other in a Python loop over the first ``naive_runs`` runs (set-up of each call
  included, as a per-run script would pay it). ``batched_matches_naive`` checks that those
  runs end with the same status and iteration count in the batch.

``campaign_run_steps_per_s`` is the end-to-end throughput of the campaign runner
(:func:`stereovs.campaign.runner.run_campaign`, local engine, one worker process per core,
pool start-up included, best of three whole campaigns, all reported; ``--quick``: a few runs
in this process, a smoke test only) on 16,000 runs of ``pbvs-euclidean`` (the settings of
the law table below);
``naive_run_steps_per_s`` the naive loop of the same law; ``campaign_speedup_vs_naive`` their
ratio.

``law_run_steps_per_s`` is the same end-to-end runner for *every* law, on its benchmark
scenario (the one of ``per_law``), in the campaign defaults: :data:`LAW_WORKERS` = 2 worker
processes, chunks of :data:`LAW_CHUNK_RUNS` = 1,000 runs, each one lockstep batch of
B = :data:`LAW_BATCH_RUNS` = 1,000, pool start-up included, best of :data:`LAW_REPEATS` whole
campaigns. Each law runs a multiple of 8,000 runs chosen from its batched figure so that one
campaign lasts about :data:`LAW_TARGET_S` seconds (8,000–48,000 runs). Beside each runner
figure, from the same process: the law's naive loop and batched figure (``per_law``),
``runner_speedup_vs_naive``, ``runner_ratio_to_pbvs_euclidean`` (its runner figure over
``pbvs-euclidean``'s) and ``runner_efficiency`` (the runner over ``LAW_WORKERS ×`` the
one-process batched figure: 1 is a runner that costs nothing beyond the batches on each core),
and the same campaign with chunks of :data:`LAW_STREAM_CHUNK_RUNS` = 4,000 runs streamed through
the same B = 1,000 (continuous batching, ``campaign.batch_runs``: a run that finishes hands its
slot to the next run of the chunk): ``streamed_run_steps_per_s`` and ``streaming_gain``, its
ratio to the runner figure.

The ``*_per_cpu_s`` figures divide by CPU seconds instead (this process, and the pool's
workers once joined), so ``runner_cpu_efficiency`` — the runner's steps per CPU second over the
batched loop's — is the runner's own overhead even on a machine that other work shares, where
the wall-clock figures measure the share of the cores the benchmark got.

``runner_gap`` splits ``pbvs-euclidean``'s runner at B = 1,000 into its parts: the same
campaign in this process (``workers = 1``: sampling, chunk files, gathering, no pool),
2 workers with chunks of 1,000 runs (one lockstep batch each: the table's setting), of 4,000
runs streamed through B = 1,000 and of 4,000 runs in one lockstep batch (B = 4,000, for
comparison only: the minimums are stated at B = 1,000), against 2 × the batched figure.

``python benchmarks/bench_campaign.py [--quick]`` prints the JSON. No figure is asserted
anywhere.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
import time
import tomllib

import numpy as np
from threadpoolctl import threadpool_limits

from stereovs.campaign import runner, sampling, spec
from stereovs.control import registry
from stereovs.sim import engine, scenario

REFERENCE_LAW = "pbvs-euclidean"
REFERENCE_SCENARIO = "fig3_4_euclidean"
START = {"rotation_deg": [0.0, 20.0], "translation_m": [0.0, 0.05], "rotation_center": "object"}
NOISE_FREE = {"noise": {"pixel": 0.0},
              "calibration_error": {"rotation_deg": [0, 0, 0], "translation_mm": [0, 0, 0], "focal_px": [0, 0],
                                    "principal_point_px": [[0, 0], [0, 0]]}}


def _scenario_for(law: str) -> str:
    """The scenario a law is benchmarked on (see the module docstring)."""
    if law == REFERENCE_LAW:
        return REFERENCE_SCENARIO
    own = []
    for name in scenario.builtin_names():
        data = tomllib.loads((scenario.builtin_dir() / f"{name}.toml").read_text(encoding="utf-8"))
        if data.get("law") != law or data.get("robot", {}).get("model", "none") != "none":
            continue
        if data.get("measurement", {}).get("mode", "lines") != "lines":
            continue
        penalty = sum(w in name for w in ("noise", "calibration", "local_minimum"))
        own.append((penalty, name))
    return min(own)[1] if own else REFERENCE_SCENARIO


def _case(law: str):
    camp = spec.from_dict({"laws": [law], "scenario": _scenario_for(law), "start": START, **NOISE_FREE},
                          source=f"<bench {law}>", name="bench")
    case = camp.cases[0]
    return camp, case, case.scenario()


def _best(fn, repeats: int, cpu: list | None = None):
    """Best wall time of ``repeats`` calls and the last result; ``cpu`` (a list) receives the
    best CPU time of this process over the calls."""
    best, best_cpu, out = np.inf, np.inf, None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        best = min(best, time.perf_counter() - t)
        best_cpu = min(best_cpu, time.process_time() - c)
    if cpu is not None:
        cpu.append(best_cpu)
    return best, out


def _cpu_s() -> float:
    """CPU seconds of this process and of its children that ended (the pool's workers, once
    joined): a runner's cost whatever else runs on the machine."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def measure_law(law: str, batch: int, naive_runs: int, repeats: int = 1) -> dict:
    """Batched and naive run-steps per second of one law."""
    camp, case, sc = _case(law)
    st = sampling.sample_starts(sc, camp.start, case.rotation_center_m, camp.seed, np.arange(batch))
    ids = np.flatnonzero(st.found)
    T = st.T_rig_obj_initial[ids]
    engine.simulate(sc, T[:1], run_ids=ids[:1], record=False)  # warm-up (imports, caches)
    cpu_b: list = []
    t_b, res = _best(lambda: engine.simulate(sc, T, run_ids=ids, record=False), repeats, cpu_b)
    steps_b = int(res.iterations.sum())
    k = min(naive_runs, ids.size)

    def naive():
        out = []
        for i in range(k):
            out.append(engine.simulate(sc, T[i:i + 1], run_ids=ids[i:i + 1], record=False))
        return out

    t_n, singles = _best(naive, repeats)
    steps_n = int(sum(int(r.iterations.sum()) for r in singles))
    same = all(str(r.status[0]) == str(res.status[i]) and int(r.iterations[0]) == int(res.iterations[i])
               for i, r in enumerate(singles))
    b_rate = steps_b / t_b if t_b > 0 else float("nan")
    n_rate = steps_n / t_n if t_n > 0 and steps_n else float("nan")
    statuses, counts = np.unique(np.asarray(res.status).astype(str), return_counts=True)
    return {
        "scenario": _scenario_for(law),
        "lines": len(case.lines),
        "batch": int(ids.size),
        "mean_iterations": float(res.iterations.mean()) if ids.size else 0.0,
        "statuses": {str(s): int(c) for s, c in zip(statuses, counts)},
        "batched_run_steps_per_s": b_rate,
        "batched_run_steps_per_cpu_s": steps_b / cpu_b[0] if cpu_b[0] > 0 else float("nan"),
        "naive_runs": k,
        "naive_run_steps_per_s": n_rate,
        "speedup_vs_naive": b_rate / n_rate if np.isfinite(n_rate) and n_rate > 0 else None,
        "batched_matches_naive": bool(same),
    }


#: the per-law runner table: worker processes, runs per chunk, runs computed at once (B),
#: repeats, seconds per campaign, and the chunks of the streamed variant
#: (three repeats: the machine's slow phases only ever slow a campaign down, and last seconds)
LAW_WORKERS, LAW_CHUNK_RUNS, LAW_BATCH_RUNS, LAW_REPEATS, LAW_TARGET_S = 2, 1000, 1000, 3, 2.0
LAW_STREAM_CHUNK_RUNS = 4000


def measure_runner(runs: int, chunk_runs: int, workers: int | None = None, repeats: int = 1,
                   law: str = REFERENCE_LAW, batch_runs: int | None = None) -> dict:
    """End-to-end run-steps per second of the campaign runner on ``law`` (its benchmark
    scenario, :func:`_scenario_for`): the best of ``repeats`` whole campaigns (each in a new
    folder, pool start-up included), like the best-of-``repeats`` figures of the batched and
    naive loops; every repeat is reported."""
    camp = spec.from_dict({"laws": [law], "scenario": _scenario_for(law), "start": START, "runs": runs,
                           "chunk_runs": chunk_runs, "batch_runs": batch_runs or chunk_runs, **NOISE_FREE},
                          source="<bench campaign>", name="bench")
    opts = runner.RunOptions(workers=workers, progress=False)
    walls, cpus, steps, res = [], [], 0, None
    for _ in range(repeats):
        with tempfile.TemporaryDirectory(prefix="stereovs-bench-") as tmp:
            t, c = time.perf_counter(), _cpu_s()
            res = runner.run_campaign(camp, tmp, opts, write_report=False)
            walls.append(time.perf_counter() - t)
            cpus.append(_cpu_s() - c)
        if res.failed_chunks:
            raise RuntimeError(f"campaign runner: {len(res.failed_chunks)} chunk(s) failed: {res.failed_chunks[0]['error']}")
        steps = res.run_steps_computed  # the same runs every time
    wall = min(walls)
    return {"runs": runs, "chunk_runs": chunk_runs, "batch_runs": camp.batch_runs, "workers": opts.n_workers,
            "engine": res.engine.get("mode"),
            "run_steps": steps, "wall_s": wall, "repeats": repeats,
            "run_steps_per_s": steps / wall if wall > 0 else float("nan"),
            "run_steps_per_s_each": [steps / w if w > 0 else float("nan") for w in walls],
            "run_steps_per_cpu_s": steps / min(cpus) if min(cpus) > 0 else float("nan")}


def law_runs(batched_run_steps_per_s: float, mean_iterations: float) -> int:
    """Runs of a law's runner campaign: a multiple of ``LAW_WORKERS × LAW_STREAM_CHUNK_RUNS`` lasting
    about ``LAW_TARGET_S`` at the runner's ideal ``LAW_WORKERS ×`` batched speed, 1–6 chunks a worker."""
    unit = LAW_WORKERS * LAW_STREAM_CHUNK_RUNS
    if not (np.isfinite(batched_run_steps_per_s) and batched_run_steps_per_s > 0 and mean_iterations > 0):
        return unit
    runs = LAW_TARGET_S * LAW_WORKERS * batched_run_steps_per_s / mean_iterations
    return unit * int(min(6, max(1, round(runs / unit))))


def law_table(per_law: dict, quick: bool = False, reference: dict | None = None) -> tuple[dict, list[str]]:
    """``law_run_steps_per_s``: the runner of every measured law (see the module docstring);
    ``reference``: an already measured runner of ``pbvs-euclidean`` with the same settings."""
    table, notes = {}, []
    for law, d in per_law.items():
        try:
            if quick:
                r = measure_runner(16, 8, workers=1, law=law)
            elif law == REFERENCE_LAW and reference is not None:
                r = reference
            else:
                runs = law_runs(d["batched_run_steps_per_s"], d["mean_iterations"])
                r = measure_runner(runs, LAW_CHUNK_RUNS, workers=LAW_WORKERS, repeats=LAW_REPEATS, law=law,
                                   batch_runs=LAW_BATCH_RUNS)
            # the same campaign with larger chunks streamed through the same batch: what streaming adds
            strm = None if quick else measure_runner(r["runs"], LAW_STREAM_CHUNK_RUNS, workers=LAW_WORKERS,
                                                     repeats=LAW_REPEATS, law=law, batch_runs=LAW_BATCH_RUNS)
        except Exception as exc:
            notes.append(f"{law}: runner not measured ({type(exc).__name__}: {exc})")
            continue
        naive, batched = d["naive_run_steps_per_s"], d["batched_run_steps_per_s"]
        rate = r["run_steps_per_s"]
        table[law] = {
            "runner_run_steps_per_s": rate,
            "naive_run_steps_per_s": naive,
            "batched_run_steps_per_s": batched,
            "runner_speedup_vs_naive": rate / naive if naive and np.isfinite(naive) else None,
            "runner_efficiency": rate / (r["workers"] * batched) if batched and np.isfinite(batched) else None,
            # the same in CPU time (this process and its workers): the runner's own cost, whatever
            # else the machine runs; 1 − it is the CPU the runner spends beyond the batches
            "runner_run_steps_per_cpu_s": r["run_steps_per_cpu_s"],
            "runner_cpu_efficiency": r["run_steps_per_cpu_s"] / d["batched_run_steps_per_cpu_s"]
            if d.get("batched_run_steps_per_cpu_s") else None,
            "runs": r["runs"], "chunk_runs": r["chunk_runs"], "batch_runs": r["batch_runs"], "workers": r["workers"],
            "engine": r["engine"],
            "wall_s": r["wall_s"], "runner_run_steps_per_s_each": r["run_steps_per_s_each"],
            "scenario": d["scenario"], "mean_iterations": d["mean_iterations"],
            "streamed_run_steps_per_s": strm["run_steps_per_s"] if strm else None,
            "streamed_run_steps_per_s_each": strm["run_steps_per_s_each"] if strm else None,
            "streamed_chunk_runs": strm["chunk_runs"] if strm else None,
            "streaming_gain": strm["run_steps_per_s"] / rate if strm and rate > 0 else None,
        }
    ref = table.get(REFERENCE_LAW, {}).get("runner_run_steps_per_s")
    for row in table.values():
        row["runner_ratio_to_pbvs_euclidean"] = row["runner_run_steps_per_s"] / ref if ref else None
    return table, notes


def runner_gap(batched: float, quick: bool = False, batched_cpu: float | None = None) -> dict:
    """``pbvs-euclidean``'s runner in this process and with 2 workers at chunks of 1,000 and
    4,000 runs, each against ``LAW_WORKERS ×`` the batched figure ``batched`` (same process)."""
    if quick:
        return {}
    out = {"batched_run_steps_per_s": batched, "batched_run_steps_per_cpu_s": batched_cpu}
    for key, (runs, chunk, batch, workers) in {"in_process_chunk_1000": (4000, 1000, 1000, 1),
                                               "workers_2_chunk_1000": (8000, 1000, 1000, 2),
                                               "workers_2_chunk_4000_streamed_batch_1000": (8000, 4000, 1000, 2),
                                               "workers_2_chunk_4000_batch_4000": (8000, 4000, 4000, 2)}.items():
        r = measure_runner(runs, chunk, workers=workers, repeats=LAW_REPEATS, batch_runs=batch)
        out[key] = {"run_steps_per_s": r["run_steps_per_s"], "runs": runs, "chunk_runs": chunk, "batch_runs": batch,
                    "workers": workers,
                    "engine": r["engine"], "wall_s": r["wall_s"], "run_steps_per_cpu_s": r["run_steps_per_cpu_s"],
                    "ratio_to_workers_x_batched": r["run_steps_per_s"] / (workers * batched) if batched else None,
                    "cpu_ratio_to_batched": r["run_steps_per_cpu_s"] / batched_cpu if batched_cpu else None}
    return out


def run(quick: bool = False, laws: list[str] | None = None) -> dict:
    # one BLAS thread in this process too, as in each worker of the runner (engines.WORKER_ENV):
    # the batched and naive loops are then the work of one core, and their CPU time is not
    # inflated by a second BLAS thread waiting for work
    with threadpool_limits(limits=1):
        return _run(quick, laws)


def _run(quick: bool, laws: list[str] | None) -> dict:
    batch, naive_runs, repeats = (16, 1, 1) if quick else (1000, 10, 1)
    names = laws or registry.names()
    per_law, notes = {}, []
    for law in names:
        try:
            per_law[law] = measure_law(law, batch, naive_runs, repeats=repeats if law != REFERENCE_LAW else (1 if quick else 2))
        except Exception as exc:  # a law being written may not run yet: say so, keep the others
            notes.append(f"{law}: not measured ({type(exc).__name__}: {exc})")
    camp = measure_runner(32, 16, workers=1) if quick else measure_runner(16000, LAW_CHUNK_RUNS, workers=LAW_WORKERS,
                                                                          repeats=LAW_REPEATS, batch_runs=LAW_BATCH_RUNS)
    same = (not quick and camp["workers"] == LAW_WORKERS and camp["chunk_runs"] == LAW_CHUNK_RUNS
            and camp["batch_runs"] == LAW_BATCH_RUNS)
    table, table_notes = law_table(per_law, quick, reference=camp if same else None)
    notes += table_notes
    ref = per_law.get(REFERENCE_LAW, {})
    naive = ref.get("naive_run_steps_per_s", float("nan"))
    out = {
        "campaign_run_steps_per_s": camp["run_steps_per_s"],
        "naive_run_steps_per_s": naive,
        "campaign_speedup_vs_naive": camp["run_steps_per_s"] / naive if naive and np.isfinite(naive) else None,
        "batched_run_steps_per_s": ref.get("batched_run_steps_per_s"),
        "batched_speedup_vs_naive": ref.get("speedup_vs_naive"),
        "campaign_runner": camp,
        "law_run_steps_per_s": table,
        "law_runner_settings": {"workers": LAW_WORKERS, "chunk_runs": LAW_CHUNK_RUNS, "batch_runs": LAW_BATCH_RUNS,
                                "streamed_chunk_runs": LAW_STREAM_CHUNK_RUNS,
                                "repeats": LAW_REPEATS,
                                "target_s": LAW_TARGET_S, "quick": quick},
        "runner_gap": runner_gap(ref.get("batched_run_steps_per_s") or float("nan"), quick,
                                 ref.get("batched_run_steps_per_cpu_s")),
        "campaign_law": REFERENCE_LAW,
        "campaign_baseline": "naive: the same engine and law with B = 1, one run after the other in a Python loop "
                             "(per-call set-up included), same process",
        "per_law": per_law,
        "notes": notes,
        "quick": quick,
        "cpus": os.cpu_count(),
        "numpy": np.__version__,
        "python": platform.python_version(),
    }
    return out


if __name__ == "__main__":
    print(json.dumps(run(quick="--quick" in sys.argv[1:]), indent=2))
