"""Per-drone reward of one policy step, as named terms (reference: Huang et al. 2024; the
shaping terms are ours, for training only, and off in `EnvConfig()`).

    reference         -0.005 (|p - g| + 0.05 |a| + [on floor] + orient + 0.1 |w|)
                      orient = -R[2,2] in the air, +1 on the floor (the reference's)
    collision         -5 s (new drone-drone + new drone-column collisions)
    proximity         -0.04 s sum_j (1 - d_ij / 0.184) over neighbours closer than 0.184 m
    room              -h s (new floor contact + new wall/ceiling contact)     h = room_penalty
    column_proximity  -c s (1 - gap / zone)^+                  c = obstacle_proximity_penalty
    progress          +k (|p_prev - g| - |p - g|)                           k = progress_reward
    goal_bonus        +b [|p - g| <= goal radius]                               b = goal_bonus
    goal_precision    +q (1 - |p - g| / rho)^+     q = goal_precision, rho = goal_precision_radius

s in [0, 1] is the collision-penalty ramp (`WorldState.penalty_scale`), which the trainer raises
over the first `penalty_ramp_fraction` of training (the reference: the first 3e8 agent-steps).
`reward` is the sum, clipped to +-`reward_clip` (10, the reference's): the ramped penalties are
added first and scaled by s once, as the reference does, so the terms of `reward_terms` add up
to it to rounding. A term whose weight is 0 in the config is not computed (which terms are on
is static); the weights it is computed with are the world's (`envs.params.EnvParams`, carried
in `RewardInputs.params`). `envs.env.step` puts each term's sum over the drones in
`State.metrics` as `reward/NAME`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from envs.collisions import proximity_penalty
from envs.config import EnvConfig
from envs.ops import norm3, sqrt, sum_last
from envs.params import EnvParams
from envs.state import DRONE, FLOOR, OBSTACLE, WALL


@struct.dataclass
class RewardInputs:
    """What the terms read, for the N drones of one world after the step."""

    pos: jax.Array  # (N, 3) m
    prev_pos: jax.Array  # (N, 3) m, before the step
    goal: jax.Array  # (N, 3) m
    goal_radius: jax.Array  # () m, the scenario's
    rot: jax.Array  # (N, 3, 3) body to world
    omega: jax.Array  # (N, 3) rad/s
    action: jax.Array  # (N, 4) in [-1, 1]
    contact: jax.Array  # (N, 4) bool, touching now, by kind
    events: jax.Array  # (N, 4) bool, new contacts, by kind
    dist: jax.Array  # (N, N) m between drones
    obstacle_gap: jax.Array | None  # (N,) m body to nearest column surface (None: not needed)
    penalty_scale: jax.Array  # () the ramp s
    params: EnvParams | None = None  # the world's weights (None: the config's)

    def weights(self, config: EnvConfig) -> EnvParams:
        return EnvParams.from_config(config) if self.params is None else self.params


# ---- the terms: (config, inputs) -> (N,) -------------------------------------------------
def reference(config: EnvConfig, x: RewardInputs) -> jax.Array:
    floor = x.contact[:, FLOOR]
    orient = jnp.where(floor, 1.0, -x.rot[:, 2, 2])  # the reference's cost_orient_raw
    return -0.005 * (norm3(x.pos - x.goal)
                     + 0.05 * sqrt(sum_last(x.action * x.action))
                     + floor.astype(jnp.float32)
                     + orient
                     + 0.1 * norm3(x.omega))


# Ramped penalties: these return the penalty before the ramp (>= 0); the reward is -s times it.
def collision(config: EnvConfig, x: RewardInputs) -> jax.Array:
    hits = x.events[:, DRONE].astype(jnp.float32) + x.events[:, OBSTACLE].astype(jnp.float32)
    return x.weights(config).collision_penalty * hits


def proximity(config: EnvConfig, x: RewardInputs) -> jax.Array:
    return x.weights(config).proximity_penalty * proximity_penalty(config, x.dist)


def room(config: EnvConfig, x: RewardInputs) -> jax.Array:
    hits = x.events[:, FLOOR].astype(jnp.float32) + x.events[:, WALL].astype(jnp.float32)
    return x.weights(config).room_penalty * hits


def column_proximity(config: EnvConfig, x: RewardInputs) -> jax.Array:
    near = jnp.clip(1.0 - x.obstacle_gap / config.obstacle_proximity_zone, 0.0, 1.0)
    return x.weights(config).obstacle_proximity_penalty * near


def progress(config: EnvConfig, x: RewardInputs) -> jax.Array:
    return x.weights(config).progress_reward * (norm3(x.prev_pos - x.goal) - norm3(x.pos - x.goal))


def goal_bonus(config: EnvConfig, x: RewardInputs) -> jax.Array:
    inside = norm3(x.pos - x.goal) <= x.goal_radius
    return x.weights(config).goal_bonus * inside.astype(jnp.float32)


def goal_precision(config: EnvConfig, x: RewardInputs) -> jax.Array:
    closeness = 1.0 - norm3(x.pos - x.goal) / config.goal_precision_radius
    return x.weights(config).goal_precision * jnp.clip(closeness, 0.0, 1.0)


# (name, term, weight field or None = always on), in the order they are added.
RAMPED = (("collision", collision, None), ("proximity", proximity, None),
          ("room", room, "room_penalty"),
          ("column_proximity", column_proximity, "obstacle_proximity_penalty"))
SHAPING = (("progress", progress, "progress_reward"), ("goal_bonus", goal_bonus, "goal_bonus"),
           ("goal_precision", goal_precision, "goal_precision"))
NAMES = ("reference",) + tuple(n for n, _, _ in RAMPED + SHAPING)


def _on(config: EnvConfig, weight: str | None) -> bool:
    return weight is None or bool(getattr(config, weight))


def needs_obstacle_gap(config: EnvConfig) -> bool:
    return bool(config.obstacle_proximity_penalty)


def active_terms(config: EnvConfig) -> tuple[str, ...]:
    """The names of the terms that are on under `config`, in the order they are added."""
    return ("reference",) + tuple(n for n, _, w in RAMPED + SHAPING if _on(config, w))


def reward_terms(config: EnvConfig, x: RewardInputs) -> dict[str, jax.Array]:
    """{name: (N,) reward of that term} for the terms that are on, ramp applied."""
    out = {"reference": reference(config, x)}
    for name, fn, weight in RAMPED:
        if _on(config, weight):
            out[name] = -x.penalty_scale * fn(config, x)
    for name, fn, weight in SHAPING:
        if _on(config, weight):
            out[name] = fn(config, x)
    return out


def reward(config: EnvConfig, x: RewardInputs) -> jax.Array:
    """(N,) the clipped sum of the terms."""
    penalty = None
    for _, fn, weight in RAMPED:
        if _on(config, weight):
            p = fn(config, x)
            penalty = p if penalty is None else penalty + p
    r = reference(config, x) - x.penalty_scale * penalty
    for _, fn, weight in SHAPING:
        if _on(config, weight):
            r = r + fn(config, x)
    clip = x.weights(config).reward_clip
    return jnp.clip(r, -clip, clip)
