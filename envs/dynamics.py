"""Crazyflie rigid-body dynamics, one 200 Hz physics sub-step.

Small-vector algebra goes through `envs.ops` (unrolled, fusible) rather than `@` or `jnp.sum`:
see that module for why.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.config import EnvConfig, VehicleParams
from envs.ops import cross, dot3, matmul3, norm2, norm3, sqrt  # noqa: F401  (re-exported)
from envs.params import EnvParams


def skew(v: jax.Array) -> jax.Array:
    z = jnp.zeros_like(v[..., 0])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return jnp.stack(
        [jnp.stack([z, -w, y], -1), jnp.stack([w, z, -x], -1), jnp.stack([-y, x, z], -1)], -2
    )


def exp_so3(phi: jax.Array) -> jax.Array:
    """Rodrigues' formula: (..., 3) rotation vector -> (..., 3, 3) rotation matrix."""
    theta2 = dot3(phi, phi)
    theta = sqrt(theta2)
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


def rotor_thrusts(config: EnvConfig, motor: jax.Array, cmd: jax.Array,
                  thrust_noise: jax.Array, params: EnvParams | None = None) -> jax.Array:
    """(N, 4) rotor thrusts in newtons from the lagged motor state. The reference adds the OU
    noise times the command to the lagged normalised thrust and clips to [0, 1]; deterministic
    (noise 0) that is max_thrust * motor^2 exactly. `params` None: the config's."""
    p = EnvParams.from_config(config) if params is None else params
    lagged = motor * motor
    if config.stochastic:
        lagged = jnp.clip(lagged + cmd * thrust_noise, 0.0, 1.0)
    return p.max_thrust * lagged


def level(rot: jax.Array) -> jax.Array:
    """(N, 3, 3) -> the rotation about z with the same heading (yaw) as `rot`. The heading's
    cosine and sine are the body x axis's horizontal part, normalised: no trigonometry."""
    hx, hy = rot[:, 0, 0], rot[:, 1, 0]
    n = sqrt(hx * hx + hy * hy)
    flat = n < 1e-6  # body x axis vertical: heading undefined, take yaw 0
    c = jnp.where(flat, 1.0, hx / jnp.where(flat, 1.0, n))
    s = jnp.where(flat, 0.0, hy / jnp.where(flat, 1.0, n))
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, z], -1), jnp.stack([s, c, z], -1),
                      jnp.stack([z, z, o], -1)], -2)


def _floor(config: EnvConfig, p: EnvParams, pos, vel, rot, omega, motor, force, on_floor):
    """The reference's floor interaction, once per sub-step after the position update.

    At or below z = arm the drone is put on the floor. A drone that was airborne lands: v = w = 0,
    attitude levelled to its yaw, motors zeroed. One already resting is re-levelled to its yaw and
    slowed by Coulomb friction mu (m g - F_z) against its horizontal velocity (at rest, the
    friction eats into the horizontal thrust instead); its vertical acceleration cannot be
    negative, so it takes off once thrust exceeds weight. Returns (pos, vel, rot, omega, motor,
    acc, on_floor, landed)."""
    v = config.vehicle
    down = pos[:, 2] <= v.arm
    landed = down & ~on_floor
    resting = down & on_floor
    rot = jnp.where(down[:, None, None], level(rot), rot)
    pos = pos.at[:, 2].set(jnp.where(down, v.arm, pos[:, 2]))
    vel = jnp.where(landed[:, None], 0.0, vel)
    omega = jnp.where(landed[:, None], 0.0, omega)
    motor = jnp.where(landed[:, None], 0.0, motor)

    friction = p.floor_friction * (p.weight - force[:, 2])
    moving = norm3(vel) >= 1e-6
    v_dir = vel[:, :2] / jnp.maximum(norm2(vel[:, :2]), 1e-12)[:, None]
    f_kinetic = force[:, :2] - v_dir * friction[:, None]
    f_xy_mag = norm2(force[:, :2])
    f_static = force[:, :2] * (jnp.maximum(f_xy_mag - friction, 0.0)
                               / jnp.maximum(f_xy_mag, 1e-12))[:, None]
    f_xy = jnp.where(moving[:, None], f_kinetic, f_static)
    f_floor = jnp.concatenate([f_xy, force[:, 2:]], -1)
    force = jnp.where(resting[:, None], f_floor, force)
    # Times the reciprocal: what XLA makes of a division by a constant mass.
    zero = jnp.zeros_like(p.gravity)
    acc = force * p.inv_mass - jnp.stack([zero, zero, p.gravity])
    acc = acc.at[:, 2].set(jnp.where(down, jnp.maximum(acc[:, 2], 0.0), acc[:, 2]))
    return pos, vel, rot, omega, motor, acc, down, landed


def physics_substep(config: EnvConfig, pos, vel, rot, omega, motor, cmd, thrust_noise,
                    on_floor, params: EnvParams | None = None):
    """Advance one sub-step of `config.sim_dt`. `cmd` (N, 4) normalised thrusts in [0, 1];
    `on_floor` (N,) bool: resting on the floor after the previous sub-step; `params` the world's
    numbers (None: the config's). Returns (pos, vel, rot, omega, motor, on_floor, landed) with
    `landed` (N,) the drones that touched down now."""
    p = EnvParams.from_config(config) if params is None else params
    dt = config.sim_dt
    # Motor lag: first-order filter on sqrt(cmd), coefficient 4 dt / tau (settles in ~tau).
    motor = motor + p.motor_alpha * (sqrt(cmd) - motor)
    f = rotor_thrusts(config, motor, cmd, thrust_noise, p)
    # Unrolled over the 4 rotors (see envs.ops): the arm's rows are static, the yaw row's
    # coefficient is the world's (spin is +-1, so spin * coeff is exact either way).
    mix = mixer_matrix(config.vehicle).astype(np.float32)
    spin = config.vehicle.spin
    wrench = [sum(float(mix[r, i]) * f[..., i] for i in range(4)) for r in range(3)]
    wrench.append(sum((spin[i] * p.yaw_torque_coeff) * f[..., i] for i in range(4)))
    thrust, torque = wrench[0], jnp.stack(wrench[1:], -1)

    # Times the reciprocal: what XLA makes of a division by a constant inertia.
    omega_dot = (torque - cross(omega, p.inertia * omega)) * p.inv_inertia

    # Attitude by the exponential map of the body rate, then the rate by explicit Euler.
    rot = matmul3(rot, exp_so3(omega * dt))
    force = rot[..., :, 2] * thrust[..., None]  # world frame, N; the updated attitude's z axis
    omega = jnp.clip(omega + dt * omega_dot, -p.max_body_rate, p.max_body_rate)
    # Position, the floor, then velocity (position uses the velocity of the start of the step).
    pos = pos + dt * vel
    pos, vel, rot, omega, motor, acc, on_floor, landed = _floor(
        config, p, pos, vel, rot, omega, motor, force, on_floor)
    vel = vel + dt * acc
    return pos, vel, rot, omega, motor, on_floor, landed
