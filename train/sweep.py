"""`lae sweep`: one setting of the editor varied over a list of values, every value evaluated
on the same configurations and compared, paired, with one base run and with a reference value
(the paper's ablations, Sec. V-D, and the diagnosis of docs/lae-diagnosis.md).

    lae sweep --param horizon --values 50,100,150,200,250,300 --configs VAL.json --out DIR

Two kinds of setting:
- evaluation settings (`threshold`, `gain`): the editor (`--editor`, default the shipped
  one) is evaluated once per value;
- fitted settings (`horizon` H, `lookahead` m, `history` n, `site`, `lcwm`, `collect_configs`,
  `strategy`: Table I's edit strategies by their stable names, `STRATEGY_ROWS`):
  per value, latents are collected (`train.collect`, cached under CACHE/datasets/, shared by
  the values that need the same collection) and the classifier and LCWM refitted
  (`train.pipeline.fit_editor`, cached under CACHE/editors/), the rest of the pipeline's
  settings as `PipelineConfig` (override with `--set`). CACHE is `--cache` (default DIR).

The configurations should be validation ones (`lae select-configs --seed-start 800000000`, the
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
from collections.abc import Callable
from pathlib import Path

import numpy as np

from envs import ConfigError, EnvConfig
from lae_jax import overrides, stats
from train import evaluate as evaluation
from train.pipeline import PipelineConfig

# The paper's base policy on its 2,600 configurations (Sec. V-B): 5,623 collisions.
PAPER_BASE_COLLISIONS = 5623


@dataclasses.dataclass(frozen=True)
class Param:
    kind: str  # "eval": the same editor evaluated per value; "fit": refitted per value
    parse: Callable
    field: str | None  # the EditorConfig (eval) or PipelineConfig (fit) field it sets
    # The paper's (collisions, zero-collision trajectories, success) for a value, None = not
    # given (Sec. V-D and Table I; 2,600 configurations, base 5,623 collisions).
    paper: dict = dataclasses.field(default_factory=dict)
    # fit params without a single field: (PipelineConfig, value) -> the PipelineConfig of that
    # value, and PipelineConfig -> its current value
    settings: Callable | None = None
    current: Callable | None = None


# Table I's edit strategies (Sec. V-C) by their stable names: the LCWM in its two variants and
# the five alternatives of `lae_jax.strategies`.
STRATEGY_ROWS = ("kdtree", "sae", "umap", "barlow", "ae", "lcwm_transformer", "lcwm_gru")
TABLE1_PAPER = {"kdtree": (2678, 1307, 0.61), "sae": (2896, 1320, 0.62),
                "umap": (3766, 491, 0.59), "barlow": (3355, 919, 0.61),
                "ae": (37749, 215, 0.59), "lcwm_transformer": (612, 2062, 0.63),
                "lcwm_gru": (583, 2175, 0.64)}


def _strategy(name: str) -> str:
    if name not in STRATEGY_ROWS:
        raise ValueError(f"strategy: must be one of {STRATEGY_ROWS}, got {name!r}")
    return name


def strategy_settings(name: str) -> dict:
    """A Table I row's PipelineConfig fields: lcwm_gru -> strategy lcwm, lcwm_kind gru."""
    if name.startswith("lcwm_"):
        return {"strategy": "lcwm", "lcwm_kind": name[len("lcwm_"):]}
    return {"strategy": name}


def strategy_row(cfg: PipelineConfig) -> str:
    """The Table I row name of a PipelineConfig's strategy."""
    return f"lcwm_{cfg.lcwm_kind}" if cfg.strategy == "lcwm" else cfg.strategy


PARAMS: dict[str, Param] = {
    "threshold": Param("eval", float, "threshold"),
    "gain": Param("eval", float, "gain"),
    "horizon": Param("fit", int, "horizon_h", {50: (1124, 1755, None), 100: (714, None, None),
                                                250: (583, 2175, 0.64)}),
    "lookahead": Param("fit", int, "lookahead_m", {5: (None, 1931, 0.63),
                                                    10: (583, 2175, 0.64),
                                                    30: (60547, None, None)}),
    "history": Param("fit", int, "history_n", {3: (583, 2175, 0.64)}),
    "site": Param("fit", str, "site", {"z1_all": (67951, 128, None),
                                       "z1_partial": (583, 2175, 0.64)}),
    "lcwm": Param("fit", str, "lcwm_kind", {"gru": (583, 2175, 0.64),
                                            "transformer": (612, 2062, 0.63)}),
    "collect_configs": Param("fit", int, "collect_configs"),
    "strategy": Param("fit", _strategy, None, TABLE1_PAPER,
                      lambda cfg, v: dataclasses.replace(cfg, **strategy_settings(v)),
                      strategy_row),
}


