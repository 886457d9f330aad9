"""Same seeds, same results, bitwise; batch composition does not change a world's results."""

import jax
import numpy as np
import pytest

from envs import EnvConfig, controller_act_fn, make_worlds, rollout

CFG = EnvConfig()
ACT = controller_act_fn(CFG)


def _leaves_equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb)
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb, strict=True))


def test_same_seeds_bitwise_identical_twice():
    seeds = np.arange(100, 108)
    a = rollout(CFG, ACT, None, make_worlds(CFG, seeds), 400, record=True)
    b = rollout(CFG, ACT, None, make_worlds(CFG, seeds), 400, record=True)
    ev = np.asarray(a.trace["events"]).sum((0, 1, 2))  # per kind: drone, obstacle, floor, wall
    assert ev[0] > 0 and ev[1] > 0  # the random responses were exercised
    assert _leaves_equal(a.trace, b.trace)
    assert _leaves_equal(a.state, b.state)
    assert _leaves_equal(a.metrics, b.metrics)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_world_alone_equals_world_in_batch_of_256():
    seeds = np.arange(2000, 2256)
    k = 17
    batch = rollout(CFG, ACT, None, make_worlds(CFG, seeds), CFG.episode_steps)
    alone = rollout(CFG, ACT, None, make_worlds(CFG, seeds[k:k + 1]), CFG.episode_steps)
    for name, v in alone.metrics.items():
        np.testing.assert_array_equal(np.asarray(v[0]), np.asarray(batch.metrics[name][k]),
                                      err_msg=name)
    # Stronger than the metrics: the whole final state matches bit for bit.
    pick = jax.tree_util.tree_map(lambda x: x[k], batch.state.pipeline_state)
    assert _leaves_equal(jax.tree_util.tree_map(lambda x: x[0], alone.state.pipeline_state), pick)
    # Every response kind happened somewhere in the batch, and downwash acted: switched off, the
    # same worlds end elsewhere.
    for kind in ("drone", "obstacle", "floor", "wall"):
        assert int(np.asarray(batch.metrics[f"{kind}_collisions"]).sum()) > 0, kind
    no_dw = EnvConfig(downwash=False)
    off = rollout(no_dw, controller_act_fn(no_dw), None, make_worlds(no_dw, seeds), 300)
    on = rollout(CFG, ACT, None, make_worlds(CFG, seeds), 300)
    assert not np.array_equal(np.asarray(off.state.pipeline_state.pos),
                              np.asarray(on.state.pipeline_state.pos))


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_stochastic_mode_differs_across_noise_seeds_only():
    cfg = EnvConfig(stochastic=True)
    act = controller_act_fn(cfg)
    seeds = np.arange(300, 304)
    a = rollout(cfg, act, None, make_worlds(cfg, seeds, noise_seed=0), 200, record=True)
    a2 = rollout(cfg, act, None, make_worlds(cfg, seeds, noise_seed=0), 200, record=True)
    b = rollout(cfg, act, None, make_worlds(cfg, seeds, noise_seed=1), 200, record=True)
    assert _leaves_equal(a.trace, a2.trace)
    pa, pb = np.asarray(a.trace["pos"]), np.asarray(b.trace["pos"])
    assert not np.array_equal(pa, pb)
    # Same worlds (layout, starts, goals): the difference is the noise, and it stays small.
    np.testing.assert_array_equal(np.asarray(a.state.pipeline_state.goal),
                                  np.asarray(b.state.pipeline_state.goal))
    assert np.abs(pa[:20] - pb[:20]).max() < 0.05
    # The deterministic mode has no noise: its observation is exact.
    d = rollout(CFG, ACT, None, make_worlds(CFG, seeds), 1, record=True, record_obs=True)
    w = make_worlds(CFG, seeds).pipeline_state
    z_obs = np.asarray(d.trace["obs"][0, :, :, 18])
    np.testing.assert_array_equal(z_obs, np.asarray(w.pos[..., 2]))


def _bytes_equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(
        np.asarray(x).tobytes() == np.asarray(y).tobytes() for x, y in zip(la, lb, strict=True))


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_draws_made_only_where_read_give_every_world_its_dense_step_byte_for_byte(monkeypatch):
    # batched_step draws the responses' noise only for the drones that read it (envs.runner);
    # the step of one world alone draws every drone's. Byte for byte (signed zeros included)
    # the same trajectory, with the sparse path, and with the capacity forced below the need
    # (every step that needs a draw falls back to drawing all).
    import jax.numpy as jnp

    from envs import env as _env
    from envs import runner

    worlds = make_worlds(CFG, np.arange(300, 332))

    def run(step_fn):
        def body(c, _):
            carry, st = c
            carry, a, _ = ACT(carry, st.obs)
            needs = jax.vmap(lambda s, x: _env.advance(CFG, s, x).contacts.needs_draws)(st, a)
            nxt = step_fn(st, a)
            return (carry, nxt), (nxt.pipeline_state.pos, jnp.sum(needs))
        (_, final), (pos, needs) = jax.lax.scan(body, (None, worlds), None, length=400)
        return final, pos, needs

    dense = jax.jit(lambda: run(jax.vmap(lambda s, a: _env.step(CFG, s, a))))()
    sparse = jax.jit(lambda: run(lambda s, a: runner.batched_step(CFG, s, a)))()
    assert int(np.asarray(sparse[2]).sum()) > 0  # some steps needed draws
    assert runner.draw_capacity(32 * CFG.n_drones) < 32 * CFG.n_drones  # the sparse path ran
    assert _bytes_equal(dense[:2], sparse[:2])
    monkeypatch.setattr(runner, "draw_capacity", lambda n: 1)
    fallback = jax.jit(lambda: run(lambda s, a: runner.batched_step(CFG, s, a)))()
    assert int(np.asarray(fallback[2]).max()) > 1  # some steps needed more rows than 1
    assert _bytes_equal(dense[:2], fallback[:2])
