"""The policy's split points compose back to the plain forward exactly (lae_jax/policy.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax import policy as P


def _obs(n=64, seed=1):
    return jax.random.normal(jax.random.PRNGKey(seed), (n, 40)) * 3.0


def test_encode_mix_act_equals_call_bitwise():
    params = P.init_policy(jax.random.PRNGKey(0))
    actor = params["actor"]
    obs = _obs()
    plain = P.Actor().apply({"params": actor}, obs)
    z1 = P.encode(actor, obs)
    z2 = P.mix(actor, z1)
    split = P.act(actor, z2)
    np.testing.assert_array_equal(np.asarray(split), np.asarray(plain))
    mean, z1f, z2f = P.forward(actor, obs)
    np.testing.assert_array_equal(np.asarray(mean), np.asarray(plain))
    np.testing.assert_array_equal(np.asarray(z1f), np.asarray(z1))
    np.testing.assert_array_equal(np.asarray(z2f), np.asarray(z2))
    assert z1.shape == (64, 30) and z2.shape == (64, 30) and plain.shape == (64, 4)


def test_split_points_compose_under_jit_and_batch_shapes():
    actor = P.init_policy(jax.random.PRNGKey(2))["actor"]
    obs = _obs(48).reshape(6, 8, 40)  # (worlds, drones, 40)
    plain = jax.jit(lambda p, o: P.Actor().apply({"params": p}, o))(actor, obs)
    split = jax.jit(lambda p, o: P.act(p, P.mix(p, P.encode(p, o))))(actor, obs)
    np.testing.assert_array_equal(np.asarray(split), np.asarray(plain))


def test_editing_z1_partial_leaves_self_part_and_changes_action():
    actor = P.init_policy(jax.random.PRNGKey(3))["actor"]
    obs = _obs(8)
    z1 = P.encode(actor, obs)
    edited = z1.at[:, P.Z1_PARTIAL].set(0.0)
    np.testing.assert_array_equal(np.asarray(edited[:, P.Z1_SELF]), np.asarray(z1[:, P.Z1_SELF]))
    a0 = P.act(actor, P.mix(actor, z1))
    a1 = P.act(actor, P.mix(actor, edited))
    assert not np.allclose(np.asarray(a0), np.asarray(a1))


def test_trained_policy_split_points(tmp_path):
    """Also exact for non-initial weights (perturbed parameters)."""
    actor = P.init_policy(jax.random.PRNGKey(4))["actor"]
    actor = jax.tree_util.tree_map(
        lambda x: x + 0.3 * jax.random.normal(jax.random.PRNGKey(5), x.shape), actor)
    obs = _obs(32, seed=6)
    plain = P.Actor().apply({"params": actor}, obs)
    split = P.act(actor, P.mix(actor, P.encode(actor, obs)))
    np.testing.assert_array_equal(np.asarray(split), np.asarray(plain))
    assert jnp.all(jnp.isfinite(plain))


def _perturbed(seed):
    params = P.init_policy(jax.random.PRNGKey(seed))
    return jax.tree_util.tree_map(
        lambda x: x + 0.5 * jax.random.normal(jax.random.PRNGKey(seed + 100), x.shape), params)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_training_forward_is_the_module_function_and_gradient():
    """The feature-major training forward (`train_action_mean`, `train_value`) computes the
    modules' function on any leading shape, and the same parameter gradient."""
    params = _perturbed(7)
    obs = _obs(96, seed=8).reshape(4, 3, 8, 40)
    ref_mean = P.Actor(batch_invariant=False).apply({"params": params["actor"]}, obs)
    ref_v = P.Critic(batch_invariant=False).apply({"params": params["critic"]}, obs)
    mean = jax.jit(P.train_action_mean)(params["actor"], obs)
    v = jax.jit(P.train_value)(params["critic"], obs)
    assert mean.shape == ref_mean.shape == (4, 3, 8, 4) and v.shape == ref_v.shape == (4, 3, 8)
    np.testing.assert_allclose(np.asarray(mean), np.asarray(ref_mean), rtol=0, atol=2e-5)
    np.testing.assert_allclose(np.asarray(v), np.asarray(ref_v), rtol=0, atol=2e-5)
    # A different network gives a different answer (the comparison can fail).
    other = _perturbed(9)["actor"]
    assert np.abs(np.asarray(P.train_action_mean(other, obs) - ref_mean)).max() > 1e-2

    def loss(fn_a, fn_c):
        return lambda p: (jnp.sum(fn_a(p["actor"], obs) ** 2)
                          + jnp.sum(jnp.sin(fn_c(p["critic"], obs))))

    g_ref = jax.grad(loss(
        lambda a, o: P.Actor(batch_invariant=False).apply({"params": a}, o),
        lambda c, o: P.Critic(batch_invariant=False).apply({"params": c}, o)))(params)
    g = jax.grad(loss(P.train_action_mean, P.train_value))(params)
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(g_ref),
                            jax.tree_util.tree_leaves(g), strict=True):
        scale = float(np.abs(np.asarray(a)).max()) + 1.0
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=0, atol=1e-4 * scale,
                                   err_msg=jax.tree_util.keystr(path))


def test_training_forward_rejects_a_wrong_observation_size():
    params = P.init_policy(jax.random.PRNGKey(0))
    try:
        P.train_action_mean(params["actor"], jnp.zeros((3, 39)))
    except ValueError as e:
        assert "39" in str(e)
    else:
        raise AssertionError("a 39-value observation was accepted")
