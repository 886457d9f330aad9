"""A scripted geometric controller: observation -> rotor thrust actions.

Cascaded: a PD position loop gives the desired acceleration, a Lee-style SO(3) attitude loop
(Lee, Leok and McClamroch 2010, with inertia-scaled gains) gives the body torques, and the
inverse of the rotor mixer gives the four thrusts. It reads only the observation (position
minus goal, velocity, rotation, body rates), so it plugs into `rollout` like any policy. It
flies straight at its goal: a sign-and-scale check of the dynamics and the first non-learned
baseline, not an obstacle avoider.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs.config import EnvConfig
from envs.dynamics import mixer_matrix
from envs.observation import OBS_LAYOUT
from envs.ops import cross, dot3, matmul3, norm2, norm3


@dataclasses.dataclass(frozen=True)
class ControllerGains:
    kp: float = 4.0  # 1/s^2
    kd: float = 3.5  # 1/s
    k_rot: float = 120.0  # 1/s^2 (scaled by inertia)
    k_rate: float = 20.0  # 1/s (scaled by inertia)
    max_lateral_acc: float = 4.0  # m/s^2, keeps the tilt moderate
    max_climb_acc: float = 4.0  # m/s^2


def geometric_controller(
    config: EnvConfig, obs: jax.Array, gains: ControllerGains = ControllerGains()
) -> jax.Array:
    """obs (..., obs_size) -> actions (..., 4) in [-1, 1] flying each drone to its goal."""
    v = config.vehicle
    g = v.gravity
    e_p = obs[..., OBS_LAYOUT["rel_goal"]]
    vel = obs[..., OBS_LAYOUT["vel"]]
    rot = obs[..., OBS_LAYOUT["rot"]].reshape(*obs.shape[:-1], 3, 3)
    omega = obs[..., OBS_LAYOUT["omega"]]

    acc = -gains.kp * e_p - gains.kd * vel
    lat = acc[..., :2]
    lat_n = norm2(lat, keepdims=True)
    lat = lat * jnp.minimum(1.0, gains.max_lateral_acc / jnp.maximum(lat_n, 1e-9))
    az = jnp.clip(acc[..., 2], -0.7 * g, gains.max_climb_acc) + g
    a_des = jnp.concatenate([lat, az[..., None]], -1)
    return thrust_actions(config, a_des, rot, omega, gains)


def thrust_actions(config: EnvConfig, a_des: jax.Array, rot: jax.Array, omega: jax.Array,
                   gains: ControllerGains = ControllerGains()) -> jax.Array:
    """The attitude loop and the mixer: a desired specific force a_des (..., 3) (the
    acceleration plus gravity, m/s^2, world frame), the attitude rot (..., 3, 3) and the body
    rates omega (..., 3) -> actions (..., 4) in [-1, 1] (the safety filter of `envs.safety`
    flies its corrected acceleration through it)."""
    v = config.vehicle
    b3 = rot[..., :, 2]
    thrust = v.mass * dot3(a_des, b3)
    b3_des = a_des / norm3(a_des, keepdims=True)
    # Heading: keep the current yaw (no yaw tracking; the rate loop damps yaw rate).
    b1_c = rot[..., :, 0]
    b2_des = cross(b3_des, b1_c)
    b2_des = b2_des / jnp.maximum(norm3(b2_des, keepdims=True), 1e-9)
    b1_des = cross(b2_des, b3_des)
    r_des = jnp.stack([b1_des, b2_des, b3_des], -1)

    rdt = jnp.swapaxes(r_des, -1, -2)
    rt = jnp.swapaxes(rot, -1, -2)
    e_mat = 0.5 * (matmul3(rdt, rot) - matmul3(rt, r_des))
    e_rot = jnp.stack([e_mat[..., 2, 1], e_mat[..., 0, 2], e_mat[..., 1, 0]], -1)
    inertia = jnp.asarray(v.inertia, jnp.float32)
    torque = inertia * (-gains.k_rot * e_rot - gains.k_rate * omega) + cross(
        omega, inertia * omega
    )

    mix_inv = np.linalg.inv(mixer_matrix(v)).astype(np.float32)
    wrench = [thrust, torque[..., 0], torque[..., 1], torque[..., 2]]
    f = jnp.stack([sum(float(mix_inv[i, r]) * wrench[r] for r in range(4)) for i in range(4)], -1)
    cmd = jnp.clip(f / v.max_thrust, 0.0, 1.0)
    return 2.0 * cmd - 1.0


def controller_act_fn(config: EnvConfig, gains: ControllerGains = ControllerGains()):
    """An `act_fn` for `envs.rollout.rollout` (stateless: the carry passes through)."""

    def act_fn(carry, obs):
        return carry, geometric_controller(config, obs, gains), {}

    return act_fn
