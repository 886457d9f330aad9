"""The report of a base-vs-LAE evaluation (`loops.evaluate.evaluate_lae`): its schema
(`EvaluationReport`) and the blocks it is made of, from the per-world outputs of
`loops.lae_runs.run_worlds`, base and edited. The metrics are `lae_jax.stats`' (defined there:
per-configuration collisions = sum over its drones of `collisions`, zero-collision
trajectories, average success rate over all drones), with the paired t-test on
per-configuration collision counts. Edit rate = edited drone-steps / all drone-steps (flagged
rate likewise). A configuration in which no drone was ever edited is replayed bitwise as the
base run; `compare` checks this on every such configuration (`never_edited_identical`).
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from envs import EnvConfig
from envs.config import SCENARIOS
from lae_jax import act_fns, behaviours, stats

METRICS = ("total_collisions", "zero_collision_trajectories", "success_rate")


@dataclasses.dataclass
class EvaluationReport:
    """What `evaluate_lae` returns. `to_json()` is what `lae evaluate --json` prints (every
    field but the arrays; `arrays=True` adds `per_config` as lists, and each stochastic run's
    own `per_config`)."""

    configs: int  # B
    steps: int
    n_drones: int  # N
    devices: int
    base: dict  # `lae_jax.stats.paper_metrics` of the base run (success: at the end), plus
    #             reached_goal_rate, success_ever_rate and reached_ever_rate (the reference's:
    #             reached at some time), mean_final_distance, nonfinite_actions,
    #             drone_collisions, obstacle_collisions and reference_total_collisions (the
    #             reference's count: drone-drone once per pair,
    #             `loops.trace_metrics.reference_collisions`)
    edited: dict  # the same with LAE, plus edit_rate, flagged_rate, drones_edited_fraction,
    #               configs_edited_fraction, per_drone_edit_fraction_max,
    #               fallback_steps (non-finite observation or action)
    stats: dict  # `stats.paired_collision_test` of per-config collisions base - edited, plus
    #              collision_reduction_pct (reference_collision_reduction_pct: the same by
    #              the reference's count), collision_reduction_ci95 (its paired bootstrap
    #              CI over configurations, `stats.reduction_ci`), clean_drones_colliding_edited and
    #              collisions_of_clean_drones_edited (drones without a base collision that
    #              collide with LAE), never_flagged_configs, never_edited_configs,
    #              never_edited_identical and, given expected collisions, base_matches_selection
    #              and base_configs_differing_from_selection; trigger: the flagged and
    #              edit rates on drones safe and colliding in the base run
    #              (`trigger_by_base_outcome`)
    numerics: dict  # `envs.numerics.info()`
    by_scenario: dict  # per scenario name: configs, base/edited {total, drone and obstacle
    #                    collisions, zero_collision_trajectories, success_rate},
    #                    collision_reduction_pct
    timing: dict  # seconds_base, seconds_edited, compile_s, edit_overhead_ratio, chunk_size
    first_edits: dict  # `first_edits`: lead of each base-colliding drone's first edit before
    #                    its first base collision (steps; quantiles), and its speed, neighbour
    #                    and column distance at that edit, avoided vs still colliding
    per_config: dict[str, np.ndarray]  # (B,): seeds, base_collisions, edited_collisions,
    #                                    flagged_steps, edited_steps,
    #                                    base/edited_reference_collisions
    per_drone: dict[str, np.ndarray]  # (B, N): base/edited_collisions, base/edited_success,
    #                                   edit_fraction, flagged_fraction,
    #                                   base_first_collision_step, first_edit_step (-1: none);
    #                                   (B, N, 3): base_final_pos, edited_final_pos
    stochastic: dict | None = None  # `evaluate_stochastic`, with stochastic_runs >= 1
    probe: dict | None = None  # `Probe.to_dict()` of a probed edited run
    behaviour: dict | None = None  # `behaviour_block`, for a behaviour other than collisions
    randomised: dict | None = None  # `envs.Randomised.to_dict()`: the worlds' vehicles drawn
    safety_filter: dict | None = None  # `filter_block`: the same worlds with the safety filter
    #                                    behind the base policy and behind LAE

    def to_json(self, arrays: bool = False) -> dict:
        out = {k: getattr(self, k) for k in ("configs", "steps", "n_drones", "devices", "base",
                                              "edited", "stats", "by_scenario", "first_edits",
                                              "numerics", "timing")}
        if self.stochastic is not None:  # each run's per-configuration counts are arrays
            out["stochastic"] = self.stochastic if arrays else {
                **self.stochastic, "per_run": [{k: v for k, v in r.items() if k != "per_config"}
                                               for r in self.stochastic["per_run"]]}
        if self.probe is not None:
            out["probe"] = self.probe
        if self.behaviour is not None:
            out["behaviour"] = self.behaviour
        if self.randomised is not None:
            out["randomised"] = self.randomised
        if self.safety_filter is not None:
            out["safety_filter"] = self.safety_filter
        if arrays:
            out["per_config"] = {k: np.asarray(v).tolist() for k, v in self.per_config.items()}
        return out


def _bitwise_equal_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(B, ...) x (B, ...) -> (B,) bool: row b identical bit for bit (NaN == NaN)."""
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    va = a.view(np.uint8).reshape(a.shape[0], -1)
    vb = b.view(np.uint8).reshape(b.shape[0], -1)
    return np.all(va == vb, axis=1)


