"""Held exploration noise (`TrainConfig.noise_hold`): a draw lasts `noise_hold` steps of each
world, a new one starts on its multiples, and the default keeps the per-step draws."""

import dataclasses

import jax
import numpy as np
import pytest

from envs import EnvConfig
from train import ppo
from train.config import ReplayConfig, TrainConfig, TrainConfigError

CFG = TrainConfig(
    env=EnvConfig(n_drones=2, obstacle_density=0.2, episode_steps=100, grace_steps=20),
    replay=ReplayConfig(capacity=8, snapshot_every=20, lookback=40, min_gap=40,
                        start_fraction=0.0),
    n_worlds=3, rollout_len=40, iters_per_chunk=1, total_agent_steps=3 * 2 * 40 * 4,
    epochs=1, minibatches=2, eval_worlds=4, eval_every=2, checkpoint_every=1,
)


def _noise(cfg):
    """(T, B, N, A) standardised exploration noise of one rollout, and the worlds' steps."""
    ts = ppo.init_train_state(cfg)
    steps = np.asarray(ts.env.pipeline_state.step)[None] + np.arange(cfg.rollout_len)[:, None]
    _, batch, _ = jax.jit(lambda t: ppo.collect(cfg, t))(ts)
    mean = ppo.action_mean(cfg, ts.params["actor"], batch["obs"])
    std = np.exp(np.asarray(ts.params["actor"]["log_std"]))
    return (np.asarray(batch["action"]) - np.asarray(mean)) / std, steps % 100


def test_noise_is_held_for_noise_hold_steps_of_each_world():
    eps, steps = _noise(dataclasses.replace(CFG, noise_hold=10))
    same = np.all(np.abs(eps[1:] - eps[:-1]) < 1e-4, axis=(-1, -2))  # (T-1, B)
    np.testing.assert_array_equal(same, (steps[1:] % 10) != 0)
    assert 0.5 < eps.std() < 2.0  # still a standard normal draw, scaled by the std


def test_default_draws_every_step_and_keeps_no_state():
    cfg = dataclasses.replace(CFG, noise_hold=1)
    assert ppo.init_train_state(cfg).noise is None
    eps, _ = _noise(cfg)
    assert not np.any(np.all(np.abs(eps[1:] - eps[:-1]) < 1e-4, axis=(-1, -2)))


def test_noise_hold_must_divide_the_snapshot_interval():
    with pytest.raises(TrainConfigError, match="noise_hold"):
        dataclasses.replace(CFG, noise_hold=7)
    with pytest.raises(TrainConfigError, match="noise_hold"):
        dataclasses.replace(CFG, noise_hold=0)
