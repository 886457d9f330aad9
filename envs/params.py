"""The world's numbers as a traced pytree: `EnvParams`, and domain randomisation over them.

`EnvConfig` is the static structure of a world family (drones, columns, steps, scenarios, which
terms and noises are on); `EnvParams` holds the numbers the step reads (the vehicle, the noise
levels, the reward weights), float32, one value per world. A batch of worlds carries a batch of
params (a leading axis), so worlds of one batch can fly different vehicles:

    params = randomise(EnvParams.from_config(config), key, Randomisation(mass=0.2), n_worlds=64)
    worlds = make_worlds(config, seeds, params=params)      # envs.runner
    result = rollout(config, act_fn, carry, worlds, steps)  # each world flies its own params

`from_config` gives the config's world, bit for bit the results of a step that reads the config:
besides the physical numbers it holds the derived ones the step uses (`max_thrust`, `weight`,
`motor_alpha` computed in float64 as the config's properties are, then rounded once to float32;
`inv_mass`, `inv_inertia` the float32 reciprocals XLA folds a division by a constant into).
`scale` changes the physical numbers by factors and keeps the derived ones consistent: a derived
value is the config's times the same factors, in float32 (factors of 1 change no bit). Change
the vehicle through `scale`, `randomise` or `from_config`, never by `replace` of one field.

What stays static: geometry (arm, collision radius, room, columns, downwash zone), time steps,
and which reward terms and noises are on (`EnvConfig.stochastic`; a reward term whose weight is
0 in the config is not computed, whatever its weight here). The scripted controller
(`envs.controller`) flies the config's nominal vehicle.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.checks import ConfigError, check, field
from envs.config import EnvConfig

__all__ = ["SCALABLE", "EnvParams", "Randomisation", "Randomised", "broadcast", "check_params",
           "randomise", "scale"]


@struct.dataclass
class EnvParams:
    """The numbers of one world: each field () float32 (`inertia` (3,)); a batch of B worlds
    has a leading axis B on every field."""

    # The vehicle.
    mass: jax.Array  # kg
    inertia: jax.Array  # (3,) kg m^2, principal moments about body x, y, z
    thrust_to_weight: jax.Array  # all four rotors at full command over the weight
    motor_tau: jax.Array  # s, settle time of the motor lag
    max_body_rate: jax.Array  # rad/s, the clip of each body rate
    gravity: jax.Array  # m/s^2
    yaw_torque_coeff: jax.Array  # N m of yaw torque per N of rotor thrust
    floor_friction: jax.Array  # Coulomb mu of a drone resting on the floor
    # Derived from the vehicle (and the config's sim_dt); `scale` keeps them consistent.
    max_thrust: jax.Array  # N per rotor: gravity mass thrust_to_weight / 4
    weight: jax.Array  # N: mass gravity
    inv_mass: jax.Array  # 1/kg
    inv_inertia: jax.Array  # (3,) 1/(kg m^2)
    motor_alpha: jax.Array  # motor lag coefficient per sub-step: 4 sim_dt / motor_tau
    # Noise levels, read only when the config is stochastic.
    thrust_noise_theta: jax.Array  # OU mean reversion per policy step
    thrust_noise_sigma: jax.Array  # OU step deviation
    pos_noise: jax.Array  # m, sensor noise deviations
    vel_noise: jax.Array  # m/s
    gyro_noise: jax.Array  # rad/s
    # Reward weights (envs.reward), read only for the terms the config switches on.
    collision_penalty: jax.Array
    proximity_penalty: jax.Array
    room_penalty: jax.Array
    obstacle_proximity_penalty: jax.Array
    progress_reward: jax.Array
    goal_bonus: jax.Array
    goal_precision: jax.Array
    reward_clip: jax.Array

    @classmethod
    def from_config(cls, config: EnvConfig) -> EnvParams:
        """The numbers of `config`'s world (unbatched), rounded to float32 as the step's
        constants are: derived values in float64 first, reciprocals of the float32 value."""
        v = config.vehicle
        f32 = np.float32
        inertia = np.asarray(v.inertia, f32)
        values = dict(
            mass=f32(v.mass),
            inertia=inertia,
            thrust_to_weight=f32(v.thrust_to_weight),
            motor_tau=f32(v.motor_tau),
            max_body_rate=f32(v.max_body_rate),
            gravity=f32(v.gravity),
            yaw_torque_coeff=f32(v.yaw_torque_coeff),
            floor_friction=f32(config.floor_friction),
            max_thrust=f32(v.max_thrust),
            weight=f32(v.mass * v.gravity),
            inv_mass=f32(1.0) / f32(v.mass),
            inv_inertia=f32(1.0) / inertia,
            motor_alpha=f32(4.0 * config.sim_dt / v.motor_tau),
        )
        for name in _CONFIG_FIELDS:
            values[name] = f32(getattr(config, name))
        return cls(**{k: jnp.asarray(x, jnp.float32) for k, x in values.items()})

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """() for one world, (B,) for a batch."""
        return tuple(jnp.shape(self.mass))


# Fields copied from EnvConfig itself (the vehicle's come from EnvConfig.vehicle).
_CONFIG_FIELDS = ("thrust_noise_theta", "thrust_noise_sigma", "pos_noise", "vel_noise",
                  "gyro_noise", "collision_penalty", "proximity_penalty", "room_penalty",
                  "obstacle_proximity_penalty", "progress_reward", "goal_bonus",
                  "goal_precision", "reward_clip")
# The fields `scale` and `randomise` can change, in the order `randomise` draws their factors.
SCALABLE = ("mass", "inertia", "thrust_to_weight", "motor_tau", "max_body_rate", "gravity",
            "yaw_torque_coeff", "floor_friction", "thrust_noise_theta", "thrust_noise_sigma",
            "pos_noise", "vel_noise", "gyro_noise", "collision_penalty", "proximity_penalty",
            "room_penalty", "obstacle_proximity_penalty", "progress_reward", "goal_bonus",
            "goal_precision")


def _expand(factor: jax.Array, like: jax.Array) -> jax.Array:
    """A factor per world (batch_shape) against a field that may have a trailing (3,) axis."""
    factor = jnp.asarray(factor, jnp.float32)
    return factor.reshape(factor.shape + (1,) * (jnp.ndim(like) - factor.ndim))


def scale(params: EnvParams, **factors) -> EnvParams:
    """`params` with the named fields (of `SCALABLE`) multiplied by the factors (scalars, or
    one per world: shape `params.batch_shape`), float32, and the derived fields with them.

    mass and gravity change the weight, not the motors: max_thrust stays, thrust_to_weight is
    divided by their factors (a heavier drone needs more command to hover). thrust_to_weight
    changes the motors: max_thrust is multiplied by its factor. motor_alpha is divided by the
    factor of motor_tau; inv_mass and inv_inertia are the reciprocals of the new values;
    inertia takes one factor for its three moments. A factor of 1 changes no bit."""
    unknown = sorted(set(factors) - set(SCALABLE))
    if unknown:
        raise ValueError(f"scale: no scalable field(s) {unknown}; those are {SCALABLE}")
    one = jnp.float32(1.0)

    def f(name, like=params.mass):
        return _expand(factors.get(name, one), like)

    new = {name: getattr(params, name) * f(name, getattr(params, name))
           for name in factors if name != "thrust_to_weight"}
    if "mass" in factors:
        new["inv_mass"] = one / new["mass"]
    if {"mass", "gravity"} & set(factors):
        new["weight"] = params.weight * f("mass") * f("gravity")
    if "thrust_to_weight" in factors:
        new["max_thrust"] = params.max_thrust * f("thrust_to_weight")
    if {"mass", "gravity", "thrust_to_weight"} & set(factors):
        new["thrust_to_weight"] = (params.thrust_to_weight * f("thrust_to_weight")
                                   / f("mass") / f("gravity"))
    if "inertia" in factors:
        new["inv_inertia"] = one / new["inertia"]
    if "motor_tau" in factors:
        new["motor_alpha"] = params.motor_alpha / f("motor_tau")
    return params.replace(**new)


@dataclasses.dataclass(frozen=True)
class Randomisation:
    """Per-world multiplicative perturbations: each field is the half-width x of a uniform
    factor U(1 - x, 1 + x) on the `EnvParams` field of that name (0: left as it is). Noise
    levels matter only in a stochastic config, a reward weight only where the config's is not 0.
    Frozen and hashable: a static argument under `jit`."""

    mass: float = field(0.0, ge=0.0, lt=1.0)
    inertia: float = field(0.0, ge=0.0, lt=1.0)
    thrust_to_weight: float = field(0.0, ge=0.0, lt=1.0)
    motor_tau: float = field(0.0, ge=0.0, lt=1.0)
    max_body_rate: float = field(0.0, ge=0.0, lt=1.0)
    gravity: float = field(0.0, ge=0.0, lt=1.0)
    yaw_torque_coeff: float = field(0.0, ge=0.0, lt=1.0)
    floor_friction: float = field(0.0, ge=0.0, lt=1.0)
    thrust_noise_theta: float = field(0.0, ge=0.0, lt=1.0)
    thrust_noise_sigma: float = field(0.0, ge=0.0, lt=1.0)
    pos_noise: float = field(0.0, ge=0.0, lt=1.0)
    vel_noise: float = field(0.0, ge=0.0, lt=1.0)
    gyro_noise: float = field(0.0, ge=0.0, lt=1.0)
    collision_penalty: float = field(0.0, ge=0.0, lt=1.0)
    proximity_penalty: float = field(0.0, ge=0.0, lt=1.0)
    room_penalty: float = field(0.0, ge=0.0, lt=1.0)
    obstacle_proximity_penalty: float = field(0.0, ge=0.0, lt=1.0)
    progress_reward: float = field(0.0, ge=0.0, lt=1.0)
    goal_bonus: float = field(0.0, ge=0.0, lt=1.0)
    goal_precision: float = field(0.0, ge=0.0, lt=1.0)

    def __post_init__(self) -> None:
        check(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Randomisation:
        unknown = sorted(set(d) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ConfigError(f"Randomisation: unknown field(s) {unknown}; the fields are "
                              f"{SCALABLE}")
        return cls(**d)

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @property
    def is_identity(self) -> bool:
        """No field is perturbed."""
        return not any(self.to_dict().values())


@dataclasses.dataclass(frozen=True)
class Randomised:
    """Worlds flown with their params randomised by `spread` from `seed`: the world of
    configuration seed s draws its factors from `fold_in(PRNGKey(seed), s)`, so its vehicle
    depends on (seed, s) alone, never on the batch it is flown in. Frozen and hashable."""

    spread: Randomisation
    seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.spread, Randomisation):
            raise ConfigError(f"Randomised: spread must be a Randomisation, got "
                              f"{type(self.spread).__name__}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer) or not (
                0 <= self.seed < 2**32):
            raise ConfigError(f"Randomised: seed must be an int in [0, 2**32), got {self.seed!r}")

    def params(self, config: EnvConfig, seeds) -> EnvParams:
        """The params (B,) of the worlds of configuration `seeds` (B,) of `config`."""
        seeds = np.asarray(seeds)
        return randomise(EnvParams.from_config(config), jax.random.PRNGKey(self.seed),
                         self.spread, ids=seeds.astype(np.uint32))

    def to_dict(self) -> dict[str, Any]:
        return {"spread": {k: v for k, v in self.spread.to_dict().items() if v},
                "seed": int(self.seed)}


def check_params(params: Any, n_worlds: int | None = None) -> None:
    """Raise a ValueError unless `params` is an EnvParams of one world, or of `n_worlds`."""
    if not isinstance(params, EnvParams):
        raise ValueError(f"params: expected an envs.EnvParams, got {type(params).__name__}")
    lead = params.batch_shape
    if len(lead) > 1 or (lead and n_worlds is not None and lead[0] != n_worlds):
        want = "() or" + (f" ({n_worlds},)" if n_worlds is not None else " (B,)")
        raise ValueError(f"params: expected a batch shape {want}, got {lead}")
    for f in dataclasses.fields(params):
        x = getattr(params, f.name)
        tail = (3,) if f.name in ("inertia", "inv_inertia") else ()
        if tuple(jnp.shape(x)) != lead + tail or jnp.result_type(x) != jnp.float32:
            raise ValueError(f"params.{f.name}: expected float32 shaped {lead + tail}, got "
                             f"{jnp.result_type(x)} {tuple(jnp.shape(x))}")


def broadcast(params: EnvParams, n_worlds: int) -> EnvParams:
    """One world's params repeated for a batch of `n_worlds` (leading axis)."""
    check_params(params)
    if params.batch_shape:
        raise ValueError(f"broadcast: params already have a batch axis {params.batch_shape}")
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n_worlds,) + x.shape), params)