def run_block(out: dict[str, np.ndarray]) -> dict:
    m = stats.paper_metrics(out["collisions"], out["success"])
    del m["configs"]
    m["reached_goal_rate"] = float(np.mean(out["reached_goal"]))
    m["drone_collisions"] = int(np.sum(out["drone_collisions"]))
    m["obstacle_collisions"] = int(np.sum(out["obstacle_collisions"]))
    # The reference's count: a drone-drone contact once per pair
    # (`loops.trace_metrics.reference_collisions`).
    m["reference_total_collisions"] = int(np.sum(out["reference_collisions"]))
    # The reference's success: the goal reached at some time (5-step mean), no collision.
    m["success_ever_rate"] = float(np.mean(out["success_ever"]))
    m["reached_ever_rate"] = float(np.mean(out["reached_ever"]))
    m["mean_final_distance"] = float(np.mean(out["final_distance"]))
    m["nonfinite_actions"] = int(np.sum(out["nonfinite_actions"]))
    return m


def by_scenario(base: dict[str, np.ndarray], edited: dict[str, np.ndarray]) -> dict:
    """The paper's metrics and the collision kinds (drone-drone, drone-column) per scenario,
    base and edited: where LAE works and where it does not."""
    out = {}
    for sid, name in enumerate(SCENARIOS):
        rows = base["scenario"] == sid
        if not rows.any():
            continue
        entry = {"configs": int(rows.sum())}
        for mode, o in (("base", base), ("edited", edited)):
            m = stats.paper_metrics(o["collisions"][rows], o["success"][rows])
            entry[mode] = {"total_collisions": m["total_collisions"],
                           "drone_collisions": int(o["drone_collisions"][rows].sum()),
                           "obstacle_collisions": int(o["obstacle_collisions"][rows].sum()),
                           "zero_collision_trajectories": m["zero_collision_trajectories"],
                           "success_rate": m["success_rate"]}
        entry["collision_reduction_pct"] = stats.reduction(entry["base"]["total_collisions"],
                                                           entry["edited"]["total_collisions"])
        out[name] = entry
    return out


def edit_block(out: dict[str, np.ndarray], steps: int) -> dict:
    per_drone = out["edited_steps"] / steps
    return {"edit_rate": float(np.mean(out["edited_steps"]) / steps),
            "flagged_rate": float(np.mean(out["flagged_steps"]) / steps),
            "drones_edited_fraction": float(np.mean(out["edited_steps"] > 0)),
            "configs_edited_fraction": float(np.mean(out["edited_steps"].sum(1) > 0)),
            "per_drone_edit_fraction_max": float(per_drone.max()),
            # drone-steps with a non-finite observation or action: fallback action written
            "fallback_steps": int(np.sum(out["fallback_steps"]))}


def trigger_by_base_outcome(base: dict, edited: dict, steps: int) -> dict:
    """How often the trigger fires, in the edited run, on the drones that are safe in the base
    run (no counted collision: every step of theirs is a safe step by the collection's label)
    and on those that collide: the paper's "rarely activates on safe trajectories", and 1 -
    the flagged rate on safe drones as the paper's accuracy on safe trajectories."""
    safe = base["collisions"] == 0
    out = {}
    for name, rows in (("safe", safe), ("colliding", ~safe)):
        f, e = edited["flagged_steps"][rows], edited["edited_steps"][rows]
        out[f"{name}_drones"] = int(rows.sum())
        out[f"{name}_flagged_rate"] = float(f.mean() / steps) if f.size else None
        out[f"{name}_edit_rate"] = float(e.mean() / steps) if e.size else None
        out[f"{name}_ever_flagged_fraction"] = float(np.mean(f > 0)) if f.size else None
    return out


