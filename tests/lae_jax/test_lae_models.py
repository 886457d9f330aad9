"""Behaviour classifier and LCWM: sizes, loops/eval modes, BN folding, the GRU's equations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax import classifier as clf
from lae_jax import lcwm
from lae_jax.policy import param_count


def _random_stats(variables, key):
    """Non-trivial running statistics and BN affine (init has mean 0, var 1, scale 1)."""
    k1, k2, k3, k4 = jax.random.split(key, 4)
    v = jax.tree_util.tree_map(lambda x: x, variables)
    h = v["params"]["hidden"]["kernel"].shape[1]
    v["batch_stats"]["norm"]["mean"] = jax.random.normal(k1, (h,))
    v["batch_stats"]["norm"]["var"] = jax.random.uniform(k2, (h,), minval=0.2, maxval=3.0)
    v["params"]["norm"]["scale"] = jax.random.uniform(k3, (h,), minval=0.5, maxval=2.0)
    v["params"]["norm"]["bias"] = 0.3 * jax.random.normal(k4, (h,))
    return v


def test_classifier_parameter_count_is_about_2k():
    v = clf.init_classifier(jax.random.PRNGKey(0))
    assert param_count(v["params"]) == 30 * 64 + 64 + 2 * 64 + 64 + 1 == 2177
    assert param_count(v["batch_stats"]) == 128
    folded = clf.fold_batch_norm(v)
    assert sum(np.size(x) for x in folded.values()) == 2049


def test_classifier_train_mode_uses_batch_stats_dropout_and_updates_running_stats():
    v = clf.init_classifier(jax.random.PRNGKey(1))
    z = 3.0 + 2.0 * jax.random.normal(jax.random.PRNGKey(2), (256, 30))
    l1, stats1 = clf.apply_train(v, z, jax.random.PRNGKey(3))
    l2, _ = clf.apply_train(v, z, jax.random.PRNGKey(3))
    l3, _ = clf.apply_train(v, z, jax.random.PRNGKey(4))
    np.testing.assert_array_equal(l1, l2)  # same dropout key, same result
    assert not np.array_equal(l1, l3)  # another key drops other units
    # running mean moved towards the batch mean (momentum 0.99 from 0)
    h = z @ v["params"]["hidden"]["kernel"] + v["params"]["hidden"]["bias"]
    np.testing.assert_allclose(stats1["norm"]["mean"], 0.01 * h.mean(0), rtol=1e-4, atol=1e-6)
    # eval mode is deterministic and differs from train mode (other statistics, no dropout)
    e1, e2 = clf.apply_eval(v, z), clf.apply_eval(v, z)
    np.testing.assert_array_equal(e1, e2)
    assert not np.allclose(e1, l1)


def test_unsafe_prob_and_threshold_agree():
    v = _random_stats(clf.init_classifier(jax.random.PRNGKey(5)), jax.random.PRNGKey(6))
    z = jax.random.normal(jax.random.PRNGKey(7), (500, 30))
    p = clf.unsafe_prob(v, z)
    for t in (0.2, 0.5, 0.8):
        flags = clf.is_unsafe(v, z, t)
        assert 0 < int(flags.sum()) < 500 or t != 0.5  # non-trivial at 0.5
        logits = clf.apply_eval(v, z)
        far = np.abs(np.asarray(logits) - clf.logit_threshold(t)) > 1e-5
        np.testing.assert_array_equal(np.asarray(flags)[far], (np.asarray(p) > t)[far])
    assert clf.logit_threshold(0.5) == 0.0
    assert clf.logit_threshold(1.0) == np.inf and not bool(clf.is_unsafe(v, z, 1.0).any())


def test_batch_norm_folding_equals_eval_mode():
    v = _random_stats(clf.init_classifier(jax.random.PRNGKey(8)), jax.random.PRNGKey(9))
    v["params"]["hidden"]["bias"] = 0.5 * jax.random.normal(jax.random.PRNGKey(10), (64,))
    z = 2.0 * jax.random.normal(jax.random.PRNGKey(11), (1000, 30))
    ref = np.asarray(clf.apply_eval(v, z), np.float64)
    folded = clf.fold_batch_norm(v)
    got = np.asarray(clf.folded_logit(folded, z), np.float64)
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)
    # in float64 the algebra is exact: the only difference left is float32 rounding
    f64 = {k: np.asarray(x, np.float64) for k, x in folded.items()}
    z64 = np.asarray(z, np.float64)
    p, st = v["params"], v["batch_stats"]
    g = lambda x: np.asarray(x, np.float64)
    hid = (z64 @ g(p["hidden"]["kernel"]) + g(p["hidden"]["bias"]) - g(st["norm"]["mean"])) \
        / np.sqrt(g(st["norm"]["var"]) + 1e-5) * g(p["norm"]["scale"]) + g(p["norm"]["bias"])
    exact = np.maximum(hid, 0) @ g(p["logit"]["kernel"])[:, 0] + g(p["logit"]["bias"])[0]
    np.testing.assert_allclose(np.maximum(z64 @ f64["w1"] + f64["b1"], 0) @ f64["w2"]
                               + f64["b2"], exact, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("d,expected", [(30, 7070), (20, 5780)])
def test_gru_lcwm_parameter_count(d, expected):
    p = lcwm.init_lcwm(jax.random.PRNGKey(0), "gru", d)
    assert param_count(p) == expected
    # classifier (folded) + GRU at d = 30 is under the paper's 10k / 40 kB
    assert 2049 + 7070 < 10_000 and 4 * (2049 + 7070) < 40_000


def test_gru_matches_flax_gate_equations_written_out():
    """The cell's equations as documented (Flax, not PyTorch), in numpy float64."""
    key = jax.random.PRNGKey(12)
    p = lcwm.init_lcwm(key, "gru", 30)
    # give every bias a value (Flax initialises them to zero)
    leaves, tree = jax.tree_util.tree_flatten(p)
    keys = jax.random.split(key, len(leaves))
    p = jax.tree_util.tree_unflatten(
        tree, [x + 0.1 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys, strict=True)])
    c = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), p["cell"])
    assert set(c) == {"ir", "iz", "in", "hr", "hz", "hn"}
    assert "bias" not in c["hr"] and "bias" not in c["hz"] and "bias" in c["hn"]
    hist = np.asarray(jax.random.normal(jax.random.PRNGKey(13), (7, 3, 30)))
    sig = lambda x: 1 / (1 + np.exp(-x))
    h = np.zeros((7, 32))
    for i in range(3):
        x = hist[:, i].astype(np.float64)
        r = sig(x @ c["ir"]["kernel"] + c["ir"]["bias"] + h @ c["hr"]["kernel"])
        u = sig(x @ c["iz"]["kernel"] + c["iz"]["bias"] + h @ c["hz"]["kernel"])
        n = np.tanh(x @ c["in"]["kernel"] + c["in"]["bias"]
                    + r * (h @ c["hn"]["kernel"] + c["hn"]["bias"]))
        h_next = (1 - u) * n + u * h
        np.testing.assert_allclose(lcwm.gru_step(p, h.astype(np.float32), x.astype(np.float32)),
                                   h_next, atol=2e-6)
        h = h_next
    out = h @ np.asarray(p["head"]["kernel"], np.float64) + np.asarray(p["head"]["bias"])
    np.testing.assert_allclose(lcwm.predict(p, jnp.asarray(hist)), out, atol=5e-6)


