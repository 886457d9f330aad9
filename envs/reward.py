"""Per-drone reward of one policy step (reference, Huang et al. 2024).

    r = -0.005 (|p - g| + 0.05 |a| + [on floor] - R[2,2] + 0.1 |w|)
        - 5 s (new drone-drone collision) - 5 s (new drone-obstacle collision)
        - 0.04 s sum_j (1 - d_ij / 0.184) over neighbours closer than 0.184 m
        + k (|p_prev - g| - |p - g|)      (progress shaping, ours: k = `progress_reward`, 0 = off;
                                            with `progress_geodesic`, |.| is the path length
                                            around the columns, `envs.geodesic`)
        + b [|p - g| <= goal radius]       (goal bonus, ours: b = `goal_bonus`, 0 = off)
        + q (1 - |p - g| / rho)^+          (goal precision, ours: q = `goal_precision`, rho =
                                            `goal_precision_radius`, 0 = off)
        - c s (1 - gap / zone)^+          (column proximity, ours: c = `obstacle_proximity_penalty`,
                                            zone = `obstacle_proximity_zone` +
                                            `obstacle_proximity_time` |v_xy|)
        - h s (new floor contact + new wall/ceiling contact)
                                           (room contacts, ours: h = `room_penalty`, 0 = off)
    clipped to +-`reward_clip` (10, the reference's), where s in [0, 1] is the collision-penalty
    ramp (`WorldState.penalty_scale`), which the trainer raises linearly over the first
    `penalty_ramp_fraction` of training (the reference: the first 3e8 agent steps).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.collisions import proximity_penalty
from envs.config import EnvConfig
from envs.geodesic import path_length
from envs.ops import norm3, sum_last
from envs.state import DRONE, FLOOR, OBSTACLE, WALL


def reward(
    config: EnvConfig,
    pos: jax.Array,
    goal: jax.Array,
    rot: jax.Array,
    omega: jax.Array,
    action: jax.Array,
    contact: jax.Array,
    events: jax.Array,
    dist: jax.Array,
    penalty_scale: jax.Array,
    prev_pos: jax.Array | None = None,
    goal_radius: jax.Array | None = None,
    obstacle_gap: jax.Array | None = None,
    speed: jax.Array | None = None,
    obstacles: jax.Array | None = None,
) -> jax.Array:
    to_goal = norm3(pos - goal)
    shaping = (
        to_goal
        + 0.05 * jnp.sqrt(sum_last(action * action))
        + contact[:, FLOOR].astype(jnp.float32)
        - rot[:, 2, 2]
        + 0.1 * norm3(omega)
    )
    collisions = events[:, DRONE].astype(jnp.float32) + events[:, OBSTACLE].astype(jnp.float32)
    penalty = config.collision_penalty * collisions + config.proximity_penalty * proximity_penalty(
        config, dist
    )
    if config.room_penalty:
        room = events[:, FLOOR].astype(jnp.float32) + events[:, WALL].astype(jnp.float32)
        penalty = penalty + config.room_penalty * room
    if config.obstacle_proximity_penalty and obstacle_gap is not None:
        zone = config.obstacle_proximity_zone
        if config.obstacle_proximity_time and speed is not None:
            zone = zone + config.obstacle_proximity_time * speed
        near = jnp.clip(1.0 - obstacle_gap / zone, 0.0, 1.0)
        penalty = penalty + config.obstacle_proximity_penalty * near
    r = -0.005 * shaping - penalty_scale * penalty
    if config.progress_reward and prev_pos is not None:
        if config.progress_geodesic:
            if obstacles is None:
                raise ValueError("progress_geodesic needs the world's obstacles")
            before = path_length(config, prev_pos, goal, obstacles)
            r = r + config.progress_reward * (before - path_length(config, pos, goal, obstacles))
        else:
            r = r + config.progress_reward * (norm3(prev_pos - goal) - to_goal)
    if config.goal_bonus and goal_radius is not None:
        r = r + config.goal_bonus * (to_goal <= goal_radius).astype(jnp.float32)
    if config.goal_precision:
        r = r + config.goal_precision * jnp.clip(
            1.0 - to_goal / config.goal_precision_radius, 0.0, 1.0)
    return jnp.clip(r, -config.reward_clip, config.reward_clip)
