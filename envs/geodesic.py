"""Path length to the goal around the columns: the potential of the geodesic progress shaping.

The Euclidean progress term `k (|p_prev - g| - |p - g|)` pays a drone for flying straight at a
column that stands between it and its goal: most column collisions of the policies trained with
it were head-on, with the column toward the goal, and most drones that missed their goal stopped
beside a column (README, "Reward shaping"). This module gives the potential that does not: a
lower bound on the length of the shortest path from p to g that keeps `clearance` (body radius
plus a margin) from every column axis.

Columns are vertical and span floor to ceiling, so the shortest 3-D path is the shortest
horizontal path L_xy unrolled with the height change dz spread along it: L = sqrt(L_xy^2 + dz^2).
For one disc of radius R around a column axis c, with a = p - c, b = g - c (horizontal),
d1 = |a|, d2 = |b|, theta the angle between a and b, and alpha_i = acos(R / d_i): the straight
segment is free if theta <= alpha_1 + alpha_2, and otherwise the shortest path is the two
tangents plus the arc between them,

    L_disc = sqrt(d1^2 - R^2) + sqrt(d2^2 - R^2) + R (theta - alpha_1 - alpha_2),

which meets |p - g| where the segment just grazes the disc, so it is continuous. We take the
maximum over the columns of these one-disc lengths (and |p - g|): exact when one column blocks
the way, a lower bound when several do, and continuous everywhere, so a per-step difference of
it is a bounded, potential-based reward (Ng et al. 1999). A point inside a disc (closer to an
axis than R) is treated as on its rim at the same bearing, so the function stays finite there.
The empty room's far sentinel column never blocks.

Tried in two training runs and not adopted (README, "Tried and not adopted: geodesic
progress"): head-on contacts stayed as frequent, and drones learnt to stop short of o_random
goals. `EnvConfig.progress_geodesic` is off by default.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.config import EnvConfig


def clearance_radius(config: EnvConfig) -> float:
    """R: column radius + the drone's collision radius + `progress_clearance`."""
    return config.obstacle_radius + config.vehicle.arm + config.progress_clearance


def horizontal_path_length(p: jax.Array, g: jax.Array, obstacles: jax.Array,
                           radius: float) -> jax.Array:
    """p, g (..., 2), obstacles (M, 2) -> (...,) lower bound on the shortest horizontal path
    from p to g that stays `radius` from every column axis (see the module docstring)."""
    straight = jnp.sqrt(jnp.sum((p - g) ** 2, axis=-1))
    best = straight
    r2 = radius * radius
    for m in range(obstacles.shape[0]):  # static and small (12 at 20% density): unrolled
        c = obstacles[m]
        a, b = p - c, g - c
        t1 = jnp.sqrt(jnp.maximum(jnp.sum(a * a, axis=-1) - r2, 0.0))  # tangent lengths
        t2 = jnp.sqrt(jnp.maximum(jnp.sum(b * b, axis=-1) - r2, 0.0))
        cross = jnp.abs(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])
        dot = a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]
        # arc = theta - (alpha_1 + alpha_2) from the sine and cosine of the difference, with
        # cos(alpha_1 + alpha_2) ~ R^2 - t1 t2 and sin ~ R (t1 + t2), both over d1 d2, and
        # cos(theta) ~ dot, sin(theta) ~ cross over d1 d2: one atan2 per column, and no
        # division (atan2 ignores a common positive factor; a point inside the disc has t = 0
        # and its (dot, cross) scale with |a|, which is its rim point's bearing).
        ca, sa = r2 - t1 * t2, radius * (t1 + t2)
        arc = jnp.arctan2(cross * ca - dot * sa, dot * ca + cross * sa)
        best = jnp.maximum(best, jnp.where(arc > 0.0, t1 + t2 + radius * arc, straight))
    return best


def path_length(config: EnvConfig, pos: jax.Array, goal: jax.Array,
                obstacles: jax.Array) -> jax.Array:
    """pos, goal (..., 3), obstacles (M, 2) -> (...,) path length to the goal around the
    columns with `clearance_radius` (the geodesic progress potential)."""
    lxy = horizontal_path_length(pos[..., :2], goal[..., :2], obstacles, clearance_radius(config))
    dz = pos[..., 2] - goal[..., 2]
    return jnp.sqrt(lxy * lxy + dz * dz)
