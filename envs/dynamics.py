"""Crazyflie rigid-body dynamics, one 200 Hz physics sub-step.

Small matrix products are written as broadcast-multiply-sum rather than `@`: on XLA:CPU a batch
of 3x3 `dot`s becomes many tiny library calls, while elementwise code fuses into one loop.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.config import EnvConfig, VehicleParams


def matmul3(a: jax.Array, b: jax.Array) -> jax.Array:
    """(..., 3, 3) x (..., 3, 3) without a dot."""
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def matvec3(a: jax.Array, v: jax.Array) -> jax.Array:
    """(..., 3, 3) x (..., 3) without a dot."""
    return jnp.sum(a * v[..., None, :], axis=-1)


def cross(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def skew(v: jax.Array) -> jax.Array:
    z = jnp.zeros_like(v[..., 0])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return jnp.stack(
        [jnp.stack([z, -w, y], -1), jnp.stack([w, z, -x], -1), jnp.stack([-y, x, z], -1)], -2
    )


def norm(v: jax.Array, axis: int = -1, keepdims: bool = False) -> jax.Array:
    return jnp.sqrt(jnp.sum(v * v, axis=axis, keepdims=keepdims))


def exp_so3(phi: jax.Array) -> jax.Array:
    """Rodrigues' formula: (..., 3) rotation vector -> (..., 3, 3) rotation matrix."""
    theta2 = jnp.sum(phi * phi, axis=-1)
    small = theta2 < 1e-12
    theta = jnp.sqrt(jnp.where(small, 1.0, theta2))
    # Taylor series below 1e-6 rad; safe denominators keep gradients and NaNs away.
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / jnp.where(small, 1.0, theta2))
    k = skew(phi)
    eye = jnp.eye(3, dtype=phi.dtype)
    return eye + a[..., None, None] * k + b[..., None, None] * matmul3(k, k)


def orthonormalise(rot: jax.Array) -> jax.Array:
    """Gram-Schmidt on the columns (body axes in the world frame), z axis kept first."""
    z = rot[..., :, 2]
    z = z / norm(z, keepdims=True)
    x = rot[..., :, 0]
    x = x - jnp.sum(x * z, -1, keepdims=True) * z
    x = x / norm(x, keepdims=True)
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
    wrench = jnp.sum(f[..., None, :] * jnp.asarray(mixer_matrix(v), jnp.float32), axis=-1)
    thrust, torque = wrench[..., 0], wrench[..., 1:]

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
