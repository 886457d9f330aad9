"""`lae table1`: the paper's Table I (Sec. V-C): every edit strategy on the same configurations,
one base run, our numbers beside the paper's; and a row past the paper, `gain`: the GRU LCWM's
edit at the gain the outcome-trained head chooses (the pipeline's stage 3, `lae fit-gain`,
fitted on the lcwm_gru row's editor; `--gain_configs`, `--gain.*`, `--gain_fit.*` set it).

    lae table1 --out DIR                  # the shipped 2,600 evaluation configurations
    lae table1 --configs VAL.json --out DIR --limit 500

A Table I run is the `strategy` sweep of `experiments.sweep` (one base run; per strategy, its editor
fitted once on the collection and cached under DIR/editors/, DIR/datasets/; evaluated paired
with the base run), on the settings of the shipped editor (site, H, n, m, threshold, gain and
its collection's size: `shipped_pipeline`) so that only the rewrite of a flagged latent
differs between rows (`lae_jax.strategies`): the classifier of every row is fitted on the same
data with the same seed, hence the same (the gain row's is the lcwm_gru row's). The
strategies' hyper-parameters are `lae_jax.strategies.StrategySettings`' defaults, chosen on
the validation configurations (docs/table1.md); `--strategies.sae.scale 2` overrides one.

DIR/table1.json: the rows keyed by the stable names of `ROWS` (total_collisions,
zero_collision_trajectories, success_rate, edit_rate, reduction with its 95% CI, fit and
evaluation seconds, the paper's figures: None for the gain row); DIR/strategies.json the
sweep's full rows (per scenario, first edits, the paired test against lcwm_gru);
DIR/table1.png the figure.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from experiments import figures, paper
from experiments.pipeline import PipelineConfig
from experiments.sweep import run_sweep
from experiments.sweep_params import GAIN_ROW, STRATEGY_ROWS, TABLE1_PAPER
from lae_jax.assets import shipped
from lae_jax.loading import load
from loops.collect import CollectConfig

ROWS = ("base",) + STRATEGY_ROWS + (GAIN_ROW,)
PAPER = {"base": paper.triple(paper.PAPER["base"]), **TABLE1_PAPER}


def shipped_pipeline(editor_dir=None, policy_dir=None) -> PipelineConfig:
    """The PipelineConfig that refits the shipped editor, or the editor `editor_dir` of policy
    `policy_dir` (loaded and checked against it, `lae_jax.loading`): `lae pipeline` settings
    as recorded in its manifest: site, threshold, gain, H, n, m, safe fraction, collection
    size."""
    run = load(policy_dir, editor_dir, with_configs=False)
    ecfg, manifest = run.editor_cfg, run.editor_manifest
    ds = manifest["config"]["dataset"]
    return PipelineConfig(collect_configs=int(ds["configs"]), editing=ecfg,
                          collect=CollectConfig(horizon_h=int(ds["horizon_h"]),
                                                history_n=int(ds["history_n"]),
                                                lookahead_m=int(ds["lookahead_m"]),
                                                safe_fraction=float(ds["safe_fraction"])))


def run_table1(out_dir, configs_file=None, *, limit: int | None = None, policy_dir=None,
               pipeline: PipelineConfig | None = None, progress: bool = True) -> dict:
    """Fit what is not fitted, evaluate every strategy, write table1.json / table1.png.
    `pipeline` (default `shipped_pipeline()`): the settings every row shares."""
    t0 = time.perf_counter()
    configs_file = shipped("eval_configs") if configs_file is None else configs_file
    pipeline = shipped_pipeline() if pipeline is None else pipeline
    sw = run_sweep("strategy", list(ROWS[1:]), configs_file, out_dir,
                   policy_dir=policy_dir, pipeline=pipeline, reference="lcwm_gru", limit=limit,
                   progress=progress, name="strategies",
                   warn_unless_validation=False)
    n = sw["configs"]
    rows = {"base": {"total_collisions": sw["base"]["total_collisions"],
                     "zero_collision_trajectories": sw["base"]["zero_collision_trajectories"],
                     "success_rate": sw["base"]["success_rate"], "edit_rate": 0.0,
                     "reduction_pct": 0.0, "reduction_ci95": [0.0, 0.0],
                     "fit_seconds": 0.0, "eval_seconds": sw["base_seconds"]}}
    keep = ("total_collisions", "zero_collision_trajectories", "success_rate", "edit_rate",
            "reduction_pct", "reduction_ci95", "fit_seconds", "eval_seconds", "vs_reference",
            "fit")
    for r in sw["rows"]:
        rows[r["value"]] = {k: r[k] for k in keep if k in r}
        rows[r["value"]]["paper"] = None  # past the paper (the gain row) unless set below
    for name, (coll, zero, succ) in PAPER.items():
        rows[name]["paper"] = {"total_collisions": coll, "zero_collision_trajectories": zero,
                               "success_rate": succ,
                               "reduction_pct": 100.0 * (1 - coll / paper.BASE_COLLISIONS)}
    result = {"configs": n, "configs_file": sw["configs_file"],
              "seed_range_name": sw["seed_range_name"], "pipeline": sw["pipeline"],
              "rows": {k: rows[k] for k in ROWS}, "paper_configs": paper.CONFIGS,
              "seconds_total": round(time.perf_counter() - t0, 1)}
    out = Path(out_dir)
    (out / "table1.json").write_text(json.dumps(result, indent=1) + "\n")
    figures.table1_figure(result, out / "table1.png")
    return result


def format_table1(r: dict) -> str:
    """The printed table (every number from `run_table1`'s JSON)."""
    w = max(20, *(len(paper.label(name)) for name in r["rows"]))
    lines = [f"Table I on {r['configs']:,} {r['seed_range_name']} configurations (paper: "
             f"{r['paper_configs']:,}, its own policy)",
             f"{'strategy':<{w}} {'collisions':>10} {'fewer %':>8} {'zero-coll':>9} "
             f"{'success':>7} {'edit %':>6} {'fit s':>6} {'eval s':>6} | {'paper coll.':>11} "
             f"{'fewer %':>8} {'zero':>6} {'succ.':>5}"]
    for name, row in r["rows"].items():
        p = row["paper"]
        red = "-" if row["reduction_pct"] is None else f"{row['reduction_pct']:.1f}"
        theirs = ("(not in the paper)" if p is None else
                  f"{p['total_collisions']:>11,} {p['reduction_pct']:>8.1f} "
                  f"{p['zero_collision_trajectories']:>6,} {p['success_rate']:>5.2f}")
        lines.append(
            f"{paper.label(name):<{w}} {row['total_collisions']:>10,} {red:>8} "
            f"{row['zero_collision_trajectories']:>9,} {row['success_rate']:>7.3f} "
            f"{100 * row['edit_rate']:>6.2f} {row['fit_seconds']:>6.0f} "
            f"{row['eval_seconds']:>6.0f} | {theirs}")
    lines.append(f"({r['seconds_total']:.0f} s in all)")
    return "\n".join(lines)
