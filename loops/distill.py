"""A second policy, written with no thought of LAE: a plain MLP (`lae_jax.mlp_policy`) trained
by imitation of the shipped policy, with DAgger (`lae distill-policy`).

    report = distill(out_dir, DistillConfig(configs=64, rounds=3))   # teacher: shipped policy

Round 1 flies the teacher on `configs` training configurations (POLICY_TRAIN seeds) and keeps
its observations and action means every `every`-th step; each later round flies the *student*
(the MLP fitted so far) on `configs` new configurations and labels the observations it reaches
with the teacher's action there (DAgger: the student learns to recover from its own mistakes,
which imitation of the teacher's states alone never shows it). After each round the MLP is
refitted on every sample so far (mean squared error on the action means, Adam, early-stopped on
the held-out configurations, `loops.fit.fit_loop`); the observation's mean and spread are those
of round 1's samples, set once and held fixed. Each round's flown student is scored on its own
configurations (success, collisions per drone), which is the learning curve of the manifest.

It is a minutes-long stand-in for "a policy of another network", not a policy as good as the
teacher: the point is a network whose latents LAE reads by site name (`hidden_0:__call__`,
docs/library.md).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from envs import ConfigError, EnvConfig, rollout
from envs.checks import Checked, field
from lae_jax import act_fns, networks
from lae_jax.loading import load
from lae_jax.mlp_policy import MLPActor, MLPConfig, init_mlp
from lae_jax.policy_artifact import policy_fingerprint, save_network_policy
from lae_jax.run_artifact import read_manifest
from lae_jax.seeds import POLICY_TRAIN
from loops import batch_run
from loops.collect import split_by_seed
from loops.fit import FitConfig, fit_loop

DEFAULT_FIT = FitConfig(lr=1e-3, batch_size=2048, max_epochs=40, patience=5)


@dataclasses.dataclass(frozen=True)
class DistillConfig(Checked):
    """The imitation: configurations per round, rounds, the kept steps, the MLP, its fit."""

    configs: int = field(64, ge=2)  # training configurations flown per round
    # 1: the teacher's states alone; more: DAgger rounds (the student flown in round 2
    # collides ten times as often as the teacher, in round 4 it is as good: docs/library.md)
    rounds: int = field(4, ge=1)
    every: int = field(5, ge=1)  # keep every every-th step of a flown episode
    # the first configuration seed: in POLICY_TRAIN, far beyond the PPO run's episodes
    seed_start: int = POLICY_TRAIN[0] + 900_000_000
    hidden: tuple[int, ...] = field((64, 64), ge=1)  # the MLP's tanh hidden layers
    fit: FitConfig = DEFAULT_FIT
    batch: int = field(64, ge=1)  # worlds per chunk

    def __post_init__(self) -> None:
        if isinstance(self.hidden, list):
            object.__setattr__(self, "hidden", tuple(self.hidden))
        super().__post_init__()
        last = self.seed_start + self.configs * self.rounds
        if not (POLICY_TRAIN[0] <= self.seed_start and last <= POLICY_TRAIN[1]):
            raise ConfigError(f"DistillConfig.seed_start: seeds {self.seed_start}..{last - 1} "
                              f"leave the training range POLICY_TRAIN {list(POLICY_TRAIN)}")

    def to_dict(self) -> dict:
        return {**dataclasses.asdict(self), "hidden": list(self.hidden),
                "fit": self.fit.to_dict()}


def _act_fn(teacher_net, student_net, fly_student: bool):
    """carry (teacher, student) params: flies the student's (or the teacher's) action; extras
    the teacher's action mean at the same observation."""
    teacher, student = act_fns.base(teacher_net), act_fns.base(student_net)

    def act(carry, obs):
        _, a_t, _ = teacher(carry[0], obs)
        a = student(carry[1], obs)[1] if fly_student else a_t
        return carry, a, {"teacher": a_t}

    return act


@dataclasses.dataclass(frozen=True)
class _Samples:
    """(teacher, student, worlds (B,)) -> per world: the kept observations (B, T', N, obs) and
    the teacher's action means there (B, T', N, 4), and the flown episode's success and
    collisions (B, N)."""

    env_cfg: EnvConfig
    teacher_net: Any
    student_net: Any
    fly_student: bool
    every: int

    def __call__(self, teacher, student, worlds):
        env_cfg, every = self.env_cfg, self.every
        act = _act_fn(self.teacher_net, self.student_net, self.fly_student)
        res = rollout(env_cfg, act, (teacher, student), worlds, env_cfg.episode_steps,
                      record=True, record_obs=True)
        out = {"obs": res.trace["obs"][::every], "action": res.trace["extras"]["teacher"][::every]}
        out = {k: jnp.swapaxes(v, 0, 1) for k, v in out.items()}
        return {**out, "success": res.metrics["success"], "collisions": res.metrics["collisions"]}


