"""Study (docs/lae-diagnosis.md section 7): would the gain head choose better if it saw more
than the latents? Flies the gain head's outcomes (`loops.outcomes`, the shipped settings: 500
collection configurations, each gain held 1 s) recording beside each sample the drone's
observation and its whole Z1 and Z2, then fits the head on each input set at two widths and
reports the held-out objective of its choice as a share of the oracle's room over the paper's
gain 1 (0: no better than gain 1; 1: the oracle's choice on every held-out sample).

    python -m experiments.gain_inputs --out inputs.json [--configs 500] [--hidden 16,64,256]

Input sets: the head's own (the n flagged latents and the LCWM's step), plus the observation
(40 values), the whole Z1 or Z2 (30), and "foresight" (per neighbour the closest approach and
its time under constant relative velocity over 1 s, the distance and the closing speed; the
column SDF, its rate along the velocity and its extrapolation 0.3 s and 1 s ahead; speed,
altitude): what a reactive chooser could know of the next second from what the drone sees;
and "world", which no drone sees: every other drone's position, velocity and goal relative to
it (nearest first) and the four nearest columns, the present state the search flies from.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from envs.runner import rollout
from lae_jax import act_fns, gain_editor, lcwm, strategies
from lae_jax import editor as lae_editor
from lae_jax.files import write_atomic
from lae_jax.gain_editor import GAINS, GainConfig
from lae_jax.loading import load
from lae_jax.seeds import LATENT_COLLECT
from loops import batch_run
from loops.collect import split_by_seed
from loops.fit import FitConfig, fit_loop
from loops.fit_gain import choice_objective, soft_loss, utilities
from loops.outcomes import flown_ahead, with_gain

FIELDS = ("buffer", "z", "obs", "z1", "z2", "outcome")


@dataclasses.dataclass(frozen=True)
class _Outcomes:
    """`loops.outcomes`' samples, with the drone's observation, Z1 and Z2 beside them."""

    env_cfg: object
    editor_cfg: object
    cfg: GainConfig

    def __call__(self, actor, eparams, worlds):
        env_cfg, editor_cfg, cfg = self.env_cfg, self.editor_cfg, self.cfg
        act = act_fns.edited(editor_cfg, ("z",))
        gains = jnp.asarray(GAINS, jnp.float32)
        sl = editor_cfg.edit_slice

        def step(carry, obs, gain):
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
            sample = {"edited": x["edited"], "buffer": now.buffer, "z": x["z"][..., sl],
                      "obs": world.obs, "z1": x["z1"], "z2": x["z2"],
                      "pos": world.pipeline_state.pos, "vel": world.pipeline_state.vel,
                      "goal": world.pipeline_state.goal,
                      "columns": world.pipeline_state.obstacles,
                      "outcome": jnp.moveaxis(score(gains), 0, -1)}
            res = rollout(env_cfg, act, carry, world, cfg.every, record=True)
            return (res.carry, res.state), sample

        _, s = jax.lax.scan(segment, (carry, worlds), None,
                            length=env_cfg.episode_steps // cfg.every)
        return jax.tree_util.tree_map(lambda v: jnp.swapaxes(v, 0, 1), s)


def foresight(obs: np.ndarray) -> np.ndarray:
    """obs (P, 40) -> (P, 14): what constant velocities say of the next second."""
    out = []
    for k in range(2):  # the two neighbour slots: p_j - p_i, v_j - v_i
        p, v = obs[:, 19 + 6 * k:22 + 6 * k], obs[:, 22 + 6 * k:25 + 6 * k]
        t = np.clip(-(p * v).sum(1) / ((v * v).sum(1) + 1e-9), 0.0, 1.0)
        dist = np.linalg.norm(p, axis=1)
        out += [np.linalg.norm(p + v * t[:, None], axis=1), t, dist,
                (p * v).sum(1) / np.maximum(dist, 1e-6)]
    g = obs[:, 31:40].reshape(-1, 3, 3)  # SDF at (dx_a, dy_b), d in (-0.1, 0, 0.1) m
    s0 = g[:, 1, 1]
    rate = ((g[:, 2, 1] - g[:, 0, 1]) / 0.2 * obs[:, 3]
            + (g[:, 1, 2] - g[:, 1, 0]) / 0.2 * obs[:, 4])
    out += [s0, rate, s0 + 0.3 * rate, s0 + rate, np.linalg.norm(obs[:, 3:6], axis=1),
            obs[:, 18]]
    return np.stack(out, 1).astype(np.float32)


def world_state(d: dict) -> np.ndarray:
    """Per sample (P,): the edited drone's view of the whole world, (P, 81): the others'
    positions, velocities and goals relative to it, nearest first (7 x 9), its goal and
    velocity (6), the four nearest column axes and their distances (12); clipped to +-20."""
    n, me = d["drone"], np.arange(len(d["drone"]))
    p0, v0 = d["pos"][me, n], d["vel"][me, n]
    rel_p, rel_v = d["pos"] - p0[:, None], d["vel"] - v0[:, None]
    dist = np.linalg.norm(rel_p, axis=-1)
    dist[me, n] = np.inf
    order = np.argsort(dist, axis=1)[:, :-1, None]
    take = lambda a: np.take_along_axis(a, order, axis=1).reshape(len(n), -1)  # noqa: E731
    col = d["columns"] - p0[:, None, :2]
    cd = np.linalg.norm(col, axis=-1)
    near = np.argsort(cd, axis=1)[:, :4]
    out = np.concatenate([take(rel_p), take(rel_v), take(d["goal"] - d["pos"]),
                          d["goal"][me, n] - p0, v0,
                          np.take_along_axis(col, near[..., None], 1).reshape(len(n), -1),
                          np.take_along_axis(cd, near, 1)], axis=1)
    return np.clip(out, -20.0, 20.0).astype(np.float32)


def input_sets(d: dict, lcwm_params: dict) -> dict[str, np.ndarray]:
    buffer = jnp.asarray(d["buffer"])
    target = jax.jit(lcwm.predict)(lcwm_params, buffer)
    own = np.asarray(gain_editor.features(buffer, jnp.asarray(d["z"]), target))
    obs, fore = d["obs"], foresight(d["obs"])
    cat = lambda *a: np.concatenate(a, axis=1).astype(np.float32)  # noqa: E731
    return {"head": own, "head+obs": cat(own, obs), "head+z1": cat(own, d["z1"]),
            "head+z2": cat(own, d["z2"]), "head+foresight": cat(own, fore),
            "head+obs+foresight": cat(own, obs, fore), "head+world": cat(own, world_state(d)),
            "head+obs+world": cat(own, obs, world_state(d))}


def fit_choice(x: np.ndarray, u: np.ndarray, val: np.ndarray, hidden: int,
               fit: FitConfig) -> dict:
    """The gain head's fit (`loops.fit_gain`'s loss, init and loop) on inputs x."""
    f = x.shape[1]
    w0 = jax.random.normal(jax.random.PRNGKey(fit.seed), (f, hidden)) * jnp.sqrt(1.0 / f)
    head = {"h0": {"kernel": w0, "bias": jnp.zeros((hidden,))},
            "h1": {"kernel": jnp.zeros((hidden, len(GAINS))),
                   "bias": jnp.zeros((len(GAINS),)).at[gain_editor.GAIN_ONE].set(
                       gain_editor.INIT_BIAS)}}
    frozen = {"mean": jnp.asarray(x[~val].mean(0)), "std": jnp.asarray(x[~val].std(0) + 1e-6)}
    xv, uv = jnp.asarray(x[val]), jnp.asarray(u[val])

    def loss_fn(h, key, idx, xt, ut):
        del key
        return soft_loss({**frozen, "head": h}, xt[idx], ut[idx], 0.0, True), h

    opt = optax.adam(fit.lr)
    head, rep = fit_loop(loss_fn, head, opt.init(head), opt,
                         (jnp.asarray(x[~val]), jnp.asarray(u[~val])), int((~val).sum()),
                         jax.jit(lambda h: soft_loss({**frozen, "head": h}, xv, uv, 0.0)),
                         fit, "fit", False)
    c = choice_objective({**frozen, "head": head}, xv, uv, 0.0)
    room = c["oracle_objective"] - c["paper_objective"]
    return {"inputs": f, **c, "share_of_oracle": (c["objective"] - c["paper_objective"]) / room,
            "best_epoch": rep["best_epoch"]}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--configs", type=int, default=500)
    ap.add_argument("--hidden", default="16,64,256")
    args = ap.parse_args(argv)
    t0 = time.time()
    run = load(None, None, with_configs=False)
    editor = strategies.paper_editor(run.editor_params)
    seeds = np.arange(LATENT_COLLECT[0], LATENT_COLLECT[0] + args.configs, dtype=np.int64)
    rows: list[dict] = []

    def consume(o, own, _index):
        w, s, n = np.nonzero(o["edited"])
        rows.append({"seed": np.asarray(own, np.int64)[w], "drone": n,
                     **{k: o[k][w, s, n] for k in FIELDS},
                     **{k: o[k][w, s] for k in ("pos", "vel", "goal", "columns")}})

    batch_run.run_seeds(_Outcomes(run.env_cfg, run.editor_cfg, GainConfig()),
                        (run.actor, editor), run.env_cfg, seeds, batch=100, desc="outcomes",
                        consume=consume)
    d = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
    u = utilities(d["outcome"].astype(np.float32), GainConfig()).astype(np.float32)
    val = split_by_seed(d["seed"], 10)
    fit = FitConfig(lr=3e-3, batch_size=512, max_epochs=200, patience=20)
    results = []
    for name, x in input_sets(d, editor["lcwm"]).items():
        for hidden in (int(h) for h in args.hidden.split(",")):
            r = {"set": name, "hidden": hidden, **fit_choice(x, u, val, hidden, fit)}
            print(f"{name:20s} hidden {hidden:3d} inputs {r['inputs']:3d}: objective "
                  f"{r['objective']:+.4f} (gain 1 {r['paper_objective']:+.4f}, oracle "
                  f"{r['oracle_objective']:+.4f}), share of the oracle's room "
                  f"{r['share_of_oracle']:.3f}", flush=True)
            results.append(r)
    doc = {"configs": args.configs, "seed_start": int(seeds[0]), "samples": int(len(u)),
           "held_out": int(val.sum()), "results": results, "seconds": time.time() - t0}
    write_atomic(args.out, json.dumps(doc, indent=1))
    return doc


if __name__ == "__main__":
    main()
