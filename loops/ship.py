"""Copy a finished policy run into the package as the shipped default (lae_jax/assets/policy).

    lae ship-policy runs/policy_main/selected [--eval-json eval.json]

Copies params/, metrics.jsonl, learning_curve.png, config.json (and selection.png from a `lae
pick-checkpoint` output), and writes a fresh manifest (kind "policy") that keeps the training run's
metrics, git commit and time, the checkpoint selection when there was one, plus the held-out
evaluation (`lae eval-policy --json` output) when given.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from lae_jax.assets import shipped
from lae_jax.errors import ArtifactError
from lae_jax.run_artifact import PARAMS_DIR, read_manifest, write_manifest


def ship_policy(run_dir, dest=None, eval_metrics: dict | None = None,
                extra: dict | None = None) -> dict:
    """Copy `run_dir` to `dest` (default: the shipped policy); returns the new manifest."""
    run_dir = Path(run_dir)
    dest = Path(dest) if dest is not None else shipped("policy")
    src = read_manifest(run_dir)
    if src["kind"] != "policy":
        raise ArtifactError(f"{run_dir}: not a finished policy run (kind {src['kind']!r})")
    if "network" in src["config"]:
        raise ArtifactError(f"{run_dir}: a {src['config']['network'].get('name')!r} policy; "
                            "only the attention network ships (the demo and the C runtime run "
                            "it): pass this run with --policy instead")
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
    for k in ("selected_from", "selected_chunk", "selection", "run_wall_s"):  # pick-checkpoint
        if k in src:
            info[k] = src[k]
    if eval_metrics is not None:
        info["eval"] = eval_metrics
    info.update(extra or {})
    return write_manifest(dest, "policy", src["config"], src["metrics"], info)
