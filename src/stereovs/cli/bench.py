"""``stereovs bench``: every benchmark of the project, gathered into one JSON object.

The benchmarks live in the source tree's ``benchmarks/`` folder (``bench_<name>.py``, each
with ``run() -> dict``); they are found next to the installed sources (editable install) or
in ``./benchmarks``, or in ``--benchmarks DIR``. Each figure comes with the baseline it was
measured against in the same run (see each module's docstring). The keys other tools read
are copied to the top level (``null`` with a note when their benchmark is missing or
failed); each benchmark's full result is under ``benchmarks.<name>``.
"""

from __future__ import annotations

import importlib.util
import inspect
import json
import os
import platform
import sys
import time
from pathlib import Path

from stereovs import jsonio
from stereovs.errors import ConfigError

#: top-level keys → the benchmark that provides them
WELL_KNOWN = {
    "campaign_run_steps_per_s": "campaign",
    "naive_run_steps_per_s": "campaign",
    "law_run_steps_per_s": "campaign",  # a table: law → runner, naive loop and ratios
    "geometry_lines_per_s": "geometry",
    "geometry_loop_lines_per_s": "geometry",
    "vision_track_update_ms_median": "vision",
    "vision_track_update_ms_p99": "vision",
    "vision_detect_ms_median": "vision",
    "stereo_match_motorcycle_lines": "stereo_match",
    "stereo_match_motorcycle_median_rel_depth_error": "stereo_match",
    "stereo_match_ms_ratio_to_lbd_mutual_best": "stereo_match",
    "stream_track_ms_median": "stream",
    "stream_track_ms_p99": "stream",
    "stream_fps": "stream",
    "visibility_run_steps_per_s": "laws",
    "visibility_plain_run_steps_per_s": "laws",
    "visibility_throughput_ratio": "laws",
}
#: keyword arguments of ``run()`` for ``--quick`` (only those the function accepts are passed)
QUICK = {
    "geometry": {"n": 5000, "n_loop": 500, "repeats": 1},
    "robot": {"n_steps": 100, "batch": 50},
    "vision": {"seeds": 1, "updates": 20},
    "campaign": {"quick": True},
    "laws": {"quick": True},
    "stereo_match": {"repeats": 1},
    "stream": {"frames": 20, "accuracy_table": False},
}
ORDER = ("geometry", "robot", "vision", "stream", "campaign")


