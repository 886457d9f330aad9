"""The paper's evaluation figures from an `evaluate_lae` report (matplotlib `Figure`, no pyplot).

    fig3_bars(report).savefig("fig3.png")     # Fig. 3: base vs LAE on the three metrics
    fig4_bars(report).savefig("fig4.png")     # Fig. 4: the same over K noise seeds, 95% CIs
    filter_bars(report).savefig("f.png")      # base, LAE, the safety filter, LAE + filter
    fig5_pair(report, env_cfg, actor, editor_params, editor_cfg).savefig("fig5.png")
                                              # Fig. 5: one configuration without / with LAE
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from envs import EnvConfig, make_worlds, rollout
from envs.plots import plot_pair, world_trace
from experiments import paper
from experiments.report import editor_label
from lae_jax import act_fns, networks
from lae_jax.figures_io import save_figure
from lae_jax.strategies import name_of

_PANELS = (("total_collisions", "total collisions", "{:,.0f}"),
           ("zero_collision_trajectories", "zero-collision trajectories", "{:,.0f}"),
           ("success_rate", "average success rate", "{:.2f}"))
_COLOURS = ("tab:gray", "tab:blue")


def _bars(values, errors, title: str,
          names: tuple[str, ...] = ("base policy", "with LAE")) -> Figure:
    """values/errors: {metric: (one value per bar)}; errors are (lo, hi) offsets or None."""
    fig = Figure(figsize=(10 if len(names) == 2 else 12, 3.6), layout="constrained")
    colours = {2: _COLOURS, 3: ("tab:gray", "tab:orange", "tab:blue"),
               4: ("tab:gray", "tab:blue", "tab:green", "tab:purple")}[len(names)]
    x = list(range(len(names)))
    for i, (key, label, fmt) in enumerate(_PANELS):
        ax = fig.add_subplot(1, 3, i + 1)
        v = values[key]
        err = errors.get(key) if errors else None
        yerr = None if err is None else np.asarray(err, float).T  # (2, bars): lower, upper
        bars = ax.bar(x, v, color=colours, yerr=yerr, capsize=6 if yerr is not None else 0)
        for b, val in zip(bars, v, strict=True):
            ax.annotate(fmt.format(val), (b.get_x() + b.get_width() / 2, b.get_height()),
                        ha="center", va="bottom", fontsize=9, xytext=(0, 2),
                        textcoords="offset points")
        ax.set_xticks(x, names, fontsize=8 if len(names) > 2 else None)
        ax.set_title(label, fontsize=10)
        top = max(v) if yerr is None else max(np.add(v, yerr[1]))
        ax.set_ylim(0, top * 1.18 if top > 0 else 1.0)
        ax.spines[["top", "right"]].set_visible(False)
    fig.suptitle(title, fontsize=10)
    return fig


def fig3_bars(report) -> Figure:
    """Bars of total collisions, zero-collision trajectories and average success rate,
    base vs LAE, deterministic setting (the paper's Fig. 3)."""
    values = {k: (report.base[k], report.edited[k]) for k, _, _ in _PANELS}
    return _bars(values, None, f"{report.configs:,} configurations, deterministic")


def fig4_bars(report, against: dict | None = None, label: str = "with LAE") -> Figure:
    """The same with motor and sensor noise: means over K noise seeds with 95% CIs as error
    bars (the paper's Fig. 4). Needs `evaluate_lae(..., stochastic_runs=K)`. `against`: another
    editor's stochastic block on the same configurations and noise seeds
    (`experiments.report.read_against`), drawn between the base policy and this editor, whose
    bars are named `label`."""
    st = report.stochastic
    if not st:
        raise ValueError("fig4_bars: the report has no stochastic runs (stochastic_runs=K)")
    blocks = [st["base"], st["edited"]]
    names = ("base policy", label)
    if against is not None:
        other = against["stochastic"]
        same = lambda a, b: json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
        if not (same(other["noise_seeds"], st["noise_seeds"]) and same(other["base"], st["base"])):
            raise ValueError("fig4_bars: the other editor's noisy runs are not of these noise "
                             "seeds and base runs")
        blocks.insert(1, other["edited"])
        names = ("base policy", against["label"], label)
    values, errors = {}, {}
    for k, _, _ in _PANELS:
        values[k] = tuple(b[k]["mean"] for b in blocks)
        if all(b[k]["ci95"] is not None for b in blocks):
            errors[k] = [(b[k]["mean"] - b[k]["ci95"][0], b[k]["ci95"][1] - b[k]["mean"])
                         for b in blocks]
    return _bars(values, errors, f"{report.configs:,} configurations, stochastic, "
                                 f"{st['runs']} noise seeds (95% CI)", names)


def filter_bars(report) -> Figure:
    """Fig. 3 with the safety filter's rows (`loops.report.filter_block`): base, LAE, the filter
    behind the base policy and behind LAE, on the same configurations."""
    f = report.safety_filter
    if not f:
        raise ValueError("filter_bars: the report has no safety-filter runs (--filter cbf)")
    rows = (report.base, report.edited, f["filter"], f["lae_filter"])
    values = {k: tuple(r[k] for r in rows) for k, _, _ in _PANELS}
    rates = ", ".join(f"{n} {100 * f[k]['intervention_rate']:.1f}%"
                      for n, k in (("filter", "filter"), ("LAE + filter", "lae_filter")))
    return _bars(values, None, f"{report.configs:,} configurations, deterministic; drone-steps "
                               f"the filter overrode: {rates}",
                 ("base policy", "with LAE", "CBF filter", "LAE + filter"))


def showcase_config(report) -> int | None:
    """Index of the configuration Fig. 5 shows: the largest collision reduction, ties broken
    by the most drones succeeding with LAE, then the fewest edits; None if LAE reduced
    collisions nowhere."""
    pc, pd = report.per_config, report.per_drone
    gain = pc["base_collisions"] - pc["edited_collisions"]
    if gain.max() <= 0:
        return None
    ok = pd["edited_success"].sum(1)
    order = np.lexsort((pc["edited_steps"], -ok, -gain))  # last key is primary
    return int(order[0])


def replay_traces(env_cfg: EnvConfig, actor, editor_params, editor_cfg, seed: int,
                  steps: int | None = None, net=None):
    """Recorded rollouts of one configuration, base and LAE: (base trace, LAE trace, base
    per-drone metrics, LAE per-drone metrics, LAE edited steps (T, N) bool). `net`: the
    policy network (default the shipped one)."""
    steps = env_cfg.episode_steps if steps is None else steps
    worlds = make_worlds(env_cfg, [seed])
    if net is None or networks.is_attention(net):
        base_act = act_fns.base() if net is None else act_fns.base(net.cfg)
    else:
        base_act = act_fns.reading(net, (("z", editor_cfg.site_spec),), latents=False)
    base = rollout(env_cfg, base_act, actor, worlds, steps, record=True)
    carry = act_fns.edited_carry(actor, editor_params, editor_cfg, (1, env_cfg.n_drones))
    lae = rollout(env_cfg, act_fns.edited(editor_cfg, ("edited",), net), carry, worlds, steps,
                  record=True)
    return (world_trace(base, 0, worlds), world_trace(lae, 0, worlds), base.metrics,
            lae.metrics, np.asarray(lae.trace["extras"]["edited"][:, 0]))


def fig5_pair(report, env_cfg: EnvConfig, actor, editor_params, editor_cfg,
              index: int | None = None, net=None) -> Figure | None:
    """The same configuration without and with LAE, top-down, coloured by speed (the paper's
    Fig. 5). `index` into the report's configurations; default `showcase_config` (None when
    LAE reduced collisions nowhere: nothing to show)."""
    index = showcase_config(report) if index is None else index
    if index is None:
        return None
    pc = report.per_config
    seed = int(pc["seeds"][index])
    left, right, mb, ml, edits = replay_traces(env_cfg, actor, editor_params, editor_cfg, seed,
                                               report.steps, net)
    got = (int(np.sum(mb["collisions"])), int(np.sum(ml["collisions"])))
    want = (int(pc["base_collisions"][index]), int(pc["edited_collisions"][index]))
    if got != want:  # one world alone should replay its batched run bit for bit
        print(f"fig5_pair: configuration {seed} replays with {got} collisions, the evaluation "
              f"had {want}", file=sys.stderr)
    ok = (int(np.sum(mb["success"])), int(np.sum(ml["success"])))
    n = env_cfg.n_drones
    titles = (f"base policy ({ok[0]}/{n} succeed)",
              f"with LAE ({ok[1]}/{n} succeed, {100 * edits.mean():.1f}% of drone-steps edited)")
    fig = plot_pair(env_cfg, left, right, titles=titles,
                    suptitle=f"configuration {seed}, without and with LAE")
    t, i = np.nonzero(edits)  # where the editor replaced the latent: outside, both runs agree
    if t.size:
        ax = fig.axes[1]
        ax.scatter(right.pos[t, i, 0], right.pos[t, i, 1], s=4, c="tab:red", alpha=0.35,
                   linewidths=0, zorder=3, label="latent edited")
        ax.legend(loc="upper right", fontsize=7)
    return fig


def write_figures(out, report, env_cfg, actor, editor_params, editor_cfg,
                  net=None, against: dict | None = None) -> list[Path]:
    """Fig. 3 (and Fig. 4 when the report has stochastic runs, with the `against` editor's
    bars when it has them too; the safety filter's bars when it has its runs) and Fig. 5 into
    `out`; returns the files written. A probed
    report (`report.probe`) gets Fig. 3 only: Fig. 5 replays the plain editor."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "fig3_base_vs_lae.png"]
    save_figure(fig3_bars(report), files[-1], dpi=130)
    if report.stochastic is not None:
        files.append(out / "fig4_stochastic.png")
        with_other = against if against and against.get("stochastic") else None
        label = "with LAE" if with_other is None else editor_label(name_of(editor_params))
        save_figure(fig4_bars(report, with_other, label), files[-1], dpi=130)
    if report.safety_filter is not None:
        files.append(out / "fig_safety_filter.png")
        save_figure(filter_bars(report), files[-1], dpi=130)
    if report.probe is not None:
        return files
    fig5 = fig5_pair(report, env_cfg, actor, editor_params, editor_cfg, net=net)
    if fig5 is not None:
        files.append(out / "fig5_trajectories.png")
        save_figure(fig5, files[-1], dpi=130)
    return files


def sweep_figure(sweep: dict, path) -> Path:
    """`lae sweep`'s figure: per value, the collisions removed against the base run (95%
    bootstrap CI) beside the paper's where it gives them, and the zero-collision fraction and
    success rate."""
    rows = sweep["rows"]
    x = np.arange(len(rows))
    labels = [str(r["value"]) for r in rows]
    fig = Figure(figsize=(10, 3.6), layout="constrained")
    ax = fig.add_subplot(1, 2, 1)
    red = np.array([np.nan if r["reduction_pct"] is None else r["reduction_pct"] for r in rows])
    ci = np.array([[np.nan if c is None else c for c in r["reduction_ci95"]] for r in rows])
    ax.errorbar(x, red, yerr=np.stack([red - ci[:, 0], ci[:, 1] - red]), fmt="o-",
                capsize=5, color="tab:blue", label=f"ours ({sweep['configs']} configs)")
    theirs = [(i, r["paper"]["reduction_pct"]) for i, r in enumerate(rows)
              if r.get("paper", {}).get("reduction_pct") is not None]
    if theirs:
        px, py = zip(*theirs, strict=True)
        floor = min(0.0, float(np.nanmin(ci[:, 0]))) - 10.0  # beyond: drawn at the floor
        ax.plot(px, np.maximum(py, floor), "s", color="tab:orange",
                label=f"paper ({paper.CONFIGS:,} configs; its base {paper.BASE_COLLISIONS:,})")
        for i, v in theirs:
            if v < floor:
                ax.annotate(f"paper {v:,.0f}%", (i, floor), textcoords="offset points",
                            xytext=(0, 6), ha="center", fontsize=8, color="tab:orange")
    ax.axhline(90, color="tab:green", ls=":", lw=1, label="target 90%")
    ax.set_xticks(x, labels)
    ax.set_xlabel(sweep["param"])
    ax.set_ylabel("collisions fewer than base (%)")
    ax.legend(fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.plot(x, [r["zero_collision_fraction"] for r in rows], "o-", label="zero-collision fraction")
    ax2.plot(x, [r["success_rate"] for r in rows], "s-", label="success rate")
    ax2.axhline(sweep["base"]["success_rate"], color="tab:gray", ls="--", lw=1,
                label="base success")
    ax2.set_xticks(x, labels)
    ax2.set_xlabel(sweep["param"])
    ax2.set_ylim(0, 1)
    ax2.legend(fontsize=8)
    fig.suptitle(f"lae sweep {sweep['param']} (reference {sweep['reference']}), "
                 f"{sweep['seed_range_name']} configurations")
    path = Path(path)
    return save_figure(fig, path, dpi=110)


def table1_figure(table: dict, path) -> Path:
    """`lae table1`'s figure: per strategy, ours beside the paper's: collisions as a share of
    the base run's (log scale: the paper's autoencoder made 6.7x its base), the zero-collision
    fraction and the success rate."""
    names = list(table["rows"])
    rows = [table["rows"][k] for k in names]
    x = np.arange(len(names))
    n, n_paper = table["configs"], table["paper_configs"]
    base, base_paper = rows[0]["total_collisions"], rows[0]["paper"]["total_collisions"]
    fig = Figure(figsize=(13, 4.2), layout="constrained")
    share = lambda c, b: 100.0 * c / b if b else float("nan")  # no base collision: undefined
    panels = [("collisions, % of the base run's",
               lambda r: share(r["total_collisions"], base),
               lambda r: share(r["paper"]["total_collisions"], base_paper)),
              ("zero-collision fraction", lambda r: r["zero_collision_trajectories"] / n,
               lambda r: r["paper"]["zero_collision_trajectories"] / n_paper),
              ("success rate", lambda r: r["success_rate"], lambda r: r["paper"]["success_rate"])]
    for i, (title, ours, theirs) in enumerate(panels):
        ax = fig.add_subplot(1, 3, i + 1)
        ax.bar(x - 0.2, [ours(r) for r in rows], 0.4, label=f"ours ({n:,} configs)",
               color="tab:blue")
        ax.bar(x + 0.2, [float("nan") if r["paper"] is None else theirs(r) for r in rows], 0.4,
               label=f"paper ({n_paper:,}, its policy)", color="tab:orange")
        if i == 0:
            ax.set_yscale("log")
            ax.axhline(100.0, color="tab:gray", ls="--", lw=1)
            ax.legend(fontsize=8)
        else:
            ax.set_ylim(0, 1)
        ax.set_xticks(x, [paper.label(k) for k in names], rotation=40, ha="right", fontsize=8)
        ax.set_title(title)
    fig.suptitle(f"Table I: edit strategies, {table['seed_range_name']} configurations")
    path = Path(path)
    return save_figure(fig, path, dpi=110)
