"""Throughput of the laws beyond the thesis and of the visibility layer, against the plain law
in the same process (``docs/laws/visibility.md``).

A *run-step* is one control iteration of one run (measurement, law, layer, integration) of a
run still active. For each case the same ``runs`` start poses are drawn with the campaign
sampler from the ranges of ``plucker_robust_visibility_triangle`` (the triangle at a frontal
goal, rotation 10–45° about its centroid, translation 0–0.35 m, 600×400 images, noise-free) and
simulated through the campaign runner (:func:`stereovs.campaign.runner.run_campaign`, local
engine, ``workers = 1``: chunks of ``chunk_runs`` runs in this process, so the plain and the
layered law are timed in the same process; the cases are interleaved, best of ``repeats``
rounds, every round reported in ``run_steps_per_s_each``):

* ``pbvs-plucker-global`` and ``pbvs-euclidean``, each plain and with ``[visibility] enabled``.

The runner's figure includes the rejection sampling of the starts (the same for both variants);
``engine`` repeats the comparison on the batched engine alone (one batch of the same starts).

``visibility_run_steps_per_s`` is ``pbvs-plucker-global`` with the layer,
``visibility_plain_run_steps_per_s`` the same law without it, ``visibility_throughput_ratio``
their ratio. The runs with the layer are not the same steps as without (the layer changes the
paths and fewer runs are lost), so each figure counts its own run-steps. ``python
benchmarks/bench_laws.py [--quick]`` prints the JSON. No figure is asserted anywhere.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
import time

import numpy as np

from stereovs.campaign import runner, spec

START = {"rotation_deg": [10.0, 45.0], "axis": "sphere", "rotation_center": "object", "translation_m": [0.0, 0.35]}
SCENARIO = "triangle_plucker_global"
CASES = (
    ("pbvs-plucker-global", False), ("pbvs-plucker-global", True),
    ("pbvs-euclidean", False), ("pbvs-euclidean", True),
)


def measure(law: str, layer: bool, runs: int, chunk_runs: int, repeats: int) -> dict:
    """Run-steps per second of one law (plain or with the layer) through the campaign runner in this process."""
    over = {"iterations": 400}
    if layer:
        over["visibility"] = {"enabled": True}
    camp = spec.from_dict({"laws": [law], "scenario": SCENARIO, "start": START, "runs": runs, "seed": 13,
                           "chunk_runs": chunk_runs, "overrides": over}, source="<bench laws>", name="bench_laws")
    opts = runner.RunOptions(workers=1, progress=False)
    walls, steps, res = [], 0, None
    for _ in range(repeats):
        with tempfile.TemporaryDirectory(prefix="stereovs-bench-laws-") as tmp:
            t = time.perf_counter()
            res = runner.run_campaign(camp, tmp, opts, write_report=False)
            walls.append(time.perf_counter() - t)
        if res.failed_chunks:
            raise RuntimeError(f"{law}: {len(res.failed_chunks)} chunk(s) failed: {res.failed_chunks[0]['error']}")
        steps = res.run_steps_computed
    wall = min(walls)
    oc, counts = np.unique(np.asarray(res.columns[law]["outcome"]).astype(str), return_counts=True)
    return {"law": law, "visibility": layer, "runs": runs, "chunk_runs": chunk_runs, "run_steps": int(steps),
            "wall_s": wall, "run_steps_per_s": steps / wall if wall > 0 else float("nan"),
            "run_steps_per_s_each": [steps / w if w > 0 else float("nan") for w in walls],
            "outcomes": {str(o): int(c) for o, c in zip(oc, counts)}}


def measure_engine(law: str, layer: bool, runs: int, repeats: int) -> dict:
    """Run-steps per second of one batch of ``runs`` runs in :func:`stereovs.sim.engine.simulate` (no sampling)."""
    from stereovs.campaign import sampling
    from stereovs.sim import engine

    over = {"iterations": 400}
    if layer:
        over["visibility"] = {"enabled": True}
    camp = spec.from_dict({"laws": [law], "scenario": SCENARIO, "start": START, "runs": runs, "seed": 13,
                           "overrides": over}, source="<bench laws>", name="bench_laws")
    case = camp.cases[0]
    sc = case.scenario()
    st = sampling.sample_starts(sc, camp.start, case.rotation_center_m, camp.seed, np.arange(runs))
    ids = np.flatnonzero(st.found)
    T = st.T_rig_obj_initial[ids]
    best, steps = np.inf, 0
    for _ in range(repeats):
        t = time.perf_counter()
        res = engine.simulate(sc, T, run_ids=ids, record=False)
        best = min(best, time.perf_counter() - t)
        steps = int(res.iterations.sum())
    return {"law": law, "visibility": layer, "batch": int(ids.size), "run_steps": steps, "wall_s": best,
            "run_steps_per_s": steps / best if best > 0 else float("nan")}


def run(quick: bool = False) -> dict:
    runs, chunk, repeats = (16, 16, 1) if quick else (2000, 1000, 3)
    # the cases interleaved, best of `repeats` rounds each: the machine's speed drifts from minute to minute
    cases, eng = {}, {}
    for _ in range(repeats):
        for law, layer in CASES:
            key = f"{law}{' + visibility' if layer else ''}"
            for store, fn in ((cases, lambda: measure(law, layer, runs, chunk, 1)),
                              (eng, lambda: measure_engine(law, layer, min(runs, 1000), 1))):
                new = fn()
                old = store.get(key)
                each = (old["run_steps_per_s_each"] if old else []) + [new["run_steps_per_s"]]
                store[key] = new if old is None or new["run_steps_per_s"] > old["run_steps_per_s"] else old
                store[key]["run_steps_per_s_each"] = each
    e_on = eng["pbvs-plucker-global + visibility"]["run_steps_per_s"]
    e_off = eng["pbvs-plucker-global"]["run_steps_per_s"]
    g_on = cases["pbvs-plucker-global + visibility"]["run_steps_per_s"]
    g_off = cases["pbvs-plucker-global"]["run_steps_per_s"]
    return {
        "visibility_run_steps_per_s": g_on,
        "visibility_plain_run_steps_per_s": g_off,
        "visibility_throughput_ratio": g_on / g_off if g_off else None,
        "engine_visibility_run_steps_per_s": e_on,
        "engine_plain_run_steps_per_s": e_off,
        "engine_throughput_ratio": e_on / e_off if e_off else None,
        "cases": cases,
        "engine": eng,
        "baseline": "the same law without [visibility], same starts, same runner, same process",
        "quick": quick,
        "cpus": os.cpu_count(),
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


if __name__ == "__main__":
    print(json.dumps(run(quick="--quick" in sys.argv[1:]), indent=2))
