"""Statistics against independent computations: scipy's Wilson interval, a hand computation,
medians/percentiles on successes only, binned rates counted by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from stereovs.campaign import stats


@pytest.mark.parametrize("k,n", [(0, 10), (1, 10), (5, 10), (10, 10), (707, 1000), (3, 1), (0, 1), (999, 1000), (17, 40)])
def test_wilson_matches_scipy(k, n):
    k = min(k, n)
    lo, hi = stats.wilson_interval(k, n)
    ci = sps.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert lo == pytest.approx(ci.low, abs=1e-12) and hi == pytest.approx(ci.high, abs=1e-12)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_wilson_by_hand():
    # k = 8, n = 10, z = 1.96: centre (0.8 + 1.9208/10) / 1.38416, half 1.96 √(0.016 + 0.0096040…)/1.38416
    z = 1.959963984540054
    p, n = 0.8, 10
    centre = (p + z * z / 20) / (1 + z * z / 10)
    half = z * math.sqrt(p * (1 - p) / n + z * z / 400) / (1 + z * z / 10)
    lo, hi = stats.wilson_interval(8, 10)
    assert (lo, hi) == pytest.approx((centre - half, centre + half), abs=1e-15)
    assert (lo, hi) == pytest.approx((0.4901624, 0.9433178), abs=1e-6)
    assert all(math.isnan(x) for x in stats.wilson_interval(0, 0))


def test_outcome_classes():
    st = np.array(["converged", "converged", "local_minimum", "feature_lost", "singular", "diverged", "max_iterations", "joint_limit"])
    reached = np.array([True, False, True, False, False, False, True, False])
    oc = stats.outcome(st, reached)
    assert oc.tolist() == ["converged_at_goal", "converged_elsewhere", "local_minimum", "feature_lost", "singular",
                           "diverged", "max_iterations", "joint_limit"]


def _synthetic(n=500, seed=0):
    rng = np.random.default_rng(seed)
    rot = rng.uniform(0, 90, n)
    tr = rng.uniform(0, 0.3, n)
    p_ok = 1 - rot / 120
    u = rng.uniform(size=n)
    oc = np.where(u < p_ok, "converged_at_goal", np.where(u < p_ok + 0.1, "converged_elsewhere", "feature_lost"))
    return {
        "outcome": oc, "reached_goal": oc == "converged_at_goal",
        "iterations": rng.integers(50, 200, n), "final_rotation_error_deg": rng.exponential(1e-6, n),
        "final_translation_error_m": rng.exponential(1e-8, n), "path_length_m": rng.uniform(0.1, 1, n),
        "start_rotation_deg": rot, "start_translation_m": tr,
    }


def test_law_summary_against_direct_computation():
    cols = _synthetic()
    s = stats.law_summary(cols, stats.bin_edges(0, 90, 6), stats.bin_edges(0, 0.3, 3))
    ok = cols["outcome"] == "converged_at_goal"
    assert s["runs"] == 500 and s["successes"] == ok.sum() and s["success_rate"] == ok.mean()
    assert s["success_ci95"] == list(stats.wilson_interval(int(ok.sum()), 500))
    assert sum(s["outcomes"].values()) == 500
    assert s["outcomes"]["converged_elsewhere"] == np.sum(cols["outcome"] == "converged_elsewhere")
    assert s["outcomes"]["singular"] == 0 and set(stats.OUTCOME_CLASSES) <= set(s["outcomes"])
    it = cols["iterations"][ok]
    assert s["on_success"]["iterations"]["median"] == np.median(it)
    assert s["on_success"]["iterations"]["p95"] == np.percentile(it, 95)
    assert s["on_success"]["path_length_m"]["median"] == np.median(cols["path_length_m"][ok])
    assert s["on_success"]["path_length_m"]["median"] != np.median(cols["path_length_m"])  # successes only
    # bins counted by hand
    for j, b in enumerate(s["by_rotation_deg"]):
        lo, hi = 15 * j, 15 * (j + 1)
        m = (cols["start_rotation_deg"] >= lo) & ((cols["start_rotation_deg"] < hi) | (j == 5))
        assert b["runs"] == m.sum() and b["successes"] == ok[m].sum()
        assert b["success_ci95"] == list(stats.wilson_interval(int(ok[m].sum()), int(m.sum())))
    assert sum(b["runs"] for b in s["by_translation_m"]) == 500 and len(s["by_translation_m"]) == 3
    rates = [b["success_rate"] for b in s["by_rotation_deg"]]
    assert rates[0] > rates[-1]  # the synthetic success falls with the angle


def test_edge_cases():
    cols = _synthetic(5)
    cols["outcome"][:] = "feature_lost"
    s = stats.law_summary(cols, stats.bin_edges(0, 90, 2), stats.bin_edges(0.1, 0.1, 4))
    assert s["success_rate"] == 0 and s["on_success"]["iterations"]["median"] is None
    assert len(s["by_translation_m"]) == 1 and s["by_translation_m"][0]["runs"] == 5  # a point range: one bin
    x = np.array([0.0, 90.0, 45.0])
    b = stats.binned_success(x, np.array([True, True, False]), np.array([0.0, 45.0, 90.0]))
    assert [r["runs"] for r in b] == [1, 2]  # 90 falls in the last, closed bin
