"""GAE and the clipped PPO loss against small numpy references (loops/ppo.py)."""

import numpy as np
import pytest

from loops.config import TrainConfig
from loops.ppo import gae, gaussian_logp, ppo_loss


def gae_numpy(r, v, nv, d, gamma, lam):
    adv = np.zeros_like(r)
    a = np.zeros_like(r[0])
    for t in reversed(range(len(r))):
        delta = r[t] + gamma * nv[t] - v[t]
        a = delta + gamma * lam * (1.0 - d[t]) * a
        adv[t] = a
    return adv, adv + v


def test_gae_matches_numpy():
    rng = np.random.default_rng(0)
    t, b, n = 13, 3, 2
    r, v, nv = (rng.normal(size=(t, b, n)).astype(np.float32) for _ in range(3))
    d = (rng.random((t, b, n)) < 0.2).astype(np.float32)
    adv, ret = gae(r, v, nv, d, 0.99, 0.95)
    adv_np, ret_np = gae_numpy(r, v, nv, d, 0.99, 0.95)
    np.testing.assert_allclose(adv, adv_np, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, ret_np, rtol=1e-5, atol=1e-5)


def test_gae_lambda_one_is_discounted_return_with_bootstrap():
    r = np.ones((4, 1), np.float32)
    v = np.zeros((4, 1), np.float32)
    nv = np.zeros((4, 1), np.float32)
    nv[-1] = 10.0  # bootstrap value after the last step
    d = np.zeros((4, 1), np.float32)
    _, ret = gae(r, v, nv, d, 0.5, 1.0)
    assert np.isclose(float(ret[0, 0]), 1 + 0.5 + 0.25 + 0.125 + 0.0625 * 10.0)


def test_gaussian_logp():
    rng = np.random.default_rng(1)
    x, m = rng.normal(size=(5, 4)), rng.normal(size=(5, 4))
    ls = rng.normal(size=4) * 0.3
    s = np.exp(ls)
    ref = np.sum(-0.5 * ((x - m) / s) ** 2 - np.log(s) - 0.5 * np.log(2 * np.pi), -1)
    np.testing.assert_allclose(gaussian_logp(x, m, ls), ref, rtol=1e-5)


def test_ppo_loss_matches_numpy():
    cfg = TrainConfig(clip=0.1, value_clip=0.5, vf_coef=0.5, ent_coef=0.01)
    rng = np.random.default_rng(2)
    m = 64
    new_lp = rng.normal(size=m).astype(np.float32) * 0.2
    old_lp = rng.normal(size=m).astype(np.float32) * 0.2
    adv = rng.normal(size=m).astype(np.float32) * 3 + 1
    new_v, old_v, ret = (rng.normal(size=m).astype(np.float32) for _ in range(3))
    ent = np.float32(1.3)
    loss, aux = ppo_loss(new_lp, old_lp, adv, new_v, old_v, ret, ent, cfg)

    a = (adv - adv.mean()) / (adv.std() + 1e-8)
    ratio = np.exp(new_lp - old_lp)
    pg = -np.mean(np.minimum(ratio * a, np.clip(ratio, 0.9, 1.1) * a))
    vc = old_v + np.clip(new_v - old_v, -0.5, 0.5)
    vf = 0.5 * np.mean(np.maximum((new_v - ret) ** 2, (vc - ret) ** 2))
    np.testing.assert_allclose(aux["policy_loss"], pg, rtol=1e-5)
    np.testing.assert_allclose(aux["value_loss"], vf, rtol=1e-5)
    np.testing.assert_allclose(loss, pg + 0.5 * vf - 0.01 * ent, rtol=1e-5)
    np.testing.assert_allclose(aux["clip_fraction"], np.mean(np.abs(ratio - 1) > 0.1))


def test_the_shuffle_is_jaxs_permutation_bit_for_bit():
    import jax

    from loops.ppo import permutation

    for n, seed in ((1, 0), (2, 1), (7, 2), (1000, 3), (5 * 4096 + 3, 4), (1 << 17, 5)):
        key = jax.random.PRNGKey(seed)
        ours = np.asarray(jax.jit(permutation, static_argnums=1)(key, n))
        assert ours.dtype == np.int32
        np.testing.assert_array_equal(ours, np.asarray(jax.random.permutation(key, n)))
    assert sorted(ours) == list(range(1 << 17))


@pytest.mark.slow  # a long proof (a rollout compiles): `python -m pytest -m slow`
def test_the_shuffles_are_drawn_from_the_key_the_rollout_ends_with():
    import dataclasses

    import jax

    from loops import ppo

    cfg = dataclasses.replace(TrainConfig(), n_worlds=2, rollout_len=3, iters_per_chunk=1,
                              epochs=2)
    ts = ppo.init_train_state(cfg)
    after, batch, _ = jax.jit(lambda t: ppo.rollout(cfg, t))(ts)
    np.testing.assert_array_equal(after.key, ppo.key_after_rollout(cfg, ts.key))
    perms = ppo.shuffles(ts.key, cfg.epochs, cfg.steps_per_iter)
    assert perms.shape == (2, 3 * 2 * cfg.env.n_drones)
    with pytest.raises(ValueError, match="perms: expected shape"):
        ppo.update(cfg, ts.params, ts.opt_state, batch, perms[:1])
