"""`lae sweep`: one setting of the editor varied over a list of values, every value evaluated
on the same configurations and compared, paired, with one base run and with a reference value
(the paper's ablations, Sec. V-D, and the diagnosis of docs/lae-diagnosis.md).

    lae sweep --param horizon --values 50,100,150,200,250,300 --configs VAL.json --out DIR

Two kinds of setting:
- evaluation settings (`threshold`, `gain`): the editor (`--editor`, default the shipped
  one) is evaluated once per value;
- fitted settings (`horizon` H, `lookahead` m, `history` n, `site`, `lcwm`, `collect_configs`,
  `strategy`: Table I's edit strategies by their stable names, `STRATEGY_ROWS`, and `gain`,
  the GRU LCWM with the pipeline's stage 3, the outcome-trained gain head on its edit):
  per value, latents are collected (`loops.collect`, cached under CACHE/datasets/, shared by
  the values that need the same collection) and the classifier and LCWM refitted
  (`experiments.pipeline.fit_editor`, cached under CACHE/editors/; the gain head by
  `experiments.gain.run_fit_gain` on that LCWM editor, cached beside it), the rest of the
  pipeline's settings as `PipelineConfig` (its flags, e.g. `--editor.site z1_all`). CACHE is
  `--cache` (default DIR).

What can be swept and each value's settings are `experiments.sweep_params`; the editors
fitted per value, kept and reused, `experiments.editor_cache`.

The configurations should be validation ones (`lae select-configs --seed_start 800000000`, the
LAE_VALIDATION range): choices are made there, never on the evaluation configurations.

Each row: the paper's three metrics, the edit rate, per-scenario and per-kind collisions, the
reduction against the base run with a 95% bootstrap CI over configurations
(`lae_jax.stats.reduction_ci`), the paired t-test against the reference value's run, the fit
and evaluation seconds, and the paper's figures for that value where the paper gives them.
DIR/sweep.json holds them, DIR/sweep.png draws them.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from envs import ConfigError
from experiments import figures, paper
from experiments.editor_cache import fitted_editor
from experiments.pipeline import PipelineConfig, gain_configs
from experiments.sweep_params import current_of, param_spec, settings_of
from lae_jax import networks, stats
from lae_jax.loading import load
from loops import evaluate as evaluation
from loops import lae_runs


def _row(value, report, ref_edited, fit_s: float, fit_metrics: dict | None,
         paper_row) -> dict:
    pc = report.per_config
    b, e = pc["base_collisions"], pc["edited_collisions"]
    n = report.configs
    red = stats.reduction_ci(b, e)
    row = {"value": value,
           "total_collisions": report.edited["total_collisions"],
           "reduction_pct": red["reduction_pct"], "reduction_ci95": red["ci95"],
           "zero_collision_trajectories": report.edited["zero_collision_trajectories"],
           "zero_collision_fraction": report.edited["zero_collision_trajectories"] / n,
           "success_rate": report.edited["success_rate"],
           "success_change_pct": (100.0 * (report.edited["success_rate"]
                                           / report.base["success_rate"] - 1.0)
                                  if report.base["success_rate"] else None),
           "drone_collisions": report.edited["drone_collisions"],
           "obstacle_collisions": report.edited["obstacle_collisions"],
           "edit_rate": report.edited["edit_rate"],
           "clean_drones_colliding": report.stats["clean_drones_colliding_edited"],
           "by_scenario": {k: {"reduction_pct": v["collision_reduction_pct"],
                               "drone_collisions": v["edited"]["drone_collisions"],
                               "obstacle_collisions": v["edited"]["obstacle_collisions"]}
                           for k, v in report.by_scenario.items()},
           "first_edits": report.first_edits,
           "fit_seconds": round(fit_s, 1),
           "eval_seconds": round(report.timing["seconds_edited"], 1)}
    if report.behaviour is not None:  # a behaviour other than collisions: its block too
        row["behaviour"] = report.behaviour
    if ref_edited is not None:
        t = stats.paired_collision_test(ref_edited, e)  # > 0: this value has fewer
        row["vs_reference"] = {"mean_fewer_per_config": t["mean_reduction"], "ci95": t["ci95"],
                               "p_text": t["p_text"],
                               "collisions_fewer": int(ref_edited.sum() - e.sum())}
    if fit_metrics:
        c = fit_metrics.get("classifier", {})
        # The edit's own fit: a gain editor's head (its LCWM's fit is kept beside it), else
        # the one strategy fitted next to the classifier.
        edit = fit_metrics.get("gain") or next(
            (v for k, v in fit_metrics.items() if k != "classifier"), {})
        row["fit"] = {"classifier_val_accuracy_all_steps": c.get("val_accuracy_all_steps"),
                      "edit_val_loss": edit.get("best_val_loss"),
                      "edit_val_loss_initial": edit.get("initial_val_loss")}
        if "lcwm" in fit_metrics:
            lcwm = fit_metrics["lcwm"]
            row["fit"].update(lcwm_val_mse=lcwm.get("best_val_loss"),
                              lcwm_val_mse_persistence=lcwm.get("val_mse_persistence"))
    if paper_row is not None:
        coll, zero, succ = paper_row
        row["paper"] = {"total_collisions": coll, "zero_collision_trajectories": zero,
                        "success_rate": succ,
                        "reduction_pct": None if coll is None else
                        100.0 * (1 - coll / paper.BASE_COLLISIONS)}
    return row


def run_sweep(param: str, values: list, configs_file, out_dir, *, policy_dir=None,
              editor_dir=None, pipeline: PipelineConfig | None = None, reference=None,
              limit: int | None = None, cache_dir=None, progress: bool = True,
              name: str = "sweep", warn_unless_validation: bool = True,
              paper_editor: bool = False) -> dict:
    """Evaluate `param` = each of `values` on the configurations of `configs_file`, paired with
    one base run; writes out_dir/sweep.json and sweep.png and returns the JSON. `reference`:
    the value the others are compared with (default: the current one: the editor's threshold
    or gain, or `pipeline`'s field). `cache_dir` (default out_dir): where collected
    latents (datasets/) and fitted editors (editors/, named by a digest of their settings) are
    kept and reused, so sweeps sharing it share their fits. `name`: the JSON is
    out_dir/<name>.json (the figure sweep.png is drawn for "sweep" only: `experiments.table1`
    draws its own); `warn_unless_validation` False for a run that reports on evaluation
    configurations on purpose (Table I, its choices made beforehand). The chunk size is
    `pipeline.batch`. `paper_editor`: a threshold / gain sweep of the editor's LCWM alone (an
    outcome-trained editor's, `lae_jax.strategies.paper_editor`)."""
    spec = param_spec(param)
    pipeline = PipelineConfig() if pipeline is None else pipeline
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(cache_dir) if cache_dir is not None else out
    t_start = time.perf_counter()
    if spec.kind == "fit" and (editor_dir is not None or paper_editor):
        raise ConfigError(f"--{'editor' if editor_dir is not None else 'paper_editor'}: a "
                          f"'{param}' sweep fits its own editors")
    run = load(policy_dir, editor_dir, configs_file, with_editor=spec.kind == "eval",
               limit=limit, paper_editor=paper_editor)
    doc = run.configs
    if doc.get("seed_range_name") != "lae_validation" and warn_unless_validation:
        print(f"lae sweep: WARNING: {doc['path']} holds {doc.get('seed_range_name')} "
              "configurations, not validation ones (LAE_VALIDATION): choices made on them are "
              "tuned on what is reported", file=sys.stderr)
    seeds, env_cfg, batch = list(run.seeds), run.env_cfg, pipeline.batch
    if spec.kind == "eval":
        default = getattr(run.editor_cfg, spec.field)
    else:
        default = current_of(spec, pipeline)
    reference = default if reference is None else spec.parse(str(reference))
    if reference not in values:
        values = [reference, *values]
    settings = {}  # value -> EditorConfig or PipelineConfig, all checked up front
    for v in values:
        try:
            settings[v] = (settings_of(spec, pipeline, v) if spec.kind == "fit"
                           else dataclasses.replace(run.editor_cfg, **{spec.field: v}))
            if spec.kind == "fit" and settings[v].gain_configs:
                gain_configs(settings[v], run.net)  # the gain head applies, or ConfigError
        except (ValueError, ConfigError) as e:
            raise ConfigError(f"{param} = {v}: {e}") from e
    # The policy's network and the behaviour steered away from: the editor's (an eval sweep)
    # or the pipeline's (a fit sweep). Another network's base run reads the editor's site (an
    # optimisation barrier there, as in its edited runs), so its sites cannot differ by value.
    if spec.kind == "eval":
        behaviour, base_site = run.behaviour, run.editor_cfg
    else:
        behaviour, base_site = pipeline.behaviour_obj, settings[reference].editing
        if not networks.is_attention(run.net) and len({settings[v].editing.site
                                                        for v in values}) > 1:
            raise ConfigError(f"--param {param}: the sites differ by value, and a policy of "
                              f"network {networks.describe(run.net)[0]!r} runs its base with the "
                              "editor's site; run lae pipeline once per site")
    base_run = lae_runs.run_worlds(run.actor, None, None, env_cfg, seeds, batch=batch,
                                   progress=progress, desc="base", net=run.net,
                                   behaviour=behaviour, base_site=base_site)
    reports, fits = {}, {}
    for v in values:
        fit_s, fit_metrics = 0.0, None
        if spec.kind == "eval":
            params, ecfg = run.editor_params, settings[v]
        else:
            params, ecfg, fit_metrics, fit_s = fitted_editor(run, settings[v], cache, progress,
                                                             policy_dir)
        reports[v] = evaluation.evaluate_lae(run.actor, params, ecfg, env_cfg, seeds,
                                             batch=batch, progress=progress, base_run=base_run,
                                             net=run.net, behaviour=behaviour)
        fits[v] = (fit_s, fit_metrics)
    ref_e = reports[reference].per_config["edited_collisions"]
    rows = [_row(v, reports[v], None if v == reference else ref_e, *fits[v],
                 spec.paper.get(v)) for v in values]
    any_r = reports[values[0]]
    result = {"param": param, "values": values, "reference": reference,
              "configs_file": doc["path"], "configs": len(seeds),
              "seed_range_name": doc.get("seed_range_name"),
              "pipeline": pipeline.to_dict() if spec.kind == "fit" else None,
              "editor": None if spec.kind == "fit" else str(editor_dir or "shipped"),
              "base": any_r.base, "base_seconds": round(base_run[1]["run_s"], 1),
              "paper_base_collisions": paper.BASE_COLLISIONS, "rows": rows,
              "seconds_total": round(time.perf_counter() - t_start, 1)}
    (out / f"{name}.json").write_text(json.dumps(result, indent=1, default=_json) + "\n")
    if name == "sweep":
        figures.sweep_figure(result, out / "sweep.png")
    return result


def _json(x):
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x)}")


