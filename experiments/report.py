"""The printed forms of an evaluation report (`loops.report.EvaluationReport.to_json`): the
results table of `lae demo` and `lae pipeline` (`report.md`) and the summary `lae evaluate`
prints. Every number is read from the report."""

from __future__ import annotations

from pathlib import Path

from envs import ConfigError
from lae_jax import stats
from lae_jax.errors import ArtifactError
from lae_jax.files import check_fields, read_json


def results_markdown(r: dict) -> str:
    """The results table (paper Fig. 3 / Table I row) from a pipeline or evaluate report."""
    b, e, s = r["base"], r["edited"], r["stats"]
    red = s["collision_reduction_pct"]
    rel = (e["success_rate"] / b["success_rate"] - 1) * 100 if b["success_rate"] else float("nan")
    n = r["configs"]
    lines = [
        f"| metric ({n} configurations) | base policy | with LAE | change |",
        "| --- | ---: | ---: | ---: |",
        f"| total collisions | {b['total_collisions']:,} | {e['total_collisions']:,} | "
        f"{-red:+.1f}% |",
        *([f"| the reference's count (a pair once) | {b['reference_total_collisions']:,} | "
           f"{e['reference_total_collisions']:,} | "
           f"{-s['reference_collision_reduction_pct']:+.1f}% |"]
          if s.get("reference_collision_reduction_pct") is not None else []),
        f"| zero-collision trajectories | {b['zero_collision_trajectories']:,} | "
        f"{e['zero_collision_trajectories']:,} ({100 * e['zero_collision_trajectories'] / n:.1f}%)"
        " | |",
        f"| average success rate | {b['success_rate']:.3f} | {e['success_rate']:.3f} | "
        f"{rel:+.1f}% |",
        f"| edit rate (drone-steps edited) | | {100 * e['edit_rate']:.2f}% | |",
        "",
        f"Paired t-test on per-configuration collisions: mean reduction "
        f"{s['mean_reduction']:.2f} (95% CI [{s['ci95'][0]:.2f}, {s['ci95'][1]:.2f}]), "
        f"p {s['p_text']}, Cohen's d = "
        f"{'undefined' if s['cohens_d'] is None else format(s['cohens_d'], '.2f')}.",
    ]
    if r.get("behaviour"):
        lines += ["", *behaviour_lines(r["behaviour"], markdown=True)]
    return "\n".join(lines) + "\n"


def behaviour_lines(bh: dict, markdown: bool = False) -> list[str]:
    """The behaviour block of a report (`loops.report.behaviour_block`): its drone-steps and
    onsets, base vs LAE, with the paired bootstrap CI of the reduction and the paired t-test."""
    cfg = ", ".join(f"{k} {v}" for k, v in bh["config"].items())
    out = [f"Behaviour {bh['name']}" + (f" ({cfg})" if cfg else "") + ", counted after the "
           "grace period, summed per configuration:"]
    for key, what in (("steps", "drone-steps in it"), ("onsets", "onsets")):
        m = bh[key]
        red, ci = m["reduction"]["reduction_pct"], m["reduction"]["ci95"]
        p = m["paired"]
        text = (f"{what}: {m['base']:,} -> {m['edited']:,}"
                + (f" (rate {100 * m['base_rate']:.3f}% -> {100 * m['edited_rate']:.3f}% of "
                   "drone-steps)" if key == "steps" else "")
                + ("" if red is None else f", {red:.1f}% fewer (95% bootstrap CI "
                   f"[{ci[0]:.1f}, {ci[1]:.1f}])")
                + ("" if p is None else f"; paired t-test mean reduction "
                   f"{p['mean_reduction']:.2f} per configuration [{p['ci95'][0]:.2f}, "
                   f"{p['ci95'][1]:.2f}], p {p['p_text']}")
                + f"; configurations without it {m['configs_without_base']:,} -> "
                f"{m['configs_without_edited']:,}")
        out.append(("- " if markdown else "  ") + text)
    c, sc = bh["collisions"], bh["success"]
    red, ci = c["reduction"]["reduction_pct"], c["reduction"]["ci95"]
    p = sc["paired"]
    out.append(("- " if markdown else "  ") + f"beside it: collisions {c['base']:,} -> "
               f"{c['edited']:,}" + ("" if red is None else f" ({red:.1f}% fewer, 95% bootstrap "
                                     f"CI [{ci[0]:.1f}, {ci[1]:.1f}])")
               + f"; success {sc['base_rate']:.3f} -> {sc['edited_rate']:.3f}"
               + ("" if p is None else f" (successful drones per configuration "
                  f"{-p['mean_reduction']:+.3f}, 95% CI [{-p['ci95'][1]:.3f}, "
                  f"{-p['ci95'][0]:.3f}])"))
    return out


