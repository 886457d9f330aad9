"""Pytree states of the swarm world.

`WorldState` is one world (arrays shaped `(n_drones, ...)`); a batch of worlds is the same
dataclass with a leading batch axis, made with `jax.vmap`. `State` carries Brax's field names so
Brax's wrappers and users' Brax code can take it, without importing Brax here.
"""

from __future__ import annotations

from typing import Any

import jax
from flax import struct

from envs.params import EnvParams

# Collision kinds, in the order of the last axis of `contact`, `events` and `collisions`.
COLLISION_KINDS = ("drone", "obstacle", "floor", "wall")
DRONE, OBSTACLE, FLOOR, WALL = range(4)

# Scenario ids, matching envs.config.SCENARIOS.
O_RANDOM, O_STATIC_SAME_GOAL, O_SWAP_GOALS = range(3)


@struct.dataclass
class WorldState:
    """Everything that evolves in one world. Shapes for N drones and M obstacle columns."""

    pos: jax.Array  # (N, 3) world frame, m
    vel: jax.Array  # (N, 3) world frame, m/s
    rot: jax.Array  # (N, 3, 3) body-to-world rotation
    omega: jax.Array  # (N, 3) body rates, rad/s
    motor: jax.Array  # (N, 4) lagged sqrt of the normalised thrust command
    thrust_noise: jax.Array  # (N, 4) Ornstein-Uhlenbeck state (stays 0 when deterministic)
    goal: jax.Array  # (N, 3)
    goal_radius: jax.Array  # () m: 0.5 for o_random, 1.0 for o_static_same_goal
    scenario: jax.Array  # () int32 scenario id
    obstacles: jax.Array  # (M, 2) column axes (x, y); a far sentinel when the room is empty
    key: jax.Array  # (2,) uint32 the world's noise key, fixed: each step hashes it with the step
    step: jax.Array  # () int32 policy steps taken
    contact: jax.Array  # (N, 4) bool: in contact after the last step, per kind
    pair_contact: jax.Array  # (N, N) bool: drone pairs in contact after the last step
    events: jax.Array  # (N, 4) bool: new contacts in the last step (grace period included)
    collisions: jax.Array  # (N, 4) int32: new contacts after the grace period, per kind
    nonfinite_actions: jax.Array  # (N,) int32: steps whose action had a NaN or inf
    recent_dist: jax.Array  # (N, 5) distances to the goal after the last 5 steps (inf: none yet)
    reached_ever: jax.Array  # (N,) bool: the 5-step mean of that distance was ever in the radius
    penalty_scale: jax.Array  # () float32: collision-penalty ramp factor in [0, 1]
    seed: jax.Array  # () uint32: the configuration seed this world was built from
    params: EnvParams  # the world's numbers: vehicle, noise levels, reward weights


@struct.dataclass
class State:
    """Brax-shaped environment state of one world (or a batch, with a leading axis)."""

    pipeline_state: WorldState
    obs: jax.Array  # (N, obs_size)
    reward: jax.Array  # (N,) per-drone reward of the last step
    done: jax.Array  # () float32, 1.0 once the episode's steps are spent
    metrics: dict[str, jax.Array] = struct.field(default_factory=dict)
    info: dict[str, Any] = struct.field(default_factory=dict)
