"""``stereovs campaign`` and ``stereovs bench``: exit codes, summary.json keys, the JSON object."""

from __future__ import annotations

import json

import pytest

from stereovs.campaign import runner
from stereovs.cli.main import main

from .helpers import SMALL, toml_text

FAST = ["--workers", "1", "--quiet"]


def test_campaign_command_writes_the_summary(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["campaign", "--law", "pbvs-euclidean", "pbvs-two-lines", "--runs", "10", "--chunk-runs", "5",
               "--rotation-deg", "0", "40", "--translation-m", "0", "0.1", "--axis", "sphere", "--seed", "4",
               "--set", "overrides.iterations=150", "--out", str(out), *FAST])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert set(s["laws"]) == {"pbvs-euclidean", "pbvs-two-lines"}
    for law, v in s["laws"].items():
        assert v["runs"] == 10
        assert 0.0 <= v["success_rate"] <= 1.0
        lo, hi = v["success_ci95"]
        assert 0.0 <= lo <= v["success_rate"] <= hi <= 1.0
        assert set(v["outcomes"]) >= {"converged_at_goal", "converged_elsewhere", "local_minimum", "feature_lost",
                                      "singular", "diverged"}
        assert sum(v["outcomes"].values()) == 10
        assert v["acceptance_ratio"] is not None and 0 < v["acceptance_ratio"] <= 1
    assert s["campaign"]["start"]["rotation_deg"] == [0.0, 40.0] and s["campaign"]["seed"] == 4
    for f in ("runs.csv", "index.md", "index.html", "compare_success.png", "compare_outcomes.png",
              "success_pbvs-euclidean.png", "success_pbvs-two-lines.png"):
        assert (out / f).is_file(), f
    assert (out / "compare_success.png").read_bytes()[:4] == b"\x89PNG"
    assert "pbvs-two-lines" in (out / "index.html").read_text()
    printed = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
    assert [p["law"] for p in printed] == ["pbvs-euclidean", "pbvs-two-lines"]
    # the same command again resumes everything
    assert main(["campaign", "--law", "pbvs-euclidean", "pbvs-two-lines", "--runs", "10", "--chunk-runs", "5",
                 "--rotation-deg", "0", "40", "--translation-m", "0", "0.1", "--seed", "4",
                 "--set", "overrides.iterations=150", "--out", str(out), "--no-plots", *FAST]) == 0
    assert "resumed 4 of 4 chunks" in capsys.readouterr().out


def test_campaign_file_and_builtin_list(tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text(toml_text({**SMALL, "runs": 6, "chunk_runs": 6, "laws": ["pbvs-euclidean"]}), encoding="utf-8")
    assert main(["campaign", str(f), "--out", str(tmp_path / "o"), "--no-plots", *FAST]) == 0
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["laws"]["pbvs-euclidean"]["runs"] == 6
    capsys.readouterr()
    assert main(["campaign", "--list"]) == 0
    assert "pbvs_laws" in capsys.readouterr().out


@pytest.mark.parametrize("argv,msg", [
    (["--runs", "0"], "runs"),
    (["--law", "no-such-law"], "unknown law"),
    (["--rotation-deg", "50", "10"], "start.rotation_deg"),
    (["--axis", "1,x,0"], "--axis"),
    (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler"),
    (["--workers", "0"], "--workers"),
    (["missing_file.toml"], "not found"),
    (["--set", "noise.pixel=-2"], "noise.pixel"),
])
def test_campaign_bad_input_exits_2(tmp_path, capsys, argv, msg):
    assert main(["campaign", *argv, "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("stereovs: error:") and msg in err


def test_campaign_with_a_failed_chunk_exits_1(tmp_path, monkeypatch, capsys):
    def broken(sp, law, start, stop):
        raise RuntimeError("boom")

    monkeypatch.setattr(runner, "run_chunk", broken)
    rc = main(["campaign", "--runs", "4", "--out", str(tmp_path / "o"), "--no-plots", *FAST])
    assert rc == 1
    assert "failed twice: RuntimeError: boom" in capsys.readouterr().err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["complete"] is False and s["laws"]["pbvs-euclidean"]["runs"] == 0


REQUIRED = ("campaign_run_steps_per_s", "naive_run_steps_per_s", "geometry_lines_per_s", "geometry_loop_lines_per_s",
            "vision_track_update_ms_median", "vision_track_update_ms_p99", "vision_detect_ms_median")


def test_bench_json_quick(capsys):
    assert main(["bench", "--json", "--quick"]) == 0
    out = capsys.readouterr().out
    res = json.loads(out)  # exactly one JSON object on stdout
    assert isinstance(res, dict)
    for key in REQUIRED:
        assert key in res
    assert res["campaign_run_steps_per_s"] > 0 and res["naive_run_steps_per_s"] > 0
    camp = res["benchmarks"]["campaign"]
    from stereovs.control import registry

    measured = set(camp["per_law"]) | {n.split(":")[0] for n in camp["notes"]}
    assert measured == set(registry.names())
    assert all(v["batched_matches_naive"] for v in camp["per_law"].values())
    # the per-law runner table, copied to the top level: every law measured, with its ratios
    table = res["law_run_steps_per_s"]
    assert table == camp["law_run_steps_per_s"] and set(table) == set(camp["per_law"])
    for law, row in table.items():
        assert row["runner_run_steps_per_s"] > 0 and row["runs"] > 0, law
        assert row["runner_speedup_vs_naive"] == pytest.approx(row["runner_run_steps_per_s"] / row["naive_run_steps_per_s"])
        assert row["runner_efficiency"] == pytest.approx(
            row["runner_run_steps_per_s"] / (row["workers"] * row["batched_run_steps_per_s"]))
    assert table["pbvs-euclidean"]["runner_ratio_to_pbvs_euclidean"] == 1.0
    for key in REQUIRED:  # each key is a number, or null with a note saying why
        assert isinstance(res[key], (int, float)) or any(key.split("_")[0] in n for n in res["notes"])


def test_bench_handles_missing_and_broken_benchmarks(tmp_path, capsys):
    (tmp_path / "bench_broken.py").write_text("def run():\n    raise RuntimeError('no luck')\n", encoding="utf-8")
    (tmp_path / "bench_tiny.py").write_text("def run(quick=False):\n    return {'tiny_per_s': 3.0, 'quick': quick}\n", encoding="utf-8")
    assert main(["bench", "--json", "--quick", "--benchmarks", str(tmp_path)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["geometry_lines_per_s"] is None and res["campaign_run_steps_per_s"] is None
    notes = " ".join(res["notes"])
    assert "'geometry' is not there yet" in notes and "'broken' failed: RuntimeError: no luck" in notes
    assert res["benchmarks"]["tiny"] == {"tiny_per_s": 3.0, "quick": False}  # quick kwargs only for known benchmarks
    assert main(["bench", "--benchmarks", str(tmp_path / "nope")]) == 2
