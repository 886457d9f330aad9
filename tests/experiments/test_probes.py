"""Probes of the editing step (`experiments.probes`): the base run's references, the plug-ins
(a trigger and two rewrites) in the deployed step, and probed evaluations that must reduce to
known runs."""

import inspect

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import EnvConfig, make_worlds, rollout
from envs.state import DRONE, OBSTACLE
from experiments.probes import Probe, ProbeInputs, base_references, params_at
from lae_jax import act_fns, labels, lcwm
from lae_jax import classifier as clf
from lae_jax import editor as lae_editor
from lae_jax.editor import EditorConfig
from lae_jax.policy import init_policy
from lae_jax.seeds import LAE_EVAL
from loops import evaluate as ev

ENV = EnvConfig(episode_steps=200)
SEEDS = list(range(LAE_EVAL[0], LAE_EVAL[0] + 4))
ACTOR = init_policy(jax.random.PRNGKey(3))["actor"]
ECFG = EditorConfig()


def _editor(bias=1.3):
    c = clf.init_classifier(jax.random.PRNGKey(1))
    c["params"]["logit"]["bias"] = c["params"]["logit"]["bias"] + bias
    return {"classifier": c, "lcwm": lcwm.init_lcwm(jax.random.PRNGKey(2), "gru", 20)}


def test_base_references_match_the_labels_and_the_lcwm_targets():
    rng = np.random.default_rng(0)
    t_len, b, n, d = 40, 2, 3, 5
    events = np.zeros((t_len, b, n, 4), bool)
    events[..., DRONE] = rng.random((t_len, b, n)) < 0.05
    events[..., OBSTACLE] = rng.random((t_len, b, n)) < 0.05
    events[..., 2] = rng.random((t_len, b, n)) < 0.3  # floor: not a collision
    z = rng.normal(size=(t_len, b, n, d)).astype(np.float32)
    probe = Probe(trigger="oracle", edit="true_future", horizon_h=6, lookahead_m=4)
    oracle, future = (np.asarray(x) for x in base_references(jnp.asarray(events),
                                                             jnp.asarray(z), probe))
    collided = (events[..., DRONE] | events[..., OBSTACLE]).reshape(t_len, b * n)
    np.testing.assert_array_equal(oracle.reshape(t_len, -1), labels.unsafe_labels(collided, 6))
    ahead = labels.steps_to_next_collision(collided)
    for t in range(t_len):
        for k in range(b * n):
            tt = min(t + 4, t + ahead[t, k], t_len - 1)
            np.testing.assert_array_equal(future[t].reshape(b * n, d)[k],
                                          z[tt].reshape(b * n, d)[k])


def test_plug_ins_replace_the_trigger_and_the_rewrite_in_the_deployed_step():
    # The deployed step is Algorithm 1 alone: no probe keywords.
    assert list(inspect.signature(lae_editor.step).parameters) == ["params", "state", "z", "cfg"]
    params = _editor(10.0)  # flags everything
    state = lae_editor.init_state((4,), ECFG)
    z = jax.random.normal(jax.random.PRNGKey(0), (4, 30))
    for _ in range(ECFG.history_n):
        plain_state, plain, _, edited = lae_editor.step(params, state, z, ECFG)
        state = plain_state
    assert bool(edited.all())
    st = lae_editor.init_state((4,), ECFG)
    for _ in range(ECFG.history_n - 1):
        st, *_ = lae_editor.step(params, st, z, ECFG)
    part = np.asarray(z[:, 10:30])
    change = np.asarray(plain[:, 10:30]) - part
    _, zs, _, _ = lae_editor.step(params, st, z, EditorConfig(gain=0.0))
    np.testing.assert_array_equal(np.asarray(zs), np.asarray(z))
    _, z2, _, _ = lae_editor.step(params, st, z, EditorConfig(gain=2.0))
    np.testing.assert_allclose(np.asarray(z2[:, 10:30]), part + 2 * change, rtol=1e-5, atol=1e-6)
    # The probes' plug-ins, put in the params as `params_at` puts them at step t.
    t = 5
    future = jnp.ones((t + 1, 4, 20))
    oracle = jnp.zeros((t + 1, 4), bool)
    x = ProbeInputs(jnp.int32(t), oracle, future, jax.random.PRNGKey(0))
    tf = params_at(Probe(edit="true_future"), params, x, (4, 20))
    assert sorted(tf) == ["classifier", "true_future"]
    _, zt, _, _ = lae_editor.step(tf, st, z, ECFG)
    np.testing.assert_array_equal(np.asarray(zt[:, 10:30]), 1.0)
    rd = params_at(Probe(edit="random_direction"), params, x, (4, 20))
    u = jnp.zeros((4, 20)).at[:, 0].set(1.0)
    rd["random_direction"]["direction"] = u
    _, zd, _, _ = lae_editor.step(rd, st, z, ECFG)
    norm = np.linalg.norm(change, axis=-1)
    np.testing.assert_allclose(np.asarray(zd[:, 10]) - part[:, 0], norm, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(zd[:, 11:30]), part[:, 1:], rtol=1e-6)
    # The oracle's flags replace the classifier's: never flagged, never edited.
    orc = params_at(Probe(trigger="oracle"), params, x, (4, 20))
    assert sorted(orc) == ["lcwm", "oracle"]
    _, zn, flagged, edited = lae_editor.step(orc, st, z, ECFG)
    assert not bool(flagged.any()) and not bool(edited.any())
    np.testing.assert_array_equal(np.asarray(zn), np.asarray(z))


