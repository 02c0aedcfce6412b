"""Statistics of a campaign: success rates with Wilson 95 % intervals, outcome counts, medians
and 95th percentiles on successes, success against the start rotation and translation.

A run's *outcome* refines the engine's status with the ground truth: ``converged_at_goal``
(status converged and the true pose within the goal tolerance), ``converged_elsewhere``
(converged, but not at the goal), then the engine's ``local_minimum``, ``feature_lost``,
``singular``, ``diverged``, ``max_iterations`` and any robot safety outcome (e.g.
``joint_limit``). *Success* is ``converged_at_goal``; ``reached_goal_rate`` also counts runs
that ended inside the goal tolerance with another status (e.g. settled on the noise floor).
"""

from __future__ import annotations

import math

import numpy as np

#: the outcome classes always present in the counts (others appear when they occur)
OUTCOME_CLASSES = (
    "converged_at_goal", "converged_elsewhere", "local_minimum", "feature_lost", "singular", "diverged", "max_iterations",
)
Z95 = 1.959963984540054  # two-sided 95 % standard normal quantile


def outcome(status, reached_goal) -> np.ndarray:
    """Outcome class ``(B,)`` of each run from the engine's status and ``reached_goal``."""
    status = np.asarray(status).astype(str)
    reached = np.asarray(reached_goal, bool)
    conv = status == "converged"
    return np.where(conv & reached, "converged_at_goal", np.where(conv, "converged_elsewhere", status)).astype(str)


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (no continuity correction); ``(nan, nan)``
    when ``n = 0``."""
    if n <= 0:
        return (math.nan, math.nan)
    p = successes / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact bounds at p = 0 and p = 1
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


def _quantiles(x) -> dict:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"median": None, "p95": None, "n": 0}
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "n": int(x.size)}


def bin_edges(lo: float, hi: float, bins: int) -> np.ndarray:
    """``bins + 1`` equal-width edges over ``[lo, hi]`` (one bin if the range is a point)."""
    if hi <= lo:
        return np.array([lo, lo])
    return np.linspace(lo, hi, bins + 1)


def binned_success(x, success, edges) -> list[dict]:
    """Success rate with its Wilson interval in each bin ``[e_j, e_{j+1})`` (last bin closed)."""
    x = np.asarray(x, float)
    success = np.asarray(success, bool)
    if edges[-1] <= edges[0]:
        idx = np.zeros(x.shape, int)
        nb = 1
    else:
        nb = len(edges) - 1
        idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, nb - 1)
    out = []
    for j in range(nb):
        m = idx == j
        n, k = int(m.sum()), int(success[m].sum())
        lo, hi = wilson_interval(k, n)
        out.append({
            "lo": float(edges[j]), "hi": float(edges[min(j + 1, len(edges) - 1)]), "runs": n, "successes": k,
            "success_rate": k / n if n else None, "success_ci95": [lo, hi] if n else [None, None],
        })
    return out


def law_summary(cols: dict, rotation_edges, translation_edges) -> dict:
    """Statistics of one law's runs (columns as arrays; only simulated runs)."""
    oc = np.asarray(cols["outcome"]).astype(str)
    n = int(oc.size)
    success = oc == "converged_at_goal"
    k = int(success.sum())
    lo, hi = wilson_interval(k, n)
    counts = {c: int(np.sum(oc == c)) for c in OUTCOME_CLASSES}
    for extra in sorted(set(oc.tolist()) - set(OUTCOME_CLASSES)):
        counts[extra] = int(np.sum(oc == extra))
    reached = np.asarray(cols["reached_goal"], bool)
    kr = int(reached.sum())
    s = success
    return {
        "runs": n,
        "successes": k,
        "success_rate": k / n if n else None,
        "success_ci95": [lo, hi] if n else [None, None],
        "reached_goal_rate": kr / n if n else None,
        "reached_goal_ci95": list(wilson_interval(kr, n)) if n else [None, None],
        "outcomes": counts,
        "on_success": {
            "iterations": _quantiles(np.asarray(cols["iterations"])[s]),
            "final_rotation_error_deg": _quantiles(np.asarray(cols["final_rotation_error_deg"])[s]),
            "final_translation_error_m": _quantiles(np.asarray(cols["final_translation_error_m"])[s]),
            "path_length_m": _quantiles(np.asarray(cols["path_length_m"])[s]),
        },
        "converged_elsewhere": {
            "final_rotation_error_deg": _quantiles(np.asarray(cols["final_rotation_error_deg"])[oc == "converged_elsewhere"]),
            "final_translation_error_m": _quantiles(np.asarray(cols["final_translation_error_m"])[oc == "converged_elsewhere"]),
        },
        "by_rotation_deg": binned_success(cols["start_rotation_deg"], success, rotation_edges),
        "by_translation_m": binned_success(cols["start_translation_m"], success, translation_edges),
    }
