"""The act_fns that fly the base policy, with and without LAE, in `envs.rollout` (the scripted
controller's is `envs.controller_act_fn`).

An act_fn maps (carry, obs (B, N, 40)) -> (carry, actions (B, N, 4), extras). The parameters
ride in the carry, so one compiled program serves every policy and editor of the same shapes.

    base(policy_cfg, latents=False)   carry: the actor params;  extras: None or {"z1", "z2"}
    edited(editor_cfg, extras=False)  carry: `EditedCarry`;     extras: None or those of
                                      `lae_jax.editor.lae_forward` (z1, z2, z_edited,
                                      flagged, edited, bad_input, bad_output)
    probed(editor_cfg, probe)         carry: (`EditedCarry`, `lae_jax.probes.ProbeInputs`);
                                      LAE with a probe of the editing step; extras: None
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from lae_jax import editor as lae_editor
from lae_jax import policy as lae_policy
from lae_jax import probes
from lae_jax.editor import EditorConfig, EditorState
from lae_jax.policy import PolicyConfig

_DEFAULT_POLICY = PolicyConfig()


class EditedCarry(NamedTuple):
    actor: Any  # the policy's actor params
    editor: Any  # {'classifier', 'lcwm'} params
    state: EditorState  # (B, N) history buffers
    flagged_steps: jax.Array  # (B, N) int32 steps flagged unsafe so far
    edited_steps: jax.Array  # (B, N) int32 steps whose latent was replaced so far
    fallback_steps: jax.Array  # (B, N) int32 steps with a non-finite input or action so far


def edited_carry(actor, editor_params, editor_cfg: EditorConfig,
                 batch_shape: tuple[int, int]) -> EditedCarry:
    """The carry an edited rollout of (B, N) drones starts from: empty buffers, no counts."""
    zeros = jnp.zeros(batch_shape, jnp.int32)
    return EditedCarry(actor, editor_params, lae_editor.init_state(batch_shape, editor_cfg),
                       zeros, zeros, zeros)


@functools.lru_cache(maxsize=16)
def base(policy_cfg: PolicyConfig = _DEFAULT_POLICY, latents: bool = False):
    """The deterministic base policy (the action mean)."""

    def act(actor, obs):
        actions, z1, z2 = lae_policy.forward(actor, obs, policy_cfg)
        return actor, actions, ({"z1": z1, "z2": z2} if latents else None)

    return act


@functools.lru_cache(maxsize=16)
def edited(editor_cfg: EditorConfig, extras: bool = False):
    """The base policy with LAE in the loop (Algorithm 1, `lae_jax.editor.lae_forward`),
    counting each drone's flagged and edited steps in the carry."""

    def act(carry: EditedCarry, obs):
        state, actions, x = lae_editor.lae_forward(carry.actor, carry.editor, carry.state, obs,
                                                   editor_cfg)
        carry = carry._replace(state=state, flagged_steps=carry.flagged_steps + x["flagged"],
                               edited_steps=carry.edited_steps + x["edited"],
                               fallback_steps=carry.fallback_steps + (x["bad_input"]
                                                                      | x["bad_output"]))
        return carry, actions, (x if extras else None)

    return act


@functools.lru_cache(maxsize=16)
def probed(editor_cfg: EditorConfig, probe: probes.Probe):
    """`edited` with a probe of the editing step (`lae_jax.probes`); the carry's ProbeInputs
    holds the step counter and the base run's references."""

    def act(carry, obs):
        inner, x = carry
        part_shape = obs.shape[:-1] + (editor_cfg.edit_dim,)
        kw = probes.step_keywords(probe, x, part_shape)
        state, actions, e = lae_editor.lae_forward(inner.actor, inner.editor, inner.state, obs,
                                                   editor_cfg, **kw)
        inner = inner._replace(state=state, flagged_steps=inner.flagged_steps + e["flagged"],
                               edited_steps=inner.edited_steps + e["edited"],
                               fallback_steps=inner.fallback_steps + (e["bad_input"]
                                                                      | e["bad_output"]))
        return (inner, x._replace(t=x.t + 1)), actions, None

    return act
