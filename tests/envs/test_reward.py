"""The per-step reward as named terms: the reference terms, the penalty ramp, our shaping."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import EnvConfig
from envs.env import step as env_step
from envs.reward import RewardInputs, active_terms, reward, reward_terms
from envs.runner import make_worlds
from envs.state import DRONE, FLOOR, OBSTACLE, WALL

CFG = EnvConfig(n_drones=2, obstacle_density=0.0)


def _inputs(pos, prev_pos=None, events=None, penalty=1.0, dist=None, radius=None, gap=None):
    n = pos.shape[0]
    return RewardInputs(
        pos=pos, prev_pos=pos if prev_pos is None else prev_pos, goal=jnp.zeros((n, 3)),
        goal_radius=jnp.float32(0.5) if radius is None else radius,
        rot=jnp.broadcast_to(jnp.eye(3), (n, 3, 3)), omega=jnp.zeros((n, 3)),
        action=jnp.zeros((n, 4)), contact=jnp.zeros((n, 4), bool),
        events=jnp.zeros((n, 4), bool) if events is None else events,
        dist=jnp.full((n, n), jnp.inf) if dist is None else dist, obstacle_gap=gap,
        penalty_scale=jnp.float32(penalty))


def _call(cfg, pos, prev_pos=None, **kw):
    return np.asarray(reward(cfg, _inputs(pos, prev_pos, **kw)))


def test_reference_terms_distance_uprightness_and_collisions():
    pos = jnp.asarray([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0]])
    r = _call(CFG, pos)
    # upright (R22 = 1) at rest, zero action: -0.005 (|p - g| - 1)
    np.testing.assert_allclose(r, [-0.005 * (0.0 - 1.0), -0.005 * (5.0 - 1.0)], rtol=1e-6)
    ev = jnp.zeros((2, 4), bool).at[0, DRONE].set(True).at[1, OBSTACLE].set(True)
    r_hit = _call(CFG, pos, events=ev, penalty=0.5)
    np.testing.assert_allclose(r_hit - r, [-2.5, -2.5], rtol=1e-6)  # ramp s = 0.5 of -5


def test_on_the_floor_the_orientation_costs_one_whatever_the_attitude():
    # The reference's cost_orient_raw: -R22 in the air, +1 on the floor (upright or not), so an
    # upright drone on the floor pays [on floor] + 1 = 2 more than the same drone in the air.
    pos = jnp.asarray([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    x = _inputs(pos)
    tilted = jnp.asarray([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # R22 = 0
    floor = x.contact.at[:, FLOOR].set(jnp.asarray([True, False]))
    r_up = np.asarray(reward(CFG, x.replace(contact=floor)))
    np.testing.assert_allclose(r_up, [-0.005 * (1.0 + 1.0 + 1.0), -0.005 * (1.0 - 1.0)], atol=1e-8)
    rot = jnp.stack([tilted, tilted])
    r_tilt = np.asarray(reward(CFG, x.replace(contact=floor, rot=rot)))
    np.testing.assert_allclose(r_tilt, [-0.005 * 3.0, -0.005 * 1.0], atol=1e-8)


def test_room_penalty_charges_new_floor_and_wall_contacts_ramped_and_is_off_by_default():
    pos = jnp.asarray([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [1.0, 0.0, 0.0]])
    ev = jnp.zeros((3, 4), bool).at[0, FLOOR].set(True).at[1, WALL].set(True)
    cfg = dataclasses.replace(CFG, n_drones=3)
    np.testing.assert_array_equal(_call(cfg, pos, events=ev), _call(cfg, pos))  # off
    on = dataclasses.replace(cfg, room_penalty=20.0)
    np.testing.assert_allclose(_call(on, pos, events=ev, penalty=0.25) - _call(cfg, pos),
                               [-5.0, -5.0, 0.0], rtol=1e-6)
    with pytest.raises(ValueError, match="room_penalty"):
        dataclasses.replace(cfg, room_penalty=-1.0)


def test_progress_shaping_pays_the_distance_gained_and_is_off_by_default():
    prev = jnp.asarray([[2.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    pos = jnp.asarray([[1.5, 0.0, 0.0], [0.0, 1.2, 0.0]])  # 0.5 m closer, 0.2 m farther
    base = _call(CFG, pos, prev)
    np.testing.assert_array_equal(base, _call(CFG, pos))  # k = 0: the reference reward
    shaped = _call(dataclasses.replace(CFG, progress_reward=2.0), pos, prev)
    np.testing.assert_allclose(shaped - base, [2.0 * 0.5, -2.0 * 0.2], rtol=1e-5, atol=1e-7)


def test_goal_bonus_only_inside_the_goal_radius():
    pos = jnp.asarray([[0.3, 0.0, 0.0], [0.0, 0.6, 0.0]])
    cfg = dataclasses.replace(CFG, goal_bonus=0.01)
    diff = _call(cfg, pos, radius=jnp.float32(0.5)) - _call(CFG, pos, radius=jnp.float32(0.5))
    np.testing.assert_allclose(diff, [0.01, 0.0], atol=1e-7)


def test_goal_precision_grows_linearly_toward_the_goal():
    pos = jnp.asarray([[0.0, 0.0, 0.0], [0.0, 0.25, 0.0], [0.0, 0.0, 0.6]])
    cfg = dataclasses.replace(CFG, n_drones=3, goal_precision=0.1, goal_precision_radius=0.5)
    plain = dataclasses.replace(cfg, goal_precision=0.0)
    np.testing.assert_allclose(_call(cfg, pos) - _call(plain, pos), [0.1, 0.05, 0.0], atol=1e-7)


def test_column_proximity_penalty_ramps_in_below_the_zone():
    pos = jnp.zeros((3, 3))
    gap = jnp.asarray([0.3, 0.075, -0.01])  # outside, half-way into the 0.15 m zone, in contact
    cfg = dataclasses.replace(CFG, n_drones=3, obstacle_proximity_penalty=0.05)
    base = _call(dataclasses.replace(cfg, obstacle_proximity_penalty=0.0), pos, gap=gap)
    diff = _call(cfg, pos, gap=gap, penalty=0.5) - _call(cfg, pos, gap=gap, penalty=0.0)
    np.testing.assert_allclose(diff, [0.0, -0.5 * 0.05 * 0.5, -0.5 * 0.05], rtol=1e-5, atol=1e-8)
    np.testing.assert_array_equal(_call(cfg, pos, gap=gap, penalty=0.0), base)  # ramp s = 0


def test_env_step_applies_progress_to_the_motion_of_the_step():
    cfg = dataclasses.replace(CFG, progress_reward=1.0)
    w = make_worlds(cfg, [5])
    s = jax.tree_util.tree_map(lambda x: x[0], w)  # one world, unbatched
    ps = s.pipeline_state
    toward = (ps.goal - ps.pos) / jnp.linalg.norm(ps.goal - ps.pos, axis=-1, keepdims=True)
    s = s.replace(pipeline_state=ps.replace(vel=2.0 * toward))  # 2 m/s toward the goal
    hover = 2.0 * cfg.vehicle.hover_cmd - 1.0
    a = jnp.full((2, 4), hover)
    shaped = env_step(cfg, s, a).reward
    plain = env_step(dataclasses.replace(cfg, progress_reward=0.0), s, a).reward
    # 0.01 s at about 2 m/s: about 0.02 m gained by each drone
    np.testing.assert_allclose(np.asarray(shaped - plain), 0.02, rtol=0.05)


def test_the_terms_add_up_to_the_reward_and_are_in_the_step_metrics():
    from loops.config import training_env

    cfg = dataclasses.replace(training_env(), n_drones=3, obstacle_density=0.0)
    pos = jnp.asarray([[0.3, 0.0, 0.0], [3.0, 4.0, 0.0], [1.0, 0.0, 0.2]])
    ev = jnp.zeros((3, 4), bool).at[0, DRONE].set(True).at[2, FLOOR].set(True)
    x = _inputs(pos, pos + 0.1, events=ev, penalty=0.5, gap=jnp.asarray([0.3, 0.05, -0.01]))
    terms = reward_terms(cfg, x)
    assert tuple(terms) == active_terms(cfg) and len(terms) == 8  # every term is on
    np.testing.assert_allclose(sum(terms.values()), reward(cfg, x), rtol=1e-6, atol=1e-7)
    assert float(terms["collision"][0]) == -0.5 * 20.0  # ramp s = 0.5 of -20
    assert active_terms(EnvConfig()) == ("reference", "collision", "proximity")
    w = make_worlds(cfg, [5])
    s = jax.tree_util.tree_map(lambda v: v[0], w)
    nxt = env_step(cfg, s, jnp.zeros((3, 4)))
    got = sum(float(nxt.metrics[f"reward/{k}"]) for k in active_terms(cfg))
    np.testing.assert_allclose(got, float(jnp.sum(nxt.reward)), rtol=1e-5)
    assert set(s.metrics) == set(nxt.metrics)  # reset and step carry the same metrics
