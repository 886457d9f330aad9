"""The control-barrier safety filter (envs/safety.py): its least-squares projection, the bits it
leaves alone, two drones flying head-on, and its determinism."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import EnvConfig, controller_act_fn, make_worlds, observe, rollout
from envs.checks import ConfigError
from envs.safety import CBFConfig, barriers, filter_actions, filter_carry, filtered, project

EMPTY = EnvConfig(n_drones=2, obstacle_density=0.0, episode_steps=500)


def _placed(env, pos, goal, seed=900_000_001):
    """One world of `env` with the drones at `pos` (N, 3), flying to `goal` (N, 3), at rest."""
    w = make_worlds(env, [seed])
    ps = w.pipeline_state.replace(pos=jnp.asarray(pos, jnp.float32)[None],
                                  goal=jnp.asarray(goal, jnp.float32)[None],
                                  vel=jnp.zeros((1, env.n_drones, 3), jnp.float32))
    return w.replace(pipeline_state=ps, obs=jax.vmap(lambda s: observe(env, s))(ps))


def test_projection_is_the_least_squares_point_of_the_constraints():
    rng = np.random.default_rng(0)
    g = rng.normal(size=(512, 3, 3))
    g /= np.linalg.norm(g, axis=-1, keepdims=True)
    # well-conditioned normals (the ascent converges slowly on nearly parallel ones)
    g = g[np.linalg.eigvalsh(g @ np.swapaxes(g, 1, 2))[:, 0] > 0.3][:64].astype(np.float32)
    assert g.shape[0] == 64
    a0 = rng.normal(size=(64, 3)).astype(np.float32) * 3.0
    b = rng.normal(size=(64, 3)).astype(np.float32)
    a = np.asarray(project(jnp.asarray(g), jnp.asarray(b), jnp.asarray(a0), 200))
    slack = np.einsum("ncd,nd->nc", g, a) - b
    assert slack.min() > -1e-4  # feasible (three constraints in 3-D: always)
    # KKT: a - a0 = sum lam_c g_c with lam >= 0 and lam_c = 0 where the constraint is slack
    for i in range(64):
        active = slack[i] < 1e-4
        if not active.any():
            assert np.array_equal(a[i], a0[i])
            continue
        lam, *_ = np.linalg.lstsq(g[i][active].T, a[i] - a0[i], rcond=None)
        assert np.allclose(g[i][active].T @ lam, a[i] - a0[i], atol=1e-3)
        assert lam.min() > -1e-3
    # one constraint: the closed form a0 + max(0, b - g.a0) g
    one = np.asarray(project(jnp.asarray(g[:, :1]), jnp.asarray(b[:, :1]), jnp.asarray(a0), 1))
    want = a0 + np.maximum(0.0, b[:, :1] - np.sum(g[:, 0] * a0, -1, keepdims=True)) * g[:, 0]
    assert np.allclose(one, want, atol=1e-5)


def test_no_active_barrier_leaves_the_action_bitwise():
    env = EMPTY
    w = _placed(env, [[-1.0, 0.0, 2.0], [1.0, 0.0, 2.0]], [[-1.0, 0.0, 2.0], [1.0, 0.0, 2.0]])
    act = controller_act_fn(env)
    base = rollout(env, act, None, w, 200, record=True)
    filt = rollout(env, filtered(env, CBFConfig(), act), filter_carry(None, (1, 2)), w, 200,
                   record=True)
    assert int(filt.carry.steps.sum()) == 0
    for k in ("pos", "vel", "events"):
        assert np.array_equal(np.asarray(base.trace[k]), np.asarray(filt.trace[k])), k
    # step level: in a real world, every drone the filter leaves alone keeps its action's bits
    env4 = EnvConfig(n_drones=4)
    worlds = make_worlds(env4, np.arange(900_000_000, 900_000_016))
    # thrusts from none to about hover: a slow barrier (alpha 1/s) stops the weakest falling
    actions = jax.random.uniform(jax.random.PRNGKey(1), (16, 4, 4), minval=-1.0, maxval=0.2)
    slow = CBFConfig(alpha=1.0)
    out, active, shift = jax.jit(jax.vmap(lambda s, a: filter_actions(env4, slow, s, a)))(
        worlds.pipeline_state, actions)
    keep = ~np.asarray(active)
    assert keep.any() and (~keep).any()
    assert np.array_equal(np.asarray(out)[keep], np.asarray(actions)[keep])
    assert np.all(np.asarray(shift)[keep] == 0.0) and np.all(np.asarray(shift)[~keep] > 0.0)


def test_two_drones_head_on_are_kept_apart():
    env = EMPTY
    # head-on along x, 5 cm off the axis so that they can pass each other (exactly on it, the
    # filter stops both and they deadlock: docs/safety-filter.md)
    w = _placed(env, [[-2.0, 0.0, 2.0], [2.0, 0.05, 2.0]], [[2.0, 0.0, 2.0], [-2.0, 0.0, 2.0]])
    act = controller_act_fn(env)
    arm = env.vehicle.arm

    def closest(res):
        p = np.asarray(res.trace["pos"])[:, 0]
        return float(np.linalg.norm(p[:, 0] - p[:, 1], axis=-1).min())

    # a slower barrier than the default's 6/s, which was chosen behind the policy: behind this
    # blind controller, flying at its goal at full speed, 6/s leaves the pair touching
    # (docs/safety-filter.md, where it fails)
    cfg = CBFConfig(alpha=3.0)
    base = rollout(env, act, None, w, 500, record=True)
    filt = rollout(env, filtered(env, cfg, act), filter_carry(None, (1, 2)), w, 500,
                   record=True)
    assert closest(base) < 2.0 * arm  # the scripted controller flies straight through
    assert closest(filt) > 2.0 * arm
    assert int(filt.carry.steps.min()) > 0
    # and both still arrive
    final = np.asarray(filt.state.pipeline_state.pos[0])
    assert np.all(np.linalg.norm(final - np.asarray(w.pipeline_state.goal[0]), axis=-1) < 0.5)


def test_barriers_see_columns_floor_and_walls():
    env = EnvConfig(n_drones=2)
    w = make_worlds(env, [900_000_001]).pipeline_state
    axis = np.asarray(w.obstacles[0, 0])
    r, arm = env.obstacle_radius, env.vehicle.arm
    pos = np.asarray(w.pos[0]).copy()
    pos[0] = [axis[0] + r + arm + 0.3, axis[1], 2.0]  # 0.3 m from the column, flying at it
    pos[1] = [0.0, 0.0, arm + 0.5]  # 0.5 m above the floor, falling
    vel = np.zeros_like(pos)
    vel[0] = [-1.0, 0.0, 0.0]
    vel[1] = [0.0, 0.0, -1.0]
    one = jax.tree.map(lambda x: x[0], w).replace(pos=jnp.asarray(pos), vel=jnp.asarray(vel))
    cfg = CBFConfig(margin=0.1, alpha=3.0, neighbours=1, columns=1)
    g, b = barriers(env, cfg, one)
    assert g.shape == (2, 1 + 1 + 6, 3)
    # drone 0's column row: normal +x, b = -(0 + 2 alpha (-1) + alpha^2 0.2)
    assert np.allclose(np.asarray(g[0, 1]), [1.0, 0.0, 0.0], atol=1e-5)
    assert np.isclose(float(b[0, 1]), -(2 * 3.0 * -1.0 + 9.0 * 0.2), atol=1e-4)
    # drone 1's floor row: normal +z, b = -(2 alpha (-1) + alpha^2 0.4)
    assert np.allclose(np.asarray(g[1, 2]), [0.0, 0.0, 1.0])
    assert np.isclose(float(b[1, 2]), -(2 * 3.0 * -1.0 + 9.0 * 0.4), atol=1e-4)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_filtered_runs_are_deterministic_and_independent_of_the_batch():
    env = EnvConfig(n_drones=4, episode_steps=120)
    seeds = np.arange(900_000_000, 900_000_006)
    act = controller_act_fn(env)
    fn = filtered(env, CBFConfig(), act)
    run = lambda s: rollout(env, fn, filter_carry(None, (len(s), env.n_drones)),
                            make_worlds(env, s), 120)
    a, b, alone = run(seeds), run(seeds), run(seeds[3:4])
    assert int(a.carry.steps.sum()) > 0
    for x, y in ((a, b), (jax.tree.map(lambda v: v[3:4], a), alone)):
        assert np.array_equal(np.asarray(x.state.pipeline_state.pos),
                              np.asarray(y.state.pipeline_state.pos))
        assert np.array_equal(np.asarray(x.carry.steps), np.asarray(y.carry.steps))


@pytest.mark.parametrize("bad", [{"alpha": 0.0}, {"margin": -0.1}, {"responsibility": 1.5},
                                 {"iterations": 0}])
def test_config_refuses_what_it_cannot_mean(bad):
    with pytest.raises(ConfigError):
        CBFConfig(**bad)
