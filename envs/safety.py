"""A control-barrier safety filter behind the policy: the classical alternative to LAE.

Each drone's commanded motion is read from its action as an acceleration under a double
integrator, a = (T / m) b3 - g z (T the commanded total thrust, b3 the body's z axis), and
changed as little as possible (least squares) so that every barrier it faces stays safe:

    h = distance - margin,   psi = dh/dt + alpha h >= 0,   enforced by   dpsi/dt + alpha psi >= 0

The acceleration enters through d^2h/dt^2, so the last line is linear in a (a second-order
barrier, critically damped at rate alpha). The barriers of a drone: its `neighbours` nearest
drones (centre distance - 2 arm; the pair's constraint is shared, each drone taking
`responsibility` of it, as in safety barrier certificates), its `columns` nearest column
surfaces (horizontal distance to the axis - radius - arm), the floor (z - arm), the ceiling and
the four walls (the centre's distance to them), the last three kinds in full. The constraints
are met by a fixed number of sweeps of Hildreth's dual coordinate ascent, which converges to the
exact least-squares solution when they are feasible and stays bounded when they are not.

Where no barrier's constraint is violated by the policy's own acceleration, the drone flies the
policy's action bit for bit. Where one is, the corrected acceleration is flown by the geometric
controller's attitude loop and mixer (`envs.controller.thrust_actions`).

What it uses that LAE does not: the true positions and velocities of the drone and of its
neighbours (the policy observes two ranked neighbours, clipped and, in the noisy world, with
sensor noise), the true column axes and the room's walls (the policy sees a 3 x 3 grid of the
columns' distance field), and the vehicle's mass and thrust model. The filter models the nominal
vehicle (`config.vehicle`), also in worlds flown with randomised numbers.

    fn = filtered(env_cfg, CBFConfig(), act_fn)   # an act_fn for `envs.rollout`
    carry = filter_carry(inner_carry, (B, N))     # the carry counts its interventions
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from envs.checks import Checked, check, field
from envs.config import EnvConfig
from envs.controller import ControllerGains, thrust_actions
from envs.observation import top_k
from envs.ops import dot3, norm2, norm3


@dataclasses.dataclass(frozen=True)
class CBFConfig(Checked):
    """The safety filter's numbers: margin, alpha and columns chosen on 300 colliding
    validation configurations (docs/safety-filter.md), K = 3 and the shared responsibility as
    GCBF+'s CBF-QP baselines."""

    margin: float = field(0.1, ge=0.0)  # m added to every collision distance
    alpha: float = field(6.0, gt=0.0)  # 1/s: the barrier's rate
    neighbours: int = field(3, ge=0)  # K nearest drones constrained
    columns: int = field(3, ge=0)  # nearest column surfaces constrained
    responsibility: float = field(0.5, gt=0.0, le=1.0)  # a drone's share of a pair constraint
    room: bool = True  # the floor, the ceiling and the walls
    iterations: int = field(10, ge=1)  # sweeps of the dual coordinate ascent

    def __post_init__(self) -> None:
        check(self)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def commanded_acceleration(config: EnvConfig, rot: jax.Array, actions: jax.Array) -> jax.Array:
    """(N, 3) the acceleration the actions (N, 4) command at attitude rot (N, 3, 3): the
    commanded total thrust along the body's z axis, minus gravity (steady state of the motors'
    lag, no drag)."""
    v = config.vehicle
    cmd = jnp.clip(0.5 * (actions + 1.0), 0.0, 1.0)
    thrust = v.max_thrust * (cmd[:, 0] + cmd[:, 1] + cmd[:, 2] + cmd[:, 3])
    a = rot[:, :, 2] * (thrust / v.mass)[:, None]
    return a.at[:, 2].add(-v.gravity)


def barriers(config: EnvConfig, cfg: CBFConfig, w) -> tuple[jax.Array, jax.Array]:
    """The constraints G a >= b on each drone's acceleration in one world `w` (WorldState):
    G (N, C, 3) unit normals, b (N, C)."""
    arm, alpha = config.vehicle.arm, cfg.alpha
    pos, vel = w.pos, w.vel
    n = pos.shape[0]
    rows_g, rows_b = [], []

    def add(normal, h, hdot, curvature, share):
        # dpsi/dt + alpha psi = h'' + 2 alpha h' + alpha^2 h, h'' = normal . a + curvature
        rows_g.append(normal)
        rows_b.append(-share * (curvature + 2.0 * alpha * hdot + alpha * alpha * h))

    k = min(cfg.neighbours, n - 1)
    if k > 0:
        rel = pos[:, None, :] - pos[None, :, :]  # (N, N, 3): i minus j
        dist = jnp.where(jnp.eye(n, dtype=bool), jnp.inf, norm3(rel))
        v_rel = vel[:, None, :] - vel[None, :, :]
        d, _, vals = top_k(dist, jnp.concatenate([rel, v_rel], -1), k)  # nearest first
        rel, v_rel = vals[..., :3], vals[..., 3:]
        nrm = rel / jnp.maximum(d, 1e-6)[..., None]
        hdot = dot3(nrm, v_rel)
        curv = (dot3(v_rel, v_rel) - hdot * hdot) / jnp.maximum(d, 1e-6)
        h = d - 2.0 * arm - cfg.margin
        for q in range(k):
            add(nrm[:, q], h[:, q], hdot[:, q], curv[:, q], cfg.responsibility)
    m = min(cfg.columns, w.obstacles.shape[0])
    if m > 0:
        rel = pos[:, None, :2] - w.obstacles[None, :, :]  # (N, M, 2)
        d, _, rel = top_k(norm2(rel), rel, m)
        nrm2 = rel / jnp.maximum(d, 1e-6)[..., None]
        nrm = jnp.concatenate([nrm2, jnp.zeros_like(nrm2[..., :1])], -1)
        v_xy = vel[:, None, :2]
        hdot = nrm2[..., 0] * v_xy[..., 0] + nrm2[..., 1] * v_xy[..., 1]
        speed2 = v_xy[..., 0] ** 2 + v_xy[..., 1] ** 2
        curv = (speed2 - hdot * hdot) / jnp.maximum(d, 1e-6)
        h = d - config.obstacle_radius - arm - cfg.margin
        for q in range(m):
            add(nrm[:, q], h[:, q], hdot[:, q], curv[:, q], 1.0)
    if cfg.room:
        hx, hy, top = config.room_size[0] / 2.0, config.room_size[1] / 2.0, config.room_size[2]
        zero = jnp.zeros((n,), pos.dtype)
        one = jnp.ones((n,), pos.dtype)
        for axis, sign, dist_to in ((2, 1.0, pos[:, 2] - arm), (2, -1.0, top - pos[:, 2]),
                                    (0, -1.0, hx - pos[:, 0]), (0, 1.0, hx + pos[:, 0]),
                                    (1, -1.0, hy - pos[:, 1]), (1, 1.0, hy + pos[:, 1])):
            normal = jnp.stack([sign * one if i == axis else zero for i in range(3)], -1)
            add(normal, dist_to - cfg.margin, sign * vel[:, axis], zero, 1.0)
    if not rows_g:
        return jnp.zeros((n, 0, 3), pos.dtype), jnp.zeros((n, 0), pos.dtype)
    return jnp.stack(rows_g, 1), jnp.stack(rows_b, 1)