def _strategy_field(param: str):
    """The type of a dotted `strategies.<name>.<field>` of PipelineConfig, else None."""
    import typing

    parts = param.split(".")
    if len(parts) != 3 or parts[0] != "strategies":
        return None
    owner = typing.get_type_hints(PipelineConfig)["strategies"]
    sub = typing.get_type_hints(owner).get(parts[1])
    if sub is None or not dataclasses.is_dataclass(sub):
        return None
    return typing.get_type_hints(sub).get(parts[2])


def param_spec(param: str) -> Param:
    """The sweep of `param`: one of PARAMS, or a strategy's hyper-parameter
    `strategies.<name>.<field>` (fitted per value; pair it with `--set strategy=<name>`)."""
    if param in PARAMS:
        return PARAMS[param]
    kind = _strategy_field(param)
    if kind not in (int, float, str):
        raise ConfigError(f"--param: must be one of {sorted(PARAMS)} or a strategy's "
                          f"hyper-parameter strategies.<name>.<field> (e.g. "
                          f"strategies.sae.scale), got {param!r}")
    get = lambda cfg: getattr(getattr(cfg.strategies, param.split(".")[1]), param.split(".")[2])
    return Param("fit", kind, None, {}, lambda cfg, v: overrides.apply(cfg, {param: v}), get)


def parse_values(param: str, text: str) -> list:
    """'5,10,15' -> [5, 10, 15] for `param`; a clear error on an unknown param or bad value."""
    spec = param_spec(param)
    parts = [v.strip() for v in str(text).split(",") if v.strip()]
    if not parts:
        raise ConfigError("--values: give at least one value, comma-separated")
    try:
        values = [spec.parse(v) for v in parts]
    except ValueError as e:
        raise ConfigError(f"--values: {e}") from e
    if len(set(values)) != len(values):
        raise ConfigError(f"--values: {values} repeats a value")
    return values


def _dataset_dir(out: Path, cfg: PipelineConfig) -> Path:
    return out / "datasets" / (f"c{cfg.collect_configs}_H{cfg.horizon_h}_n{cfg.history_n}_"
                               f"m{cfg.lookahead_m}_s{cfg.safe_fraction:g}")


def _editor_name(cfg: PipelineConfig, fingerprint: str) -> str:
    """The cache name of an editor: its pipeline settings' and policy's digest."""
    import hashlib

    d = cfg.to_dict()
    # only the settings the editor depends on: an LCWM editor does not change with another
    # strategy's hyper-parameters, nor one strategy's editor with another's
    if cfg.strategy == "lcwm":
        d.pop("strategies"), d.pop("strategy_fit")
    else:
        d.pop("lcwm_kind"), d.pop("lcwm_fit")
        d["strategies"] = {cfg.strategy: d["strategies"][cfg.strategy],
                           "max_samples": d["strategies"]["max_samples"]}
    for k in ("eval_configs", "eval_seed_start", "batch"):
        d.pop(k)
    body = json.dumps({"cfg": d, "policy": fingerprint}, sort_keys=True)
    return hashlib.sha256(body.encode()).hexdigest()[:16]


def _fitted_editor(actor, fingerprint: str, cfg: PipelineConfig, out: Path,
                   progress: bool) -> tuple[dict, object, dict, float]:
    """The editor of pipeline settings `cfg`, fitted once (CACHE/editors/<digest>) on latents
    collected once per collection setting (CACHE/datasets/...): (params, EditorConfig, fit
    metrics, seconds spent here)."""
    from lae_jax.editor_artifact import load_checked_editor
    from train.collect import collect_latents, load_dataset
    from train.pipeline import collect_config, fit_editor

    t0 = time.perf_counter()
    edir = out / "editors" / _editor_name(cfg, fingerprint)
    if (edir / "manifest.json").is_file():
        params, ecfg, manifest = load_checked_editor(edir, fingerprint)
        return params, ecfg, manifest["metrics"], 0.0
    ddir = _dataset_dir(out, cfg)
    if not (ddir / "manifest.json").is_file():
        seeds = np.arange(cfg.collect_seed_start, cfg.collect_seed_start + cfg.collect_configs)
        collect_latents(actor, EnvConfig(episode_steps=cfg.episode_steps), ddir, seeds,
                        collect_config(cfg), policy_fingerprint=fingerprint, progress=progress)
    data = load_dataset(ddir)
    params, ecfg, metrics = fit_editor(data, cfg, fingerprint, edir, progress)
    return params, ecfg, metrics, time.perf_counter() - t0


