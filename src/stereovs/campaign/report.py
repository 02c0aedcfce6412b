"""Writing a campaign's results: ``summary.json``, ``runs.csv`` (and ``runs.parquet`` when
pyarrow is installed), plots (PNG, matplotlib Agg) and an index page (``index.md``,
``index.html``).

``runs.csv`` has one row per run — ``law`` then :data:`stereovs.campaign.runner.COLUMNS` —
sorted by law (campaign order) and run. It holds no timing, so two runs of the same campaign
give the same file whatever the engine, workers or chunking. Floats are written with
Python's shortest round-trip representation.
"""

from __future__ import annotations

import csv
import html
import io
import re
from pathlib import Path

import numpy as np

from stereovs import jsonio
from stereovs.campaign import stats
from stereovs.campaign.chunks import COLUMNS
from stereovs.campaign.provenance import code_hash
from stereovs.campaign.result import CampaignResult
from stereovs.files import write_text_atomic

_COLORS = {
    "converged_at_goal": "#2ca02c", "converged_elsewhere": "#ff7f0e", "local_minimum": "#9467bd",
    "feature_lost": "#d62728", "singular": "#8c564b", "diverged": "#e377c2", "max_iterations": "#7f7f7f",
}


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)


def summarise(result: CampaignResult) -> dict:
    """The content of ``summary.json``."""
    spec = result.spec
    rot_edges = stats.bin_edges(*spec.start.rotation_deg, spec.bins)
    tr_edges = stats.bin_edges(*spec.start.translation_m, spec.bins)
    failed_runs = {law: 0 for law in spec.laws}
    for f in result.failed_chunks:
        failed_runs[f["law"]] += f["stop"] - f["start"]
    laws = {}
    for law in spec.laws:
        cols = result.columns[law]
        found = cols["outcome"] != "no_start"
        sim = {k: v[found] for k, v in cols.items()}
        s = stats.law_summary(sim, rot_edges, tr_edges)
        attempts = int(cols["attempts"].sum())
        s.update({
            "runs_requested": spec.runs,
            "runs_on_disk": int(cols["run"].size),
            "runs_missing": spec.runs - int(cols["run"].size),
            "no_start": int((~found).sum()),
            "acceptance_ratio": int(found.sum()) / attempts if attempts else None,
            "lines": list(spec.case(law).lines),
        })
        laws[law] = s
    summary = {
        "campaign": spec.describe(),
        "complete": not result.failed_chunks and all(v["runs_missing"] == 0 for v in laws.values()),
        "success_definition": "outcome converged_at_goal: status converged and the true rig pose within "
                              "stop.goal_rotation_deg / stop.goal_translation_m of the desired pose",
        "laws": laws,
        "failed_chunks": result.failed_chunks,
        "retried_chunks": result.retried_chunks,
        "execution": {
            **result.engine,
            "code_hash": code_hash(spec),
            "elapsed_s": result.elapsed_s,
            "chunks_total": result.chunks_total,
            "chunks_resumed": result.chunks_resumed,
            "chunks_computed": result.chunks_computed,
            "run_steps_computed": result.run_steps_computed,
            "run_steps_per_s": result.run_steps_per_s if result.run_steps_computed else None,
        },
    }
    return jsonio.clean(summary)


def _fmt(x) -> str:
    if isinstance(x, (bool, np.bool_)):
        return "true" if x else "false"
    if isinstance(x, (float, np.floating)):
        return repr(float(x)) if np.isfinite(x) else ("nan" if np.isnan(x) else ("inf" if x > 0 else "-inf"))
    return str(x)


def write_runs_csv(result: CampaignResult, path: Path) -> Path:
    f = io.StringIO(newline="")
    wr = csv.writer(f)
    wr.writerow(("law",) + COLUMNS)
    for law in result.spec.laws:
        cols = result.columns[law]
        arrays = [cols[k].tolist() for k in COLUMNS]
        for row in zip(*arrays):
            wr.writerow([law] + [_fmt(x) for x in row])
    return write_text_atomic(path, f.getvalue())


def write_runs_parquet(result: CampaignResult, path: Path) -> Path | None:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    laws = np.concatenate([np.full(result.columns[law]["run"].size, law) for law in result.spec.laws])
    table = {"law": laws.tolist()}
    for k in COLUMNS:
        table[k] = np.concatenate([result.columns[law][k] for law in result.spec.laws])
    pq.write_table(pa.table(table), path)
    return path


