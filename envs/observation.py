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


def rank_neighbours(pos: jax.Array, vel: jax.Array, k: int) -> jax.Array:
    """(N, 3), (N, 3) -> (N, k) indices of the k best-ranked other drones. With fewer than k
    others the surplus slots hold -1."""
    n = pos.shape[0]
    rel, dist = pair_distances(pos)
    rel_v = vel[None, :, :] - vel[:, None, :]
    unit = rel / jnp.maximum(jnp.where(jnp.isinf(dist), 1.0, dist), 1e-9)[..., None]
    score = jnp.where(jnp.isinf(dist), jnp.inf, dist + jnp.sum(unit * rel_v, -1))
    picks = []
    for _ in range(k):  # k is small and static: repeated argmin beats a sort here
        j = jnp.argmin(score, axis=-1)
        valid = jnp.isfinite(jnp.take_along_axis(score, j[:, None], -1)[:, 0])
        picks.append(jnp.where(valid, j, -1))
        score = jnp.where(jnp.arange(n)[None, :] == j[:, None], jnp.inf, score)
    return jnp.stack(picks, -1) if picks else jnp.zeros((n, 0), jnp.int32)


def neighbour_observation(config: EnvConfig, pos: jax.Array, vel: jax.Array) -> jax.Array:
    """(N, 6 K) clipped relative positions and velocities of the ranked neighbours."""
    k = config.n_neighbours
    idx = rank_neighbours(pos, vel, k)
    safe = jnp.maximum(idx, 0)
    rel_p = pos[safe] - pos[:, None, :]
    rel_v = vel[safe] - vel[:, None, :]
    missing = (idx < 0)[..., None]
    rel_p = jnp.where(missing, config.neighbour_pos_clip, rel_p)
    rel_v = jnp.where(missing, 0.0, rel_v)
    rel_p = jnp.clip(rel_p, -config.neighbour_pos_clip, config.neighbour_pos_clip)
    rel_v = jnp.clip(rel_v, -config.neighbour_vel_clip, config.neighbour_vel_clip)
    return jnp.concatenate([rel_p, rel_v], -1).reshape(pos.shape[0], 6 * k)


def observe(config: EnvConfig, world, key: jax.Array | None = None) -> jax.Array:
    """(N, obs_size) observation of every drone. `key` adds the reference's sensor noise."""
    pos, vel, omega = world.pos, world.vel, world.omega
    n = pos.shape[0]
    if key is not None:
        kp, kv, kw = jax.random.split(key, 3)
        pos_s = pos + config.pos_noise * jax.random.normal(kp, pos.shape)
        vel_s = vel + config.vel_noise * jax.random.normal(kv, vel.shape)
        omega_s = omega + config.gyro_noise * jax.random.normal(kw, omega.shape)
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
