"""Time the full LAE evaluation: N configurations, base and edited, one episode each.

    python bench/lae_eval.py [--configs 2600] [--steps 1500] [--batch 512]
                             [--policy DIR] [--editor DIR] [--seeds FILE]

Uses the shipped policy, editor and evaluation configurations when they exist (and belong
together), otherwise a randomly initialised policy/editor on consecutive LAE_EVAL seeds. The
cost of an edited step depends on how many drones are edited (the rewrite runs on the edited
rows alone while they fit `lae_jax.editor.edit_capacity`), so random weights, which edit at
another rate, time the LAE run only roughly.

Reported: `seconds_total` (wall, with compilation), `seconds_base` / `seconds_edited` (the
runs, compilation excluded), `edit_overhead_ratio` = seconds_edited / seconds_base (simulator
included: the cost of LAE per evaluation step relative to the base policy's), and
`act_overhead_ratio`, the same for the networks alone (policy forward vs policy + Algorithm 1
on a batch of observations, no simulator). The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs import EnvConfig
from lae_jax import classifier as clf
from lae_jax import editor as lae_editor
from lae_jax import lcwm
from lae_jax import policy as lae_policy
from lae_jax.errors import ArtifactError
from lae_jax.loading import load
from lae_jax.seeds import LAE_EVAL
from loops import evaluate as evaluation
from loops import lae_runs


def _artifacts(args):
    """(actor, editor params, editor cfg, seeds or None, description): the given or shipped
    artifacts through the one loader, or seeded random stand-ins where nothing is shipped."""
    try:
        run = load(args.policy, args.editor, args.seeds)
        return (run.actor, run.editor_params, run.editor_cfg, list(run.seeds),
                {"policy": str(args.policy or "shipped"), "editor": str(args.editor or "shipped"),
                 "seeds": run.configs["path"]})
    except (ArtifactError, FileNotFoundError, ValueError) as e:
        if any(x is not None for x in (args.policy, args.editor, args.seeds)):
            raise
        why = type(e).__name__
    actor = lae_policy.init_policy(jax.random.PRNGKey(0))["actor"]
    ecfg = lae_editor.EditorConfig()
    eparams = {"classifier": clf.init_classifier(jax.random.PRNGKey(1)),
               "lcwm": lcwm.init_lcwm(jax.random.PRNGKey(2), "gru", ecfg.edit_dim)}
    return actor, eparams, ecfg, None, {"policy": f"random ({why}: no shipped artifacts)",
                                        "editor": "random"}


def act_overhead(actor, eparams, ecfg, worlds: int, n_drones: int, steps: int = 200) -> dict:
    """Seconds per step of the networks alone on (worlds, n_drones, 40) observations."""
    obs = jax.random.normal(jax.random.PRNGKey(5), (steps, worlds, n_drones, 40))

    @jax.jit
    def base(obs):
        return jax.lax.scan(lambda c, o: (c + lae_policy.forward(actor, o)[0].sum(), None),
                            jnp.float32(0), obs)[0]

    @jax.jit
    def edited(obs):
        def body(c, o):
            acc, st = c
            st, a, _ = lae_editor.lae_forward(actor, eparams, st, o, ecfg)
            return (acc + a.sum(), st), None

        return jax.lax.scan(body, (jnp.float32(0), lae_editor.init_state((worlds, n_drones), ecfg)),
                            obs)[0][0]

    out = {}
    for name, f in (("base", base), ("edited", edited)):
        jax.block_until_ready(f(obs))
        t = []
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(f(obs))
            t.append(time.perf_counter() - t0)
        out[name] = float(np.median(t)) / steps
    return {"act_ms_per_step_base": 1e3 * out["base"], "act_ms_per_step_edited":
            1e3 * out["edited"], "act_overhead_ratio": out["edited"] / out["base"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", type=int, default=2600)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--drones", type=int, default=8)
    ap.add_argument("--batch", type=int, default=lae_runs.DEFAULT_BATCH)
    ap.add_argument("--policy", type=Path, default=None)
    ap.add_argument("--editor", type=Path, default=None)
    ap.add_argument("--seeds", type=Path, default=None, help="evaluation-configuration file")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    if min(args.configs, args.steps, args.drones, args.batch) < 1:
        ap.error("--configs, --steps, --drones and --batch must be >= 1")
    t_all = time.perf_counter()
    try:
        actor, eparams, ecfg, seeds, src = _artifacts(args)
    except ArtifactError as e:  # a missing or damaged run directory or file: one line
        ap.error(str(e))
    if seeds is None or len(seeds) < args.configs:
        seeds = list(range(LAE_EVAL[0], LAE_EVAL[0] + args.configs))
        src["seeds"] = "consecutive LAE_EVAL seeds"
    seeds = seeds[: args.configs]
    env_cfg = EnvConfig(n_drones=args.drones, episode_steps=args.steps)
    rep = evaluation.evaluate_lae(actor, eparams, ecfg, env_cfg, seeds, batch=args.batch,
                          progress=not args.no_progress)
    seconds_total = time.perf_counter() - t_all
    t = rep.timing
    drone_steps = len(seeds) * args.steps * args.drones
    out = {
        "configs": len(seeds), "steps": args.steps, "n_drones": args.drones,
        "batch": t["chunk_size"], "devices": rep.devices,
        "backend": jax.default_backend(), "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "seconds_total": round(seconds_total, 2),
        "seconds_base": round(t["seconds_base"], 2),
        "seconds_edited": round(t["seconds_edited"], 2),
        "compile_s": round(t["compile_s"], 2),
        "edit_overhead_ratio": round(t["edit_overhead_ratio"], 3),
        "drone_steps_per_s_base": round(drone_steps / t["seconds_base"]),
        "drone_steps_per_s_edited": round(drone_steps / t["seconds_edited"]),
        "edit_rate": rep.edited["edit_rate"],
        "total_collisions": [rep.base["total_collisions"], rep.edited["total_collisions"]],
        "sources": src,
    }
    out.update({k: round(v, 4) for k, v in act_overhead(actor, eparams, ecfg, t["chunk_size"],
                                                         args.drones).items()})
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    from envs import numerics

    numerics.pin()  # the portable numerics, before the first JAX computation
    raise SystemExit(main())
