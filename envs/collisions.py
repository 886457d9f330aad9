"""Collision detection, downwash and the collision responses, once per policy step.

Detection (reference thresholds, arm = collision radius = 0.046 m):
- drone-drone: centre distance <= 2 arm (0.092 m);
- drone-obstacle: horizontal distance to a column axis <= radius + arm (0.346 m);
- floor: z <= arm; walls and ceiling: the centre leaves the room box.
An *event* is a contact absent the step before. The noise of the responses comes from one block
of uniforms hashed from the world's key each step (`envs.ops.hash_uniform`, normals by
Box-Muller), so it is deterministic given (seed, noise_seed) and the same in any batch.

Everything below is the reference's (`gym_art/quadrotor_multi/{aerodynamics,collisions}/`,
applied in its order: downwash, drone pairs, obstacles, room), except where "choice" says:
- downwash (`config.downwash`): drone j within 0.1 m of drone i's body z axis and up to 0.7 m
  below it along that axis gains, over one policy step, a = max((6/17)(7 - 10 d) + U(+-0.1),
  1e-6) m/s^2 (d the centre distance; 2.47 m/s^2 at contact, 0 at 0.7 m) along -(z_i +
  U(+-0.1)^3) normalised, and a body-rate kick of (0.3 (d - 1)^2 + U(+-0.01)) dt about a random
  axis. Choice: the noise is drawn per drone (the axis noise per pushing drone, the rest per
  receiving one), not per pair: identical unless two drones stand over one, or one over two.
- drone-drone, NEW pairs only (a pair in contact now and not the step before): each drone gets
  the exchange of the normal velocity plus noise c + e (c ~ N(0, 0.8)^3 shared by the pair with
  opposite signs, e ~ N(0, 0.15)^3 its own), redrawn up to 3 times until both drones move apart
  along the normal (the third draw is kept otherwise); the new velocity's magnitude is scaled by
  U(0.2, 0.8) and capped at the larger pre-contact speed of the pair; spin kicks of
  U(10 pi, 20 pi) rad/s about a random axis, opposite for the two (then the 40 rad/s body-rate
  clip applies). Choice: a drone in several new pairs at once responds to its nearest partner
  (the reference applies the pairs one after another).
- obstacle, NEW contacts only: the velocity is replaced by |v| along the column's horizontal
  outward normal plus noise ~ N(0, 0.1) + N(0, 0.05) per axis (redrawn up to 3 times until it
  points outward, dropped otherwise), its magnitude scaled by U(0.2, 0.8) (by 1 when the centre
  is inside the column) and capped at |v|; spin kick U(0.5 pi, pi). The drone is not moved: as
  in the reference it can end up inside a column if it keeps pushing.
- walls and ceiling, NEW contacts: the centre is clamped into the room (on every contact step),
  the new speed is clip(U(0.2, 0.8) |v|, 0.1, 6) m/s along a random direction (U(+-1) per axis;
  U(0.1, 1) away from a touched side wall; z ~ U(-1, -0.5): always downward), spin kick
  U(10 pi, 20 pi).
- floor: handled in every physics sub-step (`envs.dynamics`): landing stops the drone and zeroes
  its motors, resting drones are re-levelled and feel friction. Choice: a drone that lands upside
  down keeps its heading (the reference draws a new yaw).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from envs.config import EnvConfig
from envs.ops import (
    any_last,
    argmin_last,
    box_muller,
    dot3,
    hash_counters,
    hash_uniform,
    norm2,
    norm3,
    sqrt,
    sum_axis,
    sum_last,
)
from envs.sdf import nearest_axis_sq
from envs.state import OBSTACLE, WALL

N_UNIFORMS = 38  # uniforms drawn per drone per step for downwash and the responses
# Slots of those uniforms. The kinds share a few (a random spin axis, the normals): a drone
# rarely starts two kinds of contact in one step, and each kind's draws stay independent.
_NORMALS = slice(0, 18)  # 18 normals: drone pair c (3 tries x 3), own e (3 x 3); obstacle noise
_DD_DECAY, _SPIN_AXIS, _DD_SPIN = 18, slice(19, 22), 22
_OB_DECAY, _OB_SPIN = 23, 24
_WALL_DIR, _WALL_SPEED, _WALL_SPIN = slice(25, 28), 28, 29
_DW_ACC, _DW_AXIS, _DW_SPIN, _DW_SPIN_AXIS = 30, slice(31, 34), 34, slice(35, 38)
_DW_FIRST = 30  # the downwash's slots are the last ones, 30 to 37
_TRIES = 3
_OBSTACLE_NOISE = float((0.1**2 + 0.05**2) ** 0.5)  # N(0, 0.1) + N(0, 0.05), one normal


def _unit(v: jax.Array, eps: float = 1e-9) -> jax.Array:
    n = norm3(v, keepdims=True) if v.shape[-1] == 3 else norm2(v, keepdims=True)
    return v / jnp.maximum(n, eps)


def normals(u: jax.Array) -> jax.Array:
    """(N, 2k) uniforms -> (N, 2k) standard normals; pair i is slots (2i, 2i + 1)."""
    return box_muller(jnp.concatenate([u[..., 0::2], u[..., 1::2]], -1))


def _kick(u3: jax.Array, u1: jax.Array, lo: float, hi: float) -> jax.Array:
    """Spin kick: a random axis (from 3 uniforms) times a magnitude in [lo, hi]."""
    axis = _unit(2.0 * u3 - 1.0)
    return axis * (lo + (hi - lo) * u1)[..., None]


def _rescale(v_new: jax.Array, decay: jax.Array, cap: jax.Array) -> jax.Array:
    """The reference's `compute_new_vel`: keep the direction of v_new, magnitude
    min(|v_new| decay, cap)."""
    mag = norm3(v_new)
    return v_new / jnp.maximum(mag, 1e-9)[:, None] * jnp.minimum(mag * decay, cap)[:, None]


def pair_distances(pos: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(N, 3) -> rel (N, N, 3) with rel[i, j] = p_j - p_i, dist (N, N) with inf on the diagonal."""
    rel = pos[None, :, :] - pos[:, None, :]
    dist = norm3(rel)
    n = pos.shape[0]
    return rel, jnp.where(jnp.eye(n, dtype=bool), jnp.inf, dist)


