"""`lae sensitivity`: how far the frozen policy's action moves under each edit of Z1[10:30], on
the held-out LCWM windows of a collected dataset (offline: no simulator)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs import ConfigError
from envs.ops import hash_normal
from lae_jax import lcwm, strategies
from lae_jax import policy as lae_policy
from lae_jax.loading import load
from loops.collect import load_dataset, split_by_seed

EDITS = ("lcwm_both", "lcwm_neighbour", "lcwm_obstacle", "true_future_both",
         "random_direction_both", "natural_m_steps")


def action_sensitivity(actor_params, lcwm_params, seg_z1: jax.Array, win_pos: jax.Array,
                       history_n: int) -> dict:
    """For K LCWM windows of a collected dataset (`loops.collect`: seg_z1 (L, 30), win_pos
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


def run(dataset_dir, policy_dir=None, editor_dir=None, windows: int = 20000) -> dict:
    """`action_sensitivity` on `windows` held-out LCWM windows (seeded draw) of the dataset in
    `dataset_dir`, with the policy and the (z1_partial LCWM) editor given (default: shipped).
    Bad input raises ConfigError naming the flag."""
    if windows < 1:
        raise ConfigError(f"--windows: must be >= 1, got {windows}")
    run = load(policy_dir, editor_dir, with_configs=False)
    if run.editor_cfg.site != "z1_partial":
        raise ConfigError(f"--editor: a z1_partial editor is needed, this one edits "
                          f"{run.editor_cfg.site}")
    try:  # an LCWM editor, or a gain editor's own LCWM (the edit its head scales)
        lcwm_params = strategies.paper_editor(run.editor_params)["lcwm"]
    except ValueError:
        raise ConfigError("--editor: an LCWM editor is needed (this one rewrites with "
                          f"{strategies.name_of(run.editor_params)})") from None
    data = load_dataset(dataset_dir)
    if data["manifest"]["config"].get("policy_fingerprint", run.fingerprint) != run.fingerprint:
        raise ConfigError(f"--dataset {dataset_dir}: collected with another policy")
    n = run.editor_manifest["config"]["dataset"]["history_n"]
    win = data["win_pos"]
    held = split_by_seed(data["seg_seed"][win[:, 0]])
    win = win[held & (win[:, 0] >= n - 1)]
    if win.size == 0:
        raise ConfigError(f"--dataset {dataset_dir}: no held-out LCWM windows")
    pick = np.random.default_rng(0).choice(len(win), min(windows, len(win)), replace=False)
    return action_sensitivity(run.actor, lcwm_params, data["seg_z1"],
                              win[np.sort(pick)], n)


def format_sensitivity(out: dict) -> str:
    lc = out["latent_change"]
    lines = [f"action change |a' - a| over {out['windows']:,} held-out LCWM windows; latent "
             f"change |Z' - Z| per token, LCWM: neighbour {lc['neighbour']:.3f}, obstacle "
             f"{lc['obstacle']:.3f}; true future: {lc['true_future_neighbour']:.3f}, "
             f"{lc['true_future_obstacle']:.3f}; cosine of the two "
             f"{lc['cos_lcwm_true_future']:.3f}",
             f"{'edit of Z1':<24} {'|a_edit - a|':>12} {'cos with true future':>21}"]
    for k, v in out.items():
        if isinstance(v, dict) and "action_change" in v:
            lines.append(f"{k:<24} {v['action_change']:>12.4f} "
                         f"{v['cos_with_true_future']:>21.3f}")
    return "\n".join(lines)
