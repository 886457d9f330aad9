"""The base-policy commands: `train-policy`, `pick-checkpoint`, `eval-policy`, `ship-policy`,
`distill-policy`.

    lae train-policy --out runs/policy [--config cfg.json] [--lr 3e-4 --env.n_drones 1]
    lae train-policy --out runs/policy --resume           # continue a killed run, bitwise
    lae pick-checkpoint --run RUN_DIR [--count 1000] [--max_minutes M] [--chunk N]
    lae eval-policy [--policy RUN_DIR] [--count N] [--seed_start S] [--json]
    lae ship-policy --run RUN_DIR [--eval_json FILE]      # install as lae_jax/assets/policy
    lae distill-policy --out DIR [--configs 64 --rounds 3]  # an MLP imitating the shipped one
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

from envs import ConfigError, EnvConfig
from envs.checks import Checked, field
from lae_cli.cli import Command
from lae_jax.assets import Regime
from lae_jax.errors import ArtifactError
from lae_jax.files import check_fields, check_output_dir, check_output_file, read_json
from lae_jax.loading import load
from lae_jax.seeds import POLICY_EVAL, range_of
from loops.config import TrainConfig
from loops.distill import DistillConfig


# ---- train-policy --------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class TrainOptions(Checked):
    """The flags of `lae train-policy` besides its TrainConfig."""

    out: Path  # the run directory to write
    resume: bool = False  # continue from the run's last checkpoint (with its config.json)
    finalise: bool = False  # write params/ and the manifest from a stopped run's last checkpoint
    progress: bool = True  # a progress bar on stderr


def run_train_policy(o: TrainOptions, cfg: TrainConfig) -> int:
    from lae_jax.policy import init_policy, param_count
    from loops.loop import finalise_from_checkpoint, train

    if o.finalise and o.resume:
        raise ConfigError("--resume and --finalise: give one (--resume trains on from the last "
                          "checkpoint, --finalise ends the run there)")
    if (o.finalise or o.resume) and not (o.out / "config.json").is_file():
        flag = "--finalise" if o.finalise else "--resume"
        raise ArtifactError(f"{o.out}: no run here to {flag[2:]} (no config.json); start one "
                            f"with lae train-policy --out {o.out}")
    if o.finalise:
        m = finalise_from_checkpoint(o.out)
        print(json.dumps({k: m.get(k) for k in ("agent_steps", "wall_s", "val_success_rate",
                                                "stopped_note")}))
        return 0
    check_output_dir(o.out)
    if o.resume and (o.out / "config.json").is_file() and cfg == TrainConfig():
        cfg = TrainConfig.from_file(o.out / "config.json")  # resume what was started
    import jax

    p = init_policy(jax.random.PRNGKey(0), cfg.policy)
    n_actor, n_critic = param_count(p["actor"]), param_count(p["critic"])
    print(f"lae train-policy: {cfg.n_chunks} chunks x {cfg.steps_per_chunk:,} agent-steps "
          f"({cfg.n_worlds} worlds x {cfg.env.n_drones} drones) -> {o.out}; policy "
          f"{n_actor:,} parameters (actor), {n_actor + n_critic:,} with the critic")
    summary = train(cfg, o.out, resume=o.resume, progress=o.progress)
    keys = ("agent_steps", "wall_s", "median_steps_per_s", "val_success_rate",
            "val_collision_rate", "time_to_val_success_0.8_s")
    print(json.dumps({k: summary.get(k) for k in keys}))
    return 0


# ---- pick-checkpoint -----------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class PickOptions(Checked):
    """The flags of `lae pick-checkpoint`."""

    run: Path  # the policy run directory (with checkpoints/)
    count: int = field(1000, ge=1)  # validation configurations (the top of POLICY_TRAIN)
    out: Path | None = None  # the finished run to write (default: RUN/selected)
    # only checkpoints written within this much training time
    max_minutes: float | None = field(None, gt=0.0)
    # validation worlds (the top of the range) on which each checkpoint's hover offset is
    # measured and trimmed before scoring; 0 = no trim
    trim_configs: int = 200
    # only the checkpoint of this chunk (a policy of a chosen strength), not the best one
    chunk: int | None = field(None, ge=1)
    progress: bool = True  # progress bars on stderr


def run_pick_checkpoint(o: PickOptions) -> int:
    from loops.select import select_checkpoint

    m = select_checkpoint(o.run, o.count, o.out, progress=o.progress,
                          max_wall_s=None if o.max_minutes is None else 60.0 * o.max_minutes,
                          trim_configs=o.trim_configs, chunk=o.chunk)
    print(f"lae pick-checkpoint: {len(m['selection']['candidates'])} checkpoints of {o.run} "
          f"on {o.count} validation configurations")
    for r in m["selection"]["candidates"]:
        mark = "  <- selected" if r["chunk"] == m["selected_chunk"] else ""
        print(f"  chunk {r['chunk']:5d} ({r['agent_steps'] / 1e6:6.1f}M steps): success "
              f"{r['success_rate']:.3f}, reached {r['reached_goal_rate']:.3f}, collision rate "
              f"{r['collision_rate']:.3f}"
              + (f", trim {tuple(r['trim_offset'])} m" if "trim_offset" in r else "") + mark)
    print(f"wrote {o.out or Path(o.run) / 'selected'}")
    return 0


# ---- eval-policy ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class EvalPolicyOptions(Checked):
    """The flags of `lae eval-policy`."""

    policy: Path | None = None  # policy run directory (default: the shipped policy)
    count: int = field(1000, ge=1)  # configurations, from --seed_start on
    seed_start: int = POLICY_EVAL[0]  # the first configuration seed (default: POLICY_EVAL)
    env: EnvConfig = EnvConfig()  # the world (deterministic)
    json: bool = False  # print one JSON object
    # a figure of the first --figure_configs configurations' trajectories ('' for none)
    figure: str = "out/eval_policy_trajectories.png"
    figure_configs: int = field(3, ge=1)


def run_eval_policy(o: EvalPolicyOptions) -> int:
    from loops.eval_policy import JSON_KEYS, evaluate_policy, trajectory_figure

    if o.figure:
        check_output_file(Path(o.figure))
    if range_of(o.seed_start) in ("lae_eval", "lae_validation"):
        print(f"lae eval-policy: warning: --seed_start {o.seed_start} lies in "
              f"{range_of(o.seed_start)}, the configurations LAE is chosen and reported on; the "
              f"policy's own held-out range starts at {POLICY_EVAL[0]}", file=sys.stderr)
    env_cfg = noise_free(o.env, "the policy is scored in the noise-free world (its training "
                         "episodes carry the noise)")
    run = load(o.policy, with_editor=False, with_configs=False)
    own = world_differences(run.policy_manifest["config"].get("env"), env_cfg)
    if own:
        print(f"lae eval-policy: note: the policy was trained in another world "
              f"({', '.join(own)}); evaluating in the one --env gives", file=sys.stderr)
    seeds = [o.seed_start + i for i in range(o.count)]
    ranges = {range_of(seeds[0]), range_of(seeds[-1])}
    t0 = time.perf_counter()
    m = evaluate_policy(run.actor, env_cfg, seeds, run.net)
    m["seconds"] = round(time.perf_counter() - t0, 2)
    m["seed_start"], m["seed_range"] = o.seed_start, "/".join(sorted(map(str, ranges)))
    m["policy"] = str(o.policy or "shipped")
    if o.figure:
        trajectory_figure(run.actor, run.net, env_cfg, seeds[: o.figure_configs],
                          Path(o.figure))
        m["figure"] = o.figure
    if o.json:
        print(json.dumps({k: m[k] for k in JSON_KEYS} | {k: m[k] for k in m if k not in
                                                         JSON_KEYS}))
    else:
        print(f"lae eval-policy: {m['worlds']} configurations x {env_cfg.n_drones} drones, "
              f"density {env_cfg.obstacle_density}, seeds {seeds[0]}..{seeds[-1]}, "
              f"deterministic ({m['seconds']} s)")
        for k, v in m.items():
            print(f"  {k:34s} {v}")
    return 0


# Fields that change the reward or the noise only: they leave a deterministic evaluation alone.
_REWARD_OR_NOISE = {"collision_penalty", "proximity_penalty", "reward_clip", "progress_reward",
                    "goal_bonus", "goal_precision", "goal_precision_radius",
                    "obstacle_proximity_penalty", "obstacle_proximity_zone", "room_penalty",
                    "stochastic", "thrust_noise_theta", "thrust_noise_sigma", "pos_noise",
                    "vel_noise", "gyro_noise"}


def noise_free(env_cfg: EnvConfig, why: str) -> EnvConfig:
    """`env_cfg` of a command that runs the noise-free world only; `--env.stochastic true`
    there is a ConfigError saying `why` and where the noise is flown instead."""
    if env_cfg.stochastic:
        raise ConfigError(f"--env.stochastic true: {why}; --stochastic_runs K of evaluate "
                          "flies LAE's configurations with the noise")
    return env_cfg


def world_differences(trained: dict | None, env_cfg: EnvConfig) -> list[str]:
    """'field=trained value' for each field of the world that moves a deterministic
    evaluation and differs between the policy's training world and `env_cfg`."""
    if not trained:
        return []
    t = EnvConfig.from_dict(trained)
    return [f"{f.name}={getattr(t, f.name)!r}" for f in dataclasses.fields(EnvConfig)
            if f.name not in _REWARD_OR_NOISE and getattr(t, f.name) != getattr(env_cfg, f.name)]


