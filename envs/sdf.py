"""Signed distance to the obstacle columns (vertical, floor to ceiling, so a 2-D problem).

The value at a point is the horizontal distance to the nearest column axis minus the column
radius (negative inside). It is exact: a brute-force minimum over the world's M columns
(12 at 20% density), unrolled (see envs.ops), cheaper on a CPU than any spatial index at this
size.

Departure from the reference: values are capped at `config.sdf_max` (10 m). The cap is reached
only when the room has no columns at all (the reference's observation is then undefined); with
any column present every point of a 10 m room is closer than that to it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.config import EnvConfig
from envs.ops import sqrt


def sdf_offsets(config: EnvConfig) -> np.ndarray:
    """(9, 2) offsets of the 3x3 observation grid: index 3 * a + b is (dx_a, dy_b) with
    d in (-spacing, 0, +spacing). Index 4 is the drone's own position."""
    s = config.sdf_spacing
    d = np.array([-s, 0.0, s], np.float32)
    dx, dy = np.meshgrid(d, d, indexing="ij")
    return np.stack([dx.ravel(), dy.ravel()], -1)


def nearest_axis_sq(
    points: jax.Array, obstacles: jax.Array, with_axis: bool = True
) -> tuple[jax.Array, jax.Array | None]:
    """points (..., 2), obstacles (M, 2) -> (squared distance to the nearest axis (...),
    that axis (..., 2) or None without `with_axis`). Ties go to the lower column index."""
    px, py = points[..., 0], points[..., 1]
    best = cx = cy = None
    for m in range(obstacles.shape[0]):
        ox, oy = obstacles[m, 0], obstacles[m, 1]
        d2 = (px - ox) ** 2 + (py - oy) ** 2
        if best is None:
            best = d2
            if with_axis:
                cx, cy = jnp.broadcast_to(ox, d2.shape), jnp.broadcast_to(oy, d2.shape)
        elif with_axis:
            closer = d2 < best
            best = jnp.where(closer, d2, best)
            cx = jnp.where(closer, ox, cx)
            cy = jnp.where(closer, oy, cy)
        else:
            best = jnp.minimum(best, d2)
    return best, (jnp.stack([cx, cy], -1) if with_axis else None)


def sdf(points: jax.Array, obstacles: jax.Array, config: EnvConfig) -> jax.Array:
    """(..., 2) points -> (...,) signed distance to the nearest column surface."""
    d2, _ = nearest_axis_sq(points, obstacles, with_axis=False)
    return jnp.minimum(sqrt(d2) - config.obstacle_radius, config.sdf_max)


def sdf_observation(pos: jax.Array, obstacles: jax.Array, config: EnvConfig) -> jax.Array:
    """(N, 3) positions -> (N, 9) SDF on the 3x3 grid around each drone (`sdf_offsets` order)."""
    pts = pos[:, None, :2] + jnp.asarray(sdf_offsets(config))
    return sdf(pts, obstacles, config)