def project(g: jax.Array, b: jax.Array, a0: jax.Array, iterations: int) -> jax.Array:
    """argmin |a - a0|^2 subject to g a >= b, per drone: g (N, C, 3), b (N, C), a0 (N, 3),
    by `iterations` sweeps of Hildreth's dual coordinate ascent (a = a0 + sum lam_c g_c,
    lam >= 0)."""
    c = g.shape[1]
    gg = jnp.maximum(dot3(g, g), 1e-12)  # (N, C)

    def sweep(_, carry):
        a, lam = carry
        lam = list(lam)
        for q in range(c):
            new = jnp.maximum(0.0, lam[q] + (b[:, q] - dot3(g[:, q], a)) / gg[:, q])
            a = a + (new - lam[q])[:, None] * g[:, q]
            lam[q] = new
        return a, tuple(lam)

    lam0 = tuple(jnp.zeros(a0.shape[:1], a0.dtype) for _ in range(c))
    a, _ = jax.lax.fori_loop(0, iterations, sweep, (a0, lam0))
    return a


def filter_actions(config: EnvConfig, cfg: CBFConfig, w, actions: jax.Array,
                   gains: ControllerGains | None = None):
    """One world's actions (N, 4) through the filter: (actions, active (N,) bool, shift (N,):
    |a_filtered - a_policy| in m/s^2, 0 where inactive). A drone whose action has a non-finite
    component is left to the world's own handling (`envs.env.sanitise_actions`). `gains`: the
    attitude loop's (default `ControllerGains()`)."""
    finite = jnp.all(jnp.isfinite(actions), -1)
    safe_in = jnp.where(finite[:, None], actions, 0.0)
    a0 = commanded_acceleration(config, w.rot, safe_in)
    g, b = barriers(config, cfg, w)
    if g.shape[1] == 0:
        return actions, jnp.zeros(finite.shape, bool), jnp.zeros(finite.shape, actions.dtype)
    violated = jnp.any(dot3(g, a0[:, None, :]) < b, -1)
    active = violated & finite
    a = project(g, b, a0, cfg.iterations)
    spec = a.at[:, 2].add(config.vehicle.gravity)
    flown = thrust_actions(config, spec, w.rot, w.omega, gains or ControllerGains())
    out = jnp.where(active[:, None], flown, actions)
    shift = jnp.where(active, norm3(a - a0), 0.0)
    return out, active, shift


@struct.dataclass
class FilterCarry:
    inner: Any  # the filtered act_fn's own carry
    steps: jax.Array  # (B, N) int32 drone-steps whose action the filter replaced
    shift: jax.Array  # (B, N) float32 sum over those steps of |a_filtered - a_policy|, m/s^2


def filter_carry(inner: Any, batch_shape: tuple[int, int]) -> FilterCarry:
    """The carry a filtered rollout of (B, N) drones starts from."""
    return FilterCarry(inner, jnp.zeros(batch_shape, jnp.int32),
                       jnp.zeros(batch_shape, jnp.float32))


@dataclasses.dataclass(frozen=True)
class filtered:  # noqa: N801  (reads as a function: filtered(config, cfg, act_fn))
    """An act_fn (`envs.runner`) flying `act_fn` with the safety filter behind it; it sees the
    world (`sees_world`), hands `act_fn` what that one sees, and counts the interventions in
    its `FilterCarry`. Hashable, so that one compiled program serves every call."""

    config: EnvConfig
    cfg: CBFConfig
    act_fn: Any
    sees_world = True

    def __call__(self, carry: FilterCarry, state):
        seen = state if getattr(self.act_fn, "sees_world", False) else state.obs
        inner, actions, extras = self.act_fn(carry.inner, seen)
        out, active, shift = jax.vmap(
            lambda w, a: filter_actions(self.config, self.cfg, w, a))(state.pipeline_state,
                                                                       actions)
        return (FilterCarry(inner, carry.steps + active.astype(jnp.int32), carry.shift + shift),
                out, extras)
