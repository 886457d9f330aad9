"""The policy's split points compose back to the plain forward exactly (lae_jax/policy.py)."""

import jax
import jax.numpy as jnp
import numpy as np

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
