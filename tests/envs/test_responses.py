"""The reference's collision responses and downwash, each on one hand-computed contact.

Uniforms are chosen so that the noise is known: a Box-Muller pair (a, b) gives the normals
(r cos 2 pi b, r sin 2 pi b) with r = sqrt(-2 ln(1 - a)), so a = 0 gives zeros. The slots are
those of `envs.collisions`.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from envs import EnvConfig
from envs.collisions import N_UNIFORMS, downwash, pair_distances, resolve
from envs.dynamics import physics_substep
from envs.state import DRONE, OBSTACLE, WALL
from envs.world import yaw_rotation

PI = np.pi
FAR = jnp.full((1, 2), 1e4)  # no columns
LEVEL2 = jnp.broadcast_to(jnp.eye(3), (2, 3, 3))


def _u(n, **slots):
    """(n, N_UNIFORMS) uniforms: 0 in the normal slots (zero noise), 0.5 elsewhere, then
    `slot=value` (a value or a per-drone list) for slot indices given as s<index>."""
    u = np.full((n, N_UNIFORMS), 0.5, np.float32)
    u[:, 0:18] = 0.0
    for k, v in slots.items():
        u[:, int(k[1:])] = v
    return u


def _run(cfg, pos, vel, u, obstacles=FAR, prev=None, prev_pair=None, omega=None):
    n = len(pos)
    pos, vel = jnp.asarray(pos, jnp.float32), jnp.asarray(vel, jnp.float32)
    prev = jnp.zeros((n, 4), bool) if prev is None else jnp.asarray(prev)
    prev_pair = jnp.zeros((n, n), bool) if prev_pair is None else jnp.asarray(prev_pair)
    omega = jnp.zeros((n, 3)) if omega is None else jnp.asarray(omega, jnp.float32)
    rot = jnp.broadcast_to(jnp.eye(3), (n, 3, 3))
    out = resolve(cfg, pos, vel, rot, omega, obstacles, prev, prev_pair, jnp.asarray(u))
    return [np.asarray(x) for x in out]


def _box_muller_a(r):
    return 1.0 - np.exp(-0.5 * r * r)


CFG2 = EnvConfig(n_drones=2, obstacle_density=0.0, downwash=False)
HEAD_ON = ([[0, 0, 2], [0.09, 0, 2]], [[1, 0, 0], [-1, 0, 0]])


def test_drone_pair_exchanges_normal_velocity_scaled_and_spins_opposite():
    # Zero noise: each takes the other's normal velocity, then |v| * U = 0.5 (decay slot 0.5).
    u = _u(2, s19=[1.0, 0.5], s20=[0.5, 1.0], s22=0.5)  # spin axes: drone 0 x, drone 1 y
    pos, vel, omega, contact, events, pair, _ = _run(CFG2, *HEAD_ON, u)
    np.testing.assert_allclose(vel, [[-0.5, 0, 0], [0.5, 0, 0]], atol=1e-6)
    # The pair's kick is the first drone's draw, opposite for the second: 15 pi about x.
    np.testing.assert_allclose(omega, [[15 * PI, 0, 0], [-15 * PI, 0, 0]], rtol=1e-5, atol=1e-4)
    np.testing.assert_array_equal(pos, np.asarray(HEAD_ON[0], np.float32))  # not moved
    assert events[:, DRONE].all() and pair[0, 1] and pair[1, 0] and not pair[0, 0]


def test_drone_pair_noise_shared_with_opposite_signs():
    # First try: c = 0.8 * 1 along x for the pair (drone 0's draw): v0 + (-2) + 0.8 = -0.2,
    # v1 + 2 - 0.8 = 0.2 (both apart), then scaled by 0.5.
    u = _u(2, s0=[_box_muller_a(1.0), 0.0], s1=0.0)
    _, vel, *_ = _run(CFG2, *HEAD_ON, u)
    np.testing.assert_allclose(vel, [[-0.1, 0, 0], [0.1, 0, 0]], atol=1e-5)


def test_drone_pair_redraws_until_the_pair_separates():
    # First try c = +3 along x would send drone 0 back into drone 1: redrawn; the second try
    # has zero noise, which separates them.
    u = _u(2, s0=[_box_muller_a(3.0 / 0.8), 0.0], s1=0.0)
    _, vel, *_ = _run(CFG2, *HEAD_ON, u)
    np.testing.assert_allclose(vel, [[-0.5, 0, 0], [0.5, 0, 0]], atol=1e-5)


def test_drone_pair_speed_capped_at_the_larger_pre_contact_speed():
    # Drone 1 at rest, drone 0 at 1 m/s. Own draws e = 0.15 r sin(2 pi b) along x (the sin half of
    # Box-Muller pair 0): -0.3 for drone 0 (so that it too moves apart), +0.75 for drone 1, which
    # then leaves at 1 + 0.75 = 1.75 m/s before scaling: 1.75 * 0.8 = 1.4 > 1, so capped at 1.
    u = _u(2, s0=[_box_muller_a(2.0), _box_muller_a(5.0)], s1=[0.75, 0.25], s18=1.0 - 1e-7)
    _, vel, *_ = _run(CFG2, HEAD_ON[0], [[1, 0, 0], [0, 0, 0]], u)
    assert np.linalg.norm(vel[1]) == pytest.approx(1.0, abs=1e-5)
    assert vel[1, 0] > 0.99


def test_drone_pair_only_new_pairs_respond():
    u = _u(2)
    both = np.ones((2, 4), bool) & np.asarray([True, False, False, False])
    _, vel, omega, contact, events, *_ = _run(CFG2, *HEAD_ON, u, prev=both,
                                             prev_pair=~np.eye(2, dtype=bool))
    np.testing.assert_array_equal(vel, np.asarray(HEAD_ON[1], np.float32))
    np.testing.assert_array_equal(omega, 0.0)
    assert contact[:, DRONE].all() and not events.any()


CFG1 = EnvConfig(n_drones=1, obstacle_density=0.0, downwash=False)
COLUMN = jnp.asarray([[0.0, 0.0]])


def test_obstacle_replaces_velocity_along_the_outward_normal():
    v = np.asarray([-1.0, 0.5, 0.3])
    u = _u(1, s19=1.0, s23=0.5, s24=0.0)
    pos, vel, omega, contact, events, *_ = _run(CFG1, [[0.34, 0, 2]], [v], u, obstacles=COLUMN)
    # |v| along +x (tangential and vertical parts gone), times U = 0.5; spin 0.5 pi about x.
    np.testing.assert_allclose(vel[0], [0.5 * np.linalg.norm(v), 0, 0], rtol=1e-5)
    np.testing.assert_allclose(omega[0], [0.5 * PI, 0, 0], rtol=1e-5)
    np.testing.assert_array_equal(pos[0], np.float32([0.34, 0, 2]))  # not moved
    assert events[0, OBSTACLE]
    # Still in contact the step after: no second response.
    _, vel2, omega2, _, events2, *_ = _run(CFG1, [[0.34, 0, 2]], [v], u, obstacles=COLUMN,
                                           prev=contact)
    np.testing.assert_allclose(vel2[0], v, rtol=1e-6)
    assert not events2.any() and np.all(omega2 == 0)


def test_obstacle_noise_kept_only_when_it_points_outward():
    # Try 1 draws -2 * 0.1118 along x against a slow drone (|v| = 0.1): it would point inward,
    # so it is redrawn; try 2 is zero.
    u = _u(1, s0=_box_muller_a(2.0), s1=0.5, s23=0.5)  # cos(pi) = -1: -2 along x
    _, vel, *_ = _run(CFG1, [[0.34, 0, 2]], [[-0.1, 0, 0]], u, obstacles=COLUMN)
    np.testing.assert_allclose(vel[0], [0.05, 0, 0], atol=1e-6)
    # A small outward draw is kept: +0.5 * 0.1118 along y.
    u = _u(1, s2=_box_muller_a(0.5), s3=0.0, s23=0.5)  # pair 1: the y draw of try 1
    _, vel, *_ = _run(CFG1, [[0.34, 0, 2]], [[-1.0, 0, 0]], u, obstacles=COLUMN)
    noisy = np.asarray([1.0, 0.5 * np.sqrt(0.0125), 0.0])
    np.testing.assert_allclose(vel[0], 0.5 * noisy, rtol=1e-5)


def test_obstacle_inside_the_column_keeps_its_speed():
    # The reference measures "inside" from the column centre at half the room's height (5 m).
    u = _u(1, s23=0.0)
    _, vel, *_ = _run(CFG1, [[0.2, 0, 5.0]], [[-2.0, 0, 0]], u, obstacles=COLUMN)
    np.testing.assert_allclose(vel[0], [2.0, 0, 0], rtol=1e-6)


def test_wall_throws_inward_and_down_and_clamps():
    u = _u(1, s25=0.5, s26=0.5, s27=0.5, s28=0.5, s19=1.0, s29=0.5)
    pos, vel, omega, contact, events, *_ = _run(CFG1, [[5.02, 0, 2]], [[2, 0, 0]], u)
    d = np.asarray([-1 + 0.9 * 0.5, 0.0, -0.75])  # U(-1, -0.1) off the +x wall; z U(-1, -0.5)
    np.testing.assert_allclose(vel[0], 1.0 * d / (np.linalg.norm(d) + 1e-5), rtol=1e-5)
    np.testing.assert_allclose(omega[0], [15 * PI, 0, 0], rtol=1e-5)
    assert pos[0, 0] == pytest.approx(5.0 - 1e-3) and events[0, WALL]
    # Ceiling, slowly: the speed is clipped up to 0.1 m/s, still downward.
    _, vel, *_ = _run(CFG1, [[0, 0, 10.05]], [[0, 0, 0.05]], u)
    assert np.linalg.norm(vel[0]) == pytest.approx(0.1, rel=1e-4) and vel[0, 2] < 0


def test_downwash_profile_matches_the_formula():
    cfg = EnvConfig(n_drones=2, obstacle_density=0.0)
    u = jnp.asarray(_u(2, s35=1.0))  # acceleration and direction noise 0; spin axis x
    for dz, dx in [(0.05, 0.0), (0.3, 0.05), (0.5, 0.09), (0.69, 0.0)]:
        pos = jnp.asarray([[0, 0, 2.0], [dx, 0, 2.0 - dz]], jnp.float32)
        rel, dist = pair_distances(pos)
        vel, omega = downwash(cfg, rel, dist, LEVEL2, jnp.zeros((2, 3)), jnp.zeros((2, 3)), u)
        d = np.hypot(dx, dz)
        expected = (6 / 17) * (7 - 10 * d) * cfg.policy_dt
        np.testing.assert_allclose(np.asarray(vel), [[0, 0, 0], [0, 0, -expected]], rtol=1e-4,
                                   atol=1e-8)
        spin = np.linalg.norm(np.asarray(omega[1]))
        assert spin == pytest.approx(0.3 * (d - 1) ** 2 * cfg.policy_dt, rel=1e-4)
    # Drone 1 outside drone 0's cylinder: too far sideways, too deep, or above it (then drone 1
    # pushes drone 0 instead).
    for dz, dx in [(0.3, 0.11), (0.71, 0.0), (-0.3, 0.0)]:
        pos = jnp.asarray([[0, 0, 2.0], [dx, 0, 2.0 - dz]], jnp.float32)
        rel, dist = pair_distances(pos)
        vel, _ = downwash(cfg, rel, dist, LEVEL2, jnp.zeros((2, 3)), jnp.zeros((2, 3)), u)
        np.testing.assert_array_equal(np.asarray(vel[1]), 0.0)
        assert (float(vel[0, 2]) < 0) == (dz < 0)


def test_downwash_follows_the_upper_drones_tilt():
    cfg = EnvConfig(n_drones=2, obstacle_density=0.0)
    tilt = 0.3  # the upper drone rolled: its body z axis (0, -sin, cos)
    c, s = np.cos(tilt), np.sin(tilt)
    rot = jnp.asarray([[[1, 0, 0], [0, c, -s], [0, s, c]], np.eye(3)], jnp.float32)
    pos = jnp.asarray([[0, 0, 2.0], [0, 0.4 * s, 2.0 - 0.4 * c]], jnp.float32)  # 0.4 m below
    rel, dist = pair_distances(pos)
    vel, _ = downwash(cfg, rel, dist, rot, jnp.zeros((2, 3)), jnp.zeros((2, 3)),
                      jnp.asarray(_u(2)))
    a = (6 / 17) * (7 - 4.0) * cfg.policy_dt
    np.testing.assert_allclose(np.asarray(vel[1]), [0, a * s, -a * c], rtol=1e-4, atol=1e-7)


def _substep(pos, vel, rot, motor, cmd, on_floor, cfg=CFG1):
    out = physics_substep(cfg, jnp.asarray(pos, jnp.float32), jnp.asarray(vel, jnp.float32),
                          jnp.asarray(rot, jnp.float32), jnp.zeros((1, 3)),
                          jnp.asarray(motor, jnp.float32), jnp.asarray(cmd, jnp.float32),
                          jnp.zeros((1, 4)), jnp.asarray(on_floor))
    return [np.asarray(x) for x in out]


def test_floor_landing_stops_levels_and_zeroes_motors():
    tilted = np.asarray(yaw_rotation(jnp.float32(0.7))) @ np.asarray(
        [[1, 0, 0], [0, np.cos(0.4), -np.sin(0.4)], [0, np.sin(0.4), np.cos(0.4)]])
    pos, vel, rot, omega, motor, on_floor, landed = _substep(
        [[1, 1, 0.047]], [[0.5, 0, -1.0]], tilted[None], [[0.7] * 4], [[0.5] * 4], [False])
    assert landed[0] and on_floor[0]
    assert pos[0, 2] == pytest.approx(0.046)
    np.testing.assert_array_equal(motor, 0.0)
    np.testing.assert_allclose(rot[0], np.asarray(yaw_rotation(jnp.float32(0.7))), atol=1e-5)
    # The sub-step's own acceleration (thrust below weight) cannot push it into the floor.
    assert vel[0, 2] >= 0 and np.all(omega == 0)


def test_floor_friction_and_take_off():
    v = CFG1.vehicle
    # Resting, sliding at 0.5 m/s, motors off: Coulomb friction mu m g decelerates by mu g.
    pos, vel, rot, *_ , on_floor, landed = _substep(
        [[1, 1, 0.046]], [[0.5, 0, 0]], np.eye(3)[None], [[0.0] * 4], [[0.0] * 4], [True])
    assert not landed[0] and on_floor[0]
    assert vel[0, 0] == pytest.approx(0.5 - CFG1.floor_friction * v.gravity * CFG1.sim_dt,
                                      rel=1e-5)
    # Full thrust: it lifts off (vertical acceleration positive) and leaves the floor.
    state = ([[1, 1, 0.046]], [[0, 0, 0]], np.eye(3)[None], [[1.0] * 4], [[1.0] * 4], [True])
    pos, vel, rot, omega, motor, on_floor, _ = _substep(*state)
    assert vel[0, 2] > 0
    for _ in range(5):
        pos, vel, rot, omega, motor, on_floor, _ = _substep(pos, vel, rot, motor, [[1.0] * 4],
                                                            on_floor)
    assert pos[0, 2] > 0.046 and not on_floor[0]