def detect(config: EnvConfig, pos: jax.Array, obstacles: jax.Array):
    """Contacts by kind (N, 4) bool, plus the geometry the responses reuse: rel, dist (pairs),
    pair (N, N) bool pairs in contact, axis (N, 2) the nearest column axis."""
    arm = config.vehicle.arm
    rel, dist = pair_distances(pos)
    pair = dist <= 2.0 * arm
    drone = any_last(pair)
    d2, axis = nearest_axis_sq(pos[:, :2], obstacles)
    obst = sqrt(d2) <= config.obstacle_radius + arm
    floor = pos[:, 2] <= arm
    hx, hy = config.room_size[0] / 2.0, config.room_size[1] / 2.0
    wall = (jnp.abs(pos[:, 0]) > hx) | (jnp.abs(pos[:, 1]) > hy) | (pos[:, 2] > config.room_size[2])
    contact = jnp.stack([drone, obst, floor, wall], axis=-1)
    return contact, (rel, dist, pair, axis)


def proximity_penalty(config: EnvConfig, dist: jax.Array) -> jax.Array:
    """(N,) sum over neighbours closer than 4 arm of (1 - d / (4 arm)), before scaling."""
    zone = 4.0 * config.vehicle.arm
    return sum_last(jnp.where(dist < zone, 1.0 - dist / zone, 0.0))


def downwash_pairs(config: EnvConfig, rel, dist, rot) -> jax.Array:
    """(N, N) bool: drone j within the downwash of drone i (rel, dist from `pair_distances`)."""
    z = rot[:, :, 2]  # (N, 3) body z axis of each drone i, world frame
    along = dot3(rel, z[:, None, :])  # (N, N): p_j - p_i along z_i
    across = sqrt(jnp.maximum(dist * dist - along * along, 0.0))
    return (along > -config.downwash_depth) & (along < 0.0) & (across < config.downwash_radius)


def downwash(config: EnvConfig, rel, dist, rot, vel, omega, u, under=None):
    """Velocity and body-rate changes over one policy step from the drones above (see the module
    docstring). rel, dist from `pair_distances`; u (N, N_UNIFORMS); under from
    `downwash_pairs`. A drone under no other keeps its velocity and body rate bit for bit."""
    dt = config.policy_dt
    if under is None:
        under = downwash_pairs(config, rel, dist, rot)
    z = rot[:, :, 2]
    acc = jnp.maximum((6.0 / 17.0) * (7.0 - 10.0 * dist) + (0.2 * u[None, :, _DW_ACC] - 0.1),
                      1e-6)
    push = -_unit(z + (0.2 * u[:, _DW_AXIS] - 0.1))  # (N, 3) each pusher's noisy -z axis
    dv = sum_axis(jnp.where(under, acc * dt, 0.0)[..., None] * push[:, None, :], axis=0)
    spin = jnp.maximum(0.3 * (dist - 1.0) ** 2 + (0.02 * u[None, :, _DW_SPIN] - 0.01), 1e-6)
    dw = sum_axis(jnp.where(under, spin * dt, 0.0), axis=0)[:, None] * _unit(
        2.0 * u[:, _DW_SPIN_AXIS] - 1.0)
    pushed = any_last(under.T)[:, None]
    return jnp.where(pushed, vel + dv, vel), jnp.where(pushed, omega + dw, omega)


