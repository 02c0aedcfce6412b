"""``stereovs reproduce``: run every built-in scenario, write figures and an index (Markdown + HTML)
with the thesis's reported outcome beside ours.

A progress bar with the ETA on stderr (when it is a terminal), one line per scenario on
stdout, then the list of every file written. Translation errors are reported in millimetres
(as in the campaign reports); ``summary.json`` and ``results.json`` keep SI units (``_m``)."""

from __future__ import annotations

import html
import sys
from pathlib import Path

from stereovs import jsonio


def register(sub) -> None:
    p = sub.add_parser("reproduce", help="run all built-in scenarios (the thesis experiments) and write an index")
    p.add_argument("--out", default="out/reproduce", help="output folder (default: out/reproduce)")
    p.add_argument("--only", action="append", default=[], metavar="NAME", help="run only these scenarios (repeatable)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--no-robust", action="store_true",
                   help="skip the comparison of the thesis laws with their robust variants (skipped with --only too)")
    p.set_defaults(func=run)


def _fmt(x, spec=".3g"):
    return format(x, spec) if isinstance(x, (int, float)) else str(x)


def run(args) -> int:
    from stereovs.sim import engine, outputs, scenario

    from stereovs.cli import outdir

    from tqdm import tqdm

    out = outdir.prepare(args.out, "--out", files=("results.json", "index.md", "index.html"))
    names = args.only or scenario.builtin_names()
    rows = []
    written = {"": ["results.json", "index.md", "index.html"]}  # folder (relative to out) → files
    with tqdm(names, desc="reproduce", unit="scenario", file=sys.stderr, disable=None, dynamic_ncols=True) as bar:
        for name in bar:
            bar.set_postfix_str(name)
            sc = scenario.load(name)
            res = engine.simulate(sc)
            s = outputs.write_run(out / name, sc, res, figures=not args.no_figures)
            s["thesis_outcome"] = sc.meta.get("thesis_outcome", "")
            s["description"] = sc.meta.get("description", "")
            rows.append(s)
            written[f"{name}/"] = ["summary.json", "trajectory.csv", *s.get("figures", [])]
            errs = (f"line {s['final_line_direction_error']:.3g} / {s['final_line_moment_error_m'] * 1e3:.3g} mm"
                    if s.get("goal") == "lines"
                    else f"{s['final_rotation_error_deg']:.3g}° {s['final_translation_error_m'] * 1e3:.3g} mm")
            bar.write(f"{name:<36} {s['status']:<14} goal={str(s['reached_goal']):<5} {errs}  ({s['iterations']} it)",
                      file=sys.stdout)
    with open(out / "results.json", "w") as f:
        jsonio.dump(rows, f, indent=2)
    _write_markdown(out / "index.md", rows)
    _write_html(out / "index.html", rows)
    if not (args.only or args.no_robust):
        _robust_comparison(out)
        written[""].append("robust.json")
        for folder in sorted({p.parent for p in (out / "robust").rglob("*") if p.is_file()}):
            written[f"{folder.relative_to(out)}/"] = sorted(p.name for p in folder.iterdir() if p.is_file())
    print(f"wrote {sum(map(len, written.values()))} files in {out}/ ({len(rows)} scenarios):")
    for folder, files in written.items():
        print(f"  {folder + ' ' if folder else ''}{', '.join(files)}")
    return 0


#: the campaigns of the thesis-vs-robust comparison (docs/laws/visibility.md) and the runs per law here
ROBUST_CAMPAIGNS = ("plucker_robust_visibility_triangle", "svs_robust_thesis", "svs_robust")
ROBUST_RUNS = 100


