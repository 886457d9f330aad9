"""Per-drone and per-world counts read off a recorded rollout's trace (`envs.rollout(...,
record=True)`): the first counted collision, the reference's collision count, the collisions
that came while a drone was being edited. Counted means after the grace period
(`EnvConfig.counted`), as the episode metrics count.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs import EnvConfig
from envs.state import DRONE, OBSTACLE


def first_counted_collision(env_cfg: EnvConfig, events: jax.Array) -> jax.Array:
    """events (T, B, N, 4) of a recorded rollout -> (B, N) int32: the policy step of each
    drone's first drone-drone or column collision the metrics count (after the grace period),
    -1 if none."""
    t = jnp.arange(events.shape[0])[:, None, None]
    hit = (events[..., DRONE] | events[..., OBSTACLE]) & env_cfg.counted(t)
    return jnp.where(hit.any(0), jnp.argmax(hit, axis=0), -1).astype(jnp.int32)


def reference_collisions(env_cfg: EnvConfig, events: jax.Array) -> jax.Array:
    """events (T, B, N, 4) of a recorded rollout -> (B,) int32: the collisions of each world
    as the reference counts them: at each counted step the drones newly in contact with
    another drone, halved and rounded down (one per pair; `len(new ids) // 2` in QuadSwarm's
    `quadrotor_multi.py`), plus the drones newly touching a column. Ours
    (`episode_metrics`' `collisions`) counts a drone-drone contact once per drone."""
    counted = env_cfg.counted(jnp.arange(events.shape[0])[:, None])
    new_drones = jnp.sum(events[..., DRONE].astype(jnp.int32), axis=-1)  # (T, B)
    obstacle = jnp.sum(events[..., OBSTACLE].astype(jnp.int32), axis=-1)
    return jnp.sum(jnp.where(counted, new_drones // 2 + obstacle, 0), axis=0).astype(jnp.int32)


UNDER_EDIT_STEPS = 10  # a collision "under edit": the drone was edited in the 10 steps before


def collisions_under_edit(env_cfg: EnvConfig, events: jax.Array, edited: jax.Array
                           ) -> jax.Array:
    """events (T, B, N, 4) and edited (T, B, N) of a recorded LAE rollout -> (B, N) int32:
    the counted collisions of each drone that came while it was being edited (an edit in one
    of the `UNDER_EDIT_STEPS` steps up to and including the colliding one): collisions the
    edit was there for and did not prevent, as against ones it never saw coming."""
    t = jnp.arange(events.shape[0])[:, None, None]
    hit = (events[..., DRONE] | events[..., OBSTACLE]) & env_cfg.counted(t)
    cs = jnp.cumsum(edited.astype(jnp.int32), axis=0)
    lagged = jnp.concatenate([jnp.zeros((UNDER_EDIT_STEPS,) + cs.shape[1:], cs.dtype),
                              cs[:-UNDER_EDIT_STEPS]], axis=0)[: cs.shape[0]]
    recent = (cs - lagged) > 0
    return jnp.sum(hit & recent, axis=0).astype(jnp.int32)