def _drone_pairs(config: EnvConfig, pos, vel, omega, dist, new_pair, g, u):
    """Responses of the drones in a new pair (module docstring). g: (N, 18) normals."""
    n = pos.shape[0]
    _, partner = argmin_last(jnp.where(new_pair, dist, jnp.inf))
    has = any_last(new_pair)
    lower = jnp.arange(n) < partner  # the pair's first drone in the reference's (i < j) order
    sign = jnp.where(lower, 1.0, -1.0)[:, None]
    c_own, e_own = 0.8 * g[:, 0:9], 0.15 * g[:, 9:18]
    kick = _kick(u[:, _SPIN_AXIS], u[:, _DD_SPIN], 10.0 * jnp.pi, 20.0 * jnp.pi)
    # One gather of everything the partner holds (an indexed take: XLA:CPU does it faster than
    # a one-hot sum over the drones).
    theirs_all = jnp.concatenate([pos, vel, c_own, e_own, kick], -1)[partner]
    p_j, v_j = theirs_all[:, 0:3], theirs_all[:, 3:6]
    c_pair = jnp.where(lower[:, None], c_own, theirs_all[:, 6:15])
    e_partner = theirs_all[:, 15:24]
    kick = jnp.where(lower[:, None], kick, theirs_all[:, 24:27])
    normal = _unit(pos - p_j)  # from the partner to this drone
    change = dot3(v_j - vel, normal)[:, None] * normal
    shift = None
    for t in reversed(range(_TRIES)):  # the first draw that separates the pair wins
        k = slice(3 * t, 3 * t + 3)
        mine = change + sign * c_pair[:, k] + e_own[:, k]
        theirs = -change - sign * c_pair[:, k] + e_partner[:, k]
        apart = (dot3(vel + mine, normal) > 0.0) & (dot3(v_j + theirs, -normal) > 0.0)
        shift = mine if shift is None else jnp.where(apart[:, None], mine, shift)
    cap = jnp.maximum(norm3(vel), norm3(v_j))
    v_new = _rescale(vel + shift, 0.2 + 0.6 * u[:, _DD_DECAY], cap)
    vel = jnp.where(has[:, None], v_new, vel)
    omega = jnp.where(has[:, None], omega + sign * kick, omega)
    return vel, omega


def _obstacle(config: EnvConfig, pos, vel, omega, axis, new, g, u):
    """Responses of the drones that newly touched a column (module docstring)."""
    normal = jnp.concatenate([_unit(pos[:, :2] - axis), jnp.zeros_like(pos[:, :1])], -1)
    speed = norm3(vel)
    v_out = speed[:, None] * normal
    noise = jnp.zeros_like(vel)
    for t in reversed(range(_TRIES)):
        draw = _OBSTACLE_NOISE * g[:, 3 * t:3 * t + 3]
        noise = jnp.where((dot3(v_out + draw, normal) > 0.0)[:, None], draw, noise)
    # The reference measures "inside" from the column's centre at half the room's height.
    centre_gap = sqrt(norm2(pos[:, :2] - axis) ** 2
                          + (pos[:, 2] - config.room_size[2] / 2.0) ** 2)
    decay = jnp.where(centre_gap < config.obstacle_radius, 1.0, 0.2 + 0.6 * u[:, _OB_DECAY])
    v_new = _rescale(v_out + noise, decay, speed)
    kick = _kick(u[:, _SPIN_AXIS], u[:, _OB_SPIN], 0.5 * jnp.pi, jnp.pi)
    return (jnp.where(new[:, None], v_new, vel),
            jnp.where(new[:, None], omega + kick, omega))


def _room(config: EnvConfig, pos, vel, omega, contact, new, u):
    """Walls and ceiling (module docstring): clamp inside, throw inward and down if new."""
    half = jnp.asarray(config.room_size[:2], jnp.float32) / 2.0
    margin = 1e-3
    lo = jnp.concatenate([-half, jnp.zeros(1)]) + margin
    hi = jnp.concatenate([half, jnp.asarray([config.room_size[2]])]) - margin
    r = u[:, _WALL_DIR]
    horizontal = jnp.where(pos[:, :2] < -half, 0.1 + 0.9 * r[:, :2],
                           jnp.where(pos[:, :2] > half, -1.0 + 0.9 * r[:, :2],
                                     2.0 * r[:, :2] - 1.0))
    direction = jnp.concatenate([horizontal, -1.0 + 0.5 * r[:, 2:]], -1)
    direction = direction / (norm3(direction, keepdims=True) + 1e-5)
    speed = jnp.clip((0.2 + 0.6 * u[:, _WALL_SPEED]) * norm3(vel), 0.1, 6.0)
    kick = _kick(u[:, _SPIN_AXIS], u[:, _WALL_SPIN], 10.0 * jnp.pi, 20.0 * jnp.pi)
    vel = jnp.where(new[:, None], direction * speed[:, None], vel)
    omega = jnp.where(new[:, None], omega + kick, omega)
    pos = jnp.where(contact[:, None], jnp.clip(pos, lo.at[2].set(-jnp.inf), hi), pos)
    return pos, vel, omega