def _randomised_line(d: dict) -> str:
    spread = ", ".join(f"{k} x U({1 - v:g}, {1 + v:g})" for k, v in d["spread"].items())
    return (f"  randomised vehicle per configuration (seed {d['seed']}): {spread}; the same "
            "with and without LAE")


def format_report(r: dict) -> str:
    """A plain-text table of an evaluation report (`EvaluationReport.to_json`)."""
    b, e, s, t = r["base"], r["edited"], r["stats"], r["timing"]
    lines = [
        f"lae evaluate: {r['configs']} configurations x {r['n_drones']} drones, {r['steps']} "
        f"steps, deterministic, {r['devices']} device(s)",
        *([_randomised_line(r["randomised"])] if r.get("randomised") else []),
        f"  {'':30s} {'base':>10s} {'LAE':>10s}",
        f"  {'total collisions':30s} {b['total_collisions']:>10,d} {e['total_collisions']:>10,d}",
        *([f"  {'  reference count (per pair)':30s} {b['reference_total_collisions']:>10,d} "
           f"{e['reference_total_collisions']:>10,d}"] if "reference_total_collisions" in b
          else []),
        f"  {'zero-collision trajectories':30s} {b['zero_collision_trajectories']:>10,d} "
        f"{e['zero_collision_trajectories']:>10,d}",
        f"  {'average success rate':30s} {b['success_rate']:>10.3f} {e['success_rate']:>10.3f}",
        f"  {'  reference success (ever)':30s} {b['success_ever_rate']:>10.3f} "
        f"{e['success_ever_rate']:>10.3f}",
        f"  edit rate {100 * e['edit_rate']:.2f}% of drone-steps (flagged "
        f"{100 * e['flagged_rate']:.2f}%), {100 * e['drones_edited_fraction']:.1f}% of drones "
        "edited at least once" + (f"; {e['fallback_steps']:,} drone-steps with a non-finite "
                                  "observation or action got the fallback action"
                                  if e.get("fallback_steps") else ""),
        *([f"  collisions {s['collision_reduction_pct']:.1f}% fewer, 95% bootstrap CI "
           f"[{s['collision_reduction_ci95'][0]:.1f}, {s['collision_reduction_ci95'][1]:.1f}] "
           "(configurations resampled)"]
          if s.get("collision_reduction_ci95", [None])[0] is not None else []),
        f"  paired t-test: mean reduction {s['mean_reduction']:.3f} per configuration, 95% CI "
        f"[{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}], p {s['p_text']}"
        + (f" (log10 p = {s['log10_p']:.1f})" if s.get("log10_p") is not None else "")
        + ", Cohen's d "
        + ("undefined" if s["cohens_d"] is None else f"{s['cohens_d']:.2f}"),
        *(f"  {name:30s} {v['configs']:,d} configs: collisions {v['base']['total_collisions']:,d} "
          f"(drone {v['base']['drone_collisions']:,d}, column "
          f"{v['base']['obstacle_collisions']:,d}) -> {v['edited']['total_collisions']:,d} "
          f"(drone {v['edited']['drone_collisions']:,d}, column "
          f"{v['edited']['obstacle_collisions']:,d})"
          + ("" if v["collision_reduction_pct"] is None
             else f", {-v['collision_reduction_pct']:+.1f}%")
          for name, v in r.get("by_scenario", {}).items()),
        *([f"  probe: {r['probe']}"] if r.get("probe") else []),
        *([f"  trigger on the {tr['safe_drones']:,d} drones safe in the base run: "
           f"{100 * tr['safe_flagged_rate']:.2f}% of their steps flagged "
           f"({100 * tr['safe_ever_flagged_fraction']:.1f}% of them ever), "
           f"{100 * tr['safe_edit_rate']:.2f}% edited; on the {tr['colliding_drones']:,d} "
           f"colliding: {100 * tr['colliding_flagged_rate']:.2f}% flagged"]
          if (tr := s.get("trigger")) and tr["safe_drones"] and tr["colliding_drones"]
          else []),
        f"  drones clean in the base run that collide with LAE: "
        f"{s['clean_drones_colliding_edited']:,d} ({s['collisions_of_clean_drones_edited']:,d} "
        "collisions)",
        f"  never-edited configurations identical to base: {s['never_edited_identical']} "
        f"({s['never_edited_configs']} of {r['configs']})",
        f"  time: base {t['seconds_base']:.1f} s, LAE {t['seconds_edited']:.1f} s (overhead "
        f"x{t['edit_overhead_ratio']:.2f}), compile {t['compile_s']:.1f} s",
    ]
    if r.get("behaviour"):
        lines += behaviour_lines(r["behaviour"])
    if r.get("safety_filter"):
        lines += filter_lines(r)
    st = r.get("stochastic")
    if st:
        lines.append(f"  stochastic, {st['runs']} noise seeds (mean [95% CI]):")
        for m in ("total_collisions", "zero_collision_trajectories", "success_rate"):
            lines.append(f"    {m:28s} base {_ci(st['base'][m])}   LAE {_ci(st['edited'][m])}")
        w = st.get("where_base_collides", {})
        if "collision_reduction_pct" in w:
            pct = w["collision_reduction_pct"]
            ci = "" if pct["ci95"] is None else f" [{pct['ci95'][0]:.1f}, {pct['ci95'][1]:.1f}]"
            det = w.get("deterministic_collision_reduction_pct")
            same = "" if det is None else f" (without noise, the same: {det['mean']:.1f}%)"
            lines.append(f"    where the run's own base collides ({w['configs']['mean']:,.1f} "
                         f"configurations): collisions {pct['mean']:.1f}%{ci} fewer{same}; "
                         f"LAE's collisions in the others {w['edited_elsewhere']['mean']:,.1f}")
    if r.get("against"):
        lines.append(against_line(r["against"]))
    if r.get("files"):
        lines.append("  wrote " + ", ".join(r["files"]))
    return "\n".join(lines)


