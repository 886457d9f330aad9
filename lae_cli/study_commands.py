"""The studies of the editor's choices: `sweep` (one setting over several values), `table1`
(every edit strategy beside the paper's numbers), `sensitivity` (how far each edit moves the
action). Each is an options dataclass (its flags) and a run function.

Several hosts: set LAE_DISTRIBUTED=1 (and JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES,
JAX_PROCESS_ID unless the cluster provides them) and start the same command on every host; see
`loops.sharding`. Only process 0 writes files.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from envs import ConfigError
from envs.checks import Checked, field
from experiments import sensitivity, sweep, sweep_params, table1
from experiments.gain import DEFAULT_FIT as GAIN_FIT
from experiments.pipeline import PipelineConfig
from lae_cli.cli import Command
from lae_jax.files import check_output_dir
from lae_jax.gain_editor import GainConfig


# ---- sweep ---------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SweepOptions(Checked):
    """The flags of `lae sweep` besides the PipelineConfig of a refitting sweep."""

    # threshold / gain (the editor evaluated per value), horizon (H), lookahead (m), history
    # (n), site, lcwm, collect_configs, strategy (refitted per value), or a strategy's
    # hyper-parameter strategies.NAME.FIELD with --strategy NAME
    param: str
    values: str  # comma-separated, e.g. 50,100,250
    # the configuration file to evaluate on: validation ones (lae select-configs --seed_start
    # 800000000)
    configs: Path
    # sweep.json, sweep.png, and the collected latents and fitted editors of a refitting
    # sweep (reused when rerun)
    out: Path
    policy: Path | None = None  # policy run directory (default: the shipped policy)
    editor: Path | None = None  # the editor of a threshold / gain sweep (default: shipped)
    # a threshold / gain sweep of the paper's LCWM editor inside --editor (no gain head)
    paper_editor: bool = False
    reference: str | None = None  # the value the others are compared with (default: current)
    # where collected latents and fitted editors are kept and reused (default: --out);
    # sweeps sharing it share their fits
    cache: Path | None = None
    limit: int | None = field(None, ge=2)  # only the first N configurations
    json: bool = False  # print one JSON object
    progress: bool = True  # progress bars on stderr


def _no_gain_stage(cfg: PipelineConfig) -> None:
    """`lae sweep` refits the paper's editor (stages 1-2) unless a strategy sweep names the
    gain row: the gain stage's flags would do nothing there, so they are refused rather than
    ignored."""
    given = [f for f, v in (("--gain_configs", cfg.gain_configs is not None),
                            ("--gain.*", cfg.gain != GainConfig()),
                            ("--gain_fit.*", cfg.gain_fit != GAIN_FIT)) if v]
    if given:
        raise ConfigError(f"{given[0]}: sweep refits and evaluates the paper's editor; "
                          "the gain head is fitted by the pipeline's stage 3, by fit-gain, "
                          "by table1's gain row and by a strategy sweep (--param strategy "
                          "--values ...,gain)")


def run_sweep(o: SweepOptions, cfg: PipelineConfig) -> int:
    values = sweep_params.parse_values(o.param, o.values)
    if not (o.param == "strategy" and sweep_params.GAIN_ROW in values):
        _no_gain_stage(cfg)
    if cfg.gain_configs == 0:
        raise ConfigError("--gain_configs 0: the gain row flies at least one configuration")
    check_output_dir(o.out)
    result = sweep.run_sweep(o.param, values, o.configs, o.out, policy_dir=o.policy,
                             editor_dir=o.editor, pipeline=cfg, reference=o.reference,
                             limit=o.limit, cache_dir=o.cache, progress=o.progress,
                             paper_editor=o.paper_editor)
    if o.json:
        print(json.dumps(result))
    else:
        print(sweep.format_sweep(result))
        print(f"files: {o.out}/sweep.json, {o.out}/sweep.png")
    return 0


# ---- table1 --------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Table1Options(Checked):
    """The flags of `lae table1` besides the PipelineConfig every row shares."""

    configs: Path | None = None  # configuration file (default: the shipped 2,600)
    # table1.json, table1.png, strategies.json, and the collected latents and fitted editors
    # (reused when rerun)
    out: Path = Path("table1")
    limit: int | None = field(None, ge=2)  # only the first N configurations
    policy: Path | None = None  # policy run directory (default: the shipped policy)
    json: bool = False  # print one JSON object
    progress: bool = True  # progress bars on stderr


def run_table1(o: Table1Options, cfg: PipelineConfig) -> int:
    if cfg.gain_configs == 0:
        raise ConfigError("--gain_configs 0: Table I's gain row flies at least one "
                          "configuration (leave it out: 500)")
    check_output_dir(o.out)
    result = table1.run_table1(o.out, o.configs, limit=o.limit, policy_dir=o.policy,
                               pipeline=cfg, progress=o.progress)
    if o.json:
        print(json.dumps(result))
    else:
        print(table1.format_table1(result))
        print(f"files: {o.out}/table1.json, {o.out}/table1.png, {o.out}/strategies.json")
    return 0


# ---- sensitivity ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SensitivityOptions(Checked):
    """The flags of `lae sensitivity`."""

    dataset: Path  # a collected latent dataset (lae pipeline writes OUT/dataset)
    policy: Path | None = None  # policy run directory (default: the shipped policy)
    editor: Path | None = None  # a z1_partial LCWM editor (default: the shipped editor)
    # LCWM windows drawn (seeded) from the held-out configurations
    windows: int = field(20000, ge=1)
    json: bool = False  # print one JSON object


def run_sensitivity(o: SensitivityOptions) -> int:
    out = sensitivity.run(o.dataset, o.policy, o.editor, o.windows)
    print(json.dumps(out) if o.json else sensitivity.format_sensitivity(out))
    return 0


def _cache_kept(o) -> str:
    return (f"the collected latents and fitted editors under {getattr(o, 'cache', None) or o.out}"
            " are kept: the same command reuses them")


COMMANDS = (
    Command("sweep", "one editor setting over several values (the paper's ablations), each "
            "paired with one base run: table, sweep.json, sweep.png", run_sweep, SweepOptions,
            PipelineConfig, writes=lambda o: o.out, kept=_cache_kept),
    Command("table1", "the paper's Table I: every edit strategy on the same configurations "
            "beside the paper's numbers: table1.json, table1.png", run_table1, Table1Options,
            PipelineConfig, writes=lambda o: o.out, kept=_cache_kept),
    Command("sensitivity", "how far the frozen policy's action moves under each edit of "
            "Z1[10:30], on collected LCWM windows", run_sensitivity, SensitivityOptions),
)
