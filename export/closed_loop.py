"""Closed loop: the C runtime chooses every drone's action in the JAX simulator, and the same
worlds are flown by the JAX policy (with or without the editor) for comparison.

    report = compare_closed_loop(env_config, bundle, lib, seeds, steps, editor=True)

Per configuration it gives both collision counts, whether they agree, and the first step at
which the two trajectories part by more than `tol_m` (chaotic divergence of float32 rounding
differences), or None if they never do. With `control=True` it also flies the JAX policy in the
same Python loop as the C runs: JAX against JAX, differing only in compilation (loop vs scan),
which shows how much divergence float32 alone explains.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs import episode_metrics, make_worlds, rollout
from envs.runner import batched_step
from export.bundle import ModelBundle
from export.c_binding import LaeLib
from lae_jax import act_fns
from lae_jax import editor as lae_editor


def fly_loop(env_config, act, worlds, steps: int) -> dict:
    """Fly `worlds` (batched State) for `steps` policy steps, one Python iteration per step,
    `act(obs (B*N, 40)) -> (actions (B*N, 4), flags (B*N,))` choosing the actions.
    Returns pos (T, B, N, 3), flags (T, B, N) and the per-drone episode metrics (B, N)."""
    step = jax.jit(lambda s, a: batched_step(env_config, s, a))
    b, n = worlds.obs.shape[:2]
    state, pos, flags = worlds, [], []
    for _ in range(steps):
        thrust, f = act(np.asarray(state.obs).reshape(b * n, -1))
        state = step(state, jnp.asarray(np.asarray(thrust).reshape(b, n, 4)))
        pos.append(np.asarray(state.pipeline_state.pos))
        flags.append(np.asarray(f).reshape(b, n))
    metrics = {k: np.asarray(v) for k, v in episode_metrics(env_config,
                                                            state.pipeline_state).items()}
    return {"pos": np.stack(pos), "flags": np.stack(flags), "metrics": metrics}


def fly_c(env_config, lib: LaeLib, worlds, steps: int, editor: bool) -> dict:
    """`fly_loop` with the C runtime's lae_step choosing every drone's action."""
    b, n = worlds.obs.shape[:2]
    states = lib.new_states(b * n, editor=editor)
    return fly_loop(env_config, lambda obs: lib.step_many(states, obs), worlds, steps)


def fly_jax_loop(env_config, bundle: ModelBundle, worlds, steps: int, editor: bool) -> dict:
    """`fly_loop` with the JAX policy: the control that shows how far two float32 programs
    of the same model part when only their compilation differs (loop vs scan)."""
    b, n = worlds.obs.shape[:2]
    cfg = lae_editor.EditorConfig(**{**bundle.editor.to_dict(), "enabled": editor})
    fwd = jax.jit(lambda st, o: lae_editor.lae_forward(bundle.actor, bundle.editor_params, st,
                                                      o, cfg))
    holder = [lae_editor.init_state((b * n,), cfg)]

    def act(obs):
        holder[0], a, ex = fwd(holder[0], jnp.asarray(obs))
        return a, np.asarray(ex["flagged"]).astype(np.uint32) | \
            np.asarray(ex["edited"]).astype(np.uint32) << 1

    return fly_loop(env_config, act, worlds, steps)


def fly_jax(env_config, bundle: ModelBundle, worlds, steps: int, editor: bool) -> dict:
    """The same with the JAX policy (`rollout`, one jitted scan)."""
    b, n = worlds.obs.shape[:2]
    if editor:
        act_fn = act_fns.edited(bundle.editor, extras=True)
        carry = act_fns.edited_carry(bundle.actor, bundle.editor_params, bundle.editor, (b, n))
    else:
        act_fn, carry = act_fns.base(), bundle.actor
    res = rollout(env_config, act_fn, carry, worlds, steps, record=True)
    out = {"pos": np.asarray(res.trace["pos"]),
           "metrics": {k: np.asarray(v) for k, v in res.metrics.items()}}
    if editor:
        ex = res.trace["extras"]
        out["flags"] = (np.asarray(ex["flagged"]).astype(np.uint32)
                        | np.asarray(ex["edited"]).astype(np.uint32) << 1)
    return out


def _divergence(pos_a, pos_b, tol_m):
    """(T, B) largest position gap per step and config; first step above tol_m (or None)."""
    gap = np.abs(pos_a - pos_b).max(axis=(2, 3))
    parted = gap > tol_m
    return gap, [int(np.argmax(parted[:, i])) if parted[:, i].any() else None
                 for i in range(gap.shape[1])]


def compare_closed_loop(env_config, bundle: ModelBundle, lib: LaeLib, seeds, steps: int,
                        editor: bool, tol_m: float = 1e-3, control: bool = False) -> dict:
    """Per-configuration comparison of C-driven and JAX-driven flights of the worlds `seeds`."""
    worlds = make_worlds(env_config, np.asarray(seeds))
    c = fly_c(env_config, lib, worlds, steps, editor)
    j = fly_jax(env_config, bundle, worlds, steps, editor)
    coll_c = c["metrics"]["collisions"].sum(-1)
    coll_j = j["metrics"]["collisions"].sum(-1)
    gap, diverge = _divergence(c["pos"], j["pos"], tol_m)
    configs = [{"seed": int(s), "collisions_c": int(coll_c[i]), "collisions_jax": int(coll_j[i]),
                "agree": bool(coll_c[i] == coll_j[i]), "diverged_at_step": diverge[i],
                "max_pos_gap_m": float(gap[:, i].max())} for i, s in enumerate(seeds)]
    out = {"editor": editor, "steps": steps, "configs": configs,
           "agree": sum(x["agree"] for x in configs), "n": len(configs),
           "diverged": sum(x["diverged_at_step"] is not None for x in configs),
           "total_collisions_c": int(coll_c.sum()), "total_collisions_jax": int(coll_j.sum())}
    if control:
        k = fly_jax_loop(env_config, bundle, worlds, steps, editor)
        _, div_k = _divergence(k["pos"], j["pos"], tol_m)
        coll_k = k["metrics"]["collisions"].sum(-1)
        for i, x in enumerate(configs):
            x["control_jax_loop_diverged_at_step"] = div_k[i]
            x["control_jax_loop_collisions"] = int(coll_k[i])
        out["control_jax_loop_agree"] = int((coll_k == coll_j).sum())
        out["control_jax_loop_diverged"] = sum(d is not None for d in div_k)
    if editor:
        out["edited_fraction_c"] = float((c["flags"] & 2).astype(bool).mean())
        out["edited_fraction_jax"] = float((j["flags"] & 2).astype(bool).mean())
    return out
