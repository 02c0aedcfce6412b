"""Geometry throughput: project lines into both cameras and reconstruct them (issue 2).

Batched: :meth:`StereoRig.project_lines` + :meth:`StereoRig.reconstruct` on a batch of
``n`` lines. Baseline, in the same process: a per-line Python loop of the same maths
(eq. 2.1 projection into both cameras, normalisation, interpretation planes, eq. 2.3–2.4
reconstruction, orientation and normalisation) on 3-vectors. Reports lines per second of
both and their ratio; ``python benchmarks/bench_geometry.py`` prints the JSON.
"""

from __future__ import annotations

import json
import time

import numpy as np

from stereovs import StereoRig
from stereovs.geometry import plucker as lines


def _random_lines(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    c = rng.uniform([-0.15, -0.1, 0.7], [0.15, 0.1, 1.5], size=(n, 3))
    d = rng.normal(size=(n, 3))
    d[:, 0] *= 0.3  # keep away from the baseline direction
    p = c - 0.1 * d
    q = c + 0.1 * d
    return lines.from_points(p, q)


def _loop(rig: StereoRig, v, w):
    """The same maths, one line at a time."""
    A_l, B_l = rig.left._A, rig.left._B
    A_r, B_r = rig.right._A, rig.right._B
    Kl, Kr = rig.left.K, rig.right.K
    Rl, Rr, tl, tr = rig.left.R, rig.right.R, rig.left.t, rig.right.t
    c_l = rig.left.center
    out_v = np.empty_like(v)
    out_w = np.empty_like(w)
    for i in range(v.shape[0]):
        vi, wi = v[i], w[i]
        ll = A_l @ wi + B_l @ vi
        ll = ll / np.hypot(ll[0], ll[1])
        lr = A_r @ wi + B_r @ vi
        lr = lr / np.hypot(lr[0], lr[1])
        kl, kr = ll @ Kl, lr @ Kr
        nl, nr = kl @ Rl, kr @ Rr
        dl, dr = kl @ tl, kr @ tr
        vv = np.cross(nl, nr)
        ww = dl * nr - dr * nl
        s = np.linalg.norm(vv)
        sign = np.sign(nl @ (ww - np.cross(c_l, vv)))
        out_v[i] = vv * (sign / s)
        out_w[i] = ww * (sign / s)
    return out_v, out_w


def _best(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def run(n: int = 100_000, n_loop: int = 5_000, repeats: int = 5) -> dict:
    rig = StereoRig.thesis()
    v, w = _random_lines(n)

    def batched():
        ll, lr = rig.project_lines(v, w)
        rec = rig.reconstruct(ll, lr)
        return rec

    rec = batched()
    assert rec.valid.mean() > 0.99, "benchmark lines should be reconstructable"
    lv, lw = _loop(rig, v[:n_loop], w[:n_loop])
    ok = rec.valid[:n_loop]
    np.testing.assert_allclose(lv[ok], rec.v[:n_loop][ok], atol=1e-9)  # same maths, same answer
    t_batch = _best(batched, repeats)
    t_loop = _best(lambda: _loop(rig, v[:n_loop], w[:n_loop]), max(1, repeats // 2))
    batch_rate = n / t_batch
    loop_rate = n_loop / t_loop
    return {
        "geometry_lines_per_s": batch_rate,
        "geometry_loop_lines_per_s": loop_rate,
        "geometry_speedup_vs_loop": batch_rate / loop_rate,
        "geometry_batch_size": n,
        "geometry_baseline": "per-line Python loop of the same projection + reconstruction maths, same process",
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
