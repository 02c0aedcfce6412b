"""Print the tables of ``docs/vision.md`` ("Real images: stereo matching") from a run of
``benchmarks/bench_stereo_match.py``.

    python benchmarks/bench_stereo_match.py > sm.json
    python benchmarks/stereo_match_tables.py sm.json

The docs quote these tables as printed; no figure is typed by hand.
"""

from __future__ import annotations

import json
import sys

PAIRS = (("motorcycle", "Motorcycle"), ("aloe", "Aloe"), ("aloe_half", "Aloe ½"), ("rendered", "rendered"))
MATCHERS = (("ours", "ours (defaults)"), ("lbd_mutual_best", "LBD mutual best"), ("naive", "naive"))


def _pct(x, digits):
    return f"{100 * x:.{digits}f} %"


def main_table(d: dict) -> list[str]:
    rows = ["| pair | matcher | lines | median rel. depth error | within 5 % | ms per pair | × LBD baseline |",
            "|---|---|---|---|---|---|---|"]
    for key, label in PAIRS:
        r = d.get(key, {})
        if not r or r.get("available") is False:
            rows.append(f"| {label} | — | not available: {r.get('reason', 'missing')} | | | | |")
            continue
        digits = 3
        for m, mlabel in MATCHERS:
            x = r[m]
            rows.append(f"| {label} | {mlabel} | {x['lines']} | {_pct(x['median_rel_depth_error'], digits)} | "
                        f"{_pct(x['share_within_5pct'], 1)} | {x['ms_per_pair']:.0f} | {x['ms_ratio_to_lbd_mutual_best']:.2f} |")
        if "lbd_issue_recipe" in r:
            x = r["lbd_issue_recipe"]
            rows.append(f"| {label} | LBD, issue 12's recipe (`line_descriptor` LSD, full Hamming matrix) | {x['lines']} | "
                        f"{_pct(x['median_rel_depth_error'], digits)} | {_pct(x['share_within_5pct'], 1)} | — | — |")
        e = r["ours_with_edge_fit"]
        rows.append(f"| {label} | ours with the edge fit (`refine=True`) | {e['lines']} | "
                    f"{_pct(e['median_rel_depth_error'], digits)} | {_pct(e['share_within_5pct'], 1)} | — | — |")
    return rows


def mixed_table(d: dict) -> list[str]:
    rows = ["| pair | matcher | lines (evaluated) | median rel. depth error | within 5 % |", "|---|---|---|---|---|"]
    for key, label in PAIRS[:3]:
        r = d.get(key, {})
        if not r or r.get("available") is False:
            continue
        for m, mlabel in MATCHERS:
            x = r[m]["mixed_pixels_excluded"]
            rows.append(f"| {label} | {mlabel} | {x['lines']} ({x['evaluated']}) | {_pct(x['median_rel_depth_error'], 2)} | "
                        f"{_pct(x['share_within_5pct'], 1)} |")
    return rows


def _sweep_table(d: dict, sweep: str, keys, head: str, with_ms: bool = False) -> list[str]:
    """One row per real pair of ``ours[sweep]``: lines · median · within 5 % (· ms) per key."""
    rows = ["| pair | " + " | ".join(f"{head} {k}" for k in keys) + " |", "|---|" + "---|" * len(keys)]
    for key, label in PAIRS[:3]:
        sw = d.get(key, {}).get("ours", {}).get(sweep)
        if not sw:
            continue
        cells = [f"{sw[k]['lines']} · {_pct(sw[k]['median_rel_depth_error'], 3)} · {_pct(sw[k]['share_within_5pct'], 1)}"
                 + (f" · {sw[k]['ms']:.0f} ms" if with_ms else "") for k in keys]
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    return rows


def gate_table(d: dict) -> list[str]:
    return _sweep_table(d, "residual_gate_sweep", ("1.25", "1.5", "2", "2.5", "3", "inf"), "ratio")


def conditioning_table(d: dict) -> list[str]:
    return _sweep_table(d, "conditioning_sweep", ("0.15", "0.2", "0.3", "0.4", "0.5"), "σ")


def scales_table(d: dict) -> list[str]:
    return _sweep_table(d, "detection_scales_sweep", ("1", "1,0.5", "1,0.7", "0.5"), "scales", with_ms=True)


def recipe_lines(d: dict) -> list[str]:
    sw = d.get("motorcycle", {}).get("lbd_issue_recipe", {}).get("min_length_sweep", {})
    return [f"* minimum length {m} px: {x['lines']} lines, {_pct(x['median_rel_depth_error'], 2)}, "
            f"{_pct(x['share_within'], 1)} within 5 %" for m, x in sw.items()]


def merge_lines(d: dict) -> list[str]:
    out = []
    for key, label in PAIRS[:2]:
        m = d.get(key, {}).get("merge_collinear")
        if m:
            out.append(f"* {label}: {m['segments']:,} segments, {m['tree_ms']:.0f} ms with the k-d tree against "
                       f"{m['sweep_ms']:.0f} ms with the angle sweep ({m['speedup']:.0f}×), same output: {m['same_output']}")
    return out


def sigma_lines(d: dict) -> list[str]:
    out = []
    for key, label in PAIRS:
        s = d.get(key, {}).get("ours", {}).get("depth_std")
        if s:
            line = (f"* {label}: median |error| / σ = {s['median_abs_error_over_std']:.2f}, "
                    f"{_pct(s['share_within_1_std'], 0)} of the lines within one σ")
            if "median_abs_error_over_cov_std" in s:
                line += (f"; with the σ of `endpoints_cov` (mean of the two ends' depth variances) "
                         f"{s['median_abs_error_over_cov_std']:.2f} and {_pct(s['share_within_1_cov_std'], 0)}")
            out.append(line)
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python benchmarks/stereo_match_tables.py BENCH.json", file=sys.stderr)
        return 2
    with open(argv[0], encoding="utf-8") as fh:
        d = json.load(fh)
    d = d.get("benchmarks", {}).get("stereo_match", d)  # a "stereovs bench" file or the benchmark's own output
    for title, rows in (("matchers", main_table(d)), ("mixed pixels excluded", mixed_table(d)),
                        ("residual gate: lines · median · within 5 %", gate_table(d)),
                        ("conditioning gate σ: lines · median · within 5 %", conditioning_table(d)),
                        ("detection scales: lines · median · within 5 % · ms", scales_table(d)), ("depth_std", sigma_lines(d)),
                        ("issue recipe, minimum length", recipe_lines(d)),
                        ("merge_collinear", merge_lines(d))):
        print(f"<!-- {title} -->")
        print("\n".join(rows))
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
