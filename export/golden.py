"""Golden vectors from JAX: inputs, every intermediate the C runtime computes, and outputs.

The policy's intermediates are the outputs of its own Flax submodules
(`capture_intermediates`), not a re-implementation, so the C code is checked against the
network that was trained. Shapes below: G single-shot inputs, T sequence steps.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from export.bundle import ModelBundle
from lae_jax import classifier as clf
from lae_jax import editor as lae_editor
from lae_jax import gain_editor, lcwm
from lae_jax import policy as lae_policy


def policy_trace(actor, obs) -> dict[str, np.ndarray]:
    """obs (G, 40) -> self_pre, neigh_pre, obst_pre (G, 10) (pre-tanh encoder outputs), q, k, v,
    attn_out, norm_out (G, 2, 10) (tokens: neighbours, obstacles), z1, z2 (G, 30), action
    (G, 4)."""
    (action, z1, z2), st = lae_policy.Actor().apply(
        {"params": actor}, jnp.asarray(obs, jnp.float32), method=lae_policy.Actor.forward,
        capture_intermediates=True, mutable=["intermediates"])
    t = st["intermediates"]["trunk"]
    get = lambda name: np.asarray(t[name]["__call__"][0])
    return {"obs": np.asarray(obs, np.float32), "self_pre": get("self_encoder"),
            "neigh_pre": get("neighbour_encoder"), "obst_pre": get("obstacle_encoder"),
            "q": get("query"), "k": get("key"), "v": get("value"), "attn_out": get("out"),
            "norm_out": get("attention_norm"), "z1": np.asarray(z1), "z2": np.asarray(z2),
            "action": np.asarray(action)}


def classifier_trace(variables, z) -> dict[str, np.ndarray]:
    """z (G, 30) -> hidden (G, 64) pre-ReLU of the folded classifier, logit (G,) eval mode."""
    folded = clf.fold_batch_norm(variables)
    return {"clf_input": np.asarray(z, np.float32),
            "clf_hidden": np.asarray(clf.folded_hidden(folded, jnp.asarray(z))),
            "clf_logit": np.asarray(clf.apply_eval(variables, jnp.asarray(z)))}


def gru_trace(params, history) -> dict[str, np.ndarray]:
    """history (G, n, d) -> hidden states after each item (G, n, hidden), prediction (G, d)."""
    history = jnp.asarray(history, jnp.float32)
    h = jnp.zeros(history.shape[:1] + (lcwm.config_of(params).hidden,))
    hs = []
    for i in range(history.shape[1]):
        h = lcwm.gru_step(params, h, history[:, i])
        hs.append(h)
    return {"gru_history": np.asarray(history), "gru_h": np.asarray(jnp.stack(hs, 1)),
            "lcwm_out": np.asarray(lcwm.predict(params, history))}


def gain_trace(bundle: ModelBundle, history, pred) -> dict[str, np.ndarray]:
    """The gain head on histories (G, n, d) with z their last entry and the LCWM's prediction
    pred (G, d): scores (G, K), the chosen gain (G,) and the edit (G, d)."""
    p = {**bundle.gain, "lcwm": bundle.lcwm}
    h, z, t = (jnp.asarray(x, jnp.float32) for x in (history, history[:, -1], pred))
    return {"gain_scores": np.asarray(gain_editor.scores(p, gain_editor.features(h, z, t))),
            "gain_chosen": np.asarray(gain_editor.choose(p, h, z, t)[:, 0]),
            "gain_out": np.asarray(gain_editor.edit(p, h, z))}


def sequence_trace(bundle: ModelBundle, obs_seq, enabled: bool = True) -> dict[str, np.ndarray]:
    """One drone through T steps of LAE: obs (T, 40) -> flags (T,) uint32 (bit 0 unsafe, bit 1
    edited, as the C runtime), z_site (T, 30) the forwarded site latent, action (T, 4)."""
    cfg = lae_editor.EditorConfig(**{**bundle.editor.to_dict(), "enabled": enabled})
    state = lae_editor.init_state((), cfg)
    fwd = jax.jit(lambda s, o: lae_editor.lae_forward(bundle.actor, bundle.editor_params, s, o,
                                                     cfg))
    flags, sites, actions = [], [], []
    for o in np.asarray(obs_seq, np.float32):
        state, a, ex = fwd(state, jnp.asarray(o))
        flags.append(int(ex["flagged"]) | (int(ex["edited"]) << 1))
        sites.append(np.asarray(ex["z_edited"]))
        actions.append(np.asarray(a))
    return {"seq_obs": np.asarray(obs_seq, np.float32), "seq_flags": np.asarray(flags, np.uint32),
            "seq_z_site": np.stack(sites), "seq_action": np.stack(actions)}


def golden_vectors(bundle: ModelBundle, obs, obs_seq, seed: int = 0) -> dict[str, np.ndarray]:
    """Everything `lae_golden.h` holds, as numpy arrays."""
    out = policy_trace(bundle.actor, obs)
    z = out["z2"] if bundle.editor.site == "z2_all" else out["z1"]
    out.update(classifier_trace(bundle.classifier, z))
    n, d = bundle.editor.history_n, bundle.editor.edit_dim
    hist = np.asarray(jax.random.normal(jax.random.PRNGKey(seed), (len(obs), n, d)))
    out.update(gru_trace(bundle.lcwm, hist))
    if bundle.gain is not None:
        out.update(gain_trace(bundle, hist, out["lcwm_out"]))
    out.update(sequence_trace(bundle, obs_seq, enabled=True))
    out["seq_action_base"] = sequence_trace(bundle, obs_seq, enabled=False)["seq_action"]
    return out
