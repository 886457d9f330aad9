"""Collision detection and responses, once per policy step (after the physics sub-steps).

Detection (reference thresholds, arm = collision radius = 0.046 m):
- drone-drone: centre distance <= 2 arm (0.092 m);
- drone-obstacle: horizontal distance to a column axis <= radius + arm (0.346 m);
- floor: z <= arm; walls and ceiling: the centre leaves the room box.
An *event* is a contact absent the step before. Responses use one block of uniforms hashed from
the world's key each step (`envs.ops.hash_uniform`), so they are deterministic given
(seed, noise_seed).

Responses (choices where the reference is loose are marked "choice"):
- drone-drone, for pairs in contact and closing: elastic exchange of the normal velocity, plus
  uniform noise of +-0.1 m/s per axis (choice), speed scaled by U(0.2, 0.8), spin kick of
  U(10 pi, 20 pi) rad/s about a random axis (then the 40 rad/s body-rate clip applies);
- obstacle, in contact and closing: horizontal velocity reflected about the column's normal,
  velocity scaled by U(0.2, 0.8), spin kick U(0.5 pi, pi); the centre is put back on the contact
  surface so it cannot tunnel into the column (choice);
- wall/ceiling: centre clamped back into the room, new speed clip(U(0.2, 0.8) |v|, 0.1, 6) m/s
  along the inward normal tilted downward and sideways at random, spin kick U(0.5 pi, pi);
- floor: on a new contact the drone stops (v = w = 0, attitude reset to its yaw); while it rests
  on the floor z is held at arm height, downward speed removed and horizontal speed slowed by
  Coulomb friction mu = 0.6 (choice of friction law). It takes off when thrust exceeds weight.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.config import EnvConfig
from envs.ops import any_last, dot3, norm2, norm3, sum_axis, sum_last
from envs.sdf import nearest_axis_sq
from envs.state import FLOOR, OBSTACLE, WALL
from envs.world import yaw_rotation

N_UNIFORMS = 16  # uniforms drawn per drone per step for the responses


def _unit(v: jax.Array, eps: float = 1e-9) -> jax.Array:
    n = norm3(v, keepdims=True) if v.shape[-1] == 3 else norm2(v, keepdims=True)
    return v / jnp.maximum(n, eps)


def _kick(u3: jax.Array, u1: jax.Array, lo: float, hi: float) -> jax.Array:
    """Spin kick: a random axis (from 3 uniforms) times a magnitude in [lo, hi]."""
    axis = _unit(2.0 * u3 - 1.0 + 1e-6)
    return axis * (lo + (hi - lo) * u1)[..., None]


def pair_distances(pos: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(N, 3) -> rel (N, N, 3) with rel[i, j] = p_j - p_i, dist (N, N) with inf on the diagonal."""
    rel = pos[None, :, :] - pos[:, None, :]
    dist = norm3(rel)
    n = pos.shape[0]
    return rel, jnp.where(jnp.eye(n, dtype=bool), jnp.inf, dist)


def detect(config: EnvConfig, pos: jax.Array, obstacles: jax.Array):
    """Contacts by kind (N, 4) bool, plus the geometry the responses reuse."""
    arm = config.vehicle.arm
    rel, dist = pair_distances(pos)
    drone = any_last(dist <= 2.0 * arm)
    d2, axis = nearest_axis_sq(pos[:, :2], obstacles)
    obst = jnp.sqrt(d2) <= config.obstacle_radius + arm
    floor = pos[:, 2] <= arm
    hx, hy = config.room_size[0] / 2.0, config.room_size[1] / 2.0
    wall = (jnp.abs(pos[:, 0]) > hx) | (jnp.abs(pos[:, 1]) > hy) | (pos[:, 2] > config.room_size[2])
    contact = jnp.stack([drone, obst, floor, wall], axis=-1)
    return contact, (rel, dist, axis)


def proximity_penalty(config: EnvConfig, dist: jax.Array) -> jax.Array:
    """(N,) sum over neighbours closer than 4 arm of (1 - d / (4 arm)), before scaling."""
    zone = 4.0 * config.vehicle.arm
    return sum_last(jnp.where(dist < zone, 1.0 - dist / zone, 0.0))


