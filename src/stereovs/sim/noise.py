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


# numpy.random.SeedSequence's hash (NumPy's bit_generator, after M. E. O'Neill's seed_seq):
# a pool of 4 uint32 words, mixed with its own multiplicative constants
_POOL = 4
_INIT_A, _MULT_A, _INIT_B, _MULT_B = 0x43B0D7E5, 0x931E8875, 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R, _MASK32 = 0xCA01F9DD, 0x4973F715, 0xFFFFFFFF


def _words(n: int) -> list[int]:
    """The uint32 words of a non-negative integer, least significant first (``[0]`` for 0),
    as SeedSequence reads an entropy or spawn-key integer."""
    if n < 0:
        raise ValueError(f"seed and run numbers must be ≥ 0, got {n}")
    out = [n & _MASK32]
    n >>= 32
    while n:
        out.append(n & _MASK32)
        n >>= 32
    return out


def _xorshift(x: np.ndarray) -> np.ndarray:
    return x ^ (x >> np.uint32(16))


def spawned_keys(entropy, run_ids) -> np.ndarray:
    """``SeedSequence(entropy, spawn_key=(i,)).generate_state(1, np.uint64)[0]`` for every
    ``i`` of ``run_ids``, computed for all runs at once (the same uint32 arithmetic, vectorised
    over runs; ``tests/sim/test_noise_keys.py`` checks it against NumPy). ``entropy``: a
    non-negative integer or a sequence of them."""
    ids = np.asarray(run_ids, dtype=np.int64).reshape(-1)
    if ids.size and ids.min() < 0:
        raise ValueError(f"run numbers must be ≥ 0, got {int(ids.min())}")
    prefix = [w for e in (entropy if isinstance(entropy, (list, tuple)) else [entropy]) for w in _words(int(e))]
    prefix += [0] * (_POOL - len(prefix))  # a spawned sequence pads its entropy to the pool size
    out = np.empty(ids.size, dtype=np.uint64)
    u = ids.astype(np.uint64)
    wide = u > np.uint64(_MASK32)  # run numbers of two words (≥ 2³²): their own pass
    for sel, n_id in ((~wide, 1), (wide, 2)):
        if not sel.any():
            continue
        v = u[sel]
        words = [np.full(v.size, w, np.uint32) for w in prefix]
        words += [(v >> np.uint64(32 * j) & np.uint64(_MASK32)).astype(np.uint32) for j in range(n_id)]
        out[sel] = _generate(_mix_entropy(words))
    return out


def _mix_entropy(entropy: list[np.ndarray]) -> list[np.ndarray]:
    hc = _INIT_A

    def hashmix(value):
        nonlocal hc
        value = value ^ np.uint32(hc)
        hc = (hc * _MULT_A) & _MASK32
        return _xorshift(value * np.uint32(hc))

    def mix(x, y):
        return _xorshift(np.uint32(_MIX_L) * x - np.uint32(_MIX_R) * y)

    pool = [hashmix(entropy[i]) for i in range(_POOL)]  # the entropy is at least the pool size
    for i_src in range(_POOL):
        for i_dst in range(_POOL):
            if i_src != i_dst:
                pool[i_dst] = mix(pool[i_dst], hashmix(pool[i_src]))
    for i_src in range(_POOL, len(entropy)):
        for i_dst in range(_POOL):
            pool[i_dst] = mix(pool[i_dst], hashmix(entropy[i_src]))
    return pool


def _generate(pool: list[np.ndarray]) -> np.ndarray:
    """``generate_state(1, np.uint64)``: two uint32 words, the first the low half."""
    hc, half = _INIT_B, []
    for i in range(2):
        value = pool[i % _POOL] ^ np.uint32(hc)
        hc = (hc * _MULT_B) & _MASK32
        half.append(_xorshift(value * np.uint32(hc)))
    return half[0].astype(np.uint64) | (half[1].astype(np.uint64) << np.uint64(32))


def run_keys(seed: int, run_ids) -> np.ndarray:
    """64-bit keys ``(B,)`` of runs ``run_ids`` for ``seed`` (SeedSequence children)."""
    return spawned_keys(int(seed), run_ids)


def uniform(keys: np.ndarray, stream, shape: tuple[int, ...]) -> np.ndarray:
    """Uniform numbers in [0, 1) of shape ``(B,) + shape`` for stream number ``stream`` (an
    integer ≥ 0, or one per run ``(B,)``: runs of a streamed batch are at their own iterations)."""
    keys = np.asarray(keys, dtype=np.uint64)
    n = int(np.prod(shape)) if shape else 1
    with np.errstate(over="ignore"):
        base = _splitmix(keys ^ (np.asarray(stream, dtype=np.uint64) * _GOLDEN + np.uint64(0x632BE59BD9B4E019)))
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