# --- plots ----------------------------------------------------------------------------------------
def _figure(w, h):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _rate_panel(ax, bins, label=None, color=None, offset=0.0):
    mids = np.array([0.5 * (b["lo"] + b["hi"]) for b in bins])
    width = np.array([b["hi"] - b["lo"] for b in bins])
    rate = np.array([np.nan if b["success_rate"] is None else b["success_rate"] for b in bins])
    lo = np.array([np.nan if b["success_ci95"][0] is None else b["success_ci95"][0] for b in bins])
    hi = np.array([np.nan if b["success_ci95"][1] is None else b["success_ci95"][1] for b in bins])
    x = mids + offset * np.where(width > 0, width, 1.0)
    yerr = np.clip(np.nan_to_num(np.array([rate - lo, hi - rate])), 0.0, None)
    ax.errorbar(x, rate, yerr=yerr, marker="o", capsize=3, label=label, color=color)
    ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)


def plot_law(path: Path, law: str, s: dict, cols: dict) -> Path:
    fig = _figure(11, 8)
    axs = fig.subplots(2, 2)
    _rate_panel(axs[0, 0], s["by_rotation_deg"], color="#1f77b4")
    axs[0, 0].set_xlabel("start rotation angle (deg)")
    axs[0, 0].set_ylabel("success rate (95% Wilson CI)")
    _rate_panel(axs[0, 1], s["by_translation_m"], color="#1f77b4")
    axs[0, 1].set_xlabel("start translation offset (m)")
    axs[0, 1].set_ylabel("success rate (95% Wilson CI)")
    names = list(s["outcomes"])
    axs[1, 0].barh(names, [s["outcomes"][k] for k in names], color=[_COLORS.get(k, "#17becf") for k in names])
    axs[1, 0].invert_yaxis()
    axs[1, 0].set_xlabel("runs")
    found = cols["outcome"] != "no_start"
    oc = cols["outcome"][found]
    for name in names:
        m = oc == name
        if m.any():
            axs[1, 1].scatter(cols["start_rotation_deg"][found][m], cols["start_translation_m"][found][m], s=6,
                              color=_COLORS.get(name, "#17becf"), label=name, alpha=0.7)
    axs[1, 1].set_xlabel("start rotation angle (deg)")
    axs[1, 1].set_ylabel("start translation offset (m)")
    if oc.size:
        axs[1, 1].legend(fontsize=7, markerscale=2)
    ci = s["success_ci95"]
    rate = s["success_rate"]
    head = f"{law}: success {100 * rate:.1f}% [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}] of {s['runs']} runs" if rate is not None else f"{law}: no runs"
    fig.suptitle(head)
    fig.tight_layout()
    fig.savefig(path)
    return path


def plot_compare(out: Path, summary: dict) -> list[Path]:
    laws = list(summary["laws"])
    n = max(1, len(laws))
    fig = _figure(12, 4.5)
    axs = fig.subplots(1, 2)
    for i, law in enumerate(laws):
        s = summary["laws"][law]
        off = (i - (n - 1) / 2) * 0.6 / n
        _rate_panel(axs[0], s["by_rotation_deg"], label=law, offset=off)
        _rate_panel(axs[1], s["by_translation_m"], label=law, offset=off)
    axs[0].set_xlabel("start rotation angle (deg)")
    axs[1].set_xlabel("start translation offset (m)")
    axs[0].set_ylabel("success rate (95% Wilson CI)")
    axs[0].legend(fontsize=8)
    fig.suptitle(f"campaign {summary['campaign']['name']}: success rate by start")
    fig.tight_layout()
    p1 = out / "compare_success.png"
    fig.savefig(p1)
    fig = _figure(10, 1.2 + 0.5 * n)
    ax = fig.subplots()
    names = []
    for law in laws:
        for k in summary["laws"][law]["outcomes"]:
            if k not in names:
                names.append(k)
    left = np.zeros(n)
    for k in names:
        frac = np.array([summary["laws"][law]["outcomes"].get(k, 0) / max(1, summary["laws"][law]["runs"]) for law in laws])
        ax.barh(laws, frac, left=left, color=_COLORS.get(k, "#17becf"), label=k)
        left += frac
    ax.invert_yaxis()
    ax.set_xlim(0, 1)
    ax.set_xlabel("fraction of runs")
    ax.legend(fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.35 if n < 3 else -0.15))
    fig.tight_layout()
    p2 = out / "compare_outcomes.png"
    fig.savefig(p2)
    return [p1, p2]


# --- index pages ----------------------------------------------------------------------------------
def _pct(x):
    return "–" if x is None else f"{100 * x:.1f}%"


def _q(d, scale=1.0, digits=3):
    if d["median"] is None:
        return "–"
    return f"{d['median'] * scale:.{digits}g} / {d['p95'] * scale:.{digits}g}"


