"""Dynamics signs and scales: hover, free fall, yaw torque, motor lag, controller reach."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import EnvConfig, controller_act_fn, make_worlds, rollout
from envs.dynamics import exp_so3, physics_substep
from envs.env import step as env_step

EMPTY1 = EnvConfig(n_drones=1, obstacle_density=0.0, grace_steps=0)


def _constant_act_fn(action):
    def act_fn(carry, obs):
        return carry, jnp.broadcast_to(jnp.asarray(action, jnp.float32), obs.shape[:-1] + (4,)), {}
    return act_fn


def _one_world(config, seed=3, **replace):
    worlds = make_worlds(config, [seed])
    return worlds.replace(pipeline_state=worlds.pipeline_state.replace(**replace))


def test_hover_holds_position():
    cfg = EMPTY1
    a_hover = 2.0 * cfg.vehicle.hover_cmd - 1.0
    hover = np.sqrt(cfg.vehicle.hover_cmd)
    worlds = _one_world(cfg, seed=7, motor=jnp.full((1, 1, 4), hover, jnp.float32))
    res = rollout(cfg, _constant_act_fn([a_hover] * 4), None, worlds, 100, record=True)
    drift = np.linalg.norm(np.asarray(res.trace["pos"][:, 0, 0] - worlds.pipeline_state.pos[0, 0]),
                           axis=-1)
    assert drift.max() < 0.01, f"hover drifted {drift.max():.4f} m in 1 s"


def test_free_fall_matches_half_g_t_squared():
    cfg = EMPTY1
    p0 = jnp.asarray([[[0.5, 0.5, 8.0]]], jnp.float32)  # (world, drone, xyz)
    worlds = _one_world(cfg, pos=p0, motor=jnp.zeros((1, 1, 4)))
    res = rollout(cfg, _constant_act_fn([-1.0] * 4), None, worlds, 100, record=True)
    z = np.asarray(res.trace["pos"][:, 0, 0, 2], np.float64)
    n_sub = cfg.sim_substeps * np.arange(1, 101)
    t = n_sub * cfg.sim_dt
    g, dt = cfg.vehicle.gravity, cfg.sim_dt
    # Position-then-velocity Euler gives exactly z0 - g dt^2 n (n - 1) / 2 ...
    np.testing.assert_allclose(z, 8.0 - g * dt**2 * n_sub * (n_sub - 1) / 2, atol=2e-4)
    # ... which is 0.5 g t^2 up to the O(dt) term g dt t / 2 (2.5 cm after 1 s).
    fall = 8.0 - z
    assert np.all(np.abs(fall - 0.5 * g * t**2) <= 0.5 * g * dt * t + 2e-4)
    assert abs(fall[-1] - 0.5 * g) / (0.5 * g) < 0.01


def test_yaw_torque_spins_about_z():
    cfg = EMPTY1
    h, d = cfg.vehicle.hover_cmd, 0.05
    spin = np.asarray(cfg.vehicle.spin)
    cmd = h + d * spin  # more thrust on the +1 rotors, less on the -1 ones: same total thrust
    worlds = _one_world(cfg, seed=11, motor=jnp.sqrt(jnp.asarray(cmd, jnp.float32))[None, None])
    res = rollout(cfg, _constant_act_fn(2 * cmd - 1), None, worlds, 40, record=True)
    w = np.asarray(res.state.pipeline_state.omega[0, 0])
    assert w[2] > 0.5, w
    assert np.all(np.abs(w[:2]) < 1e-3), w
    # Once the motors settle the yaw acceleration is the mixer's torque over Iz.
    v = cfg.vehicle
    f = v.max_thrust * cmd
    alpha = v.yaw_torque_coeff * np.sum(spin * f) / v.inertia[2]
    res2 = rollout(cfg, _constant_act_fn(2 * cmd - 1), None, res.state, 10)
    measured = (float(res2.state.pipeline_state.omega[0, 0, 2]) - w[2]) / (10 * cfg.policy_dt)
    assert measured == pytest.approx(alpha, rel=0.03)
    # The total thrust did not change: the drone neither climbs nor sinks noticeably.
    dz = float(res2.state.pipeline_state.pos[0, 0, 2] - worlds.pipeline_state.pos[0, 0, 2])
    assert abs(dz) < 0.01


def test_motor_lag_settles_in_about_0_15_s():
    cfg = EMPTY1
    h = cfg.vehicle.hover_cmd
    motor = jnp.full((1, 4), np.sqrt(h), jnp.float32)
    pos, vel = jnp.asarray([[0.0, 0.0, 2.0]]), jnp.zeros((1, 3))
    rot, omega = jnp.eye(3)[None], jnp.zeros((1, 3))
    cmd = jnp.ones((1, 4))
    fractions = []
    airborne = jnp.zeros((1,), bool)
    for _ in range(40):
        pos, vel, rot, omega, motor, airborne, _ = physics_substep(
            cfg, pos, vel, rot, omega, motor, cmd, jnp.zeros((1, 4)), airborne
        )
        fractions.append((float(motor[0, 0]) ** 2 - h) / (1.0 - h))
    frac = np.asarray(fractions)  # fraction of the thrust step done after k sub-steps
    assert frac[9] < 0.85  # 0.05 s: far from settled
    assert frac[29] > 0.95  # 0.15 s: settled within 5%
    assert np.all(np.diff(frac) > 0)


def test_exp_map_is_a_rotation():
    scales = jnp.repeat(jnp.asarray([1e-8, 1e-3, 1.0, 3.0]), 16)[:, None]
    phi = jax.random.normal(jax.random.PRNGKey(0), (64, 3)) * scales
    r = np.asarray(exp_so3(phi), np.float64)
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape),
                               atol=2e-6)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=2e-6)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_controller_reaches_goal_3m_away_within_5s():
    cfg = EMPTY1
    start = jnp.asarray([[[-1.5, -1.0, 2.0]]])
    goal = start + jnp.asarray([3.0 / np.sqrt(2), 3.0 / np.sqrt(2), 0.0])
    worlds = _one_world(cfg, seed=5, pos=start, goal=goal)
    # Observations are stale after the goal change: take one step before the real run.
    first = jax.vmap(lambda s, a: env_step(cfg, s, a))(worlds, jnp.zeros((1, 1, 4)) + 0.05)
    res = rollout(cfg, controller_act_fn(cfg), None, first, 500, record=True)
    dist = np.linalg.norm(np.asarray(res.trace["pos"][:, 0, 0] - goal[0, 0]), axis=-1)
    assert dist[0] > 2.9
    assert dist.min() < 0.05, f"closest approach {dist.min():.3f} m"
    assert dist[-1] < 0.1, f"final distance {dist[-1]:.3f} m after 5 s"
    assert int(res.state.pipeline_state.collisions.sum()) == 0


def test_sqrt_is_jnp_sqrt_with_a_zero_derivative_at_zero():
    from envs.ops import sqrt

    x = jnp.asarray([0.0, 1e-30, 0.25, 2.0, 7.3e5], jnp.float32)
    assert np.array_equal(np.asarray(jax.jit(sqrt)(x)), np.asarray(jax.jit(jnp.sqrt)(x)))
    g = jax.vmap(jax.grad(sqrt))(x)
    assert g[0] == 0.0 and np.allclose(g[2:], 0.5 / np.sqrt(np.asarray(x[2:])))


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_the_world_is_differentiable_through_contacts_and_the_floor():
    """The gradient of where the drones are after 150 policy steps of the shipped policy, with
    respect to every action added along the way, is finite: the world can be trained through
    (spawned on the floor, at rest, idle motors, columns and neighbours in reach)."""
    from envs import make_worlds
    from envs.runner import batched_step
    from lae_jax import policy as lae_policy
    from lae_jax.loading import load

    run = load(limit=4)
    worlds = make_worlds(run.env_cfg, list(run.seeds[:4]))

    def loss(delta):
        def body(s, d):
            a, _, _ = lae_policy.forward(run.actor, s.obs, lae_policy.PolicyConfig())
            s = batched_step(run.env_cfg, s, a + d)
            return s, jnp.sum(s.pipeline_state.pos) + jnp.sum(s.pipeline_state.collisions)
        return jnp.sum(jax.lax.scan(body, worlds, delta)[1])

    g = jax.jit(jax.grad(loss))(jnp.zeros((150, 4, run.env_cfg.n_drones, 4), jnp.float32))
    assert bool(jnp.all(jnp.isfinite(g))) and float(jnp.abs(g).max()) > 0.0
