"""The per-drone observation: 40 values, not normalised (K = 2 neighbours).

Index layout (`OBS_LAYOUT`, K = 2):
    0:3    position minus goal (world frame)          self   (19)
    3:6    velocity (world frame)
    6:15   rotation body -> world, row-major
    15:18  body rates
    18     altitude z
    19:25  neighbour 1: p_j - p_i (3), v_j - v_i (3)  neighbours (6 K = 12)
    25:31  neighbour 2
    31:40  SDF on the 3x3 grid, index 31 + 3 a + b at (dx_a, dy_b), d in (-0.1, 0, 0.1) m
           (index 35 is the drone's own position)     obstacles (9)

Neighbours are ranked by distance + dot(unit(p_j - p_i), v_j - v_i) (close and approaching
first, ties to the lower index) and clipped to +-10 m and +-6 m/s. When a world has fewer than K
other drones the missing slots read as a drone parked at the clip distance, (10, 10, 10) m
away, at rest relative to the observer (choice: the reference changes the observation size).
Sensor noise (stochastic mode) perturbs the self part only, as the reference.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.collisions import pair_distances
from envs.config import EnvConfig
from envs.ops import dot3, hash_normal
from envs.sdf import sdf_observation


def obs_layout(config: EnvConfig) -> dict[str, slice]:
    k = config.n_neighbours
    layout = {
        "rel_goal": slice(0, 3),
        "vel": slice(3, 6),
        "rot": slice(6, 15),
        "omega": slice(15, 18),
        "z": slice(18, 19),
        "self": slice(0, 19),
        "neighbours": slice(19, 19 + 6 * k),
        "sdf": slice(19 + 6 * k, 28 + 6 * k),
    }
    for j in range(k):
        layout[f"neighbour_{j + 1}"] = slice(19 + 6 * j, 25 + 6 * j)
    return layout


OBS_LAYOUT = obs_layout(EnvConfig())


def _ranking(pos: jax.Array, vel: jax.Array):
    """Pairwise rank scores (N, N) (inf on the diagonal), rel_p and rel_v (N, N, 3)."""
    rel, dist = pair_distances(pos)
    rel_v = vel[None, :, :] - vel[:, None, :]
    finite = jnp.where(jnp.isinf(dist), 1.0, dist)
    closing = dot3(rel, rel_v) / jnp.maximum(finite, 1e-9)
    score = jnp.where(jnp.isinf(dist), jnp.inf, dist + closing)
    return score, rel, rel_v


def top_k(score: jax.Array, values: jax.Array, k: int):
    """Insertion of each column j into k sorted slots, unrolled (see envs.ops).

    score (N, N), values (N, N, V) -> (slot scores (N, k), slot indices (N, k), slot values
    (N, k, V)). Strict comparisons keep the lower index first on ties; empty slots hold inf/-1.
    """
    n = score.shape[-1]
    s_slot = [jnp.full(score.shape[:-1], jnp.inf, score.dtype) for _ in range(k)]
    i_slot = [jnp.full(score.shape[:-1], -1, jnp.int32) for _ in range(k)]
    v_slot = [jnp.zeros(values.shape[:-2] + values.shape[-1:], values.dtype) for _ in range(k)]
    for j in range(n):
        cs, ci, cv = score[..., j], jnp.full(score.shape[:-1], j, jnp.int32), values[..., j, :]
        for q in range(k):
            better = cs < s_slot[q]
            s_slot[q], cs = jnp.where(better, cs, s_slot[q]), jnp.where(better, s_slot[q], cs)
            i_slot[q], ci = jnp.where(better, ci, i_slot[q]), jnp.where(better, i_slot[q], ci)
            b = better[..., None]
            v_slot[q], cv = jnp.where(b, cv, v_slot[q]), jnp.where(b, v_slot[q], cv)
    if k == 0:
        empty = score.shape[:-1] + (0,)
        return jnp.zeros(empty), jnp.zeros(empty, jnp.int32), jnp.zeros(empty + values.shape[-1:])
    return jnp.stack(s_slot, -1), jnp.stack(i_slot, -1), jnp.stack(v_slot, -2)


def rank_neighbours(pos: jax.Array, vel: jax.Array, k: int) -> jax.Array:
    """(N, 3), (N, 3) -> (N, k) indices of the k best-ranked other drones. With fewer than k
    others the surplus slots hold -1."""
    score, rel, rel_v = _ranking(pos, vel)
    _, idx, _ = top_k(score, jnp.concatenate([rel, rel_v], -1), k)
    return idx


def neighbour_observation(config: EnvConfig, pos: jax.Array, vel: jax.Array) -> jax.Array:
    """(N, 6 K) clipped relative positions and velocities of the ranked neighbours."""
    k = config.n_neighbours
    score, rel, rel_v = _ranking(pos, vel)
    _, idx, vals = top_k(score, jnp.concatenate([rel, rel_v], -1), k)
    missing = (idx < 0)[..., None]
    rel_p = jnp.where(missing, config.neighbour_pos_clip, vals[..., :3])
    rel_v = jnp.where(missing, 0.0, vals[..., 3:])
    rel_p = jnp.clip(rel_p, -config.neighbour_pos_clip, config.neighbour_pos_clip)
    rel_v = jnp.clip(rel_v, -config.neighbour_vel_clip, config.neighbour_vel_clip)
    return jnp.concatenate([rel_p, rel_v], -1).reshape(pos.shape[0], 6 * k)


def observe(config: EnvConfig, world, key: jax.Array | None = None) -> jax.Array:
    """(N, obs_size) observation of every drone. `key` adds the reference's sensor noise, at
    the levels of `world.params`."""
    pos, vel, omega = world.pos, world.vel, world.omega
    n = pos.shape[0]
    if key is not None:
        p = world.params
        g = hash_normal(key, pos.shape[:-1] + (9,))
        pos_s = pos + p.pos_noise * g[..., 0:3]
        vel_s = vel + p.vel_noise * g[..., 3:6]
        omega_s = omega + p.gyro_noise * g[..., 6:9]
    else:
        pos_s, vel_s, omega_s = pos, vel, omega
    parts = [
        pos_s - world.goal,
        vel_s,
        world.rot.reshape(n, 9),
        omega_s,
        pos_s[:, 2:3],
        neighbour_observation(config, pos, vel),
        sdf_observation(pos, world.obstacles, config),
    ]
    return jnp.concatenate(parts, axis=-1)
