"""The hover trim (`loops.trim`): the folded bias is the shifted goal input, exactly; on the shipped
policy it moves the resting point by the shift, and a measured offset trimmed away leaves little."""

import jax
import numpy as np
import pytest

from envs import EnvConfig
from envs.observation import obs_layout
from lae_jax.policy import Actor, Critic
from loops.config import TrainConfig
from loops.trim import apply_trim, hover_offset, trim, trim_seeds


def _shipped():
    from lae_jax.assets import shipped
    from lae_jax.policy import init_policy
    from lae_jax.policy_artifact import load_policy
    from lae_jax.run_artifact import load_params

    actor, pcfg, _ = load_policy(None)
    full = load_params(shipped("policy"), like=init_policy(jax.random.PRNGKey(0), pcfg))
    return actor, full, pcfg


def test_trim_is_the_goal_input_shifted():
    actor, full, pcfg = _shipped()
    c = np.array([0.3, -0.2, 0.1], np.float32)
    obs = np.asarray(jax.random.normal(jax.random.PRNGKey(1), (5, 8, pcfg.obs_dim)))
    shifted = obs.copy()
    shifted[..., obs_layout(EnvConfig())["rel_goal"]] += c
    before = jax.tree_util.tree_map(np.array, full)
    t = apply_trim(full, c)
    for net, name in ((Actor(pcfg), "actor"), (Critic(pcfg), "critic")):
        got = np.asarray(net.apply({"params": t[name]}, obs))
        want = np.asarray(net.apply({"params": full[name]}, shifted))
        np.testing.assert_allclose(got, want, atol=2e-5)
        assert not np.allclose(got, np.asarray(net.apply({"params": full[name]}, obs)), atol=1e-3)
    # The input is not touched, and an actor alone is trimmed like the actor of the pair.
    jax.tree_util.tree_map(np.testing.assert_array_equal, before, full)
    jax.tree_util.tree_map(np.testing.assert_array_equal, apply_trim(actor, c), t["actor"])
    for bad in ([0.1, 0.2], [0.0, np.nan, 0.0]):
        with pytest.raises(ValueError, match="trim offset"):
            apply_trim(actor, bad)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_trim_moves_the_resting_point_and_cancels_a_measured_offset():
    actor, _, pcfg = _shipped()
    env, cfg = EnvConfig(), TrainConfig()
    seeds = trim_seeds(cfg.validation_seed_start, cfg.validation_seeds, 24)
    assert seeds[-1] == cfg.validation_seed_start + cfg.validation_seeds - 1
    r0 = hover_offset(actor, env, seeds, pcfg)
    assert r0["drones"] > 20
    # A policy that reads (p - g) - c where it read p - g rests c further from its goal.
    c = np.array([0.3, -0.2, 0.1], np.float32)
    off = apply_trim(actor, -c)
    moved = hover_offset(off, env, seeds, pcfg)
    assert np.linalg.norm(moved["offset"] - (r0["offset"] + c)) < 0.08, (r0, moved)
    # One trim by the measured offset brings it back to its goal.
    back_actor, info = trim(off, env, seeds, pcfg)
    assert info["offset"] == [round(float(x), 4) for x in moved["offset"]]
    back = hover_offset(back_actor, env, seeds, pcfg)["offset"]
    assert np.linalg.norm(back) < 0.05 and np.linalg.norm(moved["offset"]) > 0.2, back
    # No drone near its goal: nothing to trim.
    none = hover_offset(actor, env, seeds[:2], pcfg, radius=1e-6)
    assert none["drones"] == 0 and not none["offset"].any()
    with pytest.raises(ValueError, match="trim configs"):
        trim_seeds(cfg.validation_seed_start, cfg.validation_seeds, 0)