def randomise(params: EnvParams, key: jax.Array, spec: Randomisation | Mapping[str, float],
              n_worlds: int | None = None, ids=None) -> EnvParams:
    """A batch of params with every world's fields of `spec` scaled by its own factors.

    params: one world's (then `n_worlds`, or the length of `ids`, says how many) or a batch
    (B,). key: a JAX PRNG key. World i draws its factors from `fold_in(key, ids[i])` (`ids`
    default 0 .. B - 1; uint32), one uniform per field of `SCALABLE` in that order, so its
    params depend on (key, its id) alone, not on the batch size or on the other fields'
    spreads. Jittable with `spec` and `n_worlds` static (pass a `Randomisation`: a mapping is
    not hashable)."""
    if not isinstance(spec, Randomisation):
        if not isinstance(spec, Mapping):
            raise ConfigError(f"randomise: spec must be a Randomisation or a mapping of field "
                              f"names to spreads, got {type(spec).__name__}")
        spec = Randomisation.from_dict(spec)
    check_params(params)
    if ids is not None:
        ids = jnp.asarray(ids)
        if ids.ndim != 1 or ids.size == 0:
            raise ValueError(f"randomise: ids must be a non-empty 1-D sequence, got shape "
                             f"{tuple(ids.shape)}")
        if n_worlds is not None and n_worlds != ids.size:
            raise ValueError(f"randomise: n_worlds {n_worlds} but {ids.size} ids")
        n_worlds = int(ids.size)
    if params.batch_shape:
        if n_worlds is not None and n_worlds != params.batch_shape[0]:
            raise ValueError(f"randomise: n_worlds {n_worlds} but params have a batch of "
                             f"{params.batch_shape[0]}")
        n_worlds = params.batch_shape[0]
    else:
        if n_worlds is None:
            raise ValueError("randomise: one world's params need n_worlds")
        params = broadcast(params, n_worlds)
    if isinstance(n_worlds, bool) or not isinstance(n_worlds, int | np.integer) or n_worlds < 1:
        raise ValueError(f"randomise: n_worlds must be a positive int, got {n_worlds!r}")
    # The weakest vehicle the spreads can draw must still hover (checked when not traced).
    worst = (1.0 - spec.thrust_to_weight) / ((1.0 + spec.mass) * (1.0 + spec.gravity))
    twr = params.thrust_to_weight
    if worst < 1.0 and not isinstance(twr, jax.core.Tracer) and float(jnp.min(twr)) * worst <= 1:
        raise ConfigError(
            f"Randomisation: spreads thrust_to_weight {spec.thrust_to_weight}, mass {spec.mass} "
            f"and gravity {spec.gravity} can take thrust-to-weight {float(jnp.min(twr)):g} to "
            f"{float(jnp.min(twr)) * worst:.3g}, too weak to hover")
    ids = jnp.arange(n_worlds, dtype=jnp.uint32) if ids is None else ids.astype(jnp.uint32)
    u = jax.vmap(lambda i: jax.random.uniform(jax.random.fold_in(key, i), (len(SCALABLE),)))(ids)
    spreads = spec.to_dict()
    factors = {name: 1.0 + spreads[name] * (2.0 * u[:, j] - 1.0)
               for j, name in enumerate(SCALABLE) if spreads[name] > 0.0}
    return scale(params, **factors)
