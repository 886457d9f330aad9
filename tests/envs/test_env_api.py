"""Robustness and the interfaces: extreme/NaN actions, bad configs, Brax wrappers, rollout API."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import ConfigError, EnvConfig, QuadSwarmEnv, make_worlds, rollout, summarise
from envs.state import COLLISION_KINDS, FLOOR

CFG = EnvConfig()


def _random_extreme_act_fn(carry, obs):
    key, sub = jax.random.split(carry)
    k1, k2, k3 = jax.random.split(sub, 3)
    shape = obs.shape[:-1] + (4,)
    a = jax.random.uniform(k1, shape, minval=-3.0, maxval=3.0)  # out of range on purpose
    extreme = jax.random.choice(k2, jnp.asarray([-1.0, 1.0, jnp.nan, jnp.inf, -jnp.inf]), shape)
    a = jnp.where(jax.random.uniform(k3, shape) < 0.2, extreme, a)
    return key, a, {}


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_1500_steps_of_random_extreme_and_nan_actions_stay_finite():
    worlds = make_worlds(CFG, np.arange(16))
    res = rollout(CFG, _random_extreme_act_fn, jax.random.PRNGKey(0), worlds, 1500)
    w = res.state.pipeline_state
    for name in ("pos", "vel", "rot", "omega", "motor"):
        assert np.all(np.isfinite(np.asarray(getattr(w, name)))), name
    assert np.all(np.isfinite(np.asarray(res.state.obs)))
    assert np.all(np.isfinite(np.asarray(res.state.reward)))
    # Every drone-step with a NaN/inf component was counted: ~1 - 0.92^4 of them.
    frac = float(np.asarray(res.metrics["nonfinite_actions"]).mean()) / 1500
    p = 1 - (1 - 0.2 * 3 / 5) ** 4
    assert abs(frac - p) < 0.02
    # Positions stay in (or on the boundary of) the room.
    pos = np.asarray(w.pos)
    assert np.all(np.abs(pos[..., :2]) <= 5.0 + 1e-3) and np.all(pos[..., 2] >= 0.0)
    assert np.all(pos[..., 2] <= 10.0 + 1e-3)
    s = summarise(res.metrics)
    assert s["nonfinite_actions"] > 0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"obstacle_density": 0.9}, "obstacle_density"),
        ({"obstacle_density": -0.1}, "obstacle_density"),
        ({"obstacle_diameter": 0.95}, "obstacle_diameter"),
        ({"n_drones": 0}, "n_drones"),
        ({"n_drones": 53}, "n_drones"),  # 64 - 12 = 52 free cells at 20%
        ({"n_drones": 14, "obstacle_density": 0.8}, "n_drones"),  # 13 free cells
        ({"scenarios": ("o_nowhere",)}, "scenarios"),
        ({"episode_steps": 0}, "episode_steps"),
    ],
)
def test_bad_configs_name_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=rf"EnvConfig\.{field}"):
        EnvConfig(**kwargs)


def test_limits_of_valid_configs():
    EnvConfig(n_drones=52)
    EnvConfig(n_drones=32, obstacle_density=0.5)
    EnvConfig(n_drones=1, obstacle_density=0.0)
    EnvConfig(obstacle_density=0.8, n_drones=13)


def test_wrong_action_shape_and_wrong_batch_are_clear_errors():
    env = QuadSwarmEnv(CFG)
    state = env.reset(0)
    with pytest.raises(ConfigError, match="action"):
        env.step(state, jnp.zeros((8, 3)))
    with pytest.raises(ValueError, match="worlds"):
        rollout(CFG, lambda c, o: (c, jnp.zeros(o.shape[:-1] + (4,)), {}), None, state, 2)
    with pytest.raises(ValueError, match="seeds"):
        make_worlds(CFG, [-1])


def test_config_json_round_trip():
    cfg = EnvConfig(n_drones=4, obstacle_density=0.5, stochastic=True)
    again = EnvConfig.from_dict(__import__("json").loads(cfg.to_json()))
    assert again == cfg and hash(again) == hash(cfg)
    with pytest.raises(ConfigError, match="unknown"):
        EnvConfig.from_dict({"n_drone": 3})


def test_step_metrics_and_episode_metrics_agree():
    cfg = EnvConfig(episode_steps=300, grace_steps=50)
    from envs.controller import controller_act_fn

    def act_fn(carry, obs):
        carry, a, _ = controller_act_fn(cfg)(carry, obs)
        return carry, a, {}

    res = rollout(cfg, act_fn, None, make_worlds(cfg, np.arange(8)), 300, record=True)
    ev = np.asarray(res.trace["events"])  # (T, B, N, 4), grace included
    counted = ev[cfg.grace_steps:].sum(0)
    for k, kind in enumerate(COLLISION_KINDS):
        got = np.asarray(res.metrics[f"{kind}_collisions"])
        np.testing.assert_array_equal(counted[..., k], got, err_msg=kind)
    assert float(res.state.done[0]) == 1.0
    m = res.metrics
    expected = np.asarray(m["reached_goal"]) & (np.asarray(m["collisions"]) == 0)
    np.testing.assert_array_equal(np.asarray(m["success"]), expected)
    expected = np.asarray(m["reached_ever"]) & (np.asarray(m["collisions"]) == 0)
    np.testing.assert_array_equal(np.asarray(m["success_ever"]), expected)


def test_the_grace_period_ignores_the_first_grace_steps_steps_exactly():
    # The reference ignores collisions in the first 1.5 s: at 100 Hz, the events of steps
    # 0 .. 149 (0-based), and counts those of step 150 on (EnvConfig.counted).
    assert not EnvConfig().counted(149) and EnvConfig().counted(150)
    # A drone dropped from 1 m: its floor contact is counted with a grace period of exactly
    # its step index, not with one step more, in the per-step and in the episode metrics.
    cfg = EnvConfig(n_drones=1, obstacle_density=0.0, scenarios=("o_random",), grace_steps=0,
                    episode_steps=100)
    worlds = make_worlds(cfg, [3])
    worlds = worlds.replace(pipeline_state=worlds.pipeline_state.replace(
        motor=jnp.zeros((1, 1, 4)), pos=worlds.pipeline_state.pos.at[0, 0, 2].set(1.0)))

    def fall(carry, obs):
        return carry, -jnp.ones(obs.shape[:-1] + (4,)), {}

    first = rollout(cfg, fall, None, worlds, 100, record=True)
    t_hit = int(np.argmax(np.asarray(first.trace["events"])[:, 0, 0, FLOOR]))
    assert 10 < t_hit < 90
    for grace, expected in ((t_hit, 1), (t_hit + 1, 0)):
        c = dataclasses.replace(cfg, grace_steps=grace)
        res = rollout(c, fall, None, worlds, 100)
        assert int(res.metrics["floor_collisions"][0, 0]) == expected, grace
        assert int(res.state.pipeline_state.collisions[0, 0, FLOOR]) == expected, grace


def test_reached_ever_is_the_reference_five_step_mean_at_any_time():
    # A drone spawned on its goal with its motors off falls away from it: it reached its goal
    # (after 5 steps of mean distance within the radius), but does not hold it at the end.
    cfg = EnvConfig(n_drones=1, obstacle_density=0.0, scenarios=("o_random",), grace_steps=0)
    worlds = make_worlds(cfg, [4])
    w = worlds.pipeline_state
    worlds = worlds.replace(pipeline_state=w.replace(pos=w.goal))

    def off(carry, obs):
        return carry, jnp.full(obs.shape[:-1] + (4,), -1.0), {}

    short = rollout(cfg, off, None, worlds, 4).state.pipeline_state
    assert not bool(short.reached_ever[0, 0])  # fewer than 5 distances so far
    res = rollout(cfg, off, None, worlds, 300)
    m = res.metrics
    assert bool(m["reached_ever"][0, 0]) and bool(m["success_ever"][0, 0])
    assert not bool(m["reached_goal"][0, 0]) and not bool(m["success"][0, 0])


def test_brax_adapter_under_brax_wrappers():
    brax_envs = pytest.importorskip("brax.envs")
    from brax.envs.wrappers.training import AutoResetWrapper, EpisodeWrapper, VmapWrapper

    import envs.brax_adapter  # noqa: F401  (registers "lae_quadswarm")

    cfg = EnvConfig(n_drones=4)
    env = brax_envs.get_environment("lae_quadswarm", config=cfg)
    assert env.observation_size == 4 * 40 and env.action_size == 16
    env = VmapWrapper(AutoResetWrapper(EpisodeWrapper(env, episode_length=5, action_repeat=1)))
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 3))
    step = jax.jit(env.step)
    hover = 2.0 * cfg.vehicle.hover_cmd - 1.0
    dones = []
    for _ in range(7):
        state = step(state, jnp.full((3, 16), hover))
        dones.append(np.asarray(state.done))
    assert state.obs.shape == (3, 160)
    assert state.reward.shape == (3,)
    assert np.asarray(dones)[4].all() and not np.asarray(dones)[5].any()  # episode of 5, reset
    assert "drone_collisions" in state.info["episode_metrics"]
    assert np.all(np.isfinite(np.asarray(state.obs)))
