"""The outcome-trained editor (`lae_jax.gain_editor`, `loops.outcomes`, `loops.fit_gain`): an
untrained one is the paper's editor bit for bit, a chosen gain edits as written and stays in
the policy's range, unflagged drones stay the base policy, an outcome is the clearance of the
future flown by hand, the samples do not depend on the chunking, and the fit lowers its own
held-out objective where the outcomes say a gain other than 1 is better."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import EnvConfig, make_worlds, rollout
from lae_jax import act_fns, gain_editor, lcwm
from lae_jax import classifier as clf
from lae_jax import editor as lae_editor
from lae_jax import policy as lae_policy
from lae_jax import strategies as st
from lae_jax.editor import EditorConfig
from lae_jax.editor_artifact import load_editor, save_editor
from lae_jax.gain_editor import GAINS, GainConfig
from lae_jax.policy import PolicyConfig, init_policy
from lae_jax.run_artifact import params_fingerprint
from lae_jax.seeds import LATENT_COLLECT
from loops import outcomes as oc
from loops.fit import FitConfig
from loops.fit_gain import fit_gain, utilities

ENV = EnvConfig(episode_steps=60)
ACTOR = init_policy(jax.random.PRNGKey(3))["actor"]
ECFG = EditorConfig()
LCWM = lcwm.init_lcwm(jax.random.PRNGKey(2), "gru", 20)
SEEDS = np.arange(LATENT_COLLECT[0], LATENT_COLLECT[0] + 3)
SMALL = GainConfig(lookahead=6, every=20)


def _classifier(bias):
    c = clf.init_classifier(jax.random.PRNGKey(1))
    c["params"]["logit"]["bias"] = c["params"]["logit"]["bias"] + bias
    return c


def _head_choosing(k: int, lo=-np.inf, hi=np.inf):
    """A "gain" strategy whose head always chooses GAINS[k], with bounds lo, hi."""
    p = gain_editor.init_gain(jax.random.PRNGKey(5), LCWM, 3, 20)
    p["head"]["h1"]["bias"] = jnp.zeros(len(GAINS)).at[k].set(1.0)
    p["lo"], p["hi"] = jnp.full((20,), lo, jnp.float32), jnp.full((20,), hi, jnp.float32)
    return p


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_an_untrained_gain_editor_is_the_paper_editor_bit_for_bit():
    hist = jax.random.normal(jax.random.PRNGKey(0), (5, 8, 3, 20))
    p = gain_editor.init_gain(jax.random.PRNGKey(5), LCWM, 3, 20)
    p["lo"], p["hi"] = jnp.full((20,), -0.1), jnp.full((20,), 0.1)  # tighter than the LCWM's
    paper = lcwm.predict(LCWM, hist)
    got = st.edit({"classifier": None, "gain": p}, hist, hist[..., -1, :])
    assert np.array_equal(np.asarray(got), np.asarray(paper))
    # and in the loop: the same flight as the LCWM editor, every drone edited (bias +20)
    worlds = make_worlds(ENV, SEEDS[:2])
    runs = []
    for strategy in ({"lcwm": LCWM}, {"gain": p}):
        e = {"classifier": _classifier(20.0), **strategy}
        carry = act_fns.edited_carry(ACTOR, e, ECFG, (2, ENV.n_drones))
        res = rollout(ENV, act_fns.edited(ECFG, ("edited",)), carry, worlds, 30, record=True)
        runs.append(res)
    assert np.asarray(runs[0].trace["extras"]["edited"]).any()
    assert np.array_equal(np.asarray(runs[0].trace["pos"]), np.asarray(runs[1].trace["pos"]))


def test_a_chosen_gain_edits_as_written_and_inside_the_range():
    hist = jax.random.normal(jax.random.PRNGKey(0), (4, 8, 3, 20))
    z = hist[..., -1, :]
    target = np.asarray(lcwm.predict(LCWM, hist))
    for k, g in enumerate(GAINS):
        got = np.asarray(gain_editor.edit(_head_choosing(k), hist, z))
        want = target if g == 1.0 else np.asarray(z) + np.float32(g) * (target - np.asarray(z))
        assert np.array_equal(got, want), g
    # clipped into [min(lo, target), max(hi, target)]: never past the policy's range, except
    # as far as the LCWM's own prediction goes
    got = np.asarray(gain_editor.edit(_head_choosing(GAINS.index(4.0), -0.5, 0.5), hist, z))
    assert np.all(got >= np.minimum(-0.5, target)) and np.all(got <= np.maximum(0.5, target))
    free = np.asarray(z) + 4.0 * (target - np.asarray(z))
    assert np.any(np.abs(free) > 0.5) and not np.array_equal(got, free)
    assert gain_editor.choose(_head_choosing(2), hist, z, target).shape == (4, 8, 1)


def test_unflagged_drones_stay_the_base_policy_bit_for_bit():
    e = {"classifier": _classifier(0.0), "gain": _head_choosing(GAINS.index(4.0))}
    obs = jax.random.normal(jax.random.PRNGKey(4), (6, 8, 40))
    full = lae_editor.EditorState(jnp.zeros((6, 8, 3, 20)), jnp.full((6, 8), 2, jnp.int32))
    _s, actions, x = lae_editor.lae_forward(ACTOR, e, full, obs, ECFG)
    base, _z1, _z2 = lae_policy.forward(ACTOR, obs, PolicyConfig())
    keep = ~np.asarray(x["edited"])
    assert keep.any() and (~keep).any()
    assert np.array_equal(np.asarray(actions)[keep], np.asarray(base)[keep])
    assert not np.array_equal(np.asarray(actions)[~keep], np.asarray(base)[~keep])


@pytest.fixture(scope="module")
def flown():
    e = {"classifier": _classifier(3.0), "lcwm": LCWM}
    return e, oc.collect_outcomes(ACTOR, e, ECFG, ENV, SEEDS, SMALL, batch=3, progress=False)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_an_outcome_is_the_clearance_of_the_future_flown_by_hand(flown):
    e, got = flown
    assert len(got["seed"]) > 0 and got["outcome"].shape == (len(got["seed"]), len(GAINS))
    assert np.all(got["lo"] <= got["hi"])
    # the first sample: replay its world to the sampled step, then fly each gain by hand
    seed, step = int(got["seed"][0]), int(got["step"][0])
    worlds = make_worlds(ENV, [seed])
    carry = act_fns.edited_carry(ACTOR, e, ECFG, (1, ENV.n_drones))
    act = act_fns.edited(ECFG, ("z",))
    if step:
        res = rollout(ENV, act, carry, worlds, step)
        carry, worlds = res.carry, res.state
    row = np.nonzero((got["seed"] == seed) & (got["step"] == step))[0]
    for k, g in enumerate(GAINS):
        c = carry.replace(editor=oc.with_gain(e, jnp.full((1, ENV.n_drones, 1), g)))
        ahead = rollout(ENV, act_fns.edited(ECFG), c, worlds, SMALL.lookahead, record=True)
        clear = oc.clearances(ENV, ahead.trace["pos"], worlds.pipeline_state.obstacles)
        best = np.asarray(jnp.min(clear, axis=0))[0]  # (N,)
        edited = np.nonzero(np.asarray(lae_editor.lae_forward(
            ACTOR, e, carry.state, worlds.obs, ECFG)[2]["edited"])[0])[0]
        assert len(edited) == len(row)
        np.testing.assert_allclose(got["outcome"][row, k], best[edited], rtol=0, atol=1e-6)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_the_samples_do_not_depend_on_the_chunking(flown):
    e, whole = flown
    split = oc.collect_outcomes(ACTOR, e, ECFG, ENV, SEEDS, SMALL, batch=2, progress=False)
    for k in ("seed", "step", "buffer", "z", "outcome", "lo", "hi"):
        assert np.array_equal(whole[k], split[k]), k


def _synthetic(n=4000, seed=0):
    """Outcomes where gain 4 keeps drones clear when the first history value is positive and
    gain 0 when it is not; gain 1 always leaves them at 0.05 m."""
    rng = np.random.default_rng(seed)
    buffer = rng.normal(size=(n, 3, 20)).astype(np.float32)
    good = np.where(buffer[:, 0, 0] > 0, GAINS.index(4.0), GAINS.index(0.0))
    outcome = np.full((n, len(GAINS)), 0.05, np.float32)
    outcome[np.arange(n), good] = 0.5
    return {"seed": LATENT_COLLECT[0] + np.arange(n) // 8, "buffer": buffer,
            "z": buffer[:, -1], "outcome": outcome,
            "lo": np.full(20, -3.0, np.float32), "hi": np.full(20, 3.0, np.float32)}


def test_the_fit_lowers_its_own_held_out_objective():
    data = _synthetic()
    params, rep = fit_gain(data, LCWM, GainConfig(penalty=0.01),
                           FitConfig(lr=1e-2, batch_size=256, max_epochs=60, patience=60),
                           progress=False)
    before, after = rep["val_choice_before"], rep["val_choice"]
    assert before["chosen_gain_fraction"]["1"] == 1.0  # untrained: the paper's edit
    assert before["objective"] == pytest.approx(before["paper_objective"])
    assert rep["best_val_loss"] < rep["initial_val_loss"]
    # the head's deployed choice closes most of the gap to the oracle on held-out seeds
    gap = before["objective"] - before["oracle_objective"]
    assert after["objective"] < before["objective"] - 0.8 * gap
    assert rep["head_params"] == gain_editor.head_param_count(params) < 2000
    u = utilities(data["outcome"], GainConfig())
    assert u.max() == 1.0 and u.min() == pytest.approx(0.05 / 0.3)


def test_artifact_round_trip_and_clear_errors(tmp_path):
    data = _synthetic(400)
    params, _rep = fit_gain(data, LCWM, SMALL, FitConfig(max_epochs=2), progress=False)
    e = {"classifier": clf.init_classifier(jax.random.PRNGKey(1)), "gain": params}
    save_editor(tmp_path, e, ECFG, clf.ClassifierConfig(), None, "fp",
                {"horizon_h": 60, "history_n": 3, "lookahead_m": 10}, strategy_cfg=SMALL)
    loaded, _ecfg, manifest = load_editor(tmp_path)
    assert manifest["config"]["strategy"]["name"] == "gain"
    assert params_fingerprint(loaded) == params_fingerprint(e)
    with pytest.raises(ValueError, match="both sides"):
        fit_gain({**data, "seed": np.full(400, LATENT_COLLECT[0] + 1)}, LCWM, progress=False)
    with pytest.raises(ValueError, match="d = 20"):
        fit_gain({**data, "buffer": data["buffer"][..., :10], "z": data["z"][:, :10]}, LCWM,
                 progress=False)
    with pytest.raises(ValueError, match="z1_partial"):
        oc.collect_outcomes(ACTOR, {"classifier": None, "lcwm": LCWM},
                            dataclasses.replace(ECFG, site="z1_all"), ENV, SEEDS)
    with pytest.raises(ValueError, match="'kdtree'"):
        oc.collect_outcomes(ACTOR, {"classifier": None, "kdtree": {}}, ECFG, ENV, SEEDS)
    # the paper's editor inside: the gain editor's own LCWM and classifier, the head dropped
    paper = st.paper_editor(loaded)
    assert set(paper) == {"classifier", "lcwm"} and st.paper_editor(paper) is paper
    assert (params_fingerprint(paper["lcwm"])
            == params_fingerprint(LCWM))
    with pytest.raises(ValueError, match="holds no LCWM"):
        st.paper_editor({"classifier": None, "kdtree": {}})
    with pytest.raises(Exception, match="safe_clearance"):
        GainConfig(safe_clearance=0.0)
