"""World generation, SDF, collision thresholds, new-contact counting, neighbour ranking."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import EnvConfig, make_world, make_worlds
from envs.collisions import N_UNIFORMS, detect, resolve
from envs.observation import OBS_LAYOUT, rank_neighbours
from envs.sdf import sdf, sdf_observation, sdf_offsets
from envs.state import DRONE, FLOOR, OBSTACLE, WALL
from envs.world import cell_centres

CFG = EnvConfig()


@pytest.mark.parametrize("density", [0.0, 0.2, 0.8])
def test_world_layout_rules(density):
    cfg = EnvConfig(obstacle_density=density, n_drones=8)
    worlds = make_worlds(cfg, np.arange(40)).pipeline_state
    centres = cell_centres(cfg)
    assert worlds.obstacles.shape[1] == max(cfg.n_obstacles, 1)
    for b in range(40):
        obst = np.asarray(worlds.obstacles[b])
        start = np.asarray(worlds.pos[b])
        if cfg.n_obstacles:
            assert len({tuple(o) for o in obst}) == cfg.n_obstacles  # without replacement
            assert all(np.min(np.abs(centres - o).sum(-1)) < 1e-6 for o in obst)  # on the grid
            # Starts sit in distinct, obstacle-free cells (jitter is at most 0.1 m).
            d = np.linalg.norm(start[:, None, :2] - obst[None], axis=-1)
            assert d.min() > 1.0 - 0.1 * np.sqrt(2) - 1e-5
        cells = {tuple(np.floor(s[:2]) + 0.5) for s in start}
        assert len(cells) == cfg.n_drones
        assert np.all((start[:, 2] >= 0.9) & (start[:, 2] <= 3.1))  # U(1, 3) + U(+-0.1)


def test_spawn_as_the_reference():
    worlds = make_worlds(CFG, np.arange(300)).pipeline_state
    np.testing.assert_array_equal(np.asarray(worlds.motor), 0.0)  # motors at rest
    pos, rot = np.asarray(worlds.pos), np.asarray(worlds.rot)
    # Heading within 60 degrees of the room's centre, and the whole arc used.
    to_centre = -pos[..., :2] / np.linalg.norm(pos[..., :2], axis=-1, keepdims=True)
    cos = np.sum(rot[..., :2, 0] * to_centre, -1)
    assert cos.min() >= 0.5 - 1e-5 and cos.min() < 0.52 and cos.max() > 0.999
    # z jittered too (not only U(1, 3)), and o_random goals may fall on another drone's start.
    assert pos[..., 2].min() < 1.0 and pos[..., 2].max() > 3.0
    rnd = np.asarray(worlds.scenario) == 0
    goal_cells = np.floor(np.asarray(worlds.goal)[rnd][..., :2])
    start_cells = np.floor(pos[rnd][..., :2])
    shared = (goal_cells[:, :, None] == start_cells[:, None, :]).all(-1).any(-1)
    assert 0.05 < shared.mean() < 0.5
    for g in goal_cells:  # distinct among themselves
        assert len({tuple(c) for c in g}) == CFG.n_drones


def test_configuration_is_a_seed():
    a = make_world(1234567, CFG)
    b = make_world(1234567, CFG)
    c = make_world(1234568, CFG)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert not np.array_equal(np.asarray(a.pos), np.asarray(c.pos))
    # The batch builder gives the same world as the single one.
    batch = make_worlds(CFG, [5, 1234567, 9]).pipeline_state
    np.testing.assert_array_equal(np.asarray(batch.obstacles[1]), np.asarray(a.obstacles))
    np.testing.assert_array_equal(np.asarray(batch.goal[1]), np.asarray(a.goal))
    # The noise seed changes only the dynamics' stream, never the layout.
    n = make_world(1234567, CFG, noise_seed=3)
    np.testing.assert_array_equal(np.asarray(n.pos), np.asarray(a.pos))
    assert not np.array_equal(np.asarray(n.key), np.asarray(a.key))


def test_scenarios_both_drawn_and_same_goal_in_free_square():
    worlds = make_worlds(CFG, np.arange(200)).pipeline_state
    scen = np.asarray(worlds.scenario)
    assert set(scen.tolist()) == {0, 1}
    same = np.nonzero(scen == 1)[0]
    for b in same[:20]:
        goal = np.asarray(worlds.goal[b])
        assert np.allclose(goal, goal[0])  # one shared goal
        obst = np.asarray(worlds.obstacles[b])
        # The goal is a free cell (tests/envs/test_goal_placement.py pins the rule).
        assert np.linalg.norm(obst - goal[0, :2], axis=-1).min() >= 1.0 - 1e-5
        assert float(worlds.goal_radius[b]) == 1.0
    assert np.all(np.asarray(worlds.goal_radius)[scen == 0] == 0.5)


def test_swap_goals_scenario():
    cfg = EnvConfig(scenarios=("o_swap_goals",))
    w = make_world(3, cfg)
    np.testing.assert_array_equal(np.asarray(w.goal), np.roll(np.asarray(w.pos), -4, axis=0))


def _numpy_sdf(points, obstacles, radius):
    d = np.linalg.norm(points[:, None, :].astype(np.float64) - obstacles[None].astype(np.float64),
                       axis=-1)
    return d.min(-1) - radius


def test_sdf_matches_brute_force_numpy():
    rng = np.random.default_rng(0)
    for seed, density in [(0, 0.2), (1, 0.5), (2, 0.8), (3, 0.05)]:
        cfg = EnvConfig(obstacle_density=density, n_drones=4)
        obst = np.asarray(make_world(seed, cfg).obstacles)
        pts = rng.uniform(-5, 5, size=(500, 2)).astype(np.float32)
        got = np.asarray(sdf(jnp.asarray(pts), jnp.asarray(obst), cfg))
        np.testing.assert_allclose(got, _numpy_sdf(pts, obst, 0.3), atol=2e-6)
    # The 3x3 observation grid: offsets 0.1 m apart, index 4 at the drone.
    pos = rng.uniform(-4, 4, size=(8, 3)).astype(np.float32)
    obs = np.asarray(sdf_observation(jnp.asarray(pos), jnp.asarray(obst), CFG))
    off = sdf_offsets(CFG)
    for k in range(9):
        np.testing.assert_allclose(obs[:, k], _numpy_sdf(pos[:, :2] + off[k], obst, 0.3),
                                   atol=2e-6)
    np.testing.assert_allclose(off[4], [0, 0])
    np.testing.assert_allclose(off[5] - off[4], [0, 0.1], atol=1e-7)  # b indexes y
    np.testing.assert_allclose(off[7] - off[4], [0.1, 0], atol=1e-7)  # a indexes x


def _positions(*xyz):
    return jnp.asarray(xyz, jnp.float32)


def test_collision_thresholds():
    cfg = EnvConfig(n_drones=2, obstacle_density=0.0)
    far = jnp.full((1, 2), 1e4)
    c, _ = detect(cfg, _positions([0, 0, 2], [0.091, 0, 2]), far)
    assert bool(c[0, DRONE]) and bool(c[1, DRONE])
    c, _ = detect(cfg, _positions([0, 0, 2], [0.093, 0, 2]), far)
    assert not bool(c[:, DRONE].any())
    col = jnp.asarray([[0.5, 0.5]])
    c, _ = detect(cfg, _positions([0.5 + 0.345, 0.5, 2], [0.5, 0.5 - 0.347, 2]), col)
    assert bool(c[0, OBSTACLE]) and not bool(c[1, OBSTACLE])
    c, _ = detect(cfg, _positions([0, 0, 0.045], [1, 1, 0.047]), far)
    assert bool(c[0, FLOOR]) and not bool(c[1, FLOOR])
    c, _ = detect(cfg, _positions([5.01, 0, 2], [0, 4.99, 9.99]), far)
    assert bool(c[0, WALL]) and not bool(c[1, WALL])
    c, _ = detect(cfg, _positions([0, 0, 10.01], [-5.01, 0, 2]), far)
    assert bool(c[0, WALL]) and bool(c[1, WALL])


def test_only_new_contacts_are_events():
    cfg = EnvConfig(n_drones=2, obstacle_density=0.0)
    far = jnp.full((1, 2), 1e4)
    pos = _positions([0, 0, 2], [0.08, 0, 2])
    vel = jnp.zeros((2, 3))
    rot = jnp.broadcast_to(jnp.eye(3), (2, 3, 3))
    u = jnp.full((2, N_UNIFORMS), 0.5)
    prev, prev_pair = jnp.zeros((2, 4), bool), jnp.zeros((2, 2), bool)
    out = resolve(cfg, pos, vel, rot, jnp.zeros((2, 3)), far, prev, prev_pair, u)
    contact, events, pair = out[3], out[4], out[5]
    assert bool(events[:, DRONE].all()) and bool(contact[:, DRONE].all()) and bool(pair[0, 1])
    # Still touching: contact, but no new event.
    out2 = resolve(cfg, pos, vel, rot, jnp.zeros((2, 3)), far, contact, pair, u)
    assert bool(out2[3][:, DRONE].all()) and not bool(out2[4].any())
    # Apart, then touching again: a new event.
    apart = resolve(cfg, _positions([0, 0, 2], [0.5, 0, 2]), vel, rot, jnp.zeros((2, 3)), far,
                    out2[3], out2[5], u)
    assert not bool(apart[3].any()) and not bool(apart[5].any())
    again = resolve(cfg, pos, vel, rot, jnp.zeros((2, 3)), far, apart[3], apart[5], u)
    assert bool(again[4][:, DRONE].all())


def test_neighbour_ranking_close_and_approaching_first():
    pos = _positions([0, 0, 2], [1.0, 0, 2], [1.5, 0, 2], [0, 0.8, 2])
    vel = _positions([0, 0, 0], [0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0])
    # Scores seen from drone 0: d1 = 1.0, d2 = 1.5 - 1 = 0.5, d3 = 0.8 + 1 = 1.8.
    idx = np.asarray(rank_neighbours(pos, vel, 2))
    assert idx[0].tolist() == [2, 1]
    rng = np.random.default_rng(1)
    for _ in range(20):
        p = rng.uniform(-3, 3, (8, 3)).astype(np.float32)
        v = rng.uniform(-2, 2, (8, 3)).astype(np.float32)
        got = np.asarray(rank_neighbours(jnp.asarray(p), jnp.asarray(v), 2))
        for i in range(8):
            rel, rv = p - p[i], v - v[i]
            d = np.linalg.norm(rel, axis=-1)
            score = d + np.sum(rel * rv, -1) / np.where(d > 0, d, 1)
            score[i] = np.inf
            assert got[i].tolist() == np.argsort(score, kind="stable")[:2].tolist()


def test_neighbour_observation_clipped_and_padded():
    from envs.observation import neighbour_observation

    cfg = EnvConfig(n_drones=2, obstacle_density=0.0)
    obs = np.asarray(neighbour_observation(cfg, _positions([0, 0, 2], [20, 0, 2]),
                                           _positions([0, 0, 0], [9, 0, 0])))
    assert obs.shape == (2, 12)
    np.testing.assert_allclose(obs[0, :6], [10, 0, 0, 6, 0, 0])  # clipped
    np.testing.assert_allclose(obs[0, 6:], [10, 10, 10, 0, 0, 0])  # missing slot
    assert OBS_LAYOUT["sdf"] == slice(31, 40)
