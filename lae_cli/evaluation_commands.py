"""The commands that replay evaluation configurations, base policy against LAE: `demo`,
`select-configs` (which configurations), `evaluate`. Each is an options dataclass (its flags)
and a run function.

Several hosts: set LAE_DISTRIBUTED=1 (and JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES,
JAX_PROCESS_ID unless the cluster provides them) and start the same command on every host; see
`loops.sharding`. Only process 0 writes files.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Literal

from envs import ConfigError, EnvConfig, Randomisation, Randomised
from envs.checks import Checked, field
from envs.safety import CBFConfig
from experiments import demo, report
from experiments.probes import Probe
from lae_cli.cli import Command
from lae_cli.policy_commands import noise_free, world_differences
from lae_jax import behaviours, networks, sites
from lae_jax.assets import Regime
from lae_jax.behaviours import BehaviourSettings
from lae_jax.editor import EditorConfig
from lae_jax.eval_configs import write_configs
from lae_jax.files import check_output_dir, check_output_file
from lae_jax.loading import load
from lae_jax.seeds import LAE_EVAL, LAE_VALIDATION, REPLAY_RANGES, range_of
from loops import colliding_configs, lae_runs
from loops import evaluate as evaluation


def _is_writer() -> bool:
    import jax

    return jax.process_index() == 0


# ---- demo ----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class DemoOptions(Checked):
    """The flags of `lae demo`."""

    # only the first N shipped configurations (default: all 2,600; two for the paired test)
    limit: int | None = field(None, ge=2)
    out: Path = Path("out")  # figures and demo_report.json
    # the paper's LCWM editor: the shipped editor's LCWM without its outcome-trained gain head
    paper_editor: bool = False
    # which shipped policy, editor and configurations: the default policy, or the paper's
    # regime (a policy as weak as the paper's base policy, lae_jax/assets/paper/)
    regime: Regime = "default"
    json: bool = False  # print one JSON object
    progress: bool = True  # progress bars on stderr


def run_demo(o: DemoOptions) -> int:
    writer = _is_writer()
    if writer:
        check_output_dir(o.out)
    result = demo.run_demo(o.limit, o.out, progress=o.progress, write=writer,
                           paper_editor=o.paper_editor, regime=o.regime)
    if result.get("selection_warning"):
        print(f"lae demo: {result['selection_warning']}", file=sys.stderr)
    if o.json:
        print(json.dumps(result))
        return 0
    editor = result["editor"]
    regime = "" if o.regime == "default" else "the paper's regime, "
    print(f"lae demo: {regime}{result['configs']} evaluation configurations (8 drones, 20% "
          f"density, deterministic), editor {editor['strategy']} at {editor['site']}, n = "
          f"{editor['history_n']}")
    print(report.results_markdown(result))
    if writer:
        print(f"figures: {o.out}/fig3_base_vs_lae.png, {o.out}/fig5_trajectories.png "
              f"({result['seconds_total']:.0f} s)")
    return 0


# ---- select-configs ------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SelectOptions(Checked):
    """The flags of `lae select-configs`."""

    out: Path  # the evaluation-configuration file (JSON) to write
    policy: Path | None = None  # policy run directory (default: the shipped policy)
    # first seed scanned: in LAE_EVAL [9e8, 1e9) for evaluation configurations, or in
    # LAE_VALIDATION [8e8, 9e8) for those the editor's choices are made on
    seed_start: int = LAE_EVAL[0]
    count: int = field(colliding_configs.DEFAULT_COUNT, ge=1)  # colliding configurations to keep
    env: EnvConfig = EnvConfig()  # the world (deterministic)
    # keep configurations in which the base policy shows this behaviour instead of colliding
    # (lae_jax.behaviours: collision, near_speeding)
    behaviour: str = "collision"
    behaviours: BehaviourSettings = BehaviourSettings()  # the behaviours' settings
    # for a policy network other than the shipped one: the editor's site by name (its base run
    # reads it as the edited run does, lae_jax.sites), e.g. hidden_1:__call__
    site: str | None = None
    batch: int = field(lae_runs.DEFAULT_BATCH, ge=1)  # worlds per jitted chunk
    # give up after this many seeds (default 200 x count)
    max_scan: int | None = field(None, ge=1)
    json: bool = False  # print one JSON object
    progress: bool = True  # progress bars on stderr


def run_select(o: SelectOptions) -> int:
    if range_of(o.seed_start) not in REPLAY_RANGES:
        raise ConfigError(f"--seed_start {o.seed_start}: outside the evaluation range LAE_EVAL "
                          f"{list(LAE_EVAL)} and the validation range LAE_VALIDATION "
                          f"{list(LAE_VALIDATION)} (it would overlap "
                          f"{range_of(o.seed_start) or 'no named range'})")
    env_cfg = noise_free(o.env, "configurations are selected on the noise-free world")
    if o.behaviour not in behaviours.names():
        raise ConfigError(f"--behaviour: must be one of {behaviours.names()}, got "
                          f"{o.behaviour!r}")
    behaviour = o.behaviours.of(o.behaviour)
    check_output_file(o.out)
    run = load(o.policy, with_editor=False, with_configs=False)
    own = world_differences(run.policy_manifest["config"].get("env"), env_cfg)
    if own:
        print(f"lae select-configs: note: the policy was trained in another world "
              f"({', '.join(own)}); selecting in the one --env gives", file=sys.stderr)
    base_site = None
    if not networks.is_attention(run.net):
        if o.site is None:
            raise ConfigError(f"--site: a {networks.describe(run.net)[0]} policy needs the "
                              "editor's site (e.g. hidden_1:__call__)")
        try:
            site, _ = sites.check(run.net, run.actor, networks.obs_dim(run.net), o.site)
        except sites.SiteError as e:
            raise ConfigError(f"--site: {e}") from None
        base_site = EditorConfig(site=str(site))
    t0 = time.perf_counter()
    try:
        sel = colliding_configs.select(run.actor, env_cfg, o.seed_start, o.count,
                                       batch=o.batch, max_scan=o.max_scan, progress=o.progress,
                                       net=run.net, behaviour=behaviour, base_site=base_site)
    except colliding_configs.TooFewConfigs as e:
        raise ConfigError(f"{e}; " + ("lower --count (the seed range ends there)"
                                      if e.range_ended else "raise --max_scan or lower --count")
                          ) from None
    seconds = time.perf_counter() - t0
    if _is_writer():
        write_configs(o.out, sel, run.fingerprint, env_cfg, behaviour)
    scanned = sel.scanned[1] - sel.scanned[0]
    out = {"configs": sel.count, "out": str(o.out), "behaviour": o.behaviour,
           "seed_range_scanned": list(sel.scanned),
           "scanned": scanned, "fraction_colliding": sel.count / scanned,
           "base_total_collisions": int(sum(sel.base_collisions)),
           "policy_fingerprint": run.fingerprint, "seconds": round(seconds, 1)}
    if o.json:
        print(json.dumps(out))
    else:
        what = "colliding" if o.behaviour == "collision" else o.behaviour
        print(f"lae select-configs: {sel.count} {what} configurations among seeds "
              f"{sel.scanned[0]}..{sel.scanned[1] - 1} ({100 * sel.count / scanned:.1f}% of "
              f"{scanned} scanned) -> {o.out} ({seconds:.0f} s)")
    return 0


# ---- evaluate ------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class EvaluateOptions(Checked):
    """The flags of `lae evaluate`."""

    configs: Path | None = None  # evaluation-configuration file (default: the shipped one)
    editor: Path | None = None  # editor directory (default: the shipped editor)
    # the paper's LCWM editor inside --editor: an outcome-trained editor without its gain head
    paper_editor: bool = False
    policy: Path | None = None  # policy run directory (default: the shipped policy)
    limit: int | None = field(None, ge=2)  # only the first N configurations (at least two)
    stochastic_runs: int = 0  # also K runs with motor and sensor noise (the paper's Fig. 4: 10)
    noise_seed_start: int = 0  # the first of the K noise seeds
    threshold: float | None = field(None, ge=0.0, le=1.0)  # replace the classifier's threshold
    # replace the editor's gain: edits Z + G (target - Z); 0: none
    gain: float | None = field(None, ge=0.0)
    batch: int = field(lae_runs.DEFAULT_BATCH, ge=1)  # worlds per jitted chunk
    out: Path = Path("out")  # evaluation.json (with per-configuration arrays) and figures
    figures: bool = True  # write Fig. 3 (and 4, 5) into --out
    json: bool = False  # print one JSON object
    progress: bool = True  # progress bars on stderr
    # a probe of the editing step (experiments/probes.py; deterministic only)
    probe: Probe = Probe()
    # another editor's evaluation.json (lae evaluate --out DIR) on the same configurations:
    # this run's edited collisions paired against its, per configuration
    against: Path | None = None
    # fly every configuration under its own randomised vehicle (model mismatch): the half-width
    # of a uniform factor per field, e.g. --randomise.mass 0.2 (masses x U(0.8, 1.2)); the
    # same vehicle with and without LAE, drawn from --randomise_seed and the configuration
    randomise: Randomisation = Randomisation()
    randomise_seed: int = field(0, ge=0)
    # cbf: also fly the same worlds with the control-barrier safety filter (envs/safety.py)
    # behind the base policy and behind LAE (deterministic runs only)
    filter: Literal["none", "cbf"] = "none"
    cbf: CBFConfig = CBFConfig()


def run_evaluate(o: EvaluateOptions) -> int:
    t0 = time.perf_counter()
    if not o.probe.is_identity and o.stochastic_runs:
        raise ConfigError("--stochastic_runs with a probe (--probe.trigger/--probe.edit): "
                          "probes run deterministic only")
    if o.filter == "none" and o.cbf != CBFConfig():
        raise ConfigError("--cbf.*: the safety filter's numbers need --filter cbf")
    if o.filter != "none" and not o.probe.is_identity:
        raise ConfigError("--filter with a probe (--probe.trigger/--probe.edit): a probe runs "
                          "without the safety filter")
    run = load(o.policy, o.editor, o.configs, limit=o.limit, threshold=o.threshold,
               gain=o.gain, paper_editor=o.paper_editor)
    if _is_writer():
        check_output_dir(o.out)
    other = (None if o.against is None else
             report.read_against(o.against, run.seeds, run.base_collisions))
    if not o.probe.is_identity and not networks.is_attention(run.net):
        raise ConfigError("--probe: probes of the editing step run on the shipped network only")
    if ((o.probe.edit == "random_direction" or o.probe.search != "off")
            and run.edit_spec.strategy != "lcwm"):
        raise ConfigError(f"--probe: the LCWM's direction and the edit search need an LCWM "
                          f"editor, this one is {run.edit_spec.strategy!r}; add --paper_editor "
                          "for its LCWM")
    randomised = (None if o.randomise.is_identity else
                  Randomised(o.randomise, o.randomise_seed))
    rep = evaluation.evaluate_lae(
        run.actor, run.editor_params, run.editor_cfg, run.env_cfg, run.seeds, batch=o.batch,
        stochastic_runs=o.stochastic_runs, noise_seed_start=o.noise_seed_start,
        # the selection's base collisions were counted on the nominal vehicle
        expected_base_collisions=run.base_collisions if randomised is None else None,
        progress=o.progress, probe=None if o.probe.is_identity else o.probe, net=run.net,
        behaviour=run.behaviour, randomised=randomised,
        safety_filter=o.cbf if o.filter == "cbf" else None)
    result = rep.to_json()
    if other is not None:
        result["against"] = report.against(rep.per_config, other)
    result["configs_file"] = run.configs["path"]
    result["editor"] = {**run.editor_cfg.to_dict(), "dir": str(o.editor or "shipped"),
                        "strategy": run.edit_spec.strategy,
                        "edit_spec": run.edit_spec.to_dict()}
    selected_for = (run.configs.get("behaviour") or {}).get("name", "collision")
    if selected_for != run.behaviour.name:
        print(f"lae evaluate: note: the configurations were selected for {selected_for}, the "
              f"editor steers away from {run.behaviour.name}", file=sys.stderr)
    if _is_writer():
        result["files"] = _write_outputs(o, rep, run, result["editor"], other)
    result["seconds_total"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(result) if o.json else report.format_report(result))
    warning = colliding_configs.selection_warning(rep.stats, run.configs.get("numerics"))
    if warning:
        print(f"lae evaluate: {warning}", file=sys.stderr)
    return 0


def _write_outputs(o: EvaluateOptions, rep, run, editor: dict, other: dict | None) -> list[str]:
    from experiments import figures

    out = Path(o.out)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "evaluation.json"]
    doc = {**rep.to_json(arrays=True), "editor": {**editor, "paper_editor": o.paper_editor}}
    files[0].write_text(json.dumps(doc, indent=1) + "\n")
    if o.figures:
        files += figures.write_figures(out, rep, run.env_cfg, run.actor, run.editor_params,
                                       run.editor_cfg, net=run.net, against=other)
    return [str(f) for f in files]



COMMANDS = (
    Command("demo", "base policy vs LAE on the shipped evaluation configurations, with the "
            "shipped policy and editor (--regime paper: the paper's regime's): the results "
            "table and the figures", run_demo,
            DemoOptions, writes=lambda o: o.out),
    Command("select-configs", "the first N configurations of a seed range in which the base "
            "policy collides (LAE_EVAL, or LAE_VALIDATION for the editor's choices)",
            run_select, SelectOptions, writes=lambda o: o.out),
    Command("evaluate", "replay configurations with and without LAE: the paper's metrics, "
            "the paired t-test, per scenario and kind; probes of the editing step",
            run_evaluate, EvaluateOptions, writes=lambda o: o.out),
)