def filter_lines(r: dict) -> list[str]:
    """The safety filter's rows (`loops.report.filter_block`) beside base and LAE."""
    f, vs = r["safety_filter"], r["safety_filter"]["vs_base"]
    rows = (("base", r["base"], None), ("LAE", r["edited"], vs["lae"]),
            ("filter", f["filter"], vs["filter"]), ("LAE + filter", f["lae_filter"],
                                                    vs["lae_filter"]))
    out = [f"  safety filter (CBF, {', '.join(f'{k} {v}' for k, v in f['config'].items())}):",
           f"    {'':14s} {'collisions':>10s} {'fewer [95% CI]':>20s} {'zero-coll.':>10s} "
           f"{'success':>8s} {'clean hit':>9s} {'filtered':>9s} {'shift':>7s}"]
    for name, m, p in rows:
        red = "" if p is None or p["collision_reduction_pct"] is None else (
            f"{p['collision_reduction_pct']:.1f}% [{p['collision_reduction_ci95'][0]:.1f}, "
            f"{p['collision_reduction_ci95'][1]:.1f}]")
        hit = "" if p is None else f"{p['clean_drones_colliding']:,d}"
        filt = (f"{100 * m['intervention_rate']:.2f}%" if "intervention_rate" in m else "")
        shift = f"{m['mean_shift']:.2f}" if "mean_shift" in m else ""
        out.append(f"    {name:14s} {m['total_collisions']:>10,d} {red:>20s} "
                   f"{m['zero_collision_trajectories']:>10,d} {m['success_rate']:>8.3f} "
                   f"{hit:>9s} {filt:>9s} {shift:>7s}")
    c, i = f["lae_filter_vs_filter"]["collisions"], f["lae_filter_vs_filter"]["interventions"]
    left = f["left_by_filter_removed_by_lae"]
    out.append(f"    LAE + filter vs filter: collisions {c['mean_reduction']:+.3f} fewer per "
               f"configuration [{c['ci95'][0]:.3f}, {c['ci95'][1]:.3f}]; filtered drone-steps "
               f"{i['mean_reduction']:+.1f} fewer per configuration [{i['ci95'][0]:.1f}, "
               f"{i['ci95'][1]:.1f}]")
    out.append(f"    drones the filter alone leaves colliding that LAE alone flies clean: "
               f"{left['drones']:,d} ({left['collisions']:,d} collisions); shift: mean change "
               "of the commanded acceleration where filtered, m/s^2")
    if "timing" in f:
        t = f["timing"]
        out.append(f"    time: filter {t['seconds_filter']:.1f} s "
                   f"(x{t['filter_overhead_ratio']:.2f} the base run), LAE + filter "
                   f"{t['seconds_lae_filter']:.1f} s")
    return out


