"""Table I's edit strategies (`lae_jax.strategies`, fitted by `loops.fit_strategies`) on a small
collection of a random policy: each fit lowers its own loss, an edit touches only the edited
drone-steps, shapes and dtypes hold, artifacts round-trip, bad settings are clear errors
(`lae table1` itself: tests/experiments/test_table1.py)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import EnvConfig
from lae_jax import classifier as clf
from lae_jax import editor as lae_editor
from lae_jax import policy as lae_policy
from lae_jax import strategies as st
from lae_jax import triggers
from lae_jax.editor import EditorConfig
from lae_jax.editor_artifact import load_editor, save_editor
from lae_jax.policy import PolicyConfig, init_policy
from lae_jax.run_artifact import params_fingerprint, save_params, write_manifest
from lae_jax.seeds import LATENT_COLLECT
from loops.collect import CollectConfig, collect_latents, load_dataset
from loops.fit import FitConfig
from loops.fit_strategies import fit_strategy

# Fits every Table I alternative once (a minute): long, `-m slow`.
pytestmark = pytest.mark.slow

ENV = EnvConfig(episode_steps=200)
SMALL = st.StrategySettings(kdtree=st.KDTreeConfig(store=256),
                            sae=st.SAEConfig(units=4, scale=3.0),
                            umap=st.UMAPConfig(points=512), max_samples=4000)
FIT = FitConfig(max_epochs=4, patience=4, batch_size=256)
NETWORKS = ("sae", "umap", "barlow", "ae")
# A trigger plug-in that flags what the test chooses (the experiments' oracle does the same).
triggers.register("chosen_flags", lambda flags, z, cfg: flags)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("strategies")
    params = init_policy(jax.random.PRNGKey(3))
    collect_latents(params["actor"], ENV, d / "data",
                    np.arange(LATENT_COLLECT[0], LATENT_COLLECT[0] + 16),
                    CollectConfig(horizon_h=60, history_n=3, lookahead_m=10, safe_fraction=0.05,
                                  worlds_per_chunk=16), progress=False)
    return d, params, load_dataset(d / "data")


@pytest.fixture(scope="module")
def fitted(setup):
    _d, _p, data = setup
    return {name: fit_strategy(data, "z1_partial", name, SMALL, FIT, progress=False)
            for name in ("kdtree",) + NETWORKS}


@pytest.mark.parametrize("name", NETWORKS)
def test_fit_lowers_its_own_loss(fitted, name):
    _params, _cfg, rep = fitted[name]
    assert rep["strategy"] == name and rep["epochs"] >= 1
    assert rep["best_val_loss"] < rep["initial_val_loss"]


def test_kdtree_is_exact_retrieval_of_what_followed(setup, fitted):
    _d, _p, data = setup
    p, cfg, rep = fitted["kdtree"]
    assert cfg.store == rep["store"] == p["values"].shape[0] <= 256
    keys = jnp.asarray(p["keys_t"]).T
    got = st.kdtree_lookup(p, keys)  # each stored key is its own nearest neighbour
    assert np.array_equal(np.asarray(p["values"])[np.asarray(got)], np.asarray(p["values"]))
    # the stored successors carry information: a store with shuffled successors does worse
    seg = data["seg_z1"][:, 10:30]
    win = data["win_pos"][data["seg_seed"][data["win_pos"][:, 0]] % 10 == 0]
    zq, tq = jnp.asarray(seg[win[:, 0]]), jnp.asarray(seg[win[:, 1]])
    mse = lambda vals: float(jnp.mean((vals[st.kdtree_lookup(p, zq)] - tq) ** 2))
    shuffled = jnp.asarray(np.random.default_rng(0).permutation(np.asarray(p["values"])))
    assert mse(jnp.asarray(p["values"])) < mse(shuffled)


def test_sae_steers_its_most_unsafe_units(fitted):
    p, cfg, rep = fitted["sae"]
    steer = np.asarray(p["steer"])
    assert sorted(np.nonzero(steer != 1.0)[0].tolist()) == sorted(rep["steered_units"])
    assert len(rep["steered_units"]) == cfg.units and np.all(steer[rep["steered_units"]] == 3.0)
    corr = rep["steered_correlation"]
    assert corr == sorted(corr, reverse=True)
    # with every unit left alone the edit is the identity, bit for bit
    z = jax.random.normal(jax.random.PRNGKey(0), (7, 20))
    plain = {"classifier": {}, "sae": {**p, "steer": jnp.ones_like(p["steer"])}}
    assert np.array_equal(np.asarray(st.edit(plain, jnp.stack([z] * 3, 1), z)), np.asarray(z))


@pytest.mark.parametrize("name", ("kdtree",) + NETWORKS)
def test_edit_shapes_dtypes_and_only_edited_steps_change(setup, fitted, name):
    _d, params, data = setup
    p, _cfg, _rep = fitted[name]
    assert all(np.asarray(x).dtype == np.float32 for x in jax.tree_util.tree_leaves(p))
    c = clf.init_classifier(jax.random.PRNGKey(1))
    eparams = {"classifier": c, name: p}
    z1 = jnp.asarray(data["clf_z1"][:48].reshape(6, 8, 30))
    hist = jnp.stack([z1[..., 10:30]] * 3, axis=-2)
    out = st.edit(eparams, hist, z1[..., 10:30])
    assert out.shape == (6, 8, 20) and out.dtype == jnp.float32
    assert bool(jnp.all(jnp.isfinite(out)))
    # three steps of Algorithm 1 with chosen flags: only the full-buffer flagged drone-steps
    # change, and only in Z1[10:30]
    cfg = EditorConfig()
    state = lae_editor.init_state((6, 8), cfg)
    flags = jax.random.bernoulli(jax.random.PRNGKey(2), 0.7, (3, 6, 8))
    flags = flags.at[:, 0, :].set(True)  # some drones flagged three times in a row
    for t in range(3):
        zt = z1 + 0.01 * t
        chosen = {"chosen_flags": flags[t], name: p}
        state, z_ed, _f, edited = lae_editor.step(chosen, state, zt, cfg)
        keep = ~np.asarray(edited)
        assert np.array_equal(np.asarray(z_ed)[keep], np.asarray(zt)[keep])
        assert np.array_equal(np.asarray(z_ed)[..., :10], np.asarray(zt)[..., :10])
    assert np.asarray(edited)[0].all()
    assert not np.allclose(np.asarray(z_ed)[0], np.asarray(zt)[0])
    # and the policy's actions of unedited drones are the base policy's, bit for bit
    obs = jax.random.normal(jax.random.PRNGKey(4), (6, 8, 40))
    full = lae_editor.EditorState(jnp.zeros((6, 8, 3, 20)), jnp.full((6, 8), 2, jnp.int32))
    _s, actions, x = lae_editor.lae_forward(params["actor"], eparams, full, obs, cfg)
    base, _z1, _z2 = lae_policy.forward(params["actor"], obs, PolicyConfig())
    keep = ~np.asarray(x["edited"])
    assert keep.any() and np.array_equal(np.asarray(actions)[keep], np.asarray(base)[keep])


@pytest.mark.parametrize("name", ("kdtree",) + NETWORKS)
def test_artifact_round_trip(tmp_path, fitted, name):
    p, cfg, _rep = fitted[name]
    e = {"classifier": clf.init_classifier(jax.random.PRNGKey(1)), name: p}
    save_editor(tmp_path, e, EditorConfig(), clf.ClassifierConfig(), None, "fp",
                {"horizon_h": 60, "history_n": 3, "lookahead_m": 10}, strategy_cfg=cfg)
    loaded, _ecfg, manifest = load_editor(tmp_path)
    assert manifest["config"]["strategy"]["name"] == name
    assert params_fingerprint(loaded) == params_fingerprint(e)


def test_bad_strategy_settings_are_clear_errors(setup, fitted, tmp_path):
    _d, _p, data = setup
    with pytest.raises(ValueError, match="one of"):
        st.name_of({"classifier": {}, "pca": {}})
    with pytest.raises(ValueError, match="units"):
        fit_strategy(data, "z1_partial", "sae",
                     dataclasses.replace(SMALL, sae=st.SAEConfig(dict_size=8, units=9)), FIT,
                     progress=False)
    with pytest.raises(ValueError, match="fit_lcwm"):
        fit_strategy(data, "z1_partial", "lcwm")
    p, cfg, _ = fitted["kdtree"]  # d = 20, but site z1_all edits 30 values
    e = {"classifier": clf.init_classifier(jax.random.PRNGKey(1)), "kdtree": p}
    with pytest.raises(ValueError, match="d=20"):
        save_editor(tmp_path, e, EditorConfig(site="z1_all"), clf.ClassifierConfig(), None,
                    "fp", {"horizon_h": 60, "history_n": 3, "lookahead_m": 10},
                    strategy_cfg=cfg)
    with pytest.raises(ValueError, match="strategy_cfg"):
        save_editor(tmp_path, e, EditorConfig(), clf.ClassifierConfig(), None, "fp",
                    {"horizon_h": 60, "history_n": 3, "lookahead_m": 10})


def test_export_refuses_a_strategy_the_c_runtime_does_not_run(tmp_path, setup, fitted):
    from export.bundle import load_bundle

    d, params, _data = setup
    save_params(tmp_path / "policy", params)
    write_manifest(tmp_path / "policy", "policy", {"policy": PolicyConfig().to_dict()},
                   {})
    p, cfg, _ = fitted["ae"]
    e = {"classifier": clf.init_classifier(jax.random.PRNGKey(1)), "ae": p}
    from lae_jax.policy_artifact import policy_fingerprint

    fp = policy_fingerprint(params["actor"] if "actor" in params else params)
    save_editor(tmp_path / "editor", e, EditorConfig(), clf.ClassifierConfig(), None, fp,
                {"horizon_h": 60, "history_n": 3, "lookahead_m": 10}, strategy_cfg=cfg)
    with pytest.raises(ValueError, match="GRU LCWM only"):
        load_bundle(tmp_path / "policy", tmp_path / "editor")
