"""Tiny training settings the tests share (train, kill/resume, the CLI's reliability cases)."""

from envs import EnvConfig
from loops.config import ReplayConfig, TrainConfig

# Two drones in a dense forest, a short episode, few worlds: compiles and runs in seconds. The
# replay curriculum is on from the start, so its insert/sample paths run in the jitted loop too.
TINY = TrainConfig(
    env=EnvConfig(n_drones=2, obstacle_density=0.8, episode_steps=200, grace_steps=20),
    replay=ReplayConfig(capacity=8, snapshot_every=20, lookback=40, min_gap=40,
                        start_fraction=0.0),
    n_worlds=4, rollout_len=20, iters_per_chunk=2, total_agent_steps=4 * 2 * 20 * 2 * 4,
    epochs=1, minibatches=2, eval_worlds=4, eval_every=2, checkpoint_every=1,
    keep_checkpoints=10,
)