def first_edits(base: dict, edited: dict) -> dict:
    """When LAE first edits each drone that collides in the base run, against that collision:
    lead = first base collision step - first edit step (> 0: edited before it), and what the
    drone saw at its first edit (`act_fns.FIRST_EDIT_OBS`), split by whether it still collides
    with LAE (was the collision left one the policy had no time or room to avoid?); and how
    many of the collisions left with LAE came while the drone was being edited
    (`loops.trace_metrics.collisions_under_edit`: the edit was there and did not prevent it)."""
    t_c, t_e = base["first_collision_step"], edited["first_edit_step"]
    hit = t_c >= 0
    before = hit & (t_e >= 0) & (t_e <= t_c)
    still = edited["collisions"] > 0
    lead = (t_c - t_e)[before]
    q = lambda a: ({"p10": float(np.percentile(a, 10)), "p25": float(np.percentile(a, 25)),
                    "median": float(np.median(a)), "p75": float(np.percentile(a, 75))}
                   if a.size else None)
    out = {"edited_collisions": int(edited["collisions"].sum()),
           "edited_collisions_under_edit": int(edited["collisions_under_edit"].sum()),
           "base_colliding_drones": int(hit.sum()),
           "edited_before_first_collision": int(before.sum()),
           "never_edited_before_first_collision": int((hit & ~before).sum()),
           "lead_steps": q(lead),
           "lead_steps_still_colliding": q((t_c - t_e)[before & still]),
           "lead_steps_avoided": q((t_c - t_e)[before & ~still])}
    obs = edited["first_edit_obs"]
    for i, name in enumerate(act_fns.FIRST_EDIT_OBS):
        out[f"{name}_at_first_edit"] = {"still_colliding": q(obs[before & still][:, i]),
                                        "avoided": q(obs[before & ~still][:, i])}
    return out


def compare(base: dict, edited: dict, expected_base_collisions=None) -> dict:
    """Paired test plus the consistency checks of one base/edited pair of runs."""
    b = stats.config_collisions(base["collisions"])
    out = _paired(base, edited)
    out["reference_collision_reduction_pct"] = stats.reduction(base["reference_collisions"],
                                                               edited["reference_collisions"])
    # Drones the edit hurt: clean in the base run, colliding with LAE.
    out["clean_drones_colliding_edited"] = out.pop("clean_drones_colliding")
    clean_hit = (base["collisions"] == 0) & (edited["collisions"] > 0)
    out["collisions_of_clean_drones_edited"] = int(edited["collisions"][clean_hit].sum())
    never_flagged = edited["flagged_steps"].sum(1) == 0
    never_edited = edited["edited_steps"].sum(1) == 0
    same = (_bitwise_equal_rows(base["final_pos"], edited["final_pos"])
            & _bitwise_equal_rows(base["final_vel"], edited["final_vel"])
            & np.all(base["collisions"] == edited["collisions"], axis=1))
    out["never_flagged_configs"] = int(never_flagged.sum())
    out["never_edited_configs"] = int(never_edited.sum())
    out["never_edited_identical"] = bool(np.all(same[never_edited]))
    if not out["never_edited_identical"]:
        print(f"lae evaluate: WARNING: {int(np.sum(never_edited & ~same))} configurations that "
              "LAE never edited differ from the base run (a nondeterminism bug)", file=sys.stderr)
    if expected_base_collisions is not None:
        exp = np.asarray(expected_base_collisions, np.int64)
        differ = int(np.sum(exp != b)) if exp.shape == b.shape else int(b.size)
        out["base_matches_selection"] = differ == 0
        out["base_configs_differing_from_selection"] = differ
    return out


