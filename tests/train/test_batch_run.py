"""The one evaluator loop (train/batch_run.py): chunking, padding, order, early stop."""

import functools

import jax.numpy as jnp
import numpy as np
import pytest

from envs import ConfigError
from train import batch_run, sharding


@functools.lru_cache(maxsize=1)
def _program():
    def local(scale, seeds):
        return {"x": seeds.astype(jnp.float32) * scale, "pair": jnp.stack([seeds, seeds], -1)}

    return batch_run.worlds_program(local, sharding.world_mesh(), n_replicated=1)


def test_outputs_are_in_seed_order_whatever_the_chunking():
    seeds = np.arange(100, 123)
    want = seeds.astype(np.float32) * 2.0
    for batch in (1, 5, 7, 23, 64):
        out, timing = batch_run.run_seeds(_program(), (np.float32(2.0),), seeds, batch=batch,
                                          progress=False)
        np.testing.assert_array_equal(out["x"], want)  # padded worlds dropped
        assert out["pair"].shape == (23, 2) and timing["chunk_size"] <= max(batch, 1) + 1
    # 23 at 7: 4 chunks evened out to 6 worlds each, the last padded
    assert batch_run.chunk_size(23, 7, sharding.world_mesh()) == 6


def test_exact_chunks_and_an_early_stop():
    seen = []

    def consume(out, chunk_seeds, index):
        seen.append((index, chunk_seeds.tolist()))
        np.testing.assert_array_equal(out["x"], chunk_seeds * 3.0)
        return StopIteration if index == 1 else index

    kept, _ = batch_run.run_seeds(_program(), (np.float32(3.0),), np.arange(10), batch=4,
                                  exact=True, progress=False, consume=consume)
    assert seen == [(0, [0, 1, 2, 3]), (1, [4, 5, 6, 7])] and kept == [0]


def test_bad_seeds_and_batch_are_refused():
    with pytest.raises(ConfigError, match="seeds"):
        batch_run.run_seeds(_program(), (np.float32(1.0),), [], batch=4, progress=False)
    with pytest.raises(ConfigError, match="batch"):
        batch_run.run_seeds(_program(), (np.float32(1.0),), [1, 2], batch=0, progress=False)
