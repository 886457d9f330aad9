"""Copy a finished policy run into the package as the shipped default (lae_jax/assets/policy).

    python -m train.ship runs/policy_main [--eval-json eval.json]

Copies params/, metrics.jsonl, learning_curve.png, config.json (and selection.png from a `lae
select-policy` output), and writes a fresh manifest (kind "policy") that keeps the training run's
metrics, git commit and time, the checkpoint selection when there was one, plus the held-out
evaluation (`lae eval-policy --json` output) when given.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from lae_jax.artifacts import PARAMS_DIR, read_manifest, write_manifest
from train.cli import SHIPPED_POLICY


def ship_policy(run_dir, dest=SHIPPED_POLICY, eval_metrics: dict | None = None,
                extra: dict | None = None) -> dict:
    run_dir, dest = Path(run_dir), Path(dest)
    src = read_manifest(run_dir)
    if src["kind"] != "policy":
        raise ValueError(f"{run_dir}: not a finished policy run (kind {src['kind']!r})")
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    shutil.copytree(run_dir / PARAMS_DIR, dest / PARAMS_DIR)
    for name in ("metrics.jsonl", "learning_curve.png", "config.json", "selection.png"):
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, dest / name)
    info = {
        "training_run": str(run_dir),
        "training_git_commit": src.get("git_commit"),
        "training_created": src.get("created"),
        "agent_steps": src.get("agent_steps"),
        "training_wall_s": src.get("training_wall_s"),
    }
    for k in ("selected_from", "selected_chunk", "selection", "run_wall_s"):  # select-policy
        if k in src:
            info[k] = src[k]
    if eval_metrics is not None:
        info["eval"] = eval_metrics
    info.update(extra or {})
    return write_manifest(dest, "policy", src["config"], src["metrics"], info)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m train.ship")
    p.add_argument("run_dir", type=Path)
    p.add_argument("--eval-json", type=Path, help="output of `lae eval-policy --json`")
    p.add_argument("--extra-json", type=Path, help="more manifest fields (e.g. the ablation)")
    p.add_argument("--dest", type=Path, default=SHIPPED_POLICY)
    a = p.parse_args(argv)
    ev = json.loads(a.eval_json.read_text()) if a.eval_json else None
    extra = json.loads(a.extra_json.read_text()) if a.extra_json else None
    m = ship_policy(a.run_dir, a.dest, ev, extra)
    print(f"shipped {a.run_dir} -> {a.dest} (params {m['params_fingerprint'][:12]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