def resolve(config: EnvConfig, pos, vel, rot, omega, obstacles, prev_contact, u):
    """Detect contacts and apply the responses.

    u: (N, N_UNIFORMS) uniforms. Returns (pos, vel, rot, omega, contact, events, dist) with
    contact/events (N, 4) bool and dist (N, N) the pair distances used for the reward.
    """
    arm = config.vehicle.arm
    contact, (rel, dist, c) = detect(config, pos, obstacles)
    events = contact & ~prev_contact

    # --- drone-drone: elastic exchange of the normal velocity for touching, closing pairs.
    n_ij = rel / jnp.maximum(dist, 1e-9)[..., None]  # unit p_j - p_i (diagonal: 0)
    rel_v = vel[None, :, :] - vel[:, None, :]  # v_j - v_i
    closing = dot3(rel_v, n_ij)  # < 0 when approaching
    hit = (dist <= 2.0 * arm) & (closing < 0.0)
    dv = sum_axis(jnp.where(hit[..., None], closing[..., None] * n_ij, 0.0), axis=1)
    hit_i = any_last(hit)
    v_dd = (vel + dv + 0.1 * (2.0 * u[:, 0:3] - 1.0)) * (0.2 + 0.6 * u[:, 3:4])
    w_dd = omega + _kick(u[:, 4:7], u[:, 7], 10.0 * jnp.pi, 20.0 * jnp.pi)
    vel = jnp.where(hit_i[:, None], v_dd, vel)
    omega = jnp.where(hit_i[:, None], w_dd, omega)

    # --- obstacle: reflect the horizontal velocity about the column normal.
    n_out = _unit(pos[:, :2] - c)  # c: (N, 2) nearest axis
    vn = vel[:, 0] * n_out[:, 0] + vel[:, 1] * n_out[:, 1]
    hit_o = contact[:, OBSTACLE] & (vn < 0.0)
    v_xy = vel[:, :2] - 2.0 * vn[:, None] * n_out
    v_o = jnp.concatenate([v_xy, vel[:, 2:]], -1) * (0.2 + 0.6 * u[:, 8:9])
    w_o = omega + _kick(u[:, 4:7], u[:, 9], 0.5 * jnp.pi, jnp.pi)
    surface = c + n_out * (config.obstacle_radius + arm + 1e-4)
    vel = jnp.where(hit_o[:, None], v_o, vel)
    omega = jnp.where(hit_o[:, None], w_o, omega)
    pos = pos.at[:, :2].set(jnp.where(contact[:, OBSTACLE, None], surface, pos[:, :2]))

    # --- walls and ceiling: clamp inside, fly away from the wall and downward.
    half = jnp.asarray(config.room_size[:2], jnp.float32) / 2.0
    margin = 1e-3
    lo = jnp.concatenate([-half, jnp.zeros(1)]) + margin
    hi = jnp.concatenate([half, jnp.asarray([config.room_size[2]])]) - margin
    inward = jnp.where(pos > hi, -1.0, 0.0) + jnp.where(pos < lo, 1.0, 0.0)
    inward = inward.at[:, 2].set(jnp.where(pos[:, 2] > hi[2], -1.0, 0.0))  # floor: below
    tilt = jnp.stack([u[:, 10] - 0.5, u[:, 11] - 0.5, -0.5 - 0.5 * u[:, 12]], -1)
    direction = _unit(inward + tilt)
    speed = jnp.clip((0.2 + 0.6 * u[:, 13]) * norm3(vel), 0.1, 6.0)
    hit_w = contact[:, WALL]
    vel = jnp.where(hit_w[:, None], direction * speed[:, None], vel)
    omega = jnp.where(hit_w[:, None], omega + _kick(u[:, 4:7], u[:, 14], 0.5 * jnp.pi, jnp.pi),
                      omega)
    pos = jnp.where(hit_w[:, None], jnp.clip(pos, lo.at[2].set(-jnp.inf), hi), pos)

    # --- floor: stop on touchdown, then rest with friction until thrust lifts it.
    on_floor = contact[:, FLOOR]
    land = events[:, FLOOR]
    yaw = jnp.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    rot = jnp.where(land[:, None, None], yaw_rotation(yaw), rot)
    vel = jnp.where(land[:, None], 0.0, vel)
    omega = jnp.where(land[:, None], 0.0, omega)
    v_h = vel[:, :2]
    speed_h = norm2(v_h)
    slow = jnp.maximum(speed_h - config.floor_friction * config.vehicle.gravity * config.policy_dt,
                       0.0)
    v_h = v_h * (slow / jnp.maximum(speed_h, 1e-9))[:, None]
    vel = jnp.where(
        on_floor[:, None], jnp.concatenate([v_h, jnp.maximum(vel[:, 2:], 0.0)], -1), vel
    )
    pos = pos.at[:, 2].set(jnp.where(on_floor, jnp.maximum(pos[:, 2], arm), pos[:, 2]))
    return pos, vel, rot, omega, contact, events, dist