def _row(value, report, ref_edited, fit_s: float, fit_metrics: dict | None, paper) -> dict:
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
    if ref_edited is not None:
        t = stats.paired_collision_test(ref_edited, e)  # > 0: this value has fewer
        row["vs_reference"] = {"mean_fewer_per_config": t["mean_reduction"], "ci95": t["ci95"],
                               "p_text": t["p_text"],
                               "collisions_fewer": int(ref_edited.sum() - e.sum())}
    if fit_metrics:
        c = fit_metrics.get("classifier", {})
        edit = next((v for k, v in fit_metrics.items() if k != "classifier"), {})
        row["fit"] = {"classifier_val_accuracy_all_steps": c.get("val_accuracy_all_steps"),
                      "edit_val_loss": edit.get("best_val_loss"),
                      "edit_val_loss_initial": edit.get("initial_val_loss")}
        if "lcwm" in fit_metrics:
            row["fit"].update(lcwm_val_mse=edit.get("best_val_loss"),
                              lcwm_val_mse_persistence=edit.get("val_mse_persistence"))
    if paper is not None:
        coll, zero, succ = paper
        row["paper"] = {"total_collisions": coll, "zero_collision_trajectories": zero,
                        "success_rate": succ,
                        "reduction_pct": None if coll is None else
                        100.0 * (1 - coll / PAPER_BASE_COLLISIONS)}
    return row


def run_sweep(param: str, values: list, configs_file, out_dir, *, policy_dir=None,
              editor_dir=None, pipeline: PipelineConfig | None = None, reference=None,
              limit: int | None = None, batch: int = evaluation.DEFAULT_BATCH,
              cache_dir=None, progress: bool = True, name: str = "sweep",
              warn_unless_validation: bool = True) -> dict:
    """Evaluate `param` = each of `values` on the configurations of `configs_file`, paired with
    one base run; writes out_dir/sweep.json and sweep.png and returns the JSON. `reference`:
    the value the others are compared with (default: the current one: the editor's threshold
    or gain, or `pipeline`'s field). `cache_dir` (default out_dir): where collected
    latents (datasets/) and fitted editors (editors/, named by a digest of their settings) are
    kept and reused, so sweeps sharing it share their fits. `name`: the JSON is
    out_dir/<name>.json (the figure sweep.png is drawn for "sweep" only: `train.table1` draws
    its own); `warn_unless_validation` False for a run that reports on evaluation
    configurations on purpose (Table I, its choices made beforehand)."""
    from lae_jax.editor_artifact import load_checked_editor
    from lae_jax.eval_configs import read_configs
    from lae_jax.policy_artifact import load_policy

    spec = param_spec(param)
    pipeline = PipelineConfig() if pipeline is None else pipeline
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(cache_dir) if cache_dir is not None else out
    t_start = time.perf_counter()
    actor, _pcfg, _ = load_policy(policy_dir)
    fp = evaluation.policy_fingerprint(actor)
    doc = read_configs(configs_file, policy_fingerprint=fp)
    if doc.get("seed_range_name") != "lae_validation" and warn_unless_validation:
        print(f"lae sweep: WARNING: {doc['path']} holds {doc.get('seed_range_name')} "
              "configurations, not validation ones (LAE_VALIDATION): choices made on them are "
              "tuned on what is reported", file=sys.stderr)
    seeds = list(doc["seeds"])[:limit] if limit else list(doc["seeds"])
    env_cfg = dataclasses.replace(EnvConfig.from_dict(doc["env"]), stochastic=False)
    if spec.kind == "eval":
        eparams, ecfg0, _ = load_checked_editor(editor_dir, fp)
        default = getattr(ecfg0, spec.field)
    else:
        if editor_dir is not None:
            raise ConfigError(f"--editor: a '{param}' sweep fits its own editors")
        default = (spec.current(pipeline) if spec.current is not None
                   else getattr(pipeline, spec.field))
    reference = default if reference is None else spec.parse(str(reference))
    if reference not in values:
        values = [reference, *values]
    settings = {}  # value -> (EditorConfig, Probe) or PipelineConfig, all checked up front
    for v in values:
        try:
            if spec.kind == "fit":
                settings[v] = (spec.settings(pipeline, v) if spec.settings is not None
                               else dataclasses.replace(pipeline, **{spec.field: v}))
            else:
                settings[v] = (dataclasses.replace(ecfg0, **{spec.field: v}), None)
        except (ValueError, ConfigError) as e:
            raise ConfigError(f"{param} = {v}: {e}") from e
    base_run = evaluation.run_worlds(actor, None, None, env_cfg, seeds, batch=batch,
                                     progress=progress, desc="base")
    reports, fits = {}, {}
    for v in values:
        fit_s, fit_metrics, probe = 0.0, None, None
        if spec.kind == "eval":
            params, (ecfg, probe) = eparams, settings[v]
        else:
            params, ecfg, fit_metrics, fit_s = _fitted_editor(actor, fp, settings[v], cache,
                                                              progress)
        reports[v] = evaluation.evaluate_lae(actor, params, ecfg, env_cfg, seeds, batch=batch,
                                             progress=progress, probe=probe, base_run=base_run)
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
              "paper_base_collisions": PAPER_BASE_COLLISIONS, "rows": rows,
              "seconds_total": round(time.perf_counter() - t_start, 1)}
    (out / f"{name}.json").write_text(json.dumps(result, indent=1, default=_json) + "\n")
    if name == "sweep":
        from train.figures import sweep_figure

        sweep_figure(result, out / "sweep.png")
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
