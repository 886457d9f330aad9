"""Behaviours: what an editor is fitted to steer away from (the axis of intervention).

The paper's label (eq. 1) marks Z_t unsafe iff a collision follows within H steps; the
classifier reads that off the latent and the LCWM learns where latents go before a collision.
Nothing in that needs a collision: a behaviour marks, per drone and policy step of a recorded
rollout,

    state  (T, ..., N) bool   the unwanted behaviour holds after step t (what is counted)
    onset  (T, ..., N) bool   where it starts (where LCWM windows end: their targets are
                              clamped there, as at a collision)

and the collection labels Z_t unsafe iff `state` holds at some t' in [t, t + H]
(`lae_jax.labels`). `marks(env_cfg, trace)` reads a recorded trace of `envs.rollout`
(pos, vel (T, ..., N, 3) after each step, events (T, ..., N, 4)) and is jitted with it.

Built in:
    collision       drone-drone or drone-column contact events (the default: the paper's
                    label, state = onset = the events, exactly as before behaviours existed)
    near_speeding   flying faster than `speed_limit` m/s within `distance` m of another drone
                    (state: both hold after the step; onset: the first step of each spell)

A behaviour of one's own is a frozen dataclass with a `name`, `marks` and fields for its
settings: `register(cls)` once, and it is a name for `build`, the collection, the selection
and the evaluation (`docs/library.md`).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp

from envs.checks import check, field
from envs.ops import norm3
from envs.state import DRONE, OBSTACLE


def onsets(state: jax.Array) -> jax.Array:
    """(T, ...) bool -> (T, ...) bool: True where `state` turns on (at t = 0 if on there)."""
    prev = jnp.concatenate([jnp.zeros_like(state[:1]), state[:-1]], axis=0)
    return state & ~prev


@dataclasses.dataclass(frozen=True)
class Collision:
    """Drone-drone or drone-column collisions (the paper's label)."""

    name: ClassVar[str] = "collision"

    def marks(self, env_cfg, trace: dict) -> tuple[jax.Array, jax.Array]:
        ev = trace["events"]
        hit = ev[..., DRONE] | ev[..., OBSTACLE]
        return hit, hit

    def to_dict(self) -> dict:
        return {}


@dataclasses.dataclass(frozen=True)
class NearSpeeding:
    """Flying faster than a speed limit within a distance of another drone."""

    name: ClassVar[str] = "near_speeding"
    speed_limit: float = field(0.75, gt=0.0)  # m/s
    distance: float = field(0.5, gt=0.0)  # m, centre to centre, to the nearest other drone

    def __post_init__(self) -> None:
        check(self)

    def marks(self, env_cfg, trace: dict) -> tuple[jax.Array, jax.Array]:
        pos, vel = trace["pos"], trace["vel"]  # (T, ..., N, 3)
        n = pos.shape[-2]
        dist = norm3(pos[..., None, :, :] - pos[..., :, None, :])  # (T, ..., N, N)
        dist = jnp.where(jnp.eye(n, dtype=bool), jnp.inf, dist)
        nearest = jnp.min(dist, axis=-1)
        state = (norm3(vel) > self.speed_limit) & (nearest < self.distance)
        return state, onsets(state)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


_REGISTRY: dict[str, type] = {"collision": Collision, "near_speeding": NearSpeeding}
BUILTIN = tuple(_REGISTRY)
DEFAULT = Collision()


def register(cls: type) -> None:
    """Make `cls.name` a behaviour (a frozen dataclass with `name`, `marks`, `to_dict`)."""
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name or not callable(getattr(cls, "marks", None)):
        raise ValueError(f"behaviour {cls!r}: needs a class attribute `name` and `marks`")
    if _REGISTRY.get(name, cls) is not cls:
        raise ValueError(f"behaviour {name!r} is registered already")
    _REGISTRY[name] = cls


def names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def build(name: str, config: dict | None = None):
    if name not in _REGISTRY:
        raise ValueError(f"behaviour {name!r}: not one of {names()} (register it with "
                         "lae_jax.behaviours.register)")
    return _REGISTRY[name](**(config or {}))


def describe(behaviour) -> dict:
    """{'name', 'config'}: what datasets, editors and configuration files record."""
    return {"name": behaviour.name, "config": behaviour.to_dict()}


def from_dict(d: dict | None):
    """The behaviour a record names (None: the default, collisions)."""
    return DEFAULT if not d else build(d["name"], d.get("config"))


def is_collision(behaviour) -> bool:
    return behaviour is None or isinstance(behaviour, Collision)


def counted(behaviour, env_cfg, trace: dict) -> tuple[jax.Array, jax.Array]:
    """Per drone, the steps in the behaviour and its onsets after the grace period (the
    steps the metrics count, as collisions): ((..., N) int32, (..., N) int32)."""
    state, onset = behaviour.marks(env_cfg, trace)
    after = env_cfg.counted(jnp.arange(state.shape[0]).reshape((-1,) + (1,) * (state.ndim - 1)))
    return (jnp.sum(state & after, axis=0).astype(jnp.int32),
            jnp.sum(onset & after, axis=0).astype(jnp.int32))


@dataclasses.dataclass(frozen=True)
class BehaviourSettings:
    """The settings of each built-in behaviour (`--behaviours.near_speeding.speed_limit 1.0`)."""

    near_speeding: NearSpeeding = NearSpeeding()

    def __post_init__(self) -> None:
        check(self)

    def of(self, name: str):
        if name == "collision":
            return DEFAULT
        if name in {f.name for f in dataclasses.fields(self)}:
            return getattr(self, name)
        return build(name)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
