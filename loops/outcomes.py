"""Outcomes of candidate edits, flown ahead from the true world: what the outcome-trained editor
learns from (`loops.fit_gain`) and what the edit search chooses by (`experiments.search`).

    outcomes = collect_outcomes(actor, editor_params, editor_cfg, env_cfg, seeds, gain_cfg)

The simulator is deterministic, so a world in the middle of a rollout is the start of every
future one can fly from it. Every `GainConfig.every` policy steps of an LAE rollout, each of the
gains `lae_jax.gain_editor.GAINS` is held by every edited drone of the world for
`GainConfig.lookahead` steps, and each drone's smallest clearance over that lookahead
(`clearance`: the distance to the nearest neighbour's arm or column surface, <= 0 in contact) is
its outcome under that gain. The rollout itself flies the editor it was given: the paper's LCWM
in the first round, the outcome-trained editor of the round before in a later one (DAgger: the
samples are the situations the editor being trained meets); the gains always scale the LCWM's
own edit. A sample is a drone
edited at a sampled step: its history buffer, its latent, its outcome per gain.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs.collisions import pair_distances
from envs.config import EnvConfig
from envs.runner import batched_step, rollout
from envs.sdf import nearest_axis_sq
from lae_jax import act_fns, gain_editor, strategies
from lae_jax import editor as lae_editor
from lae_jax.gain_editor import GainConfig
from loops import batch_run


def clearance(config: EnvConfig, pos: jax.Array, obstacles: jax.Array) -> jax.Array:
    """pos (N, 3), obstacles (M, 2) -> (N,): the distance from each drone's arm to the nearest
    neighbour's arm or column surface (<= 0 in contact, +inf alone in an empty room)."""
    arm = config.vehicle.arm
    _, dist = pair_distances(pos)
    d2, _ = nearest_axis_sq(pos[:, :2], obstacles, with_axis=False)
    return jnp.minimum(jnp.min(dist, axis=-1) - 2.0 * arm,
                       jnp.sqrt(d2) - config.obstacle_radius - arm)


def clearances(config: EnvConfig, pos: jax.Array, obstacles: jax.Array) -> jax.Array:
    """pos (T, B, N, 3), obstacles (B, M, 2) -> (T, B, N)."""
    per_world = jax.vmap(lambda p, o: clearance(config, p, o))
    return jax.vmap(lambda p: per_world(p, obstacles))(pos)


def _at_gain(p, history, z):
    """The editor's own strategy's rewrite at gain p["gain"] (per drone, (..., 1)): Z + g
    (target - Z), exactly the target at g = 1."""
    target = strategies.edit(p["strategy"], history, z)
    g = p["gain"]
    return jnp.where(g == 1.0, target, z + g * (target - z))


strategies.register("at_gain", _at_gain)


def with_gain(editor: dict, gain: jax.Array) -> dict:
    """An editor's params {trigger, strategy} with the strategy's edit at `gain` (per drone,
    (..., 1)), through the plug-in strategy "at_gain"."""
    name = strategies.name_of(editor)
    out = {k: v for k, v in editor.items() if k != name}
    out["at_gain"] = {"strategy": {name: editor[name]}, "gain": gain}
    return out


def flown_ahead(env_cfg: EnvConfig, step, carry, world, candidate, steps: int) -> jax.Array:
    """Each drone's smallest clearance (B, N) over `steps` policy steps from `world` with
    `step(carry, obs, *candidate) -> (carry, actions, extras)` held throughout."""

    def held(c, obs):
        carry, cand = c
        carry, actions, x = step(carry, obs, *cand)
        return (carry, cand), actions, x

    c1, actions, _ = step(carry, world.obs, *candidate)
    first = batched_step(env_cfg, world, actions)
    pos = first.pipeline_state.pos[None]
    if steps > 1:
        ahead = rollout(env_cfg, held, (c1, candidate), first, steps - 1, record=True)
        pos = jnp.concatenate([pos, ahead.trace["pos"]], axis=0)
    return jnp.min(clearances(env_cfg, pos, world.pipeline_state.obstacles), axis=0)