def test_transformer_lcwm_shapes_and_config_roundtrip():
    p = lcwm.init_lcwm(jax.random.PRNGKey(14), "transformer", 20, history_n=3)
    cfg = lcwm.config_of(p)
    assert (cfg.kind, cfg.d, cfg.hidden, cfg.heads, cfg.mlp) == ("transformer", 20, 32, 2, 64)
    hist = jax.random.normal(jax.random.PRNGKey(15), (4, 8, 3, 20))
    out = lcwm.predict(p, hist)
    assert out.shape == (4, 8, 20) and bool(jnp.all(jnp.isfinite(out)))
    # the prediction depends on the order of the history (positions are learned)
    assert not np.allclose(out, lcwm.predict(p, hist[..., ::-1, :]))
    with pytest.raises(ValueError):
        lcwm.predict(p, jnp.zeros((1, 9, 20)))
    with pytest.raises(ValueError):
        lcwm.LCWMConfig(kind="lstm")


def test_lcwm_is_deterministic_under_jit():
    p = lcwm.init_lcwm(jax.random.PRNGKey(16), "gru", 30)
    hist = jax.random.normal(jax.random.PRNGKey(17), (64, 3, 30))
    a = jax.jit(lcwm.predict)(p, hist)
    b = jax.jit(lcwm.predict)(p, hist)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a, lcwm.predict(p, hist), atol=1e-6)
