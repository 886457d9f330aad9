"""The collision replay buffer: insert, sample and drop rules (loops/replay.py)."""

import jax
import jax.numpy as jnp
import numpy as np

from loops import replay as rb


def _states(values):
    """A toy 'world state' pytree per value: {'x': (2,) float, 'n': () int}."""
    v = jnp.asarray(values, jnp.float32)
    return {"x": jnp.stack([v, -v], -1), "n": v.astype(jnp.int32)}


def _example():
    return jax.tree_util.tree_map(lambda x: x[0], _states([0.0]))


def test_insert_fills_free_slots_in_order_then_overwrites_oldest():
    buf = rb.init(_example(), 3)
    buf = rb.insert(buf, _states([1, 2, 3, 4]), jnp.array([True, False, True, False]))
    np.testing.assert_array_equal(buf.valid, [True, True, False])
    np.testing.assert_array_equal(buf.states["n"], [1, 3, 0])
    buf = rb.insert(buf, _states([5, 6]), jnp.array([True, True]))  # free slot 2, then oldest 0
    np.testing.assert_array_equal(buf.states["n"], [6, 3, 5])
    np.testing.assert_array_equal(buf.states["x"][:, 1], [-6, -3, -5])
    assert int(buf.size()) == 3 and int(buf.inserted) == 4
    buf = rb.insert(buf, _states([7]), jnp.array([True]))  # oldest is now slot 1 (value 3)
    np.testing.assert_array_equal(buf.states["n"], [6, 7, 5])


def test_inserts_beyond_capacity_in_one_call_are_dropped():
    buf = rb.init(_example(), 2)
    buf = rb.insert(buf, _states([1, 2, 3]), jnp.ones(3, bool))
    np.testing.assert_array_equal(buf.states["n"], [1, 2])
    assert int(buf.inserted) == 2


def test_sample_only_live_events_and_drop_after_max_replays():
    buf = rb.init(_example(), 4)
    buf = rb.insert(buf, _states([10, 20]), jnp.ones(2, bool))
    key = jax.random.PRNGKey(0)
    seen = set()
    for i in range(3):  # 3 calls x 2 worlds = 6 replays of 2 events
        buf, picked, idx, hit = rb.sample(buf, jax.random.fold_in(key, i), jnp.ones(2, bool), 100)
        assert bool(hit.all())
        seen |= set(np.asarray(picked["n"]).tolist())
        assert set(np.asarray(idx).tolist()) <= {0, 1}
    assert seen <= {10, 20}
    assert int(buf.replays.sum()) == 6
    # With max_replays = 2, every event is dropped once it has been replayed twice.
    buf = rb.init(_example(), 4)
    buf = rb.insert(buf, _states([10]), jnp.ones(1, bool))
    buf, _, _, hit = rb.sample(buf, key, jnp.array([True, False]), 2)
    np.testing.assert_array_equal(hit, [True, False])
    assert bool(buf.valid[0])
    buf, _, _, hit = rb.sample(buf, key, jnp.array([True, False]), 2)
    assert not bool(buf.valid[0])  # replayed twice: dropped
    buf, _, _, hit = rb.sample(buf, key, jnp.array([True, True]), 2)
    assert not bool(hit.any())  # empty buffer: nobody replays
    # A freed slot is reused first.
    buf = rb.insert(buf, _states([30]), jnp.ones(1, bool))
    assert int(buf.states["n"][0]) == 30 and int(buf.replays[0]) == 0


def test_insert_and_sample_are_jittable_and_deterministic():
    buf = rb.init(_example(), 8)
    ins = jax.jit(rb.insert)
    smp = jax.jit(rb.sample, static_argnums=3)
    buf = ins(buf, _states(np.arange(5)), jnp.ones(5, bool))
    a = smp(buf, jax.random.PRNGKey(3), jnp.ones(6, bool), 10)[2]
    b = smp(buf, jax.random.PRNGKey(3), jnp.ones(6, bool), 10)[2]
    np.testing.assert_array_equal(a, b)