def register(sub) -> None:
    p = sub.add_parser("bench", help="run every benchmark and print the figures (with their baselines)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="tiny sizes: a smoke test of the benchmarks (figures not meaningful)")
    p.add_argument("--only", nargs="+", default=None, metavar="NAME", help="run only these benchmarks (e.g. campaign geometry)")
    p.add_argument("--benchmarks", default=None, metavar="DIR", help="folder of the bench_*.py modules")
    p.add_argument("--out", default=None, metavar="FILE", help="also write the JSON to FILE")
    p.set_defaults(func=run_bench)


def find_benchmarks_dir(given: str | None = None) -> Path | None:
    if given is not None:
        d = Path(given)
        if not d.is_dir():
            raise ConfigError(f"--benchmarks: not a folder: {given}")
        return d
    import stereovs

    for d in (Path(stereovs.__file__).resolve().parents[2] / "benchmarks", Path.cwd() / "benchmarks"):
        if d.is_dir() and any(d.glob("bench_*.py")):
            return d
    return None


def _load(path: Path):
    name = f"stereovs_bench_{path.stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _kwargs(fn, wanted: dict) -> dict:
    params = inspect.signature(fn).parameters
    return {k: v for k, v in wanted.items() if k in params}


def gather(quick: bool = False, only: list[str] | None = None, folder: str | None = None, log=None) -> dict:
    """Run the benchmarks; returns the combined object (never raises for a failing benchmark)."""
    d = find_benchmarks_dir(folder)
    notes: list[str] = []
    results: dict[str, dict] = {}
    timings: dict[str, float] = {}
    available = {p.stem[len("bench_"):]: p for p in sorted(d.glob("bench_*.py"))} if d else {}
    if d is None:
        notes.append("no benchmarks/ folder found (it ships with the source tree, not the wheel); use --benchmarks DIR")
    names = [n for n in ORDER if n in available] + sorted(set(available) - set(ORDER))
    if only:
        unknown = sorted(set(only) - set(available) - set(WELL_KNOWN.values()))
        if unknown:
            raise ConfigError(f"--only: unknown benchmark(s) {unknown}; available: {', '.join(names) or 'none'}")
        names = [n for n in names if n in only]
    for want in sorted(set(WELL_KNOWN.values()) - set(available)):
        if only is None or want in only:
            notes.append(f"benchmark {want!r} is not there yet (no benchmarks/bench_{want}.py): its keys are null")
    for name in names:
        if log:
            log(f"bench: {name} …")
        t = time.perf_counter()
        try:
            mod = _load(available[name])
            fn = mod.run
            res = fn(**_kwargs(fn, QUICK.get(name, {}) if quick else {}))
            if not isinstance(res, dict):
                raise TypeError(f"run() returned {type(res).__name__}, not a dict")
            results[name] = res
        except Exception as exc:  # one broken benchmark must not hide the others
            notes.append(f"benchmark {name!r} failed: {type(exc).__name__}: {exc}")
        timings[name] = time.perf_counter() - t
    out: dict = {}
    for key, src in WELL_KNOWN.items():
        val = results.get(src, {}).get(key)
        out[key] = val
        if val is None and src in results:
            notes.append(f"benchmark {src!r} did not report {key!r}")
    out.update({
        "quick": quick,
        "benchmarks": results,
        "seconds": timings,
        "notes": notes,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
    })
    return jsonio.clean(json.loads(json.dumps(out, default=_plain)))  # strict JSON: NaN/inf → null


def _plain(o):
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:
        pass
    return str(o)


def _human(res: dict) -> str:
    lines = []
    for key in WELL_KNOWN:
        val = res.get(key)
        if isinstance(val, dict):
            lines.append(f"{key:<34} (table below, {len(val)} laws)")
            continue
        lines.append(f"{key:<34} {'—' if val is None else f'{val:,.4g}'}")
    for name, r in res["benchmarks"].items():
        lines.append(f"\n[{name}] ({res['seconds'].get(name, 0):.1f} s)")
        for k, v in r.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                lines.append(f"  {k:<44} {v:,.4g}")
            elif isinstance(v, (str, bool)):
                lines.append(f"  {k:<44} {v}")
        if name == "campaign" and "per_law" in r:
            lines.append(f"  {'law':<18} {'batched steps/s':>16} {'naive steps/s':>14} {'ratio':>7}  scenario (lines)")
            for law, d in r["per_law"].items():
                ratio = d.get("speedup_vs_naive")
                lines.append(f"  {law:<18} {d['batched_run_steps_per_s']:>16,.0f} {d['naive_run_steps_per_s']:>14,.0f} "
                             f"{'—' if ratio is None else f'{ratio:7.1f}'}  {d['scenario']} ({d['lines']})")
        if name == "campaign" and r.get("law_run_steps_per_s"):
            lines.append(_law_table(r["law_run_steps_per_s"]))
    for n in res["notes"]:
        lines.append(f"note: {n}")
    return "\n".join(lines)


def _num(v, fmt: str) -> str:
    """``v`` in ``fmt`` (a width first, e.g. ``"12.2f"``), or a dash as wide when unknown."""
    if v is None:
        return "—".rjust(int(fmt.split(",")[0].split(".")[0]))
    return format(v, fmt)


def _law_table(table: dict) -> str:
    """The per-law runner table (``law_run_steps_per_s``) as text."""
    head = (f"  {'law (runner)':<18} {'runner steps/s':>15} {'naive steps/s':>14} {'×naive':>7} "
            f"{'×pbvs-eucl.':>11} {'÷(W×batched)':>12} {'CPU ÷batched':>12} {'runs':>6} {'W':>2} {'chunk':>5} {'B':>5}")
    rows = [head]
    for law, d in table.items():
        rows.append(f"  {law:<18} {_num(d.get('runner_run_steps_per_s'), '15,.0f')} "
                    f"{_num(d.get('naive_run_steps_per_s'), '14,.0f')} {_num(d.get('runner_speedup_vs_naive'), '7.1f')} "
                    f"{_num(d.get('runner_ratio_to_pbvs_euclidean'), '11.2f')} {_num(d.get('runner_efficiency'), '12.2f')} "
                    f"{_num(d.get('runner_cpu_efficiency'), '12.2f')} "
                    f"{d.get('runs', 0):>6} {d.get('workers', 0):>2} {d.get('chunk_runs', 0):>5} "
                    f"{d.get('batch_runs', d.get('chunk_runs', 0)):>5}")
    return "\n".join(rows)


def run_bench(args) -> int:
    if args.out:  # checked before the benchmarks run
        from stereovs.cli import outdir

        target = outdir.check_file(args.out, "--out")
    res = gather(quick=args.quick, only=args.only, folder=args.benchmarks,
                 log=None if args.json else (lambda m: print(m, file=sys.stderr)))
    text = jsonio.dumps(res, indent=2)
    if args.out:
        outdir.write_text(target, text + "\n")
    print(text if args.json else _human(res))
    return 0
