"""Compare two sets of campaign results run by run: the check that a speed-up changed no result.

``python benchmarks/compare_campaigns.py OLD NEW [--rtol 1e-9]`` where ``OLD`` and ``NEW`` are
folders holding one sub-folder per campaign (each with the ``runs.csv`` that
``stereovs campaign NAME --out OLD/NAME`` writes), or two campaign folders themselves.

For every campaign present in both, the rows are paired by ``(law, run)`` and:

* the discrete columns (``outcome``, ``status``, ``reached_goal``, ``iterations``,
  ``attempts``) must be equal;
* every numeric column (start pose, initial and final errors, ``final_task_norm``,
  ``path_length_m``) must agree to ``rtol`` relative: ``|new - old| <= rtol * |old|``
  (``NaN`` only against ``NaN``).

Prints one line per campaign and law (runs compared, differing discrete values, the largest
relative difference of each final-error column) and a JSON summary; exits 1 when anything
differs, 2 on unusable input. Used to close issue 16 (every law faster, results unchanged).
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


def _rel(old: str, new: str) -> float:
    """Relative difference of two numeric cells (0 when both are the same text or both NaN)."""
    if old == new:
        return 0.0
    a, b = float(old), float(new)
    if math.isnan(a) or math.isnan(b):
        return 0.0 if math.isnan(a) and math.isnan(b) else math.inf
    if a == b:
        return 0.0
    return abs(b - a) / abs(a) if a != 0 else math.inf


def compare(old: Path, new: Path, rtol: float) -> dict:
    """Differences between two ``runs.csv`` files, per law."""
    a, b = _read(old), _read(new)
    if set(a) != set(b):
        only = sorted(set(a) ^ set(b))[:5]
        return {"error": f"different runs in {old} and {new}, e.g. {only}"}
    laws: dict[str, dict] = {}
    numeric = [c for c in next(iter(a.values())) if c not in DISCRETE + KEY]
    for key, ra in a.items():
        rb = b[key]
        d = laws.setdefault(key[0], {"runs": 0, "discrete_differences": 0, "worst_rel": {}, "failing": []})
        d["runs"] += 1
        bad = [c for c in DISCRETE if ra.get(c) != rb.get(c)]
        if bad:
            d["discrete_differences"] += 1
            if len(d["failing"]) < 3:
                d["failing"].append({"run": key[1], **{c: [ra.get(c), rb.get(c)] for c in bad}})
        for c in numeric:
            r = _rel(ra[c], rb[c])
            if r > d["worst_rel"].get(c, 0.0):
                d["worst_rel"][c] = r
    for d in laws.values():
        d["ok"] = d["discrete_differences"] == 0 and all(v <= rtol for v in d["worst_rel"].values())
    return {"laws": laws}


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
    ns = ap.parse_args(argv)
    for p in (ns.old, ns.new):
        if not p.is_dir():
            print(f"compare_campaigns: {p}: not a folder", file=sys.stderr)
            return 2
    pairs = _pairs(ns.old, ns.new)
    if not pairs:
        print(f"compare_campaigns: no campaign with a runs.csv in both {ns.old} and {ns.new}", file=sys.stderr)
        return 2
    out, ok = {}, True
    for name, a, b in pairs:
        try:
            res = compare(a, b, ns.rtol)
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
            worst = ", ".join(f"{c} {v:.1e}" for c, v in sorted(fin.items())) or "all final errors identical"
            print(f"{name:<42} {law:<20} {d['runs']:>5} runs  {d['discrete_differences']} discrete differences  "
                  f"{worst}  {'ok' if d['ok'] else 'DIFFERENT'}")
    print(json.dumps({"rtol": ns.rtol, "identical_within_rtol": bool(ok), "campaigns": out}, default=float))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
