"""The run keys computed for a whole batch at once are NumPy's SeedSequence children, bit for
bit (seeds and run numbers of one and of several 32-bit words, the campaign's start-pose
entropy [seed, tag])."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stereovs.campaign import sampling
from stereovs.sim import noise


def _numpy(entropy, ids):
    return np.array([np.random.SeedSequence(entropy, spawn_key=(int(i),)).generate_state(1, np.uint64)[0] for i in ids],
                    dtype=np.uint64)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**80), ids=st.lists(st.integers(0, 2**63 - 1), min_size=1, max_size=20))
def test_spawned_keys_are_seed_sequence_children(seed, ids):
    assert np.array_equal(noise.run_keys(seed, ids), _numpy(seed, ids))


def test_word_boundaries_and_a_batch():
    ids = np.concatenate([np.arange(300), [2**32 - 1, 2**32, 2**32 + 1, 2**62]])
    for seed in (0, 1, 2**32 - 1, 2**32, 2**64 + 3):
        assert np.array_equal(noise.run_keys(seed, ids), _numpy(seed, ids)), seed
    # a run's key does not depend on the runs around it
    assert np.array_equal(noise.run_keys(5, ids[::-1]), noise.run_keys(5, ids)[::-1])


@pytest.mark.parametrize("seed", [0, 7, 123456789, 2**40])
def test_start_keys_are_the_tagged_seed_sequence_children(seed):
    ids = np.arange(0, 5000, 7)
    assert np.array_equal(sampling.start_keys(seed, ids), _numpy([seed, sampling.SAMPLING_TAG], ids))


def test_negative_run_numbers_are_refused():
    with pytest.raises(ValueError, match="≥ 0"):
        noise.run_keys(1, [3, -1])
    with pytest.raises(ValueError, match="≥ 0"):
        noise.run_keys(-1, [3])
