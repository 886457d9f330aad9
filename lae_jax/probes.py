"""Probes of LAE: changes to the editing step that isolate what limits the method.

Never shipped, never exported: `lae evaluate --trigger ... --edit ...` runs them to answer
"is it the trigger, the prediction, or the policy's response?".

- trigger "oracle": edit exactly the drone-steps the base run labels unsafe (a collision of
  that drone within H steps in the base run, eq. 1), instead of the classifier's choice. The
  history buffer fills and empties as with the classifier (n consecutive flags before an edit).
- edit "true_future": the base run's own latent m steps later (clamped at that drone's next
  base collision, as the LCWM's training target), instead of the LCWM's prediction. Exact for
  a drone's first edit; stale once the edited flight has left the base one.
- edit "random_direction": the LCWM's change with its norm kept and its direction drawn
  uniformly at random (a control: does the direction matter, or only that Z moves?).
(The edit's size, Z + g (target - Z), is the editor's own `EditorConfig.gain`.)

The base run's quantities come from `base_references`, computed on the device from a recorded
base rollout of the same worlds.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from envs.ops import hash_normal
from envs.state import DRONE, OBSTACLE

TRIGGERS = ("learned", "oracle")
EDITS = ("lcwm", "true_future", "random_direction")


@dataclasses.dataclass(frozen=True)
class Probe:
    trigger: str = "learned"
    edit: str = "lcwm"
    horizon_h: int = 250  # the oracle's H (the classifier's labels use the same)
    lookahead_m: int = 10  # the true future's m
    seed: int = 0  # random directions

    def __post_init__(self) -> None:
        if self.trigger not in TRIGGERS:
            raise ValueError(f"Probe.trigger: must be one of {TRIGGERS}, got {self.trigger!r}")
        if self.edit not in EDITS:
            raise ValueError(f"Probe.edit: must be one of {EDITS}, got {self.edit!r}")
        if self.horizon_h < 0 or self.lookahead_m < 1:
            raise ValueError("Probe: need horizon_h >= 0 and lookahead_m >= 1")

    @property
    def needs_base_run(self) -> bool:
        return self.trigger == "oracle" or self.edit == "true_future"

    @property
    def is_identity(self) -> bool:
        """The plain LAE step."""
        return self == Probe(horizon_h=self.horizon_h, lookahead_m=self.lookahead_m,
                             seed=self.seed)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def steps_to_next_collision(collided: jax.Array, far: int) -> jax.Array:
    """collided (T, ...) bool -> (T, ...) int32: t_c - t for the first t_c >= t with a
    collision, `far` where there is none (`lae_jax.labels.steps_to_next_collision` on the
    device)."""

    def back(nxt, c):
        nxt = jnp.where(c, 0, jnp.minimum(nxt + 1, far))
        return nxt, nxt

    _, out = jax.lax.scan(back, jnp.full(collided.shape[1:], far, jnp.int32), collided,
                          reverse=True)
    return out


def base_references(events: jax.Array, z_part: jax.Array, probe: Probe):
    """From a recorded base rollout: events (T, B, N, 4) bool and the edited part of its site
    latents z_part (T, B, N, d) -> (oracle (T, B, N) bool, future (T, B, N, d)).

    oracle[t]: a drone-drone or column collision of that drone within H steps of t (eq. 1, the
    classifier's labels); future[t] = z_part[min(t + m, t_next, T - 1)], t_next the drone's next
    collision at or after t."""
    collided = events[..., DRONE] | events[..., OBSTACLE]
    t_len = collided.shape[0]
    far = t_len + probe.horizon_h + probe.lookahead_m + 1
    ahead = steps_to_next_collision(collided, far)
    oracle = ahead <= probe.horizon_h
    t = jnp.arange(t_len, dtype=jnp.int32).reshape((t_len,) + (1,) * (collided.ndim - 1))
    target_t = jnp.minimum(jnp.minimum(t + probe.lookahead_m, t + ahead), t_len - 1)
    future = jnp.take_along_axis(z_part, target_t[..., None], axis=0)
    return oracle, future


class ProbeInputs(NamedTuple):
    t: jax.Array  # () int32 the policy step
    oracle: Any  # (T, B, N) bool or None
    future: Any  # (T, B, N, d) or None
    key: jax.Array  # (2,) uint32


def step_keywords(probe: Probe, x: ProbeInputs, part_shape: tuple[int, ...]) -> dict:
    """The probe keywords of `lae_jax.editor.step` at step x.t; part_shape (B, N, d)."""
    kw: dict = {}
    if probe.trigger == "oracle":
        kw["flagged"] = x.oracle[x.t]
    if probe.edit == "true_future":
        kw["target"] = x.future[x.t]
    if probe.edit == "random_direction":
        g = hash_normal(jax.random.fold_in(x.key, x.t), part_shape)
        kw["direction"] = g / jnp.sqrt(jnp.sum(g * g, axis=-1, keepdims=True) + 1e-30)
    return kw


# ---- how much the action moves under an edit (offline, on collected LCWM windows) ----------
SENSITIVITY_EDITS = ("lcwm_both", "lcwm_neighbour", "lcwm_obstacle", "true_future_both",
                     "random_direction_both", "natural_m_steps")


def action_sensitivity(actor_params, lcwm_params, seg_z1: jax.Array, win_pos: jax.Array,
                       history_n: int) -> dict:
    """For K LCWM windows of a collected dataset (`train.collect`: seg_z1 (L, 30), win_pos
    (K, 2) flat (t, t*)), the action the frozen policy takes from Z_t as produced and under
    each edit of Z1[10:30] (a z1_partial LCWM's prediction from [Z_{t-n+1}..Z_t] written into
    both tokens, only the neighbour token Z1[10:20] or only the obstacle token Z1[20:30]; the
    true future Z_{t*}; the LCWM's change with a random direction of the same norm), and the
    action the policy really took at t* (the natural change over m steps).

    Returns {edit: {'action_change' mean |a' - a| (L2 over the 4 motors), 'cos_with_true_future'
    mean cosine of (a' - a) with the true future's (a_future - a)}} plus 'latent_change'
    {'neighbour', 'obstacle'}: mean |LCWM - Z| per token, the same of the true future, and the
    mean cosine of the two changes. Everything per window, then averaged.
    """
    from lae_jax import lcwm
    from lae_jax import policy as lae_policy

    if lcwm.config_of(lcwm_params).d != 20:
        raise ValueError("action_sensitivity: needs a z1_partial LCWM (d = 20)")
    seg_z1, win_pos = jnp.asarray(seg_z1), jnp.asarray(win_pos)
    t, t_star = win_pos[:, 0], win_pos[:, 1]
    hist = seg_z1[t[:, None] + jnp.arange(-history_n + 1, 1)[None, :]][..., 10:30]
    z = seg_z1[t]
    pred = lcwm.predict(lcwm_params, hist)
    future = seg_z1[t_star]
    change = pred - z[:, 10:30]
    g = hash_normal(jax.random.PRNGKey(0), change.shape)
    rand = z[:, 10:30] + g / jnp.linalg.norm(g, axis=-1, keepdims=True) * jnp.linalg.norm(
        change, axis=-1, keepdims=True)
    act = lambda zz: lae_policy.act(actor_params, lae_policy.mix(actor_params, zz))
    a0 = act(z)
    variants = {"lcwm_both": z.at[:, 10:30].set(pred),
                "lcwm_neighbour": z.at[:, 10:20].set(pred[:, :10]),
                "lcwm_obstacle": z.at[:, 20:30].set(pred[:, 10:]),
                "true_future_both": z.at[:, 10:30].set(future[:, 10:30]),
                "random_direction_both": z.at[:, 10:30].set(rand),
                "natural_m_steps": future}
    da = {k: act(v) - a0 for k, v in variants.items()}
    ref = da["true_future_both"]
    norm = lambda x: jnp.linalg.norm(x, axis=-1)
    cos = lambda a, b: jnp.sum(a * b, -1) / jnp.maximum(norm(a) * norm(b), 1e-12)
    out = {k: {"action_change": float(jnp.mean(norm(d))),
               "cos_with_true_future": float(jnp.mean(cos(d, ref)))} for k, d in da.items()}
    true_change = future[:, 10:30] - z[:, 10:30]
    out["latent_change"] = {"neighbour": float(jnp.mean(norm(change[:, :10]))),
                            "obstacle": float(jnp.mean(norm(change[:, 10:]))),
                            "true_future_neighbour": float(jnp.mean(norm(true_change[:, :10]))),
                            "true_future_obstacle": float(jnp.mean(norm(true_change[:, 10:]))),
                            "cos_lcwm_true_future": float(jnp.mean(cos(change, true_change)))}
    out["windows"] = int(t.shape[0])
    return out
