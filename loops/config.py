"""Frozen, hashable configuration of a PPO training run (static under `jit`).

A run is (TrainConfig, seed): same config and seed give a bitwise-identical run on one machine.
The defaults are the hyper-parameters of the shipped policy (docs/training.md).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from envs.checks import check, field
from envs.config import ConfigError, EnvConfig
from lae_jax.files import check_fields, read_json
from lae_jax.policy import PolicyConfig
from lae_jax.seeds import POLICY_TRAIN


class TrainConfigError(ConfigError):
    """An invalid training configuration; the message names the field."""


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    """The collision replay curriculum of the reference (Huang et al. 2024)."""

    enabled: bool = True
    # events kept (the reference: 20, with 144 envs; we run more worlds)
    capacity: int = field(64, ge=1)
    snapshot_every: int = field(50, ge=1)  # policy steps between world snapshots (0.5 s)
    lookback: int = 150  # restart from the snapshot at least 1.5 s before the collision
    # at most one stored event per 5 s per episode
    min_gap: int = 500
    # a new episode starts from a stored event with this probability
    prob: float = field(0.75, ge=0.0, le=1.0)
    max_replays: int = field(10, ge=1)  # an event is dropped after this many replays
    # replay only after this fraction of training ("once they fly")
    start_fraction: float = field(0.1, ge=0.0, le=1.0)

    def __post_init__(self) -> None:
        check(self)


def training_env() -> EnvConfig:
    """The training world: the evaluation world with our reward shaping on top of the
    reference reward (see `envs.reward`): progress toward the goal paid at once, a bonus while
    within the goal radius and a graded one toward its centre, a column proximity warning,
    -20 (not -5) per collision, with the reward clip raised to match, and -20 per new floor or
    wall contact. None of it changes a metric. Training runs with the reference's motor (OU
    thrust) and sensor noise on, as the reference's obstacle runs did and the paper's policy was
    trained; every evaluation switches it off (the paper's Sec. IV-A)."""
    return EnvConfig(progress_reward=1.0, goal_bonus=0.05, goal_precision=0.05,
                     obstacle_proximity_penalty=0.05, collision_penalty=20.0, reward_clip=20.0,
                     room_penalty=20.0, stochastic=True)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A PPO run of the base policy: its world, network, replay curriculum and hyper-parameters."""

    env: EnvConfig = dataclasses.field(default_factory=training_env)
    policy: PolicyConfig = dataclasses.field(default_factory=PolicyConfig)
    replay: ReplayConfig = dataclasses.field(default_factory=ReplayConfig)
    seed: int = 0
    # Warm start: a finished policy run directory (`lae train-policy` output, `RUN/selected`, or
    # `lae_jax/assets/policy`) whose actor and critic, log-std included, replace the fresh
    # initialisation; "" = from scratch. A probe of how a change moves a trained policy (the
    # fine-tuning probes of docs/training-log.md), not how a shipped policy is trained: those
    # start from scratch. The manifest records the fingerprint of the parameters it started from.
    init_from: str = ""
    n_worlds: int = field(256, ge=1)  # parallel worlds B; agents per step = B * n_drones
    rollout_len: int = field(64, ge=1)  # policy steps per world per PPO update
    iters_per_chunk: int = field(8, ge=1)  # PPO updates per jitted chunk (one host round trip)
    # A whole number of chunks (n_worlds x n_drones x rollout_len x iters_per_chunk agent-steps
    # each): 420 chunks of 1,048,576, the 440.4M the shipped run trained (47.1 min,
    # docs/training.md; its schedules spanned 440,000,000: `--schedule_agent_steps 440000000`).
    total_agent_steps: int = field(440_401_920, ge=1)
    # The length of the schedules: the learning-rate decay, the collision-penalty ramp and the
    # replay start are fractions of it, and hold their final values beyond it. 0: the whole
    # run. A run longer than its schedule continues at the final learning rate.
    schedule_agent_steps: int = 0
    # Initial std of the Gaussian actor, exp(init_log_std) = 0.37 (the reference: 1.0). Set on the
    # actor's `log_std` after `init_policy`, so the network config stays the default one.
    init_log_std: float = field(-1.0, ge=None)
    # PPO.
    lr: float = field(1e-3, gt=0.0)
    # linear decay of the learning rate to this fraction
    lr_final_fraction: float = field(0.1, ge=0.0, le=1.0)
    adam_eps: float = field(1e-6, gt=0.0)
    # the reference: 0.99 (a 1 s horizon; too short to pay for reaching)
    gamma: float = field(0.995, gt=0.0, le=1.0)
    # 0.99, not 0.95: at 100 Hz, 0.95 gives a step's action (0.995 x 0.95)^50 = 6% of the
    # credit for a collision 0.5 s later, about the time a drone needs to steer around a column.
    gae_lambda: float = field(0.99, ge=0.0, le=1.0)
    clip: float = field(0.1, gt=0.0)
    value_clip: float = field(5.0, gt=0.0)
    vf_coef: float = field(0.5, ge=0.0)
    ent_coef: float = field(0.0, ge=0.0)
    max_grad_norm: float = field(5.0, gt=0.0)
    # 3, not 2: at 440M steps held-out success 0.855 against 0.835, collision rate 0.045 against
    # 0.099 (docs/training-log.md, variant table), for 1.43x the time per iteration
    # (bench/ppo_throughput.py).
    epochs: int = field(3, ge=1)
    minibatches: int = field(16, ge=1)
    # Collision-penalty ramp: 0 -> 1 linearly over this fraction of training (reference 0.3).
    penalty_ramp_fraction: float = field(0.3, ge=0.0, le=1.0)
    # Held-out validation during training (deterministic actions), from the top of POLICY_TRAIN,
    # which training episodes never draw (see `train_seed_range`).
    eval_worlds: int = field(128, ge=1)
    # chunks
    eval_every: int = field(6, ge=1)
    checkpoint_every: int = field(5, ge=1)  # chunks
    # the candidates of `lae pick-checkpoint` (the last 60 chunks)
    keep_checkpoints: int = field(12, ge=1)
    # size of the reserved top of POLICY_TRAIN
    validation_seeds: int = field(1_000_000, ge=1, lt=POLICY_TRAIN[1] - POLICY_TRAIN[0])

    def __post_init__(self) -> None:
        self.validate()

    @property
    def agents(self) -> int:
        return self.n_worlds * self.env.n_drones

    @property
    def steps_per_iter(self) -> int:
        """Agent-steps per PPO update."""
        return self.agents * self.rollout_len

    @property
    def steps_per_chunk(self) -> int:
        return self.steps_per_iter * self.iters_per_chunk

    @property
    def n_chunks(self) -> int:
        return self.total_agent_steps // self.steps_per_chunk  # whole: `validate` says so

    @property
    def schedule_steps(self) -> int:
        """Agent-steps the schedules span (`schedule_agent_steps`, or the whole run)."""
        return self.schedule_agent_steps or self.total_agent_steps

    @property
    def n_iters(self) -> int:
        return self.n_chunks * self.iters_per_chunk

    @property
    def train_seed_range(self) -> tuple[int, int]:
        lo, hi = POLICY_TRAIN
        return lo, hi - self.validation_seeds

    @property
    def validation_seed_start(self) -> int:
        return POLICY_TRAIN[1] - self.validation_seeds

    def validate(self) -> None:
        def fail(name: str, why: str) -> None:
            raise TrainConfigError(f"TrainConfig.{name}: {why}")

        check(self)  # every field's type and bounds; below, what holds across fields
        if self.policy.obs_dim != self.env.obs_size:
            fail("policy", f"obs_dim {self.policy.obs_dim} != env obs_size {self.env.obs_size}")
        chunk = self.steps_per_chunk
        if self.total_agent_steps % chunk:
            near = sorted({max(1, self.total_agent_steps // chunk) * chunk,
                           (self.total_agent_steps // chunk + 1) * chunk})
            fail("total_agent_steps", f"{self.total_agent_steps:,} is not a whole number of "
                 f"chunks of {chunk:,} agent-steps (n_worlds x n_drones x rollout_len x "
                 f"iters_per_chunk); the nearest: {' or '.join(map(str, near))}")
        if not 0 <= self.schedule_agent_steps <= self.total_agent_steps:
            fail("schedule_agent_steps", f"must lie in [0, total_agent_steps = "
                 f"{self.total_agent_steps}], got {self.schedule_agent_steps}")
        if (self.agents * self.rollout_len) % self.minibatches:
            fail("minibatches", f"must divide the {self.agents * self.rollout_len} samples")
        if self.replay.lookback % self.replay.snapshot_every:
            fail("replay.lookback", "must be a multiple of replay.snapshot_every")

    # ---- (de)serialisation ----------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        d = dict(d)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise TrainConfigError(f"TrainConfig: unknown field(s) {sorted(unknown)} (a run "
                                   "made by an older lae-jax? docs/training-log.md says which "
                                   "fields were removed)")
        if "env" in d:
            d["env"] = EnvConfig.from_dict(d["env"]) if isinstance(d["env"], dict) else d["env"]
        for name, sub in (("policy", PolicyConfig), ("replay", ReplayConfig)):
            if name in d and isinstance(d[name], dict):
                try:
                    d[name] = sub(**d[name])
                except TypeError as e:
                    raise TrainConfigError(f"TrainConfig.{name}: {e}") from e
        return cls(**_before_whole_chunks(cls, d))

    @classmethod
    def from_file(cls, path: str | Path) -> TrainConfig:
        doc = check_fields(read_json(path, "a JSON file of TrainConfig fields"), path, {})
        try:
            return cls.from_dict(doc)
        except (TypeError, ValueError) as e:  # a field of the wrong type, or out of range
            raise TrainConfigError(f"{path}: {e}") from None


def _before_whole_chunks(cls, d: dict[str, Any]) -> dict[str, Any]:
    """A run recorded before `total_agent_steps` had to be whole chunks trained the chunks that
    covered its request (rounded up) on schedules spanning the request itself: read it as that
    run, exactly (total = the chunks it trained, schedule = what it asked for), so its
    `--resume`, `--finalise` and manifest mean what they did."""
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    get = lambda k: d.get(k, defaults[k])  # noqa: E731
    env = d.get("env") or training_env()
    total = get("total_agent_steps")
    try:
        chunk = get("n_worlds") * env.n_drones * get("rollout_len") * get("iters_per_chunk")
        stale = chunk > 0 and total > 0 and total % chunk != 0
    except TypeError:  # a wrong type: the checks name it
        return d
    if not stale:
        return d
    return {**d, "total_agent_steps": -(-total // chunk) * chunk,
            "schedule_agent_steps": get("schedule_agent_steps") or total}
