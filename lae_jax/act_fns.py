"""The act_fns that fly the base policy, with and without LAE, in `envs.rollout` (the scripted
controller's is `envs.controller_act_fn`).

An act_fn maps (carry, obs (B, N, 40)) -> (carry, actions (B, N, 4), extras). The parameters
ride in the carry, so one compiled program serves every policy and editor of the same shapes.

    base(policy_cfg, latents=False)   carry: the actor params;  extras: None or {"z1", "z2"}
    reading(net, reads, latents)      carry: the actor params;  extras: None or the latents
                                      read by name ({name: site}, `lae_jax.sites`)
    edited(editor_cfg, extras=False,  carry: `EditedCarry`;     extras: None, or those of
           net=None)                  `lae_jax.editor.lae_forward` (z, z_edited, flagged,
                                      edited, bad_input, bad_output; z1, z2 on the shipped
                                      network), or the named ones of them (("edited",))

`policy_cfg` is the shipped network's `PolicyConfig` (its explicit split) or any Flax module
whose `__call__` maps observations to actions (`net`: the policy network, static).

`counted` and `select_extras` are the bookkeeping of `edited`, for an act_fn that wraps the
editing step with a plug-in (the probes of `experiments.probes`).
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from lae_jax import editor as lae_editor
from lae_jax import policy as lae_policy
from lae_jax import sites
from lae_jax.editor import EditorConfig, EditorState
from lae_jax.policy import PolicyConfig

_DEFAULT_POLICY = PolicyConfig()


@struct.dataclass
class EditedCarry:
    actor: Any  # the policy's actor params
    editor: Any  # {'classifier', 'lcwm'} params
    state: EditorState  # (B, N) history buffers
    flagged_steps: jax.Array  # (B, N) int32 steps flagged unsafe so far
    edited_steps: jax.Array  # (B, N) int32 steps whose latent was replaced so far
    fallback_steps: jax.Array  # (B, N) int32 steps with a non-finite input or action so far
    t: jax.Array  # () int32 policy steps taken
    first_edit_step: jax.Array  # (B, N) int32 the step of the drone's first edit, -1 if none
    first_edit_obs: jax.Array  # (B, N, 4) float32 at that step (`FIRST_EDIT_OBS`), else 0


# What `EditedCarry.first_edit_obs` records of the observation at a drone's first edit.
FIRST_EDIT_OBS = ("speed", "neighbour_distance", "column_distance", "goal_distance")


def _situation(obs: jax.Array) -> jax.Array:
    """obs (..., 40) -> (..., 4): `FIRST_EDIT_OBS` (the drone's speed, the distance to its
    first-ranked neighbour, the column SDF at its position, the distance to its goal)."""
    from envs.observation import OBS_LAYOUT as L
    norm = lambda v: jnp.sqrt(jnp.sum(v * v, axis=-1))
    nb = L["neighbour_1"].start
    sdf_centre = L["sdf"].start + 4  # the 3 x 3 grid's middle: the drone's own position
    return jnp.stack([norm(obs[..., L["vel"]]), norm(obs[..., nb:nb + 3]),
                      obs[..., sdf_centre], norm(obs[..., L["rel_goal"]])], axis=-1)


def edited_carry(actor, editor_params, editor_cfg: EditorConfig,
                 batch_shape: tuple[int, int]) -> EditedCarry:
    """The carry an edited rollout of (B, N) drones starts from: empty buffers, no counts."""
    zeros = jnp.zeros(batch_shape, jnp.int32)
    return EditedCarry(actor, editor_params, lae_editor.init_state(batch_shape, editor_cfg),
                       zeros, zeros, zeros, jnp.int32(0), zeros - 1,
                       jnp.zeros(tuple(batch_shape) + (len(FIRST_EDIT_OBS),), jnp.float32))


def counted(carry: EditedCarry, state: EditorState, obs: jax.Array, x: dict) -> EditedCarry:
    """The carry after one edited step: the new buffers, the counts, the first edits."""
    first = x["edited"] & (carry.first_edit_step < 0)
    return carry.replace(
        state=state, flagged_steps=carry.flagged_steps + x["flagged"],
        edited_steps=carry.edited_steps + x["edited"],
        fallback_steps=carry.fallback_steps + (x["bad_input"] | x["bad_output"]),
        t=carry.t + 1, first_edit_step=jnp.where(first, carry.t, carry.first_edit_step),
        first_edit_obs=jnp.where(first[..., None], _situation(obs), carry.first_edit_obs))


@functools.lru_cache(maxsize=16)
def base(policy_cfg: PolicyConfig | Any = _DEFAULT_POLICY, latents: bool = False):
    """The deterministic base policy (the action mean). `policy_cfg`: a `PolicyConfig` or an
    `Actor` (the shipped network's explicit split: latents z1, z2), or another network
    (a Flax module; its latents are read by name, `reading`)."""
    if isinstance(policy_cfg, lae_policy.Actor):
        policy_cfg = policy_cfg.cfg
    if not isinstance(policy_cfg, PolicyConfig):
        if latents:
            raise ValueError("act_fns.base: the latents of a network without split points are "
                             "read by name: act_fns.reading(net, {name: site}, latents=True)")
        net = policy_cfg

        def act_net(actor, obs):
            return actor, net.apply({"params": actor}, obs), None

        return act_net

    def act(actor, obs):
        actions, z1, z2 = lae_policy.forward(actor, obs, policy_cfg)
        return actor, actions, ({"z1": z1, "z2": z2} if latents else None)

    return act


@functools.lru_cache(maxsize=16)
def reading(net, reads: tuple[tuple[str, sites.Site], ...], latents: bool = True):
    """The base policy `net` (a Flax module), its latents read by name: `reads` holds
    (name, site) pairs (`lae_jax.sites`; the first is the edit site), extras {name: the
    site's whole output} (None with `latents` False). The first site's output passes an
    optimisation barrier, as an edited run's does (`lae_jax.editor.step`), so that the base
    run and an edited run that never edits compute bitwise the same actions."""
    if not reads or len(dict(reads)) != len(reads):
        raise ValueError(f"act_fns.reading: expected (name, site) pairs with distinct names, "
                         f"got {reads}")
    (name0, site0), rest = reads[0], dict(reads[1:])

    def act(actor, obs):
        actions, z, before, _ = sites.edit(net, actor, obs, site0, jax.lax.optimization_barrier,
                                           reads=rest)
        return actor, actions, ({name0: z, **before} if latents else None)

    return act


def select_extras(x: dict, extras):
    """The per-step outputs an act_fn returns: all of them (True), none (False), or only the
    named ones (a tuple of names)."""
    if extras is True:
        return x
    return {k: x[k] for k in extras} if extras else None


@functools.lru_cache(maxsize=16)
def edited(editor_cfg: EditorConfig, extras: bool | tuple[str, ...] = False, net=None):
    """The base policy (`net`: a Flax module, default the shipped network) with LAE in the
    loop (Algorithm 1 at the site by name, `lae_jax.editor.lae_forward`), counting each drone's
    flagged and edited steps in the carry. `extras`: True for every output of `lae_forward`,
    or a tuple of their names."""

    def act(carry: EditedCarry, obs):
        state, actions, x = lae_editor.lae_forward(carry.actor, carry.editor, carry.state, obs,
                                                   editor_cfg, net)
        return counted(carry, state, obs, x), actions, select_extras(x, extras)

    return act
