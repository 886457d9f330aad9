"""The one evaluator loop (loops/batch_run.py): the worlds of each chunk made by
envs.make_worlds, chunking, padding, order, early stop."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from envs import ConfigError, EnvConfig, make_worlds
from loops import batch_run, sharding

ENV = EnvConfig(n_drones=2, n_neighbours=1)


@dataclasses.dataclass(frozen=True)
class Seeds:
    """The worlds' seeds, scaled, and their first drone's start (to check the worlds)."""

    offset: float = 0.0

    def __call__(self, scale, worlds):
        seeds = worlds.pipeline_state.seed
        return {"x": seeds.astype(jnp.float32) * scale + self.offset,
                "pair": jnp.stack([seeds, seeds], -1), "pos": worlds.pipeline_state.pos}


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_outputs_are_in_seed_order_whatever_the_chunking():
    seeds = np.arange(100, 123)
    want = seeds.astype(np.float32) * 2.0
    made = np.asarray(make_worlds(ENV, seeds).pipeline_state.pos)
    for batch in (1, 5, 7, 23, 64):
        out, timing = batch_run.run_seeds(Seeds(), (np.float32(2.0),), ENV, seeds, batch=batch,
                                          progress=False)
        np.testing.assert_array_equal(out["x"], want)  # padded worlds dropped
        np.testing.assert_array_equal(out["pos"], made)  # the worlds make_worlds makes
        assert out["pair"].shape == (23, 2) and timing["chunk_size"] <= max(batch, 1) + 1
    # 23 at 7: 4 chunks evened out to 6 worlds each, the last padded
    assert batch_run.chunk_size(23, 7, sharding.world_mesh()) == 6


def test_the_noise_seed_reaches_the_worlds():
    seeds = np.arange(5)
    noisy = dataclasses.replace(ENV, stochastic=True)
    key = lambda k: batch_run.run_seeds(  # noqa: E731
        lambda w: {"key": w.pipeline_state.key}, (), noisy, seeds, batch=8, noise_seed=k,
        progress=False)[0]["key"]
    np.testing.assert_array_equal(key(3), np.asarray(make_worlds(noisy, seeds, 3)
                                                     .pipeline_state.key))
    assert not np.array_equal(key(3), key(4))


def test_an_equal_fly_reuses_the_compiled_program():
    seeds = np.arange(6)
    batch_run.run_seeds(Seeds(1.0), (np.float32(1.0),), ENV, seeds, batch=6, progress=False)
    before = batch_run._compiled.cache_info()
    batch_run.run_seeds(Seeds(1.0), (np.float32(3.0),), ENV, seeds, batch=6, progress=False)
    after = batch_run._compiled.cache_info()
    assert (after.hits, after.misses) == (before.hits + 1, before.misses)


def test_exact_chunks_and_an_early_stop():
    seen = []

    def consume(out, chunk_seeds, index):
        seen.append((index, chunk_seeds.tolist()))
        np.testing.assert_array_equal(out["x"], chunk_seeds * 3.0)
        return StopIteration if index == 1 else index

    kept, _ = batch_run.run_seeds(Seeds(), (np.float32(3.0),), ENV, np.arange(10), batch=4,
                                  exact=True, progress=False, consume=consume)
    assert seen == [(0, [0, 1, 2, 3]), (1, [4, 5, 6, 7])] and kept == [0]


def test_bad_seeds_and_batch_are_refused():
    with pytest.raises(ConfigError, match="seeds"):
        batch_run.run_seeds(Seeds(), (np.float32(1.0),), ENV, [], batch=4, progress=False)
    with pytest.raises(ConfigError, match="batch"):
        batch_run.run_seeds(Seeds(), (np.float32(1.0),), ENV, [1, 2], batch=0, progress=False)
    with pytest.raises(ValueError, match=r"2\*\*32"):
        batch_run.run_seeds(Seeds(), (np.float32(1.0),), ENV, [2**32], batch=4, progress=False)
