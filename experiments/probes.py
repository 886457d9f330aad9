"""Probes of LAE: changes to the editing step that isolate what limits the method.

Never shipped, never exported: `lae evaluate --probe.trigger oracle --probe.edit true_future`
runs them to answer "is it the trigger, the prediction, or the policy's response?". A probe is
what the library already plugs in elsewhere: a trigger (`lae_jax.triggers`) or an edit strategy
(`lae_jax.strategies`), registered here, so the deployed step stays Algorithm 1:

- trigger "oracle": edit exactly the drone-steps the base run labels unsafe (a collision of
  that drone within H steps in the base run, eq. 1), instead of the classifier's choice. The
  history buffer fills and empties as with the classifier (n consecutive flags before an edit).
- edit "true_future": the base run's own latent m steps later (clamped at that drone's next
  base collision, as the LCWM's training target), instead of the LCWM's prediction. Exact for
  a drone's first edit; stale once the edited flight has left the base one.
- edit "random_direction": the LCWM's change with its norm kept and its direction drawn
  uniformly at random (a control: does the direction matter, or only that Z moves?).
(The edit's size, Z + g (target - Z), is the editor's own `EditorConfig.gain`.)
- search "edit" / "action": at every step, candidate edits or escapes flown ahead in the world,
  each drone keeping its safest (`experiments.search`: what any edit or intervention at this
  trigger could avoid).

A `Probe` is what `loops.lae_runs` runs in the edited run's place: from a recorded base run of
the same worlds it builds its references (`references`), and its act_fn writes, at each step t,
the probe's inputs for t into the editor's params under the plug-ins' names.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import jax
import jax.numpy as jnp
from flax import struct

from envs.checks import ConfigError, check, field
from envs.config import EnvConfig
from envs.ops import hash_normal
from envs.state import DRONE, OBSTACLE
from experiments import search
from lae_jax import act_fns, lcwm, strategies, triggers
from lae_jax import editor as lae_editor

TRIGGERS = ("learned", "oracle")
EDITS = ("lcwm", "true_future", "random_direction")


# ---- the plug-ins: their inputs ride in the params, under their names -----------------------
def _oracle(flags, z, cfg):
    del z, cfg
    return flags


def _true_future(p, history, z):
    del history, z
    return p["target"]


def _random_direction(p, history, z):
    change = lcwm.predict(p["lcwm"], history) - z
    return z + p["direction"] * jnp.sqrt(jnp.sum(change * change, axis=-1, keepdims=True))


triggers.register("oracle", _oracle)
strategies.register("true_future", _true_future)
strategies.register("random_direction", _random_direction)


@dataclasses.dataclass(frozen=True)
class Probe:
    """A probe of the editing step (deterministic evaluations only)."""

    trigger: Literal["learned", "oracle"] = "learned"  # oracle: the base run's unsafe labels
    # true_future: the base run's latent lookahead_m steps later; random_direction: the LCWM's
    # change, its direction random
    edit: Literal["lcwm", "true_future", "random_direction"] = "lcwm"
    horizon_h: int = field(250, ge=0)  # the oracle's H (the classifier's labels use the same)
    lookahead_m: int = field(10, ge=1)  # the true future's m
    seed: int = 0  # random directions
    # edit / action: at every step fly candidate edits (the LCWM's at several gains) or escapes
    # (brake, climb, sidestep) search_steps ahead and keep each drone's safest
    # (`experiments.search`)
    # rich: finer gains and each token of z1_partial alone; gains: rich's gains without the
    # tokens (`experiments.search`)
    search: Literal["off", "edit", "gains", "rich", "action"] = "off"
    search_steps: int = field(30, ge=1)  # the searches' lookahead, policy steps

    def __post_init__(self) -> None:
        check(self)
        if self.search != "off" and self.edit != "lcwm":
            raise ConfigError(f"Probe: a search varies the editor's own edit; it runs with "
                              f"edit 'lcwm', not {self.edit!r}")

    @property
    def needs_base_run(self) -> bool:
        return self.trigger == "oracle" or self.edit == "true_future"

    @property
    def is_identity(self) -> bool:
        """The plain LAE step."""
        return self.trigger == "learned" and self.edit == "lcwm" and self.search == "off"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    # ---- what loops.lae_runs calls ----------------------------------------------------------
    def references(self, events: jax.Array, z_part: jax.Array):
        """From a recorded base run: events (T, B, N, 4), z_part (T, B, N, d) ->
        (oracle (T, B, N) bool, future (T, B, N, d)) (`base_references`)."""
        return base_references(events, z_part, self)

    def initial(self, references, noise_seed) -> ProbeInputs:
        oracle, future = references if references is not None else (None, None)
        return ProbeInputs(jnp.int32(0), oracle, future,
                           jax.random.fold_in(jax.random.PRNGKey(self.seed), noise_seed))

    def act_fn(self, editor_cfg: lae_editor.EditorConfig, extras=False,
               env_cfg: EnvConfig | None = None):
        if self.search == "off":
            return _probed(editor_cfg, self, extras)
        if env_cfg is None:
            raise ValueError("Probe.act_fn: a search flies ahead in the world: pass env_cfg")
        plain = dataclasses.replace(self, search="off")
        return search.search_act_fn(env_cfg, editor_cfg, self.search, self.search_steps,
                                    _probed(editor_cfg, plain, ("edited",)), extras)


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


@struct.dataclass
class ProbeInputs:
    t: jax.Array  # () int32 the policy step
    oracle: Any  # (T, B, N) bool or None
    future: Any  # (T, B, N, d) or None
    key: jax.Array  # (2,) uint32


def params_at(probe: Probe, editor_params: dict, x: ProbeInputs,
              part_shape: tuple[int, ...]) -> dict:
    """The editor's params at step x.t with the probe plugged in: the trigger 'oracle' in the
    classifier's place, the strategy 'true_future' or 'random_direction' in the LCWM's."""
    p = dict(editor_params)
    if probe.trigger == "oracle":
        del p["classifier"]
        p["oracle"] = x.oracle[x.t]
    if probe.edit == "true_future":
        del p[strategies.name_of(editor_params)]
        p["true_future"] = {"target": x.future[x.t]}
    if probe.edit == "random_direction":
        g = hash_normal(jax.random.fold_in(x.key, x.t), part_shape)
        direction = g / jnp.sqrt(jnp.sum(g * g, axis=-1, keepdims=True) + 1e-30)
        p["random_direction"] = {"lcwm": p.pop("lcwm"), "direction": direction}
    return p


def _probed(editor_cfg: lae_editor.EditorConfig, probe: Probe, extras):
    """The edited act_fn of `lae_jax.act_fns` with the probe's plug-ins in the params; the
    carry is (`act_fns.EditedCarry`, `ProbeInputs`)."""

    def act(carry, obs):
        inner, x = carry
        part_shape = obs.shape[:-1] + (editor_cfg.edit_dim,)
        params = params_at(probe, inner.editor, x, part_shape)
        state, actions, e = lae_editor.lae_forward(inner.actor, params, inner.state, obs,
                                                   editor_cfg)
        return ((act_fns.counted(inner, state, obs, e), x.replace(t=x.t + 1)), actions,
                act_fns.select_extras(e, extras))

    return act
