"""`lae simulate` (the scripted controller in the simulator) and `lae export` (C headers).

    lae simulate [--count N] [--env.n_drones N] [--env.obstacle_density D] [--out DIR]
    lae export --policy RUN --classifier EDITOR_DIR --out c_runtime/gen
    lae export --random_seed 0 --site z1_partial --out c_runtime/build/generated
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Literal

from envs import ConfigError, EnvConfig
from envs.checks import Checked, field
from lae_cli.cli import Command
from lae_jax.figures_io import save_figure
from lae_jax.files import check_output_dir


@dataclasses.dataclass(frozen=True)
class SimulateOptions(Checked):
    """The flags of `lae simulate`."""

    count: int = field(64, ge=1)  # worlds, from --seed_start on
    seed_start: int = 0  # the first configuration seed
    env: EnvConfig = EnvConfig()  # the world; its episode_steps is the rollout's length
    out: Path = Path("out")  # the trajectory figure simulate_rollout.png
    json: bool = False  # print one JSON object


def run_simulate(o: SimulateOptions) -> int:
    import jax

    from envs import controller_act_fn, make_worlds, rollout, summarise
    from envs.plots import plot_rollout, world_trace

    config, steps = o.env, o.env.episode_steps
    check_output_dir(o.out)
    seeds = [o.seed_start + i for i in range(o.count)]
    worlds = make_worlds(config, seeds)
    act = controller_act_fn(config)
    t0 = time.perf_counter()
    result = rollout(config, act, None, worlds, steps, record=True)
    jax.block_until_ready(result.metrics)
    elapsed = time.perf_counter() - t0
    summary = summarise(result.metrics)
    summary.update(policy="geometric controller", steps=steps,
                   seconds_including_jit=round(elapsed, 3))
    fig_path = o.out / "simulate_rollout.png"
    tr = world_trace(result, 0, worlds)
    save_figure(plot_rollout(config, tr, title=f"geometric controller, configuration {seeds[0]}"),
                fig_path, dpi=120)
    summary["figure"] = str(fig_path)
    if o.json:
        print(json.dumps(summary))
    else:
        print(f"lae simulate: {o.count} worlds x {config.n_drones} drones, {steps} steps "
              f"({elapsed:.1f} s with compilation)")
        for k, v in summary.items():
            print(f"  {k:32s} {v}")
    return 0


@dataclasses.dataclass(frozen=True)
class ExportOptions(Checked):
    """The flags of `lae export`."""

    out: Path  # the directory for lae_config.h, lae_params.h and lae_golden.h
    policy: Path | None = None  # policy run directory
    # classifier run directory, or an editor directory holding {'classifier', 'lcwm'} when
    # --lcwm is left out
    classifier: Path | None = None
    lcwm: Path | None = None  # GRU LCWM run directory
    random_seed: int | None = None  # export seeded random stand-ins instead of artifacts
    # editing settings (default: from the manifests, else the defaults)
    site: Literal["z1_all", "z1_partial", "z2_all"] | None = None
    history_n: int | None = field(None, ge=1)
    threshold: float | None = field(None, ge=0.0, le=1.0)
    format: Literal["hex", "dec"] = "hex"  # float literals: hexfloat, or %.9g
    golden_n: int = field(8, ge=1)  # single-shot golden vectors
    golden_t: int = field(64, ge=1)  # golden Algorithm-1 sequence steps
    golden_seed: int = 0


def run_export(o: ExportOptions) -> int:
    from export.c_export import export_c

    overrides = {k: v for k, v in (("site", o.site), ("history_n", o.history_n),
                                   ("threshold", o.threshold)) if v is not None}
    if o.random_seed is not None and (o.policy or o.classifier or o.lcwm):
        raise ConfigError("--random_seed: give artifact directories or --random_seed, not both")
    if o.random_seed is None and not (o.policy and o.classifier):
        raise ConfigError("--policy and --classifier are required (or --random_seed for "
                          "stand-ins)")
    check_output_dir(o.out)
    print(json.dumps(export_c(o.out, policy=o.policy, classifier=o.classifier, lcwm=o.lcwm,
                              random_seed=o.random_seed, editor_overrides=overrides,
                              fmt=o.format, golden_n=o.golden_n, golden_t=o.golden_t,
                              golden_seed=o.golden_seed)))
    return 0


COMMANDS = (
    Command("simulate", "the scripted geometric controller in N worlds: a summary and a "
            "trajectory figure", run_simulate, SimulateOptions, writes=lambda o: o.out),
    Command("export", "the policy, classifier, LCWM and editing settings as the C runtime's "
            "headers, with golden vectors from JAX", run_export, ExportOptions,
            writes=lambda o: o.out),
)