def format_sweep(r: dict) -> str:
    """The printed table of a sweep (every number from `run_sweep`'s JSON)."""
    b = r["base"]
    lines = [f"lae sweep {r['param']} on {r['configs']} {r['seed_range_name']} configurations: "
             f"base {b['total_collisions']:,} collisions, success {b['success_rate']:.3f}",
             f"{'value':>12} {'collisions':>10} {'fewer %':>8} {'95% CI':>15} {'zero-coll':>9} "
             f"{'success':>7} {'edit %':>6} {'vs ref (per config)':>24} {'paper fewer %':>13}"]
    for row in r["rows"]:
        ci = row["reduction_ci95"]
        vs = row.get("vs_reference")
        vs_t = ("reference" if vs is None else
                f"{vs['mean_fewer_per_config']:+.3f} [{vs['ci95'][0]:+.3f}, {vs['ci95'][1]:+.3f}]")
        p = row.get("paper", {}).get("reduction_pct")
        red, ci_t = "-", "-"  # no base collision: no reduction
        if row["reduction_pct"] is not None:
            red, ci_t = f"{row['reduction_pct']:.1f}", f"[{ci[0]:.1f}, {ci[1]:.1f}]"
        lines.append(f"{str(row['value']):>12} {row['total_collisions']:>10,} "
                     f"{red:>8} {ci_t:>15} "
                     f"{row['zero_collision_trajectories']:>9,} {row['success_rate']:>7.3f} "
                     f"{100 * row['edit_rate']:>6.2f} {vs_t:>24} "
                     f"{'' if p is None else f'{p:.1f}':>13}")
    lines.append(f"({r['seconds_total']:.0f} s; vs ref: mean collisions per configuration fewer "
                 "than the reference value's run, paired t 95% CI)")
    return "\n".join(lines)