def read_against(other_file, seeds, base_collisions=None) -> dict:
    """The per-configuration collisions of the evaluation.json `other_file` (`lae evaluate
    --out`), checked to be of the configurations `seeds` (and their base collisions) before
    anything runs: otherwise a ConfigError naming --against. Returns {'file', 'seeds',
    'base_collisions', 'edited_collisions'} (lists of ints)."""
    path = Path(other_file)
    what = "an evaluation.json of `lae evaluate --out`"
    try:
        doc = check_fields(read_json(path, what), path, {"per_config": dict})
        per = check_fields(doc["per_config"], f"{path}: per_config",
                           {k: [int] for k in ("seeds", "base_collisions", "edited_collisions")})
    except ArtifactError as e:
        raise ConfigError(f"--against {e}") from None
    other = {k: per[k] for k in ("seeds", "base_collisions", "edited_collisions")}
    editor = doc.get("editor") if isinstance(doc.get("editor"), dict) else {}
    other["label"] = editor_label(editor.get("strategy"), editor.get("paper_editor")) if editor \
        else path.parent.name or str(path)
    if isinstance(doc.get("stochastic"), dict):
        other["stochastic"] = doc["stochastic"]  # Fig. 4 draws its bars beside this run's
    if other["seeds"] != [int(x) for x in seeds] or (
            base_collisions is not None
            and other["base_collisions"] != [int(x) for x in base_collisions]):
        raise ConfigError(f"--against {path}: evaluated on other configurations than these "
                          f"{len(seeds)} (its seeds or base collisions differ)")
    return {**other, "file": str(path)}


def editor_label(strategy: str | None, paper_editor: bool | None = None) -> str:
    """How a figure names an editor: the paper's (the LCWM alone) or the shipped kind."""
    if paper_editor or strategy == "lcwm":
        return "paper's editor (LCWM)"
    return {"gain": "LCWM + gain head"}.get(strategy, f"{strategy} editor")


def against(per_config: dict, other: dict) -> dict:
    """Two editors on the same configurations: this run's per-configuration arrays
    (`EvaluationReport.per_config`) paired against `other` (`read_against`): the paired t-test
    of per-configuration edited collisions, other - this (positive: this run has fewer)."""
    mine = [int(x) for x in per_config["edited_collisions"]]
    if [int(x) for x in per_config["base_collisions"]] != other["base_collisions"]:
        raise ConfigError(f"--against {other['file']}: its base run differs from this one")
    test = stats.paired_collision_test(other["edited_collisions"], mine)
    return {"file": other["file"], "other_total_collisions": sum(other["edited_collisions"]),
            "total_collisions": sum(mine), **test}


def against_line(a: dict) -> str:
    return (f"  against {a['file']}: {a['other_total_collisions']:,d} -> "
            f"{a['total_collisions']:,d} collisions, {a['mean_reduction']:.3f} fewer per "
            f"configuration, 95% CI [{a['ci95'][0]:.3f}, {a['ci95'][1]:.3f}], p {a['p_text']}")


def _ci(m: dict) -> str:
    if m["ci95"] is None:
        return f"{m['mean']:.3f}"
    return f"{m['mean']:.3f} [{m['ci95'][0]:.3f}, {m['ci95'][1]:.3f}]"