def _robust_comparison(out: Path) -> None:
    """Each thesis law beside its robust variant on the same sampled starts (fewer runs than the
    built-in campaigns): success with the Wilson 95 % interval and the outcome classes, appended to
    ``index.md`` and written to ``robust.json``; the campaigns' own reports under ``robust/``."""
    from stereovs.campaign import runner, spec, stats

    rows = []
    for name in ROBUST_CAMPAIGNS:
        camp = spec.load(name, [f"runs={ROBUST_RUNS}", f"chunk_runs={ROBUST_RUNS}"])
        res = runner.run_campaign(camp, out / "robust" / name, runner.RunOptions(workers=1, progress=False, overwrite=True),
                                  figures=False)
        for law, cols in res.columns.items():
            oc = [o for o in cols["outcome"].astype(str) if o != "no_start"]
            ok = sum(o == "converged_at_goal" for o in oc)
            lo, hi = stats.wilson_interval(ok, len(oc))
            opts = camp.case(law).scenario()
            variant = "robust" if (law == "pbvs-plucker-global" or opts.visibility.enabled) else "thesis"
            kinds = sorted(set(oc))
            rows.append({"campaign": name, "law": law, "variant": variant, "runs": len(oc), "successes": ok,
                         "success_rate": ok / len(oc) if oc else None, "success_ci95": [lo, hi],
                         "outcomes": {k: oc.count(k) for k in kinds}})
            print(f"{name:<36} {law:<20} {variant:<7} {ok}/{len(oc)} at goal  95 % CI [{lo:.3f}, {hi:.3f}]")
    with open(out / "robust.json", "w") as f:
        jsonio.dump(rows, f, indent=2)
    lines = ["", "## Thesis laws beside their robust variants", "",
             f"Campaigns {', '.join(ROBUST_CAMPAIGNS)} with {ROBUST_RUNS} runs per law (same starts for every law of a "
             "campaign; svs_robust_thesis and svs_robust share theirs). Success = converged at the ground-truth goal; "
             "Wilson 95 % interval.", "",
             "| campaign | law | variant | success | 95 % CI | outcomes |", "|---|---|---|---|---|---|"]
    for r in rows:
        oc = ", ".join(f"{k} {v}" for k, v in r["outcomes"].items())
        lines.append(f"| {r['campaign']} | {r['law']} | {r['variant']} | {r['successes']}/{r['runs']} | "
                     f"[{r['success_ci95'][0]:.3f}, {r['success_ci95'][1]:.3f}] | {oc} |")
    with open(out / "index.md", "a", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")


HEAD = ["scenario", "thesis figure", "law", "thesis reports", "our status", "reached goal",
        "final rotation error (deg)", "final translation error (mm)", "iterations"]


def _cells(r):
    if r.get("goal") == "lines":  # one-line laws: 4 DOF, the goal is the line (the 6-DOF pose is free)
        rot = f"line direction error {_fmt(r['final_line_direction_error'])} (rig pose free: {_fmt(r['final_rotation_error_deg'])}°)"
        tr = (f"line moment error {_fmt(r['final_line_moment_error_m'] * 1e3)} mm "
              f"(rig pose free: {_fmt(r['final_translation_error_m'] * 1e3)} mm)")
    else:
        rot, tr = _fmt(r["final_rotation_error_deg"]), _fmt(r["final_translation_error_m"] * 1e3)
    return [r["scenario"], r.get("figure") or "", r["law"], r["thesis_outcome"], r["status"], "yes" if r["reached_goal"] else "no",
            rot, tr, str(r["iterations"])]


def _write_markdown(path: Path, rows) -> None:
    lines = ["# stereovs — thesis experiments reproduced", "",
             "Ground-truth errors of the final rig pose against the desired pose; `reached goal` uses the "
             "tolerances in each summary.json. Generated by `stereovs reproduce`.", "",
             "| " + " | ".join(HEAD) + " |", "|" + "---|" * len(HEAD)]
    for r in rows:
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in _cells(r)) + " |")
    lines.append("")
    for r in rows:
        lines += [f"## {r['scenario']}", "", r.get("title") or "", "", r.get("description") or "", ""]
        for fig in r.get("figures", []):
            lines.append(f"![{r['scenario']} {fig}]({r['scenario']}/{fig})")
        lines.append("")
    path.write_text("\n".join(lines), encoding="utf-8")


def _write_html(path: Path, rows) -> None:
    e = html.escape
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>stereovs reproduce</title>",
             "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}td,th{border:1px solid #ccc;"
             "padding:4px 8px;font-size:13px;vertical-align:top}img{max-width:900px}</style></head><body>",
             "<h1>stereovs — thesis experiments reproduced</h1><table><tr>" + "".join(f"<th>{e(h)}</th>" for h in HEAD) + "</tr>"]
    for r in rows:
        c = _cells(r)
        c[0] = f"<a href='#{e(r['scenario'])}'>{e(r['scenario'])}</a>"
        parts.append("<tr>" + "".join(f"<td>{x if i == 0 else e(x)}</td>" for i, x in enumerate(c)) + "</tr>")
    parts.append("</table>")
    for r in rows:
        parts.append(f"<h2 id='{e(r['scenario'])}'>{e(r['scenario'])}</h2><p>{e(r.get('title') or '')}</p><p>{e(r.get('description') or '')}</p>")
        for fig in r.get("figures", []):
            parts.append(f"<img src='{e(r['scenario'])}/{e(fig)}' alt='{e(fig)}'><br>")
    parts.append("</body></html>")
    path.write_text("\n".join(parts), encoding="utf-8")