@pytest.fixture(scope="module")
def oracle_gain0():
    return ev.evaluate_lae(ACTOR, _editor(), EditorConfig(gain=0.0), ENV, SEEDS, batch=4,
                           progress=False, probe=Probe(trigger="oracle"))


def test_oracle_trigger_with_zero_gain_is_the_base_run_flagging_the_labelled_steps(
        oracle_gain0):
    r = oracle_gain0
    pd = r.per_drone
    # Z' = Z: the edited run is the base run, bit for bit.
    np.testing.assert_array_equal(pd["edited_collisions"], pd["base_collisions"])
    np.testing.assert_array_equal(pd["edited_final_pos"], pd["base_final_pos"])
    # ... and it flags exactly the drone-steps the base run labels unsafe (eq. 1, H = 250).
    worlds = make_worlds(ENV, SEEDS)
    ref = rollout(ENV, act_fns.base(), ACTOR, worlds, ENV.episode_steps, record=True)
    ev_ = np.asarray(ref.trace["events"])
    collided = (ev_[..., DRONE] | ev_[..., OBSTACLE]).reshape(ev_.shape[0], -1)
    unsafe = labels.unsafe_labels(collided, 250).sum(0).reshape(len(SEEDS), -1)
    assert unsafe.sum() > 0, "the test needs collisions in the base run"
    np.testing.assert_array_equal(np.round(pd["flagged_fraction"] * ENV.episode_steps), unsafe)
    assert r.probe["trigger"] == "oracle" and r.to_json()["probe"]["edit"] == "lcwm"


def test_probes_that_change_nothing_are_the_plain_evaluation():
    plain = ev.evaluate_lae(ACTOR, _editor(), ECFG, ENV, SEEDS, batch=4, progress=False)
    same = ev.evaluate_lae(ACTOR, _editor(), ECFG, ENV, SEEDS, batch=4, progress=False,
                           probe=Probe())
    np.testing.assert_array_equal(plain.per_drone["edited_final_pos"],
                                  same.per_drone["edited_final_pos"])
    # A true future with the oracle, and a random direction, do edit (and differ).
    tf = ev.evaluate_lae(ACTOR, _editor(), ECFG, ENV, SEEDS, batch=4, progress=False,
                         probe=Probe(edit="random_direction"))
    assert not np.array_equal(tf.per_drone["edited_final_pos"],
                              plain.per_drone["edited_final_pos"])
    with pytest.raises(ValueError, match="deterministic"):
        ev.evaluate_lae(ACTOR, _editor(), ECFG, ENV, SEEDS, batch=4, progress=False,
                        probe=Probe(trigger="oracle"), stochastic_runs=1)
    with pytest.raises(ValueError, match="trigger"):
        Probe(trigger="psychic")  # type: ignore[arg-type]


def test_action_sensitivity_reads_the_policy_on_each_edit():
    """Hand-checkable cases: with the true future equal to Z_t (t* = t) every true-future change
    is zero; an edit writing only one token moves the action as the policy's own forward pass
    says; a site of another width is refused."""
    from experiments.sensitivity import action_sensitivity
    from lae_jax import policy as lae_policy

    rng = np.random.default_rng(0)
    seg = rng.normal(size=(50, 30)).astype(np.float32)
    win = np.stack([np.arange(5, 25), np.arange(5, 25) + 3], -1)
    lc = lcwm.init_lcwm(jax.random.PRNGKey(2), "gru", 20)
    out = action_sensitivity(ACTOR, lc, seg, win, history_n=3)
    assert out["windows"] == 20
    z, hist = seg[win[:, 0]], np.stack([seg[win[:, 0] + k][:, 10:30] for k in (-2, -1, 0)], 1)
    pred = np.asarray(lcwm.predict(lc, jnp.asarray(hist)))
    act = lambda zz: np.asarray(lae_policy.act(ACTOR, lae_policy.mix(ACTOR, jnp.asarray(zz))))
    zo = z.copy()
    zo[:, 20:30] = pred[:, 10:]
    want = np.mean(np.linalg.norm(act(zo) - act(z), axis=-1))
    assert out["lcwm_obstacle"]["action_change"] == pytest.approx(want, rel=1e-4)
    assert out["latent_change"]["obstacle"] == pytest.approx(
        np.mean(np.linalg.norm(pred[:, 10:] - z[:, 20:30], axis=-1)), rel=1e-5)
    same = action_sensitivity(ACTOR, lc, seg, np.stack([win[:, 0], win[:, 0]], -1), 3)
    assert same["true_future_both"]["action_change"] == 0.0
    with pytest.raises(ValueError, match="z1_partial"):
        action_sensitivity(ACTOR, lcwm.init_lcwm(jax.random.PRNGKey(2), "gru", 30), seg, win, 3)