@dataclasses.dataclass(frozen=True)
class _Outcomes:
    """(actor, editor params, worlds (C,)) -> per world: at each sampled step
    (S = episode // every) the drones edited (C, S, N), their buffers (C, S, N, n, d) and
    latents (C, S, N, d), the outcome per gain (C, S, N, K); and the range of the edited
    slice over every drone-step of the rollout (C, d) min and max."""

    env_cfg: EnvConfig
    editor_cfg: lae_editor.EditorConfig
    cfg: GainConfig

    def __call__(self, actor, eparams, worlds):
        env_cfg, editor_cfg, cfg = self.env_cfg, self.editor_cfg, self.cfg
        act = act_fns.edited(editor_cfg, ("z",))
        gains = jnp.asarray(gain_editor.GAINS, jnp.float32)
        segments = env_cfg.episode_steps // cfg.every
        sl = editor_cfg.edit_slice

        def step(carry, obs, gain):  # one LAE step with every edit the LCWM's at `gain` (B, N)
            editor = with_gain(strategies.paper_editor(carry.editor), gain[..., None])
            state, actions, x = lae_editor.lae_forward(carry.actor, editor, carry.state, obs,
                                                       editor_cfg)
            return carry.replace(state=state), actions, x

        shape = (worlds.obs.shape[0], env_cfg.n_drones)
        carry = act_fns.edited_carry(actor, eparams, editor_cfg, shape)

        def segment(c, _):
            carry, world = c
            now, _, x = lae_editor.lae_forward(carry.actor, carry.editor, carry.state,
                                               world.obs, editor_cfg)
            score = jax.vmap(lambda g: flown_ahead(env_cfg, step, carry, world,
                                                   (jnp.full(shape, g),), cfg.lookahead))
            sample = {"edited": x["edited"], "buffer": now.buffer,
                      "z": x["z"][..., sl], "outcome": jnp.moveaxis(score(gains), 0, -1)}
            res = rollout(env_cfg, act, carry, world, cfg.every, record=True)
            part = res.trace["extras"]["z"][..., sl]  # (every, C, N, d)
            sample["lo"] = jnp.min(part, axis=(0, 2))
            sample["hi"] = jnp.max(part, axis=(0, 2))
            return (res.carry, res.state), sample

        _, s = jax.lax.scan(segment, (carry, worlds), None, length=segments)
        s = jax.tree_util.tree_map(lambda v: jnp.swapaxes(v, 0, 1), s)  # (C, S, ...)
        s["lo"], s["hi"] = jnp.min(s["lo"], axis=1), jnp.max(s["hi"], axis=1)
        return s


def collect_outcomes(actor, editor_params: dict, editor_cfg: lae_editor.EditorConfig,
                     env_cfg: EnvConfig, seeds, cfg: GainConfig | None = None, *,
                     batch: int = 64, noise_seed: int = 0, progress: bool = True) -> dict:
    """The samples of the rollouts of `seeds`: a dict of numpy arrays, one row per drone edited
    at a sampled step: seed (P,), step (P,), buffer (P, n, d), z (P, d), outcome (P, K); and
    lo, hi (d,), the edited slice's range over every drone-step flown (edited or not), and
    timing. Deterministic: a world's samples depend on its seed only, not on `batch`."""
    if editor_cfg.site != "z1_partial" or not editor_cfg.enabled:
        raise ValueError(f"collect_outcomes: the gain editor edits the shipped policy at "
                         f"z1_partial, got site {editor_cfg.site!r} (enabled "
                         f"{editor_cfg.enabled})")
    if strategies.name_of(editor_params) not in ("lcwm", "gain"):
        raise ValueError("collect_outcomes: fly an LCWM editor (strategy 'lcwm') or an "
                         "outcome-trained one ('gain'), got "
                         f"{strategies.name_of(editor_params)!r}")
    cfg = GainConfig() if cfg is None else cfg
    lo = np.full(editor_cfg.edit_dim, np.inf, np.float32)
    hi = np.full(editor_cfg.edit_dim, -np.inf, np.float32)
    rows: list[dict] = []

    def consume(out, own, _index):
        nonlocal lo, hi
        lo, hi = np.minimum(lo, out["lo"].min(0)), np.maximum(hi, out["hi"].max(0))
        w, s, n = np.nonzero(out["edited"])
        rows.append({"seed": np.asarray(own, np.int64)[w], "step": s * cfg.every,
                     "buffer": out["buffer"][w, s, n], "z": out["z"][w, s, n],
                     "outcome": out["outcome"][w, s, n]})
        return None

    _, timing = batch_run.run_seeds(_Outcomes(env_cfg, editor_cfg, cfg), (actor, editor_params),
                                    env_cfg, seeds, noise_seed=noise_seed, batch=batch,
                                    progress=progress, desc="outcomes", consume=consume)
    out = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
    out.update(lo=lo, hi=hi, timing=timing)
    return out