def _table(summary: dict) -> tuple[list[str], list[list[str]]]:
    head = ["law", "runs", "success [95% CI]", "reached goal", "converged elsewhere", "local min", "feature lost",
            "singular", "diverged", "max iter", "iterations (median / p95)", "final rot. err. deg", "final transl. err. mm",
            "path length m", "acceptance"]
    rows = []
    for law, s in summary["laws"].items():
        o = s["outcomes"]
        ci = s["success_ci95"]
        rows.append([
            law, str(s["runs"]),
            f"{_pct(s['success_rate'])} [{_pct(ci[0])}, {_pct(ci[1])}]", _pct(s["reached_goal_rate"]),
            str(o["converged_elsewhere"]), str(o["local_minimum"]), str(o["feature_lost"]), str(o["singular"]),
            str(o["diverged"]), str(o["max_iterations"]),
            _q(s["on_success"]["iterations"]), _q(s["on_success"]["final_rotation_error_deg"]),
            _q(s["on_success"]["final_translation_error_m"], 1e3), _q(s["on_success"]["path_length_m"]),
            _pct(s["acceptance_ratio"]),
        ])
    return head, rows


def write_index(out: Path, summary: dict, figures: list[str]) -> tuple[Path, Path]:
    c = summary["campaign"]
    st = c["start"]
    params = [
        f"laws: {', '.join(c['laws'])}" + (f" (skipped: {', '.join(f'{k} — {v}' for k, v in c['skipped_laws'].items())})" if c["skipped_laws"] else ""),
        f"runs per law: {c['runs_per_law']}, seed {c['seed']}",
        f"start rotation {st['rotation_deg'][0]}–{st['rotation_deg'][1]} deg ({st['angle_distribution']}, axis {st['axis']}, "
        f"about {st['rotation_center']}), translation {st['translation_m'][0]}–{st['translation_m'][1]} m ({st['translation_distribution']})",
        f"success = {summary['success_definition']}",
    ]
    head, rows = _table(summary)
    md = [f"# Campaign {c['name']}" + (f": {c['title']}" if c["title"] else ""), ""]
    if c["description"]:
        md += [c["description"], ""]
    md += [f"- {p}" for p in params] + [""]
    if not summary["complete"]:
        md += [f"**Incomplete:** {len(summary['failed_chunks'])} chunk(s) failed; run the campaign again to retry them.", ""]
        md += [f"- {f['law']} runs {f['start']}–{f['stop'] - 1}: {f['error']}" for f in summary["failed_chunks"]] + [""]
    md += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    md += ["| " + " | ".join(r) + " |" for r in rows]
    md += ["", "Files: `summary.json`, `runs.csv`" + (", `runs.parquet`" if (out / "runs.parquet").exists() else ""), ""]
    md += [f"![{f}]({f})" for f in figures]
    p_md = write_text_atomic(out / "index.md", "\n".join(md) + "\n")
    e = html.escape
    h = ["<!doctype html><html><head><meta charset='utf-8'>", f"<title>Campaign {e(c['name'])}</title>",
         "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}td,th{border:1px solid #ccc;"
         "padding:3px 6px;font-size:90%}img{max-width:100%}.warn{color:#b00}</style></head><body>",
         f"<h1>Campaign {e(c['name'])}{': ' + e(c['title']) if c['title'] else ''}</h1>"]
    if c["description"]:
        h.append(f"<p>{e(c['description'])}</p>")
    h.append("<ul>" + "".join(f"<li>{e(p)}</li>" for p in params) + "</ul>")
    if not summary["complete"]:
        h.append(f"<p class='warn'><b>Incomplete:</b> {len(summary['failed_chunks'])} chunk(s) failed; run the campaign again to retry them.</p>")
        h.append("<ul>" + "".join(f"<li>{e(f['law'])} runs {f['start']}–{f['stop'] - 1}: {e(f['error'])}</li>" for f in summary["failed_chunks"]) + "</ul>")
    h.append("<table><tr>" + "".join(f"<th>{e(x)}</th>" for x in head) + "</tr>")
    h += ["<tr>" + "".join(f"<td>{e(x)}</td>" for x in r) + "</tr>" for r in rows]
    h.append("</table><p>Files: <a href='summary.json'>summary.json</a>, <a href='runs.csv'>runs.csv</a></p>")
    h += [f"<h3>{e(f)}</h3><img src='{e(f)}'>" for f in figures]
    h.append("</body></html>")
    p_html = write_text_atomic(out / "index.html", "\n".join(h) + "\n")
    return p_md, p_html


def write_all(result: CampaignResult, figures: bool = True) -> dict:
    """Write every output of the campaign into ``result.out``; returns the summary."""
    out = result.out
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(result)
    write_runs_csv(result, out / "runs.csv")
    files = ["summary.json", "runs.csv", "index.md", "index.html"]
    if write_runs_parquet(result, out / "runs.parquet") is not None:
        files.append("runs.parquet")
    figs: list[str] = []
    if figures:
        for law in result.spec.laws:
            p = plot_law(out / f"success_{_safe(law)}.png", law, summary["laws"][law], result.columns[law])
            figs.append(p.name)
        figs = [p.name for p in plot_compare(out, summary)] + figs
    summary["files"] = files + figs
    write_index(out, summary, figs)
    write_text_atomic(out / "summary.json", jsonio.dumps(summary, indent=2) + "\n")
    return summary
