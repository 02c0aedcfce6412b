"""The numerical noise floor of the campaign results: the built-in campaigns run with every
law's screw perturbed by a few ulps, for ``compare_campaigns.py --noise``.

    python benchmarks/noise_floor.py OUT --scale 2            # every screw × (1 + 2 eps)
    python benchmarks/noise_floor.py OUT --random 1           # each component × (1 + u·4 eps), u ~ U[−1, 1], seed 1
    python benchmarks/noise_floor.py OUT --random 1 -- svs_robust pbvs_laws    # some campaigns only

It perturbs the output of every registered law's ``step`` (``LawOutput.twist``) before
anything else sees it (the ``[visibility]`` layer included), then runs each campaign in this
process (``--workers 1``, so the patched classes are the ones that run) into ``OUT/<name>``.
Run it with the *old* code on ``PYTHONPATH`` (e.g. a ``git worktree`` of the commit before a
change): the differences between those results and the old code's unperturbed ones are what
rounding alone does — a run that flips outcome or iteration count under a few ulps sits on a
stop-rule threshold, and a converged run's final error (≈ 1e-10 m) moves by ≈ 1e-14 m. A
change that reorders floating-point sums cannot be held to less. A uniform scale and random
per-component scales probe different directions: use several of each (a run can be sensitive
to one direction only).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np


def patch_laws(scale_ulps: float | None, seed: int | None) -> None:
    """Wrap every registered law's ``step`` so that its twist is perturbed (see the module doc)."""
    from stereovs.control import registry

    eps = np.finfo(float).eps
    calls = [0]
    for name in registry.names():
        cls = registry.get(name)
        if getattr(cls.step, "_noise_floor", False):
            continue
        inner = cls.step

        def step(self, obs, state, _inner=inner):
            out, new_state = _inner(self, obs, state)
            tw = np.asarray(out.twist, float)
            if seed is None:
                f = 1.0 + scale_ulps * eps
            else:
                calls[0] += 1
                rng = np.random.default_rng([seed, calls[0]])
                f = 1.0 + rng.uniform(-1.0, 1.0, tw.shape) * 4.0 * eps
            return dataclasses.replace(out, twist=tw * f), new_state

        step._noise_floor = True
        cls.step = step


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--scale", type=float, metavar="K", help="every screw × (1 + K eps)")
    g.add_argument("--random", type=int, metavar="SEED", help="each component × (1 + u·4 eps), u ~ U[−1, 1]")
    ap.add_argument("campaigns", nargs="*", help="built-in campaign names (default: all)")
    ns = ap.parse_args(argv)
    from stereovs.campaign import spec
    from stereovs.cli.main import main as stereovs_main

    patch_laws(ns.scale, ns.random)
    names = ns.campaigns or spec.builtin_names()
    failed = []
    for name in names:
        rc = stereovs_main(["campaign", name, "--out", str(ns.out / name), "--workers", "1", "--no-plots", "--quiet",
                            "--overwrite"])
        if rc != 0:
            failed.append(name)
    if failed:
        print(f"noise_floor: campaigns failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