def behaviour_block(behaviour, base: dict, edited: dict, steps: int, env_cfg: EnvConfig
                    ) -> dict:
    """The behaviour's counts base vs edited, per configuration summed over its drones: the
    drone-steps in it after the grace period ('steps'; its rate: per counted drone-step) and
    its onsets ('onsets'), with the paired t-test (`stats.paired_collision_test`: mean
    reduction per configuration and its 95% CI) and the reduction with a paired bootstrap CI
    (`stats.reduction_ci`); configurations with none of it, base and edited."""
    counted = max(int(np.sum(env_cfg.counted(np.arange(steps)))), 1) * base["collisions"].shape[1]
    out = {**behaviours.describe(behaviour), "counted_drone_steps_per_config": counted}
    for key in ("steps", "onsets"):
        b = stats.config_collisions(base[f"behaviour_{key}"])
        e = stats.config_collisions(edited[f"behaviour_{key}"])
        out[key] = {"base": int(b.sum()), "edited": int(e.sum()),
                    "base_rate": float(b.sum() / (counted * b.size)),
                    "edited_rate": float(e.sum() / (counted * e.size)),
                    "configs_without_base": int(np.sum(b == 0)),
                    "configs_without_edited": int(np.sum(e == 0)),
                    "reduction": stats.reduction_ci(b, e),
                    "paired": stats.paired_collision_test(b, e) if b.size >= 2 else None}
    # beside it, on the same configurations: collisions and success (they must not get worse)
    bc, ec = (stats.config_collisions(o["collisions"]) for o in (base, edited))
    out["collisions"] = {"base": int(bc.sum()), "edited": int(ec.sum()),
                         "reduction": stats.reduction_ci(bc, ec),
                         "paired": stats.paired_collision_test(bc, ec) if bc.size >= 2
                         else None}
    bs, es = (stats.config_collisions(o["success"]) for o in (base, edited))
    out["success"] = {"base_rate": float(np.mean(base["success"])),
                      "edited_rate": float(np.mean(edited["success"])),
                      # mean_reduction < 0: more drones succeed with LAE
                      "paired": stats.paired_collision_test(bs, es) if bs.size >= 2 else None}
    return out


def _paired(before: dict, after: dict) -> dict:
    """Collisions of two runs of the same worlds paired per configuration (before - after):
    `stats.paired_collision_test`, the reduction with its paired bootstrap CI over
    configurations (None without a collision before), and the drones clean before that collide
    after. `compare` and `filter_block` read it."""
    b = stats.config_collisions(before["collisions"])
    a = stats.config_collisions(after["collisions"])
    ci = stats.reduction_ci(b, a)
    clean_hit = (before["collisions"] == 0) & (after["collisions"] > 0)
    return {**stats.paired_collision_test(b, a), "collision_reduction_pct": ci["reduction_pct"],
            "collision_reduction_ci95": ci["ci95"], "clean_drones_colliding": int(clean_hit.sum())}


def _interventions(out: dict, steps: int) -> dict:
    n = out["filter_steps"]
    total = int(n.sum())
    return {"intervention_rate": float(total / (n.size * steps)),
            "drones_filtered_fraction": float(np.mean(n > 0)),
            "mean_shift": float(out["filter_shift"].sum() / max(total, 1))}


def filter_block(cfg: dict, base: dict, edited: dict, base_f: dict, edited_f: dict,
                 steps: int) -> dict:
    """The safety filter's rows beside Table I's, all on the same worlds: the filter behind
    the base policy ('filter') and behind LAE ('lae_filter'), each with `run_block`'s metrics
    and its interventions (the rate over drone-steps, the drones it ever overrode, the mean
    change of the commanded acceleration where it did, m/s^2); each run paired against the
    base run ('vs_base'); LAE + filter against the filter alone ('lae_filter_vs_filter':
    collisions, and the interventions per configuration, paired: positive, fewer with LAE);
    and the collisions the filter leaves that LAE removes: drones colliding with the filter
    alone that LAE alone flies clean ('left_by_filter_removed_by_lae')."""
    rows = {"filter": {**run_block(base_f), **_interventions(base_f, steps)},
            "lae_filter": {**run_block(edited_f), **_interventions(edited_f, steps)}}
    per_cfg = lambda out: out["filter_steps"].sum(1)
    left = (base_f["collisions"] > 0) & (edited["collisions"] == 0)
    return {"config": cfg, **rows,
            "vs_base": {"filter": _paired(base, base_f), "lae": _paired(base, edited),
                        "lae_filter": _paired(base, edited_f)},
            "lae_filter_vs_filter": {
                "collisions": _paired(base_f, edited_f),
                "interventions": stats.paired_collision_test(per_cfg(base_f),
                                                             per_cfg(edited_f))},
            "left_by_filter_removed_by_lae": {"drones": int(left.sum()),
                                              "collisions": int(base_f["collisions"][left].sum())}}