# ---- ship-policy ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ShipOptions(Checked):
    """The flags of `lae ship-policy`."""

    run: Path  # a finished policy run (e.g. RUN/selected)
    eval_json: Path | None = None  # the output of lae eval-policy --json, kept in the manifest
    extra_json: Path | None = None  # more manifest fields, as a JSON object
    # the shipped regime it becomes the policy of (lae_jax/assets/policy, or
    # lae_jax/assets/paper/policy for the paper's regime); refit its editor with lae pipeline
    # --ship --regime the same
    regime: Regime = "default"
    dest: Path | None = None  # install here instead (default: the regime's policy folder)


def run_ship_policy(o: ShipOptions) -> int:
    from lae_jax.assets import shipped
    from loops.ship import ship_policy

    def read(path):
        return None if path is None else check_fields(read_json(path, "a JSON object"), path, {})

    if o.dest is not None and o.regime != "default":
        raise ConfigError("lae ship-policy: --dest and --regime name two destinations; give one")
    dest = o.dest or shipped("policy", o.regime)
    m = ship_policy(o.run, dest, read(o.eval_json), read(o.extra_json))
    print(f"lae ship-policy: {o.run} -> {dest} (fingerprint {m.get('params_fingerprint')})")
    return 0


# ---- distill-policy ------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class DistillOptions(Checked):
    """The flags of `lae distill-policy` besides its DistillConfig."""

    out: Path  # the policy run directory written (network "mlp")
    teacher: Path | None = None  # the policy imitated (default: the shipped policy)
    json: bool = False  # print one JSON object
    progress: bool = True  # progress bars on stderr