@struct.dataclass
class Contacts:
    """What the detection of one step hands to the responses (shapes per world)."""

    contact: jax.Array  # (N, 4) bool, touching now, by kind
    events: jax.Array  # (N, 4) bool, new contacts
    pair: jax.Array  # (N, N) bool, the pairs in contact
    new_pair: jax.Array  # (N, N) bool, the pairs in contact now and not the step before
    rel: jax.Array  # (N, N, 3) p_j - p_i
    dist: jax.Array  # (N, N) pair distances, inf on the diagonal
    axis: jax.Array  # (N, 2) the nearest column axis
    under: jax.Array  # (N, N) bool, drone j in the downwash of drone i (all False: downwash off)
    needs_draws: jax.Array  # (N,) bool, the drones whose responses read their uniforms


def contacts(config: EnvConfig, pos, rot, obstacles, prev_contact, prev_pair) -> Contacts:
    """Detection, new contacts, the downwash geometry, and which drones need the responses'
    random draws: the only ones whose responses read them (a new drone pair, column or wall
    contact). A drone outside that set is unaffected by those draws. Downwash, which lasts as
    long as drones stand over one another, reads its own few slots of every drone
    (`with_downwash_draws`)."""
    contact, (rel, dist, pair, axis) = detect(config, pos, obstacles)
    events = contact & ~prev_contact
    n = pos.shape[0]
    if config.downwash:
        under = downwash_pairs(config, rel, dist, rot)
    else:
        under = jnp.zeros((n, n), bool)
    new_pair = pair & ~prev_pair
    needs = any_last(new_pair) | events[:, OBSTACLE] | events[:, WALL]
    return Contacts(contact, events, pair, new_pair, rel, dist, axis, under, needs)


def draws(key: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    """The step's uniforms (n, N_UNIFORMS) and normals (n, 18) of one world from its step key."""
    u = hash_uniform(key, (n, N_UNIFORMS))
    return u, normals(u[:, _NORMALS])


def with_downwash_draws(key: jax.Array, u: jax.Array) -> jax.Array:
    """u (N, N_UNIFORMS) with the downwash's slots drawn for every drone (bitwise those of
    `draws`): a drone in a stack feels downwash step after step, so these few are drawn densely
    and the sparse rows of a batch serve only the contacts' responses."""
    n = u.shape[0]
    counter = (jnp.arange(n, dtype=jnp.uint32)[:, None] * jnp.uint32(N_UNIFORMS)
               + jnp.arange(_DW_FIRST, N_UNIFORMS, dtype=jnp.uint32)[None, :])
    return jnp.concatenate([u[:, :_DW_FIRST], hash_counters(key, counter)], -1)


def draw_row(key: jax.Array, drone: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Row `drone` of `draws(key, n)` alone, bit for bit: (N_UNIFORMS,), (18,)."""
    u = hash_uniform(key, (N_UNIFORMS,), offset=drone * N_UNIFORMS)
    return u, normals(u[_NORMALS])


def respond(config: EnvConfig, pos, vel, rot, omega, c: Contacts, u, g):
    """Downwash and the responses to the new contacts. u (N, N_UNIFORMS) uniforms and g (N, 18)
    normals: only the rows of `c.needs_draws` are read. Returns (pos, vel, omega)."""
    if config.downwash:
        vel, omega = downwash(config, c.rel, c.dist, rot, vel, omega, u, c.under)
    vel, omega = _drone_pairs(config, pos, vel, omega, c.dist, c.new_pair, g, u)
    vel, omega = _obstacle(config, pos, vel, omega, c.axis, c.events[:, OBSTACLE], g, u)
    return _room(config, pos, vel, omega, c.contact[:, WALL], c.events[:, WALL], u)


def resolve(config: EnvConfig, pos, vel, rot, omega, obstacles, prev_contact, prev_pair, u):
    """Detect contacts, apply downwash and the responses to the new ones (one world, dense).

    prev_contact (N, 4), prev_pair (N, N): the contacts of the step before; u: (N, N_UNIFORMS)
    uniforms. Returns (pos, vel, omega, contact, events, pair, dist): contact/events (N, 4)
    bool, pair (N, N) bool the pairs in contact, dist (N, N) the pair distances for the reward.
    """
    c = contacts(config, pos, rot, obstacles, prev_contact, prev_pair)
    pos, vel, omega = respond(config, pos, vel, rot, omega, c, u, normals(u[:, _NORMALS]))
    return pos, vel, omega, c.contact, c.events, c.pair, c.dist
