"""Compare two sets of campaign results run by run: the check that a speed-up changed no result.

``python benchmarks/compare_campaigns.py OLD NEW [--rtol 1e-9] [--noise P1 P2 …] [--factor 10]``
where ``OLD`` and ``NEW`` are folders holding one sub-folder per campaign (each with the
``runs.csv`` that ``stereovs campaign NAME --out OLD/NAME`` writes), or two campaign folders.

For every campaign present in both, the rows are paired by ``(law, run)`` and:

* the discrete columns (``outcome``, ``status``, ``reached_goal``, ``iterations``,
  ``attempts``) must be equal;
* every numeric column (start pose, initial and final errors, ``final_task_norm``,
  ``path_length_m``) must agree to ``rtol`` relative: ``|new - old| <= rtol * |old|``
  (``NaN`` only against ``NaN``).

Without ``--noise`` that is all: bit-for-bit arithmetic passes, any other fails (a converged
run's final errors are about 1e-10 m and 1e-8°, so the rounding of one changed product already
moves them by more than 1e-9 relative).

``--noise P1 P2 …``: the same campaigns run by the OLD code with every law's screw perturbed
by a few ulps (``benchmarks/noise_floor.py``: a uniform scale ``1 + k·eps`` or random
per-component scales, one probe per folder): the old code's own numerical noise floor.
Then a run whose discrete columns flip under such a perturbation is *sensitive* (it sits on a
stop-rule threshold; which side it lands on is rounding) and its discrete columns are not
compared (they are counted and listed); and a numeric column passes when
``|new - old| <= rtol * |old|`` or ``|new - old| <= factor * E``, with ``E`` the largest
``|perturbed - old|`` of that column and law over the sensitive-free runs of every perturbed
folder (the noise envelope; ``factor`` default 10).

Prints one line per campaign and law (runs compared, differing discrete values, sensitive
runs, the largest relative difference of each final-error column and its ratio to the
envelope) and a JSON summary; exits 1 when anything differs, 2 on unusable input. Used to
close issue 16 (every law faster, results unchanged).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

DISCRETE = ("outcome", "status", "reached_goal", "iterations", "attempts")
KEY = ("law", "run")


def _read(path: Path) -> dict[tuple[str, str], dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no runs")
    return {(r["law"], r["run"]): r for r in rows}


def _abs(old: str, new: str) -> float:
    """Absolute difference of two numeric cells (0 for the same text or two NaN; inf for NaN against a number)."""
    if old == new:
        return 0.0
    a, b = float(old), float(new)
    if math.isnan(a) or math.isnan(b):
        return 0.0 if math.isnan(a) and math.isnan(b) else math.inf
    return abs(b - a)


def _rel(old: str, new: str) -> float:
    """:func:`_abs` relative to ``|old|`` (inf against an old value of 0 or an infinite difference)."""
    d = _abs(old, new)
    if d == 0.0 or math.isinf(d):
        return d
    a = abs(float(old))
    return d / a if a != 0 else math.inf


def noise_floor(old: dict, perturbed: list[dict]) -> tuple[set, dict]:
    """``(sensitive runs, envelope)`` of the old results against its ulp-perturbed runs:
    the ``(law, run)`` keys whose discrete columns flip in any perturbed set, and per
    ``(law, column)`` the largest absolute difference over the other runs."""
    sensitive: set = set()
    for p in perturbed:
        for key, ra in old.items():
            rb = p.get(key)
            if rb is None or any(ra.get(c) != rb.get(c) for c in DISCRETE):
                sensitive.add(key)
    env: dict = {}
    numeric = [c for c in next(iter(old.values())) if c not in DISCRETE + KEY]
    for p in perturbed:
        for key, ra in old.items():
            if key in sensitive:
                continue
            rb = p[key]
            for c in numeric:
                d = _abs(ra[c], rb[c])
                if d > env.get((key[0], c), 0.0):
                    env[(key[0], c)] = d
    return sensitive, env


def compare(old: Path, new: Path, rtol: float, noise: list[Path] = (), factor: float = 10.0) -> dict:
    """Differences between two ``runs.csv`` files, per law (see the module doc)."""
    a, b = _read(old), _read(new)
    if set(a) != set(b):
        only = sorted(set(a) ^ set(b))[:5]
        return {"error": f"different runs in {old} and {new}, e.g. {only}"}
    sensitive, env = noise_floor(a, [_read(p) for p in noise]) if noise else (set(), {})
    laws: dict[str, dict] = {}
    numeric = [c for c in next(iter(a.values())) if c not in DISCRETE + KEY]
    for key, ra in a.items():
        rb = b[key]
        d = laws.setdefault(key[0], {"runs": 0, "discrete_differences": 0, "sensitive_runs": 0,
                                     "sensitive_differing": [], "worst_rel": {}, "worst_over_envelope": {},
                                     "failing": []})
        d["runs"] += 1
        bad = [c for c in DISCRETE if ra.get(c) != rb.get(c)]
        if key in sensitive:
            d["sensitive_runs"] += 1
            if bad:
                d["sensitive_differing"].append({"run": key[1], **{c: [ra.get(c), rb.get(c)] for c in bad}})
            continue
        if bad:
            d["discrete_differences"] += 1
            if len(d["failing"]) < 3:
                d["failing"].append({"run": key[1], **{c: [ra.get(c), rb.get(c)] for c in bad}})
        for c in numeric:
            r = _rel(ra[c], rb[c])
            if r > d["worst_rel"].get(c, 0.0):
                d["worst_rel"][c] = r
            if noise and r > rtol:
                e = env.get((key[0], c), 0.0)
                q = _abs(ra[c], rb[c]) / e if e > 0 else math.inf
                if q > d["worst_over_envelope"].get(c, 0.0):
                    d["worst_over_envelope"][c] = q
    for d in laws.values():
        within = (all(v <= factor for v in d["worst_over_envelope"].values()) if noise
                  else all(v <= rtol for v in d["worst_rel"].values()))
        d["ok"] = d["discrete_differences"] == 0 and within
    return {"laws": laws, "noise_folders": [str(p) for p in noise], "factor": factor if noise else None}


def _pairs(old: Path, new: Path) -> list[tuple[str, Path, Path]]:
    if (old / "runs.csv").is_file() and (new / "runs.csv").is_file():
        return [(old.name, old / "runs.csv", new / "runs.csv")]
    names = sorted(p.parent.name for p in old.glob("*/runs.csv"))
    return [(n, old / n / "runs.csv", new / n / "runs.csv") for n in names if (new / n / "runs.csv").is_file()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--rtol", type=float, default=1e-9)
    ap.add_argument("--noise", type=Path, nargs="+", default=[],
                    help="folders of the OLD code's campaigns with an ulp-perturbed screw (the noise floor)")
    ap.add_argument("--factor", type=float, default=10.0, help="allowed multiple of the noise envelope")
    ns = ap.parse_args(argv)
    for p in (ns.old, ns.new, *ns.noise):
        if not p.is_dir():
            print(f"compare_campaigns: {p}: not a folder", file=sys.stderr)
            return 2
    pairs = _pairs(ns.old, ns.new)
    if not pairs:
        print(f"compare_campaigns: no campaign with a runs.csv in both {ns.old} and {ns.new}", file=sys.stderr)
        return 2
    out, ok = {}, True
    for name, a, b in pairs:
        noise = []
        for p in ns.noise:
            f = p / "runs.csv" if (p / "runs.csv").is_file() and len(pairs) == 1 else p / name / "runs.csv"
            if not f.is_file():
                print(f"compare_campaigns: {f}: missing (every --noise folder needs campaign {name})", file=sys.stderr)
                return 2
            noise.append(f)
        try:
            res = compare(a, b, ns.rtol, noise, ns.factor)
        except (OSError, ValueError, KeyError) as exc:
            print(f"compare_campaigns: {exc}", file=sys.stderr)
            return 2
        out[name] = res
        if "error" in res:
            ok = False
            print(f"{name}: {res['error']}")
            continue
        for law, d in sorted(res["laws"].items()):
            ok &= d["ok"]
            fin = {c: v for c, v in d["worst_rel"].items() if c.startswith("final_")}
            worst = ", ".join(f"{c} {v:.1e}" for c, v in sorted(fin.items()) if v > 0) or "final errors identical"
            if ns.noise:
                env = {c: v for c, v in d["worst_over_envelope"].items()}
                worst += "; ≤ envelope ×" + (f"{max(env.values()):.2g}" if env else "0")
                worst += f"; {d['sensitive_runs']} sensitive ({len(d['sensitive_differing'])} differ)"
            print(f"{name:<42} {law:<20} {d['runs']:>5} runs  {d['discrete_differences']} discrete differences  "
                  f"{worst}  {'ok' if d['ok'] else 'DIFFERENT'}")
    print(json.dumps({"rtol": ns.rtol, "identical_within_rtol": bool(ok) if not ns.noise else None,
                      "within_noise_floor": bool(ok) if ns.noise else None, "campaigns": out}, default=float))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