def run_distill_policy(o: DistillOptions, cfg: DistillConfig) -> int:
    from loops.distill import distill

    m = distill(o.out, cfg, o.teacher, progress=o.progress)
    if o.json:
        print(json.dumps(m))
        return 0
    print(f"lae distill-policy: an MLP {list(cfg.hidden)} imitating "
          f"{o.teacher or 'the shipped policy'} ({m['seconds']:.0f} s)")
    for r in m["rounds"]:
        print(f"  round {r['round']}: {r['flown']:7s} flown on seeds {r['seeds'][0]}.."
              f"{r['seeds'][1]}: success {r['success_rate']:.3f}, collisions per drone "
              f"{r['collisions_per_drone']:.3f}; {r['samples']:,} samples, held-out MSE "
              f"{r['val_mse_initial']:.4f} -> {r['val_mse']:.4f}")
    print(f"wrote {o.out} (fingerprint {m['fingerprint'][:16]}...); score it with "
          f"lae eval-policy --policy {o.out}")
    return 0


def _train_kept(o: TrainOptions) -> str:
    from loops.checkpoint import checkpoint_dirs

    last = checkpoint_dirs(o.out)
    if not last:
        return f"no checkpoint was written yet in {o.out}: nothing to resume"
    return (f"the last checkpoint is {last[-1].name} in {o.out}/checkpoints: resume with "
            f"`lae train-policy --out {o.out} --resume`")


COMMANDS = (
    Command("train-policy", "independent PPO for the base policy on the CPU (--resume "
            "continues a killed run bitwise)", run_train_policy, TrainOptions, TrainConfig,
            writes=lambda o: o.out, kept=_train_kept),
    Command("pick-checkpoint", "hover-trims each retained checkpoint of a run, scores it on "
            "the reserved validation configurations and writes the best as a finished run",
            run_pick_checkpoint, PickOptions, writes=lambda o: o.out or o.run / "selected"),
    Command("ship-policy", "install a finished policy run as the package default "
            "(lae_jax/assets/policy, or --regime paper's); refit the editor on it with lae "
            "pipeline --ship",
            run_ship_policy, ShipOptions, writes=lambda o: o.dest),
    Command("distill-policy", "a second policy of another network: a plain MLP imitating the "
            "shipped one (DAgger), for LAE by site name (docs/library.md)", run_distill_policy,
            DistillOptions, DistillConfig, writes=lambda o: o.out),
    Command("eval-policy", "deterministic evaluation of a policy on N configurations and a "
            "trajectory figure", run_eval_policy, EvalPolicyOptions,
            writes=lambda o: Path(o.figure) if o.figure else None),
)
