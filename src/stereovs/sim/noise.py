"""Reproducible, vectorised random numbers keyed by run (counter-based).

Each run ``i`` of a simulation or campaign with seed ``s`` gets a 64-bit key from
``numpy.random.SeedSequence(s, spawn_key=(i,))`` — the same key as the ``i``-th child of
``SeedSequence(s).spawn(...)``. Random numbers are then a pure function of
``(key, stream, index)`` through the SplitMix64 finaliser, computed for the whole batch at
once. Results therefore do not depend on how runs are batched, chunked or distributed.
"""

from __future__ import annotations

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def _splitmix(z: np.ndarray) -> np.ndarray:
    z = z.copy()
    z ^= z >> np.uint64(30)
    z *= _M1
    z ^= z >> np.uint64(27)
    z *= _M2
    z ^= z >> np.uint64(31)
    return z


def run_keys(seed: int, run_ids) -> np.ndarray:
    """64-bit keys ``(B,)`` of runs ``run_ids`` for ``seed`` (SeedSequence children)."""
    ids = np.asarray(run_ids, dtype=np.int64).reshape(-1)
    return np.array(
        [np.random.SeedSequence(int(seed), spawn_key=(int(i),)).generate_state(1, np.uint64)[0] for i in ids],
        dtype=np.uint64,
    )


def uniform(keys: np.ndarray, stream: int, shape: tuple[int, ...]) -> np.ndarray:
    """Uniform numbers in [0, 1) of shape ``(B,) + shape`` for stream number ``stream``."""
    keys = np.asarray(keys, dtype=np.uint64)
    n = int(np.prod(shape)) if shape else 1
    with np.errstate(over="ignore"):
        base = _splitmix(keys ^ (np.uint64(stream) * _GOLDEN + np.uint64(0x632BE59BD9B4E019)))
        idx = np.arange(1, n + 1, dtype=np.uint64) * _GOLDEN
        z = _splitmix(base[:, None] + idx[None, :])
    u = (z >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)
    return u.reshape((keys.shape[0],) + tuple(shape))


def symmetric(keys: np.ndarray, stream: int, shape: tuple[int, ...], half_width: float) -> np.ndarray:
    """Uniform numbers in ``[−half_width, half_width)``."""
    return (2.0 * uniform(keys, stream, shape) - 1.0) * half_width


def normal(keys: np.ndarray, stream: int, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normal numbers (Box–Muller on two uniform streams)."""
    u1 = uniform(keys, 2 * stream + 1, shape)
    u2 = uniform(keys, 2 * stream + 2, shape)
    return np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * np.pi * u2)
