"""``benchmarks/compare_campaigns.py``: the run-by-run check that a speed-up changed no result,
on small hand-made ``runs.csv`` files (the real use compares whole built-in campaigns)."""

from __future__ import annotations

import csv
import json
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("compare_campaigns", ROOT / "benchmarks" / "compare_campaigns.py")
cc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cc)

COLS = ["law", "run", "outcome", "status", "reached_goal", "iterations", "attempts",
        "final_rotation_error_deg", "final_translation_error_m", "path_length_m"]


def _write(folder: Path, rows) -> Path:
    (folder / "c").mkdir(parents=True)
    with (folder / "c" / "runs.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLS)
        w.writerows(rows)
    return folder


def _row(run, it=50, rot=1e-8, tr=2e-10, path=0.1, outcome="converged_at_goal"):
    return ["pbvs", str(run), outcome, "converged", "true", str(it), "1", repr(rot), repr(tr), repr(path)]


@pytest.fixture
def old(tmp_path):
    return _write(tmp_path / "old", [_row(0), _row(1), _row(2, it=80)])


def test_the_same_results_pass_and_another_bit_fails(old, tmp_path, capsys):
    assert cc.main([str(old), str(old)]) == 0
    new = _write(tmp_path / "new", [_row(0), _row(1, tr=2e-10 * (1 + 1e-6)), _row(2, it=80)])
    assert cc.main([str(old), str(new)]) == 1
    assert "DIFFERENT" in capsys.readouterr().out


def test_a_changed_outcome_fails_even_within_the_noise(old, tmp_path):
    pert = _write(tmp_path / "p", [_row(0), _row(1, tr=2.5e-10), _row(2, it=80)])
    new = _write(tmp_path / "new", [_row(0), _row(1), _row(2, it=81)])
    assert cc.main([str(old), str(new), "--noise", str(pert)]) == 1


def test_the_noise_floor_admits_rounding_and_sensitive_runs_only(old, tmp_path, capsys):
    # the old code perturbed by a few ulps: run 1's final error moves by 5e-11 m, run 2 stops one iteration later
    pert = _write(tmp_path / "p", [_row(0), _row(1, tr=2.5e-10), _row(2, it=81)])
    new = _write(tmp_path / "new", [_row(0), _row(1, tr=2.2e-10), _row(2, it=79)])
    assert cc.main([str(old), str(new), "--noise", str(pert)]) == 0
    out = capsys.readouterr().out
    assert "1 sensitive (1 differ)" in out
    far = _write(tmp_path / "far", [_row(0), _row(1, tr=2e-10 + 6e-10), _row(2, it=80)])  # 12× the envelope
    assert cc.main([str(old), str(far), "--noise", str(pert)]) == 1
    assert cc.main([str(old), str(far), "--noise", str(pert), "--factor", "20"]) == 0


def test_a_column_the_noise_never_moved_must_stay_within_rtol(old, tmp_path):
    pert = _write(tmp_path / "p", [_row(0), _row(1, tr=2.5e-10), _row(2, it=80)])
    new = _write(tmp_path / "new", [_row(0), _row(1, path=0.1 * (1 + 1e-6)), _row(2, it=80)])
    assert cc.main([str(old), str(new), "--noise", str(pert)]) == 1


def test_unusable_input_exits_2(old, tmp_path, capsys):
    assert cc.main([str(old), str(tmp_path / "missing")]) == 2
    other = _write(tmp_path / "other", [_row(0), _row(1)])
    assert cc.main([str(old), str(other)]) == 1  # different runs: reported, not a crash
    assert "different runs" in capsys.readouterr().out


def test_the_noise_floor_probe_scales_every_laws_screw():
    """``benchmarks/noise_floor.py`` patches the law classes (in a child process: the patch must not
    leak into this one): one pbvs-euclidean step's twist is the unpatched one × (1 + K eps)."""
    import subprocess
    import sys

    code = (
        "import importlib.util, numpy as np\n"
        "from stereovs.sim import scenario, engine\n"
        "sc = scenario.load('fig3_4_euclidean', ['iterations=1'])\n"
        "a = engine.simulate(sc, record=True)\n"
        f"spec = importlib.util.spec_from_file_location('nf', {str(ROOT / 'benchmarks' / 'noise_floor.py')!r})\n"
        "nf = importlib.util.module_from_spec(spec); spec.loader.exec_module(nf)\n"
        "nf.patch_laws(1e12, None)\n"
        "b = engine.simulate(sc, record=True)\n"
        "ta, tb = a.history['twist'][0, 0], b.history['twist'][0, 0]\n"
        "print(float(np.max(np.abs(tb / ta - (1 + 1e12 * np.finfo(float).eps)))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    assert float(out.stdout.split()[-1]) < 1e-12


def test_the_campaign_tables_print_the_benchmarks_own_figures(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("campaign_tables", ROOT / "benchmarks" / "campaign_tables.py")
    ct = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ct)
    law = {"runner_run_steps_per_s": 301_000.0, "naive_run_steps_per_s": 600.0, "batched_run_steps_per_s": 180_000.0,
           "runner_speedup_vs_naive": 501.7, "runner_ratio_to_pbvs_euclidean": 0.78, "scenario": "fig4_3_ibvs_chaumette",
           "streamed_run_steps_per_s": 250_000.0, "streaming_gain": 0.83}
    ref = {**law, "runner_run_steps_per_s": 385_000.0, "runner_ratio_to_pbvs_euclidean": 1.0, "scenario": "fig3_4_euclidean",
           "streamed_run_steps_per_s": None, "streaming_gain": None}
    gap = {"batched_run_steps_per_s": 245_000.0,
           "workers_2_chunk_4000_streamed_batch_1000": {"run_steps_per_s": 493_000.0, "ratio_to_workers_x_batched": 1.01}}
    f = tmp_path / "bench.json"
    f.write_text(json.dumps({"benchmarks": {"campaign": {"law_run_steps_per_s": {"ibvs-chaumette": law,
                                                                                   "pbvs-euclidean": ref},
                                                           "per_law": {"ibvs-chaumette": {"lines": 3}},
                                                           "runner_gap": gap}}}))
    assert ct.main([str(f)]) == 0
    out = capsys.readouterr().out
    assert "| ibvs-chaumette | fig4_3_ibvs_chaumette (3) | 301 k | 502× | 0.78 | 180 k | 600 | 250 k | 0.83 | yes |" in out
    assert "| pbvs-euclidean | fig3_4_euclidean (?) | 385 k | 502× | 1.00 | 180 k | 600 | — | — | no (≥ 600 k) |" in out
    assert "| runner, 2 workers, chunks of 4,000 streamed through B = 1,000 | 493 k | 1.01 |" in out
    f.write_text("{}")
    assert ct.main([str(f)]) == 2
