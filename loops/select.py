"""Pick the checkpoint of a run to ship by a large validation (model selection).

    lae pick-checkpoint runs/policy [--configs 1000] [--out runs/policy/selected] [--max-minutes M]

The 128-configuration validation logged during training moves by +-0.05 between neighbouring
checkpoints, so the last checkpoint is often not the best one. This evaluates every retained
checkpoint of a run (deterministic actions) on `--configs` worlds from the reserved validation
range at the top of POLICY_TRAIN (never a training world, and disjoint from POLICY_EVAL, the
held-out range that `lae eval-policy` reports on), and writes the one with the highest success
rate (ties: the later) to `--out` as a finished policy run: params/, manifest.json (with the
selection table), config.json, metrics.jsonl, learning_curve.png (the whole run, the selected
checkpoint marked) and selection.png. Each checkpoint is hover-trimmed first (`loops.trim`: its
resting offset from the goal, measured on the top `--trim-configs` worlds of the validation
range, is folded into its goal input) and scored trimmed; `--trim-configs 0` scores and ships
the checkpoints as trained. `--max-minutes M` leaves out the checkpoints written after
M minutes of training (their wall time from metrics.jsonl), so a run that overshoots a time
budget on a slow machine still ships a policy trained within it.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import jax
import numpy as np
from tqdm.auto import tqdm

from lae_jax.errors import ArtifactError
from lae_jax.figures_io import save_figure
from lae_jax.run_artifact import read_manifest, save_params, write_manifest
from loops import checkpoint as checkpoints
from loops import ppo
from loops import trim as _trim
from loops.config import TrainConfig
from loops.eval_policy import evaluate_policy
from loops.loop import read_rows

KEYS = ("success_rate", "reached_goal_rate", "collision_rate", "collisions_per_episode",
        "fraction_configs_with_collision", "mean_final_distance")


def checkpoint_wall_s(rows: list[dict], chunk: int) -> float | None:
    """Training wall time at the end of chunk `chunk` (a checkpoint's `chunk` counts the chunks
    done; the metrics row of the last of them has index chunk - 1)."""
    at = [r for r in rows if r["chunk"] == chunk - 1 and "wall_s" in r]
    return float(at[-1]["wall_s"]) if at else None


def select_checkpoint(run_dir, n_configs: int = 1000, out=None, progress: bool = True,
                      max_wall_s: float | None = None,
                      trim_configs: int = _trim.TRIM_CONFIGS, chunk: int | None = None) -> dict:
    """Evaluate the retained checkpoints of `run_dir` and write the best to `out` (default
    `run_dir/selected`). Returns the new manifest. `max_wall_s`: consider only checkpoints
    written within this much training wall time (a time budget for the shipped policy).
    `trim_configs`: worlds (the top of the validation range) on which each checkpoint's hover
    offset is measured and trimmed before it is scored; 0 = no trim. `chunk`: only the checkpoint
    of that chunk (a policy of a chosen strength rather than the best), scored the same way."""
    run_dir = Path(run_dir)
    out = Path(out) if out is not None else run_dir / "selected"
    cfg = TrainConfig.from_file(run_dir / "config.json")
    if not 1 <= n_configs <= cfg.validation_seeds:
        raise ArtifactError(f"--configs must lie in [1, {cfg.validation_seeds}] (the reserved "
                            f"validation range), got {n_configs}")
    if not 0 <= trim_configs <= cfg.validation_seeds - n_configs:
        raise ArtifactError(f"--trim-configs must lie in [0, {cfg.validation_seeds - n_configs}] "
                            f"(the validation range less the --configs scored), got {trim_configs}")
    ckpts = checkpoints.checkpoint_dirs(run_dir)
    if not ckpts:
        raise ArtifactError(f"{run_dir}: no complete checkpoint to select from")
    if out.resolve() == run_dir.resolve() or out.resolve() in ckpts[0].resolve().parents:
        raise ArtifactError(f"--out {out}: must not be the run directory itself")
    rows = read_rows(run_dir / "metrics.jsonl", upto_chunk=10**9)  # every row
    if max_wall_s is not None:
        if not max_wall_s > 0:
            raise ArtifactError(f"max_wall_s must be > 0, got {max_wall_s}")
        timed = {p: checkpoint_wall_s(rows, int(p.name.split("_")[1])) for p in ckpts}
        if any(w is None for w in timed.values()):
            raise ArtifactError(f"{run_dir}/metrics.jsonl: no wall time for checkpoint(s) "
                                f"{[p.name for p, w in timed.items() if w is None]}, so a time "
                                f"budget cannot be applied")
        within = [p for p in ckpts if timed[p] <= max_wall_s]
        if not within:
            raise ArtifactError(f"{run_dir}: no retained checkpoint within {max_wall_s:.0f} s of "
                                f"training (the earliest, {ckpts[0].name}, came at "
                                f"{timed[ckpts[0]]:.0f} s)")
        ckpts = within
    if chunk is not None:
        chosen = [p for p in ckpts if int(p.name.split("_")[1]) == chunk]
        if not chosen:
            raise ArtifactError(f"{run_dir}: no retained checkpoint of chunk {chunk} (retained: "
                                f"{', '.join(str(int(p.name.split('_')[1])) for p in ckpts)})")
        ckpts = chosen
    seeds = cfg.validation_seed_start + np.arange(n_configs)
    trim_seeds = (_trim.trim_seeds(cfg.validation_seed_start, cfg.validation_seeds, trim_configs)
                  if trim_configs else None)
    like = ppo.init_train_state(cfg)
    table, best, best_state, best_trim = [], None, None, None
    t0 = time.perf_counter()
    for path in tqdm(ckpts, desc="checkpoints", disable=not progress, dynamic_ncols=True):
        ts, host = checkpoints.restore(path, like, cfg.to_dict())
        deploy = jax.device_get(ts.params)
        trim_info = None
        if trim_seeds is not None:
            deploy, trim_info = _trim.trim(deploy, cfg.env, trim_seeds, cfg.policy)
        m = evaluate_policy(deploy["actor"], cfg.env, seeds, cfg.policy)
        row = {"chunk": int(host["chunk"]),
               "agent_steps": int(host["chunk"]) * cfg.steps_per_chunk,
               **{k: float(m[k]) for k in KEYS}}
        if trim_info is not None:
            row["trim_offset"] = trim_info["offset"]
        table.append(row)
        if best is None or row["success_rate"] >= best["success_rate"]:
            best, best_state, best_trim = row, deploy, trim_info
    seconds = time.perf_counter() - t0

    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    save_params(out, best_state)
    for name in ("config.json", "metrics.jsonl"):
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, out / name)
    at = [r for r in rows if r["chunk"] == best["chunk"] - 1]
    metrics = dict(at[-1]) if at else {}
    run_manifest = read_manifest(run_dir) if (run_dir / "manifest.json").is_file() else {}
    for k in ("time_to_val_success_0.8_s", "agent_steps_to_val_success_0.8",
              "median_steps_per_s"):
        if k in run_manifest.get("metrics", {}):
            metrics[k] = run_manifest["metrics"][k]
    metrics.update({f"selection_{k}": best[k] for k in KEYS})
    extra = {
        "agent_steps": best["agent_steps"],
        "training_wall_s": metrics.get("wall_s"),
        "run_wall_s": rows[-1]["wall_s"] if rows else None,
        "selected_from": str(run_dir),
        "selected_chunk": best["chunk"],
        "trim": best_trim,
        "selection": {"configs": n_configs, "seed_start": int(seeds[0]),
                      "max_wall_s": max_wall_s, "trim_configs": trim_configs,
                      "chunk": chunk,
                      "metric": "success_rate", "seconds": round(seconds, 1),
                      "candidates": table},
    }
    manifest = write_manifest(out, "policy", cfg.to_dict(), metrics, extra)
    _figures(out, table, best, n_configs, trimmed=trim_configs > 0)
    return manifest


def _figures(out: Path, table: list[dict], best: dict, n_configs: int,
             trimmed: bool) -> None:
    """selection.png (the candidates) and learning_curve.png (the selected one marked). A
    figure never loses the selection: failures are printed."""
    try:
        from matplotlib.figure import Figure

        x = [r["agent_steps"] / 1e6 for r in table]
        fig = Figure(figsize=(6.4, 3.6), layout="constrained")
        ax = fig.add_subplot()
        ax.plot(x, [r["success_rate"] for r in table], "o-", label="success rate")
        ax.plot(x, [r["collision_rate"] for r in table], "s-", label="collision rate / drone")
        ax.plot(x, [r["reached_goal_rate"] for r in table], "^-", label="goal reached")
        ax.axvline(best["agent_steps"] / 1e6, color="k", lw=0.8, ls="--")
        ax.set_xlabel("agent-steps (M)")
        how = ", each hover-trimmed" if trimmed else ""
        ax.set_title(f"checkpoint selection: {len(table)} checkpoints{how}, "
                     f"{n_configs} validation configurations", fontsize=9)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        save_figure(fig, out / "selection.png", dpi=110)
        if (out / "metrics.jsonl").is_file():
            from loops.curves import plot_learning_curve

            plot_learning_curve(out / "metrics.jsonl", out / "learning_curve.png",
                                mark_steps=best["agent_steps"])
    except Exception as e:  # noqa: BLE001 - a figure must never lose a selection
        print(f"selection figures not drawn: {e}")
