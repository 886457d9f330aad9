"""The commands that fit an editor: `pipeline` (from a policy to a report, the editor on the
way) and `fit-gain` (the outcome-trained gain head). Each is an options dataclass (its flags)
and a run function.

Several hosts: set LAE_DISTRIBUTED=1 (and JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES,
JAX_PROCESS_ID unless the cluster provides them) and start the same command on every host; see
`loops.sharding`. Only process 0 writes files.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from envs import ConfigError
from envs.checks import Checked, field
from experiments import gain, pipeline
from experiments.gain import DEFAULT_FIT as GAIN_FIT
from experiments.pipeline import PipelineConfig
from lae_cli.cli import Command
from lae_jax.assets import Regime
from lae_jax.files import check_output_dir
from lae_jax.gain_editor import GainConfig
from lae_jax.seeds import LATENT_COLLECT
from loops.fit import FitConfig


# ---- pipeline ------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class PipelineOptions(Checked):
    """The flags of `lae pipeline` besides its PipelineConfig."""

    out: Path  # the report directory to write
    policy: Path | None = None  # policy run directory (default: the shipped policy)
    # afterwards, install the editor and the evaluation configurations as the package
    # defaults (lae_jax/assets/), beside the policy `lae ship-policy` installed there
    ship: bool = False
    # the shipped regime --ship installs into: the default, or the paper's regime
    # (lae_jax/assets/paper/)
    regime: Regime = "default"
    json: bool = False  # print the report as one JSON object
    progress: bool = True  # progress bars on stderr


def run_pipeline(o: PipelineOptions, cfg: PipelineConfig) -> int:
    # The latent dataset dominates: 2,000 configurations made 237 MB (the shipped editor's run).
    if o.regime != "default" and not o.ship:
        raise ConfigError("lae pipeline: --regime names where --ship installs; give --ship too")
    check_output_dir(o.out, need_bytes=cfg.collect_configs * 150_000 + 50_000_000)
    result = pipeline.run_pipeline(o.policy, o.out, cfg, progress=o.progress)
    if o.ship:
        print(f"lae pipeline: shipped the editor and configurations to "
              f"{pipeline.ship(o.out, regime=o.regime)}", file=sys.stderr)
    if o.json:
        print(json.dumps({k: v for k, v in result.items() if k != "per_config"}))
    else:
        print((o.out / "report.md").read_text())
        print(f"report: {o.out}/report.json, figures: {o.out}/*.png")
    return 0


# ---- fit-gain ------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class FitGainOptions(Checked):
    """The flags of `lae fit-gain`."""

    out: Path  # the editor directory to write, with each round's outcomes_R.npz (a rerun reuses)
    policy: Path | None = None  # policy run directory (default: the shipped policy)
    editor: Path | None = None  # the LCWM editor whose edit the head scales (default: shipped)
    configs: int = field(500, ge=2)  # collection configurations the outcomes are flown on
    seed_start: int = LATENT_COLLECT[0]  # the first of them (the collection range)
    # rounds > 1: the editor just fitted flies the next configurations and the head is refitted
    # on every round's outcomes (DAgger)
    rounds: int = field(1, ge=1)
    gain: GainConfig = GainConfig()  # the head, the outcomes and the objective
    fit: FitConfig = GAIN_FIT  # the head's optimisation
    batch: int = field(100, ge=1)  # worlds per jitted chunk of the outcomes
    json: bool = False  # print the fit's report as one JSON object
    progress: bool = True  # progress bars on stderr


def run_fit_gain(o: FitGainOptions) -> int:
    end = o.seed_start + o.rounds * o.configs
    if o.seed_start < LATENT_COLLECT[0] or end > LATENT_COLLECT[1]:
        raise ConfigError(f"--seed_start: the outcomes are flown on the collection range "
                          f"[{LATENT_COLLECT[0]:,}, {LATENT_COLLECT[1]:,}), got "
                          f"[{o.seed_start:,}, {end:,})")
    check_output_dir(o.out, need_bytes=o.rounds * o.configs * 40_000 + 10_000_000)
    rep = gain.run_fit_gain(o.out, o.policy, o.editor, o.configs, o.seed_start, o.gain, o.fit,
                            o.batch, o.progress, o.rounds)
    if o.json:
        print(json.dumps(rep))
        return 0
    print(gain.format_report(rep))
    print(f"editor: {o.out} (lae evaluate --editor {o.out})")
    return 0


def _pipeline_kept(o) -> str:
    return (f"the stages completed in {o.out} are kept ({o.out}/pipeline_stages.json): the same "
            "command resumes after them")


def _outcomes_kept(o) -> str:
    return (f"the outcomes of each completed round are kept ({o.out}/outcomes_R.npz): the same "
            "command reuses them")


COMMANDS = (
    Command("pipeline", "from a policy to a report: collect latents, fit the classifier and "
            "the LCWM, the gain head on outcomes, select colliding configurations, evaluate "
            "base vs LAE, figures",
            run_pipeline, PipelineOptions, PipelineConfig, writes=lambda o: o.out,
            kept=_pipeline_kept),
    Command("fit-gain", "the outcome-trained editor: the LCWM's edit at a gain a small head "
            "chooses per drone-step, trained on what each gain avoided when flown ahead",
            run_fit_gain, FitGainOptions, writes=lambda o: o.out, kept=_outcomes_kept),
)
