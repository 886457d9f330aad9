"""Signed distance to the obstacle columns (vertical, floor to ceiling, so a 2-D problem).

The value at a point is the horizontal distance to the nearest column axis minus the column
radius (negative inside). It is exact: a brute-force minimum over the world's M columns
(12 at 20% density), cheaper on a CPU than any spatial index at this size.

Departure from the reference: values are capped at `config.sdf_max` (10 m). The cap is reached
only when the room has no columns at all (the reference's observation is then undefined); with
any column present every point of a 10 m room is closer than that to it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.config import EnvConfig


def sdf_offsets(config: EnvConfig) -> np.ndarray:
    """(9, 2) offsets of the 3x3 observation grid: index 3 * a + b is (dx_a, dy_b) with
    d in (-spacing, 0, +spacing). Index 4 is the drone's own position."""
    s = config.sdf_spacing
    d = np.array([-s, 0.0, s], np.float32)
    dx, dy = np.meshgrid(d, d, indexing="ij")
    return np.stack([dx.ravel(), dy.ravel()], -1)


def nearest_axis_sq(points: jax.Array, obstacles: jax.Array) -> tuple[jax.Array, jax.Array]:
    """points (..., 2), obstacles (M, 2) -> (squared distance to, index of) the nearest axis."""
    d = points[..., None, :] - obstacles
    d2 = jnp.sum(d * d, axis=-1)
    return jnp.min(d2, axis=-1), jnp.argmin(d2, axis=-1)


def sdf(points: jax.Array, obstacles: jax.Array, config: EnvConfig) -> jax.Array:
    """(..., 2) points -> (...,) signed distance to the nearest column surface."""
    d2, _ = nearest_axis_sq(points, obstacles)
    return jnp.minimum(jnp.sqrt(d2) - config.obstacle_radius, config.sdf_max)


def sdf_observation(pos: jax.Array, obstacles: jax.Array, config: EnvConfig) -> jax.Array:
    """(N, 3) positions -> (N, 9) SDF on the 3x3 grid around each drone (`sdf_offsets` order)."""
    pts = pos[:, None, :2] + jnp.asarray(sdf_offsets(config))
    return sdf(pts, obstacles, config)
