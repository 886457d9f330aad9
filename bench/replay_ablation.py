"""Ablation of the collision replay curriculum at equal agent-steps.

    .venv/bin/python bench/replay_ablation.py --main runs/policy_main --chunks 75 \
        --out runs/ablation_noreplay [--eval-configs 500]

Trains the main run's exact config with `replay.enabled = false` up to `--chunks` chunks (same
seed, same learning-rate schedule). The two runs are bitwise identical until the replay starts
(`replay.start_fraction`), so the ablation branches from the main run's checkpoint `--branch`
(before that point) instead of repeating those chunks. It then evaluates both policies at
chunk `--chunks` (the main run's checkpoint there) deterministically on validation seeds from the
reserved top of POLICY_TRAIN (not POLICY_EVAL). Prints one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np

from lae_jax.artifacts import read_manifest, write_manifest
from train import checkpoint as ck
from train import ppo
from train.config import TrainConfig
from train.eval_policy import evaluate_policy
from train.loop import train

KEYS = ("success_rate", "collision_rate", "collisions_per_episode",
        "fraction_configs_with_collision", "mean_final_distance")


def actor_at(run_dir: Path, cfg: TrainConfig, chunk: int):
    path = Path(run_dir) / ck.CKPT_DIR / f"chunk_{chunk:06d}"
    ts, _ = ck.restore(path, ppo.init_train_state(cfg), cfg.to_dict())
    return ts.params["actor"]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--main", type=Path, required=True, help="run directory with replay on")
    p.add_argument("--chunks", type=int, required=True, help="a checkpointed chunk of --main")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--branch", type=int, default=0,
                   help="checkpointed chunk of --main, before the replay starts, to branch from")
    p.add_argument("--eval-configs", type=int, default=500)
    a = p.parse_args()
    cfg = TrainConfig.from_file(a.main / "config.json")
    off = dataclasses.replace(cfg, replay=dataclasses.replace(cfg.replay, enabled=False))
    if a.branch * cfg.steps_per_chunk >= cfg.replay.start_fraction * cfg.total_agent_steps:
        raise SystemExit("--branch must lie before the replay starts")
    if not ck.checkpoint_dirs(a.out) and a.branch > 0:
        src = a.main / ck.CKPT_DIR / f"chunk_{a.branch:06d}"
        dst = a.out / ck.CKPT_DIR / src.name
        shutil.copytree(src, dst)
        m = read_manifest(dst)  # same arrays; only the config differs from here on
        write_manifest(dst, ck.KIND, off.to_dict(), m["metrics"], {"chunk": a.branch,
                       "branched_from": str(src)})
        rows = (a.main / "metrics.jsonl").read_text().splitlines()[: a.branch]
        (a.out / "metrics.jsonl").write_text("".join(r + "\n" for r in rows))
        (a.out / "config.json").write_text(off.to_json() + "\n")
    if not ck.checkpoint_dirs(a.out):
        train(off, a.out, progress=False, stop_after=a.chunks)
    elif int(ck.checkpoint_dirs(a.out)[-1].name.split("_")[1]) < a.chunks:
        train(off, a.out, resume=True, progress=False, stop_after=a.chunks)
    seeds = cfg.validation_seed_start + 1000 + np.arange(a.eval_configs)
    out = {"chunk": a.chunks, "agent_steps": a.chunks * cfg.steps_per_chunk,
           "eval_configs": a.eval_configs, "eval_seeds": f"{seeds[0]}..{seeds[-1]}"}
    for name, run, c in (("replay", a.main, cfg), ("no_replay", a.out, off)):
        m = evaluate_policy(actor_at(run, c, a.chunks), c.env, seeds, c.policy)
        out[name] = {k: m[k] for k in KEYS}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