def fly(run, student_net, student, seeds, fly_student: bool, cfg: DistillConfig,
        progress: bool) -> dict:
    """One round's samples: {'obs' (S, obs), 'action' (S, 4), 'seed' (S,)} and the flown
    policy's success rate and collisions per drone."""
    fly_chunk = _Samples(run.env_cfg, run.net, student_net, fly_student, cfg.every)
    out, _ = batch_run.run_seeds(fly_chunk, (run.actor, student), run.env_cfg, seeds,
                                 batch=cfg.batch, progress=progress, desc="flying")
    per_world = out["obs"].shape[1] * out["obs"].shape[2]
    return {"obs": out["obs"].reshape(-1, out["obs"].shape[-1]),
            "action": out["action"].reshape(-1, out["action"].shape[-1]),
            "seed": np.repeat(np.asarray(seeds, np.int64), per_world),
            "success_rate": float(np.mean(out["success"])),
            "collisions_per_drone": float(np.mean(out["collisions"]))}


def fit_student(net: MLPActor, params: dict, obs: np.ndarray, action: np.ndarray,
                seed: np.ndarray, fit: FitConfig, progress: bool) -> tuple[dict, dict]:
    """The MLP fitted to the teacher's action means (MSE), early-stopped on the held-out
    configurations (every fit.val_every-th seed); starts from `params`."""
    val = split_by_seed(seed, fit.val_every)
    if val.all() or not val.any():
        raise ValueError(f"distill: {len(np.unique(seed))} configurations cannot be split into "
                         f"training and held-out ones (every {fit.val_every}-th is held out); "
                         "fly more configurations")
    train_net = MLPActor(net.cfg, batch_invariant=False)
    ot, at = jnp.asarray(obs[~val]), jnp.asarray(action[~val])
    ov, av = jnp.asarray(obs[val]), jnp.asarray(action[val])

    def loss_fn(p, _key, idx, o, a):
        pred = train_net.apply({"params": p}, o[idx])
        return jnp.mean((pred - a[idx]) ** 2), p

    @jax.jit
    def val_loss(p):
        return jnp.mean((train_net.apply({"params": p}, ov) - av) ** 2)

    optimizer = optax.adam(fit.lr)
    params, report = fit_loop(loss_fn, params, optimizer.init(params), optimizer, (ot, at),
                              int(ot.shape[0]), val_loss, fit, "distill", progress)
    return params, report


def distill(out_dir, cfg: DistillConfig = DistillConfig(), teacher=None,
            progress: bool = True) -> dict:
    """Imitate the teacher policy (default: the shipped one) with an MLP; writes the policy run
    in `out_dir` (a policy artifact of network "mlp", loadable wherever a policy is) and
    returns its manifest's metrics: per round the flown policy's success and collisions per
    drone, the samples, and the fit's held-out MSE."""
    t0 = time.perf_counter()
    run = load(teacher, with_editor=False, with_configs=False)
    net = MLPActor(MLPConfig(obs_dim=networks.obs_dim(run.net), hidden=cfg.hidden))
    student = init_mlp(jax.random.PRNGKey(cfg.fit.seed), net.cfg)
    pooled: dict[str, list] = {"obs": [], "action": [], "seed": []}
    rounds = []
    for r in range(cfg.rounds):
        start = cfg.seed_start + r * cfg.configs
        seeds = np.arange(start, start + cfg.configs, dtype=np.int64)
        flown = fly(run, net, student, seeds, r > 0, cfg, progress)
        for k in pooled:
            pooled[k].append(flown[k])
        if r == 0:  # the observation's standardisation, from the teacher's own states
            mean = flown["obs"].mean(0)
            std = np.maximum(flown["obs"].std(0), 1e-3)
            student = {**student, "obs_mean": jnp.asarray(mean, jnp.float32),
                       "obs_std": jnp.asarray(std, jnp.float32)}
        data = {k: np.concatenate(v) for k, v in pooled.items()}
        student, rep = fit_student(net, student, data["obs"], data["action"], data["seed"],
                                   cfg.fit, progress)
        rounds.append({"round": r + 1, "flown": "student" if r else "teacher",
                       "seeds": [int(seeds[0]), int(seeds[-1])],
                       "success_rate": flown["success_rate"],
                       "collisions_per_drone": flown["collisions_per_drone"],
                       "samples": int(len(data["seed"])),
                       "val_mse": rep["best_val_loss"], "val_mse_initial": rep["initial_val_loss"],
                       "epochs": rep["epochs"]})
    student = jax.tree_util.tree_map(np.asarray, jax.device_get(student))
    metrics = {"rounds": rounds, "seconds": round(time.perf_counter() - t0, 1)}
    env = run.policy_manifest["config"].get("env")
    save_network_policy(Path(out_dir), student, net,
                        {"distill": cfg.to_dict(), "teacher_fingerprint": run.fingerprint,
                         **({"env": env} if env is not None else {})}, metrics)
    read_manifest(Path(out_dir))  # written whole, or this raises
    metrics["fingerprint"] = policy_fingerprint(student)
    return metrics
