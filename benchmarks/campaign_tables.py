"""The per-law throughput tables of ``docs/campaigns.md``, printed from a benchmark's JSON.

    stereovs bench --only campaign --out bench.json
    python benchmarks/campaign_tables.py bench.json

prints two Markdown tables, so that the figures in the docs are the benchmark's own, never
typed: the campaign runner of every law (``law_run_steps_per_s``: 2 workers, chunks of 1,000
runs, each one batch of B = 1,000, beside the naive per-run loop and ``pbvs-euclidean``
measured in the same process, the same campaign with chunks of 4,000 streamed through B = 1,000,
and issue 16's minimums), and the runner's overhead split (``runner_gap``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

MIN_LAW = 250_000  # issue 16: every law in the 2-worker runner at B = 1,000
MIN_REFERENCE = 600_000  # issue 16: pbvs-euclidean
MIN_VS_NAIVE = 100.0


def _k(x: float) -> str:
    return f"{x / 1000:.0f} k"


def law_table(camp: dict) -> str:
    laws = camp["law_run_steps_per_s"]
    per_law = camp.get("per_law", {})
    rows = ["| law | scenario (lines) | runner, 2 workers | ×naive | ×pbvs-euclidean | one process, batched | naive "
            "| streamed, chunks of 4,000 | × by streaming | minimum met |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for law, d in sorted(laws.items()):
        r = d["runner_run_steps_per_s"]
        need = MIN_REFERENCE if law == "pbvs-euclidean" else MIN_LAW
        met = r >= need and d["runner_speedup_vs_naive"] >= MIN_VS_NAIVE
        lines = per_law.get(law, {}).get("lines", "?")
        strm, gain = d.get("streamed_run_steps_per_s"), d.get("streaming_gain")
        rows.append(f"| {law} | {d['scenario']} ({lines}) | {_k(r)} | {d['runner_speedup_vs_naive']:.0f}× | "
                    f"{d['runner_ratio_to_pbvs_euclidean']:.2f} | {_k(d['batched_run_steps_per_s'])} | "
                    f"{d['naive_run_steps_per_s']:.0f} | {_k(strm) if strm else '—'} | "
                    f"{f'{gain:.2f}' if gain else '—'} | {'yes' if met else f'no (≥ {_k(need)})'} |")
    return "\n".join(rows)


def gap_table(camp: dict) -> str:
    g = camp["runner_gap"]
    rows = ["| pbvs-euclidean | run-steps/s | ÷ (workers × one-process batched) |", "|---|---|---|",
            f"| one process, one batch of 1,000 (`engine.simulate`) | {_k(g['batched_run_steps_per_s'])} | 1 |"]
    for key, label in (("in_process_chunk_1000", "runner in this process, chunks of 1,000 (one batch each)"),
                       ("workers_2_chunk_1000", "runner, 2 workers, chunks of 1,000 (one batch each: the table's setting)"),
                       ("workers_2_chunk_4000_streamed_batch_1000",
                        "runner, 2 workers, chunks of 4,000 streamed through B = 1,000"),
                       ("workers_2_chunk_4000_batch_4000", "runner, 2 workers, chunks of 4,000 in one batch (B = 4,000)")):
        if key in g:
            rows.append(f"| {label} | {_k(g[key]['run_steps_per_s'])} | {g[key]['ratio_to_workers_x_batched']:.2f} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python benchmarks/campaign_tables.py BENCH_JSON", file=sys.stderr)
        return 2
    path = Path(argv[0])
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        camp = data["benchmarks"]["campaign"] if "benchmarks" in data else data
        print(law_table(camp))
        print()
        print(gap_table(camp))
    except (OSError, ValueError, KeyError) as exc:
        print(f"campaign_tables: {path}: not a campaign benchmark result ({type(exc).__name__}: {exc})", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
