"""Observation normalisation of training: running statistics against numpy, the fold into the
encoders against the normalised network, and a normalised run: bitwise deterministic,
bitwise resumable, and written out as a plain policy on raw observations."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_ppo_train import TINY

from lae_jax.artifacts import load_params, params_fingerprint, read_manifest
from lae_jax.policy import Actor, Critic, PolicyConfig, init_policy
from train import obs_norm, ppo
from train.checkpoint import checkpoint_dirs
from train.loop import train

NORM = dataclasses.replace(TINY, obs_norm=True)


def test_merge_matches_numpy_mean_and_variance():
    rng = np.random.default_rng(0)
    batches = [rng.normal(3.0, 5.0, (n, 4, 40)).astype(np.float32) for n in (7, 1, 30)]
    s = obs_norm.init(40)
    for b in batches:
        s = obs_norm.merge(s, jnp.asarray(b))
    allx = np.concatenate([b.reshape(-1, 40) for b in batches]).astype(np.float64)
    assert float(s.count) == allx.shape[0]
    np.testing.assert_allclose(np.asarray(s.mean), allx.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(s.var), allx.var(0), rtol=1e-4)


def test_identity_before_the_first_merge():
    x = jnp.linspace(-3.0, 3.0, 40)
    np.testing.assert_allclose(np.asarray(obs_norm.normalise(obs_norm.init(40), x)),
                               np.asarray(x), rtol=1e-6)
    assert obs_norm.normalise(None, x) is x


def test_fold_gives_the_normalised_network_on_raw_observations():
    cfg = PolicyConfig()
    params = init_policy(jax.random.PRNGKey(3), cfg)
    rng = np.random.default_rng(1)
    raw = jnp.asarray(rng.normal(0.0, 1.0, (64, 40)) * rng.uniform(0.01, 8.0, 40) + 2.0,
                      jnp.float32)
    stats = obs_norm.merge(obs_norm.init(40), raw)
    folded = obs_norm.fold_all(params, stats, cfg)
    a, c = Actor(cfg), Critic(cfg)
    want_z1 = a.apply({"params": params["actor"]}, obs_norm.normalise(stats, raw),
                      method=Actor.encode)
    got_z1 = a.apply({"params": folded["actor"]}, raw, method=Actor.encode)
    np.testing.assert_allclose(np.asarray(got_z1), np.asarray(want_z1), atol=2e-5)
    np.testing.assert_allclose(
        np.asarray(a.apply({"params": folded["actor"]}, raw)),
        np.asarray(a.apply({"params": params["actor"]}, obs_norm.normalise(stats, raw))),
        atol=2e-5)
    np.testing.assert_allclose(
        np.asarray(c.apply({"params": folded["critic"]}, raw)),
        np.asarray(c.apply({"params": params["critic"]}, obs_norm.normalise(stats, raw))),
        atol=2e-5)
    # The fold really changes the encoders (the statistics are far from the identity).
    k0 = params["actor"]["trunk"]["self_encoder"]["kernel"]
    assert not np.allclose(np.asarray(folded["actor"]["trunk"]["self_encoder"]["kernel"]),
                           np.asarray(k0))
    with pytest.raises(ValueError, match="inputs"):
        obs_norm.fold(params["actor"], stats, dataclasses.replace(cfg, self_dim=18,
                                                                   neigh_dim=13))


def test_off_keeps_the_state_of_older_runs():
    assert ppo.init_train_state(TINY).obs_stats is None
    n_off = len(jax.tree_util.tree_leaves(ppo.init_train_state(TINY)))
    n_on = len(jax.tree_util.tree_leaves(ppo.init_train_state(NORM)))
    assert n_on == n_off + 3


def test_normalised_run_is_deterministic_moves_its_statistics_and_resumes_bitwise(tmp_path):
    f = ppo.chunk_fn(NORM)
    a, _ = f(ppo.init_train_state(NORM))
    b, _ = f(ppo.init_train_state(NORM))
    assert params_fingerprint(jax.device_get(a)) == params_fingerprint(jax.device_get(b))
    n = NORM.iters_per_chunk * NORM.steps_per_iter
    assert float(a.obs_stats.count) == n
    assert not np.allclose(np.asarray(a.obs_stats.mean), 0.0)
    # A different trajectory from the unnormalised run of the same seed.
    plain, _ = ppo.chunk_fn(TINY)(ppo.init_train_state(TINY))
    assert params_fingerprint(jax.device_get(plain.params)) != params_fingerprint(
        jax.device_get(a.params))

    full, killed = tmp_path / "full", tmp_path / "killed"
    train(NORM, full, progress=False)
    train(NORM, killed, progress=False, stop_after=2)
    train(NORM, killed, resume=True, progress=False)
    assert read_manifest(full)["params_fingerprint"] == read_manifest(killed)["params_fingerprint"]
    # What the run wrote is the folded network: the plain actor on raw observations.
    from train import checkpoint as ck
    ts, _ = ck.restore(checkpoint_dirs(full)[-1], ppo.init_train_state(NORM), NORM.to_dict())
    written = load_params(full)
    obs = ts.env.obs.reshape(-1, 40)
    np.testing.assert_allclose(
        np.asarray(Actor(NORM.policy).apply({"params": written["actor"]}, obs)),
        np.asarray(Actor(NORM.policy).apply({"params": ts.params["actor"]},
                                            obs_norm.normalise(ts.obs_stats, obs))),
        atol=1e-4)
