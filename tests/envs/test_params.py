"""EnvParams: the world's numbers as a traced pytree. At the config's values every bit is the
config's; one rollout vmaps over worlds of different mass and noise; randomisation draws each
world from its own id; bad params are refused with the field named."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import (
    ConfigError,
    EnvConfig,
    EnvParams,
    Randomisation,
    Randomised,
    make_worlds,
    randomise,
    rollout,
)
from envs.params import scale

EMPTY1 = EnvConfig(n_drones=1, obstacle_density=0.0, grace_steps=0)
SMALL = EnvConfig(n_drones=4, episode_steps=60, grace_steps=0)


def _constant(action):
    def act_fn(carry, obs):
        return carry, jnp.broadcast_to(jnp.asarray(action, jnp.float32), obs.shape[:-1] + (4,)), {}
    return act_fn


def _leaves_equal(a, b) -> bool:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    if len(la) != len(lb):
        return False
    return all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
               for x, y in zip(la, lb, strict=True))


@pytest.mark.parametrize("stochastic", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_the_configs_params_and_factors_of_one_change_no_bit(stochastic):
    cfg = dataclasses.replace(SMALL, stochastic=stochastic)
    seeds = [3, 11, 12]
    nominal = EnvParams.from_config(cfg)
    ones = scale(nominal, **{k: 1.0 for k in ("mass", "inertia", "thrust_to_weight",
                                              "motor_tau", "gravity", "pos_noise")})
    runs = [rollout(cfg, _constant([0.1, -0.2, 0.3, 0.05]), None,
                    make_worlds(cfg, seeds, noise_seed=5, params=p), cfg.episode_steps,
                    record=True)
            for p in (None, nominal, ones)]
    assert _leaves_equal(ones, nominal)
    for other in runs[1:]:
        assert _leaves_equal(runs[0].trace, other.trace)
        assert _leaves_equal(runs[0].state, other.state)


def test_one_rollout_flies_worlds_of_different_mass():
    # Three copies of one world, masses x 0.8, 1, 1.2, all at the nominal hover command: the
    # nominal one holds, the light one climbs, the heavy one sinks at g (1/1.2 - 1).
    cfg = EMPTY1
    steps, dt = 50, cfg.sim_dt * cfg.sim_substeps
    factors = jnp.asarray([0.8, 1.0, 1.2], jnp.float32)
    params = scale(jax.tree_util.tree_map(lambda x: jnp.stack([x] * 3),
                                          EnvParams.from_config(cfg)), mass=factors)
    worlds = make_worlds(cfg, [7, 7, 7], params=params)
    hover = np.sqrt(cfg.vehicle.hover_cmd)
    worlds = worlds.replace(pipeline_state=worlds.pipeline_state.replace(
        motor=jnp.full((3, 1, 4), hover, jnp.float32)))
    a = 2.0 * cfg.vehicle.hover_cmd - 1.0
    res = rollout(cfg, _constant([a] * 4), None, worlds, steps)
    dz = np.asarray(res.state.pipeline_state.pos[:, 0, 2] - worlds.pipeline_state.pos[:, 0, 2])
    assert dz[0] > 0.1 and abs(dz[1]) < 0.01 and dz[2] < -0.1, dz
    expected = 0.5 * cfg.vehicle.gravity * (1 / 1.2 - 1) * (steps * dt) ** 2
    assert dz[2] == pytest.approx(expected, rel=0.1)
    # the nominal row is the nominal world, bit for bit
    alone = rollout(cfg, _constant([a] * 4), None,
                    jax.tree_util.tree_map(lambda x: x[1:2], worlds), steps)
    assert np.array_equal(np.asarray(alone.state.pipeline_state.pos[0]),
                          np.asarray(res.state.pipeline_state.pos[1]))


def test_sensor_noise_levels_are_per_world():
    cfg = dataclasses.replace(SMALL, stochastic=True)
    base = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 2), EnvParams.from_config(cfg))
    params = scale(base, pos_noise=jnp.asarray([1.0, 2.0], jnp.float32))
    noisy = make_worlds(cfg, [4, 4], noise_seed=2, params=params).obs
    clean = make_worlds(dataclasses.replace(cfg, stochastic=False), [4, 4]).obs
    dev = np.asarray(noisy - clean)
    assert np.abs(dev[0]).max() > 0
    # position (relative to the goal: columns 0-2) twice as noisy, velocity and rates as noisy
    np.testing.assert_allclose(dev[1][:, :3], 2 * dev[0][:, :3], rtol=1e-3, atol=1e-6)
    np.testing.assert_array_equal(dev[1][:, 3:18], dev[0][:, 3:18])


def test_randomise_draws_each_world_from_its_id_alone():
    p = EnvParams.from_config(SMALL)
    key = jax.random.PRNGKey(0)
    spec = Randomisation(mass=0.2, pos_noise=0.5)
    many = randomise(p, key, spec, ids=np.asarray([5, 7, 9], np.uint32))
    one = randomise(p, key, Randomisation(mass=0.2, pos_noise=0.5, inertia=0.1),
                    ids=np.asarray([9], np.uint32))
    assert float(many.mass[2]) == float(one.mass[0])
    ratio = np.asarray(many.mass) / float(p.mass)
    assert np.all((ratio >= 0.8) & (ratio <= 1.2)) and len(set(ratio.tolist())) == 3
    np.testing.assert_allclose(np.asarray(many.inv_mass) * np.asarray(many.mass), 1, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(many.max_thrust), float(p.max_thrust))
    drawn = Randomised(spec, seed=0).params(SMALL, [9, 5])
    assert float(drawn.mass[0]) == float(many.mass[2])


def test_bad_params_and_spreads_are_refused():
    p = EnvParams.from_config(SMALL)
    with pytest.raises(ConfigError, match="too weak to hover"):
        randomise(p, jax.random.PRNGKey(0), Randomisation(thrust_to_weight=0.5, mass=0.5),
                  n_worlds=2)
    with pytest.raises(ConfigError, match="unknown field"):
        randomise(p, jax.random.PRNGKey(0), {"mass": 0.1, "colour": 0.1}, n_worlds=2)
    with pytest.raises(ConfigError):
        Randomisation(mass=1.5)
    with pytest.raises(ValueError, match="batch shape"):
        make_worlds(SMALL, [1, 2, 3], params=randomise(p, jax.random.PRNGKey(0),
                                                       Randomisation(mass=0.1), n_worlds=2))
    with pytest.raises(ValueError, match="params.mass: expected float32"):
        make_worlds(SMALL, [1], params=p.replace(mass=jnp.asarray(0.03, jnp.float16)))
    with pytest.raises(ValueError, match="no scalable field"):
        scale(p, arm=1.1)
