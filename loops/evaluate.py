"""The base-vs-LAE evaluation (paper Sec. V-B) of selected configurations
(`loops.colliding_configs`).

    report = evaluate_lae(actor, editor_params, editor_cfg, env_cfg, seeds)
    print(json.dumps(report.to_json()))

Evaluation replays exactly the selected worlds (same seeds, same initial states) with the
base policy and with LAE in the loop (Algorithm 1, `lae_jax.editor.lae_forward`), through
`loops.lae_runs.run_worlds`, and reports them (`loops.report.EvaluationReport`); per-drone
fractions are kept in `report.per_drone`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from envs import EnvConfig, Randomised, numerics
from envs.safety import CBFConfig
from lae_jax import behaviours, stats, strategies
from lae_jax import editor as lae_editor
from lae_jax.seeds import check_eval_seeds
from loops import sharding
from loops.lae_runs import DEFAULT_BATCH, Probe, run_worlds
from loops.report import (
    METRICS,
    EvaluationReport,
    behaviour_block,
    by_scenario,
    compare,
    edit_block,
    filter_block,
    first_edits,
    run_block,
    trigger_by_base_outcome,
)


def check_editor(editor_params: dict, editor_cfg: lae_editor.EditorConfig,
                 width: int | None = None) -> None:
    """Raise a clear error when the editor parameters cannot run at `editor_cfg.site`, whose
    output has `width` values (default: 30 at a preset of the shipped network, unchecked at a
    site by name, which `lae_jax.edit_spec.check` checks against its network)."""
    if not isinstance(editor_params, dict) or "classifier" not in editor_params:
        raise ValueError("editor_params: expected {'classifier': ..., 'lcwm': ...} (or another "
                         "strategy of lae_jax.strategies for 'lcwm')")
    name = strategies.name_of(editor_params)
    d = strategies.dim_of(editor_params)
    if d != editor_cfg.edit_dim:
        raise ValueError(f"editor: the {name} rewrites {d} values but site {editor_cfg.site!r} "
                         f"edits {editor_cfg.edit_dim}")
    width = 30 if width is None and editor_cfg.is_preset else width
    k = editor_params["classifier"]["params"]["hidden"]["kernel"]
    if width is not None and k.shape[0] != width:
        raise ValueError(f"editor: the classifier reads {k.shape[0]} values, the site latent "
                         f"has {width}")


def evaluate_lae(actor_params, editor_params: dict, editor_cfg: lae_editor.EditorConfig,
                 env_cfg: EnvConfig, seeds, *, steps: int | None = None,
                 batch: int = DEFAULT_BATCH, mesh=None, stochastic_runs: int = 0,
                 noise_seed_start: int = 0, expected_base_collisions=None,
                 progress: bool = True, probe: Probe | None = None,
                 base_run: tuple[dict, dict] | None = None, net=None,
                 behaviour=None, randomised: Randomised | None = None,
                 safety_filter: CBFConfig | None = None) -> EvaluationReport:
    """Replay configurations `seeds` (B,) of LAE_EVAL (or LAE_VALIDATION) with and without
    LAE, deterministic. `probe`: LAE with that probe of its editing step (`Probe`) in the
    edited run. `base_run`: the (outputs, timing) of `run_worlds` for the base policy on
    these seeds and steps, when the caller already has them (a sweep compares many editors
    with one base run); otherwise it is run here. `net`: the policy network (a Flax module;
    default the shipped one). `behaviour` (`lae_jax.behaviours`, other than collisions): the
    report's `behaviour` block counts it, base and edited, with paired CIs. `randomised`
    (`envs.Randomised`): every world flies its own randomised vehicle, the same one with and
    without LAE (and in every noise run), so the comparison stays paired. `safety_filter`
    (`envs.safety.CBFConfig`): also the same worlds with that filter behind the base policy
    and behind LAE (the report's `safety_filter` block, `loops.report.filter_block`).

    Returns an `EvaluationReport` (its fields say what each block holds).
    """
    seeds = check_eval_seeds(seeds)
    check_editor(editor_params, editor_cfg)
    if probe is not None and stochastic_runs:
        raise ValueError("evaluate_lae: a probe runs in the deterministic setting only "
                         "(stochastic_runs must be 0)")
    if probe is not None and safety_filter is not None:
        raise ValueError("evaluate_lae: a probe runs without the safety filter")
    det = dataclasses.replace(env_cfg, stochastic=False)
    steps = det.episode_steps if steps is None else int(steps)
    mesh = sharding.world_mesh() if mesh is None else mesh
    kw = {"steps": steps, "batch": batch, "mesh": mesh, "progress": progress, "net": net,
          "behaviour": behaviour, "randomised": randomised}
    if base_run is None:
        base_run = run_worlds(actor_params, None, None, det, seeds, desc="base",
                              base_site=editor_cfg, **kw)
    base, tb = base_run
    if base["collisions"].shape != (seeds.size, det.n_drones):
        raise ValueError(f"base_run: outputs for {base['collisions'].shape[0]} worlds, "
                         f"expected {seeds.size}")
    edited, te = run_worlds(actor_params, editor_params, editor_cfg, det, seeds,
                            desc="LAE" if probe is None else "LAE (probe)", probe=probe, **kw)
    per_config = {
        "seeds": seeds, "base_collisions": stats.config_collisions(base["collisions"]),
        "edited_collisions": stats.config_collisions(edited["collisions"]),
        "flagged_steps": edited["flagged_steps"].sum(1),
        "edited_steps": edited["edited_steps"].sum(1),
        "base_reference_collisions": base["reference_collisions"],
        "edited_reference_collisions": edited["reference_collisions"]}
    per_drone = {
        "base_collisions": base["collisions"], "edited_collisions": edited["collisions"],
        "base_success": base["success"], "edited_success": edited["success"],
        "edit_fraction": edited["edited_steps"] / steps,
        "flagged_fraction": edited["flagged_steps"] / steps,
        "base_final_pos": base["final_pos"], "edited_final_pos": edited["final_pos"],
        "base_first_collision_step": base["first_collision_step"],
        "first_edit_step": edited["first_edit_step"]}
    timing = {"seconds_base": tb["run_s"], "seconds_edited": te["run_s"],
              "compile_s": tb["compile_s"] + te["compile_s"],
              "edit_overhead_ratio": te["run_s"] / tb["run_s"], "chunk_size": tb["chunk_size"]}
    filtered = None
    if safety_filter is not None:
        base_f, tbf = run_worlds(actor_params, None, None, det, seeds, desc="base + filter",
                                 base_site=editor_cfg, safety_filter=safety_filter, **kw)
        edited_f, tef = run_worlds(actor_params, editor_params, editor_cfg, det, seeds,
                                   desc="LAE + filter", safety_filter=safety_filter, **kw)
        filtered = filter_block(safety_filter.to_dict(), base, edited, base_f, edited_f, steps)
        filtered["timing"] = {"seconds_filter": tbf["run_s"], "seconds_lae_filter": tef["run_s"],
                              "filter_overhead_ratio": tbf["run_s"] / tb["run_s"],
                              "compile_s": tbf["compile_s"] + tef["compile_s"]}
    stochastic = None
    if stochastic_runs:
        stochastic = evaluate_stochastic(
            actor_params, editor_params, editor_cfg, env_cfg, seeds, runs=stochastic_runs,
            noise_seed_start=noise_seed_start,
            deterministic=(per_config["base_collisions"], per_config["edited_collisions"]), **kw)
    return EvaluationReport(
        configs=int(seeds.size), steps=steps, n_drones=det.n_drones, devices=tb["devices"],
        base=run_block(base), edited={**run_block(edited), **edit_block(edited, steps)},
        stats={**compare(base, edited, expected_base_collisions),
               "trigger": trigger_by_base_outcome(base, edited, steps)},
        numerics=numerics.info(),
        by_scenario=by_scenario(base, edited), first_edits=first_edits(base, edited),
        timing=timing, per_config=per_config,
        per_drone=per_drone, stochastic=stochastic,
        probe=None if probe is None else probe.to_dict(),
        behaviour=None if behaviours.is_collision(behaviour) else
        behaviour_block(behaviour, base, edited, steps, det),
        randomised=None if randomised is None else randomised.to_dict(),
        safety_filter=filtered)


def _subset(base: np.ndarray, edited: np.ndarray, s: np.ndarray) -> dict:
    return {"base_collisions": int(base[s].sum()), "edited_collisions": int(edited[s].sum()),
            "collision_reduction_pct": stats.reduction(base[s], edited[s])}


def where_base_collides(base: np.ndarray, edited: np.ndarray, deterministic=None) -> dict:
    """A run's collisions per configuration (B,) x (B,), restricted to the configurations its
    own base run collides in: the deterministic protocol's selection, made in that run's
    world. Configurations chosen as colliding without noise need not collide with it, and
    the editor's collisions in those that do not (`edited_elsewhere`) count in the whole
    set's total against no base collision. `deterministic`: the deterministic run's (base,
    edited) per configuration, given on the same configurations beside."""
    base, edited = np.asarray(base), np.asarray(edited)
    s = base >= 1
    out = {"configs": int(s.sum()), **_subset(base, edited, s),
           "edited_elsewhere": int(edited[~s].sum())}
    if deterministic is not None:
        out["deterministic"] = _subset(*(np.asarray(x) for x in deterministic), s)
    return out


def evaluate_stochastic(actor_params, editor_params: dict, editor_cfg: lae_editor.EditorConfig,
                        env_cfg: EnvConfig, seeds, *, runs: int, noise_seed_start: int = 0,
                        steps: int | None = None, batch: int = DEFAULT_BATCH, mesh=None,
                        progress: bool = True, net=None, behaviour=None,
                        randomised: Randomised | None = None, deterministic=None) -> dict:
    """The paper's Fig. 4: the same configurations with motor and sensor noise on, for noise
    seeds noise_seed_start .. + runs - 1 (only the noise changes, not the worlds). Returns
    {'runs': K, 'noise_seeds', 'base': {metric: `stats.mean_ci`}, 'edited': {...},
    'mean_reduction': mean_ci, 'edit_rate': mean_ci, 'where_base_collides': {metric: mean_ci},
    'per_run': [K blocks]}; each block has the run's collisions per configuration
    (`per_config`, in the order of `seeds`) and `where_base_collides` of them (with
    `deterministic`, the deterministic run's (base, edited) per configuration, beside the same
    figures without noise on the same configurations)."""
    if runs < 1:
        raise ValueError(f"stochastic runs: must be >= 1, got {runs}")
    seeds = check_eval_seeds(seeds)
    check_editor(editor_params, editor_cfg)
    noisy = dataclasses.replace(env_cfg, stochastic=True)
    steps = noisy.episode_steps if steps is None else int(steps)
    kw = {"steps": steps, "batch": batch, "mesh": mesh, "progress": progress, "net": net,
          "randomised": randomised}
    del behaviour  # counted in the deterministic setting only
    per_run = []
    for k in range(runs):
        ns = noise_seed_start + k
        base, _ = run_worlds(actor_params, None, None, noisy, seeds, noise_seed=ns,
                             desc=f"base, noise {ns}", base_site=editor_cfg, **kw)
        edited, _ = run_worlds(actor_params, editor_params, editor_cfg, noisy, seeds,
                               noise_seed=ns, desc=f"LAE, noise {ns}", **kw)
        b, e = (stats.config_collisions(x["collisions"]) for x in (base, edited))
        test = stats.paired_collision_test(b, e)
        per_run.append({"noise_seed": ns, "base": run_block(base),
                        "edited": {**run_block(edited), **edit_block(edited, steps)},
                        "mean_reduction": test["mean_reduction"], "p_text": test["p_text"],
                        "where_base_collides": where_base_collides(b, e, deterministic),
                        "per_config": {"base_collisions": [int(c) for c in b],
                                       "edited_collisions": [int(c) for c in e]}})
    pick = lambda mode, m: [r[mode][m] for r in per_run]
    return {"runs": runs, "noise_seeds": [r["noise_seed"] for r in per_run],
            "base": {m: stats.mean_ci(pick("base", m)) for m in METRICS},
            "edited": {m: stats.mean_ci(pick("edited", m)) for m in METRICS},
            "mean_reduction": stats.mean_ci([r["mean_reduction"] for r in per_run]),
            "edit_rate": stats.mean_ci(pick("edited", "edit_rate")),
            "where_base_collides": _mean_over_runs(
                [_run_figures(r["where_base_collides"]) for r in per_run]),
            "per_run": per_run}


def _run_figures(w: dict) -> dict:
    """A run's `where_base_collides` as the scalars averaged over the runs."""
    out = {m: w[m] for m in ("configs", "collision_reduction_pct", "edited_elsewhere")}
    if "deterministic" in w:
        out["deterministic_collision_reduction_pct"] = w["deterministic"][
            "collision_reduction_pct"]
    return out


def _mean_over_runs(runs: list[dict]) -> dict:
    """{figure: `stats.mean_ci` over the runs}, for the figures every run has (not None)."""
    return {m: stats.mean_ci([r[m] for r in runs]) for m in runs[0]
            if all(r[m] is not None for r in runs)}
