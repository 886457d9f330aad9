"""Crazyflie rigid-body dynamics, one 200 Hz physics sub-step.

Small-vector algebra goes through `envs.ops` (unrolled, fusible) rather than `@` or `jnp.sum`:
see that module for why.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.config import EnvConfig, VehicleParams
from envs.ops import cross, dot3, matmul3, norm3  # noqa: F401  (re-exported)


def skew(v: jax.Array) -> jax.Array:
    z = jnp.zeros_like(v[..., 0])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return jnp.stack(
        [jnp.stack([z, -w, y], -1), jnp.stack([w, z, -x], -1), jnp.stack([-y, x, z], -1)], -2
    )


def exp_so3(phi: jax.Array) -> jax.Array:
    """Rodrigues' formula: (..., 3) rotation vector -> (..., 3, 3) rotation matrix."""
    theta2 = dot3(phi, phi)
    theta = jnp.sqrt(theta2)
    # sin(t)/t and (1 - cos t)/t^2 = 0.5 sinc(t/2)^2, both free of cancellation near t = 0.
    a = jnp.sinc(theta / jnp.pi)
    b = 0.5 * jnp.sinc(theta / (2.0 * jnp.pi)) ** 2
    eye = jnp.eye(3, dtype=phi.dtype)
    # skew(phi)^2 = phi phi^T - |phi|^2 I: no matrix product needed.
    k2 = phi[..., :, None] * phi[..., None, :] - theta2[..., None, None] * eye
    return eye + a[..., None, None] * skew(phi) + b[..., None, None] * k2


def orthonormalise(rot: jax.Array) -> jax.Array:
    """Gram-Schmidt on the columns (body axes in the world frame), z axis kept first."""
    z = rot[..., :, 2]
    z = z / norm3(z, keepdims=True)
    x = rot[..., :, 0]
    x = x - dot3(x, z)[..., None] * z
    x = x / norm3(x, keepdims=True)
    y = cross(z, x)
    return jnp.stack([x, y, z], axis=-1)


def mixer_matrix(v: VehicleParams) -> np.ndarray:
    """(4, 4) map from rotor thrusts to [total thrust, torque x, torque y, torque z]."""
    xy = np.asarray(v.motor_signs, np.float64) * v.arm_xy
    spin = np.asarray(v.spin, np.float64)
    return np.stack([np.ones(4), xy[:, 1], -xy[:, 0], spin * v.yaw_torque_coeff])


def rotor_thrusts(config: EnvConfig, motor: jax.Array, thrust_noise: jax.Array) -> jax.Array:
    """(N, 4) rotor thrusts in newtons from the lagged motor state."""
    return config.vehicle.max_thrust * motor * motor * (1.0 + thrust_noise)


def physics_substep(config: EnvConfig, pos, vel, rot, omega, motor, cmd, thrust_noise):
    """Advance one sub-step of `config.sim_dt`. `cmd` (N, 4) normalised thrusts in [0, 1]."""
    v = config.vehicle
    dt = config.sim_dt
    # Motor lag: first-order filter on sqrt(cmd), coefficient 4 dt / tau (settles in ~tau).
    alpha = 4.0 * dt / v.motor_tau
    motor = motor + alpha * (jnp.sqrt(cmd) - motor)
    f = rotor_thrusts(config, motor, thrust_noise)
    mix = mixer_matrix(v).astype(np.float32)
    # Unrolled over the 4 rotors, constants folded in (see envs.ops).
    wrench = [sum(float(mix[r, i]) * f[..., i] for i in range(4)) for r in range(4)]
    thrust, torque = wrench[0], jnp.stack(wrench[1:], -1)

    inertia = jnp.asarray(v.inertia, jnp.float32)
    omega_dot = (torque - cross(omega, inertia * omega)) / inertia
    acc = rot[..., :, 2] * (thrust / v.mass)[..., None] - jnp.asarray([0.0, 0.0, v.gravity])

    # Attitude by the exponential map of the body rate, then the rate by explicit Euler.
    rot = matmul3(rot, exp_so3(omega * dt))
    omega = jnp.clip(omega + dt * omega_dot, -v.max_body_rate, v.max_body_rate)
    # Position then velocity (position uses the velocity of the start of the sub-step).
    pos = pos + dt * vel
    vel = vel + dt * acc
    return pos, vel, rot, omega, motor
