"""How many drone-steps Algorithm 1 edits at each step of an LAE run, and what that means for
the rewrite that runs on the edited rows alone (`lae_jax.editor.rewrite_edited`).

    python bench/edit_share.py [--configs FILE] [--worlds 256] [--json FILE]

Flies the first `--worlds` configurations of FILE (default: the shipped evaluation
configurations) with the shipped policy and editor for one episode, records which drones are
edited at each step, and prints the edited share per 100-step block and, for each capacity
(a share of the batch), the share of steps whose edits fit it and the rows the rewrite then
computes against a dense rewrite of every row. Choose a capacity on validation configurations
(`lae select-configs --seed_start 800000000 --count 300 --out VAL300.json`), never on the
evaluation ones. The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from envs import EnvConfig
from envs.runner import make_worlds, rollout
from lae_jax import act_fns
from lae_jax import editor as lae_editor
from lae_jax.errors import ArtifactError
from lae_jax.loading import load

SHARES = (1 / 32, 1 / 16, 1 / 8, 1 / 4, 1 / 2)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--configs", default=None, help="configuration file (default: shipped)")
    ap.add_argument("--worlds", type=int, default=256, help="configurations flown at once")
    ap.add_argument("--steps", type=int, default=None, help="policy steps (default: an episode)")
    ap.add_argument("--json", default=None, help="also write the JSON object to this file")
    args = ap.parse_args(argv)
    if args.worlds < 1 or (args.steps is not None and args.steps < 1):
        ap.error("--worlds and --steps must be >= 1")
    cfg = EnvConfig()
    steps = args.steps or cfg.episode_steps
    try:
        run = load(configs=args.configs, limit=args.worlds)
    except ArtifactError as e:  # a missing or damaged file: one line, exit 2
        ap.error(str(e))
    seeds = list(run.seeds)
    worlds = make_worlds(cfg, seeds)
    carry = act_fns.edited_carry(run.actor, run.editor_params, run.editor_cfg,
                                 (len(seeds), cfg.n_drones))
    res = rollout(cfg, act_fns.edited(run.editor_cfg, ("edited",)), carry, worlds, steps,
                  record=True)
    edited = np.asarray(res.trace["extras"]["edited"]).reshape(steps, -1)
    share = edited.mean(-1)
    rows = edited.shape[1]
    blocks = [round(float(share[i:i + 100].mean()), 4) for i in range(0, steps, 100)]
    caps = {}
    for s in SHARES:
        cap = max(1, int(rows * s))
        fits = edited.sum(-1) <= cap
        caps[f"{s:g}"] = {"steps_that_fit": round(float(fits.mean()), 4),
                          "rows_computed": round(float(np.where(fits, cap / rows, 1.0).mean()), 4)}
    shipped = lae_editor.edit_capacity(rows)
    print(f"{len(seeds)} configurations x {cfg.n_drones} drones, {steps} steps: "
          f"{share.mean():.1%} of drone-steps edited; the shipped capacity is {shipped} of "
          f"{rows} rows")
    print("edited share per 100 steps: " + " ".join(f"{b:.3f}" for b in blocks))
    print(f"{'capacity':>9} {'steps that fit':>15} {'rows computed':>14}")
    for k, v in caps.items():
        print(f"{k:>9} {v['steps_that_fit']:>15.3f} {v['rows_computed']:>14.3f}")
    result = {"benchmark": "edit_share", "configurations": len(seeds), "steps": steps,
              "rows": rows, "edited_share": round(float(share.mean()), 4),
              "shipped_capacity": shipped, "per_100_steps": blocks, "capacities": caps}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    from envs import numerics

    numerics.pin()  # the portable numerics, before the first JAX computation
    raise SystemExit(main())
