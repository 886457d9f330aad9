"""Table I's edit strategies (`lae_jax.strategies`, fitted by `train.fit_strategies`) on a small
collection of a random policy: each fit lowers its own loss, an edit touches only the edited
drone-steps, shapes and dtypes hold, artifacts round-trip, bad settings are clear errors, and
`lae table1` writes its table."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import ConfigError, EnvConfig
from lae_jax import artifacts, eval_configs
from lae_jax import classifier as clf
from lae_jax import editor as lae_editor
from lae_jax import policy as lae_policy
from lae_jax import strategies as st
from lae_jax.editor import EditorConfig
from lae_jax.editor_artifact import load_editor, save_editor
from lae_jax.policy import PolicyConfig, init_policy
from lae_jax.seeds import LAE_VALIDATION, LATENT_COLLECT
from train import evaluate as ev
from train import sweep
from train.collect import CollectConfig, collect_latents, load_dataset
from train.fit import FitConfig
from train.fit_strategies import fit_strategy
from train.pipeline import PipelineConfig
from train.table1 import ROWS, format_table1, run_table1

ENV = EnvConfig(episode_steps=200)
SMALL = st.StrategySettings(kdtree=st.KDTreeConfig(store=256),
                            sae=st.SAEConfig(units=4, scale=3.0),
                            umap=st.UMAPConfig(points=512), max_samples=4000)
FIT = FitConfig(max_epochs=4, patience=4, batch_size=256)
NETWORKS = ("sae", "umap", "barlow", "ae")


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
        state, z_ed, _f, edited = lae_editor.step(eparams, state, zt, cfg, flagged=flags[t])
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
    assert artifacts.params_fingerprint(loaded) == artifacts.params_fingerprint(e)


def test_bad_strategy_settings_are_clear_errors(setup, fitted, tmp_path):
    _d, _p, data = setup
    with pytest.raises(ConfigError, match="strategy"):
        PipelineConfig(strategy="pca")
    with pytest.raises(ConfigError, match="strategy"):
        sweep.parse_values("strategy", "kdtree,pca")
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
    artifacts.save_params(tmp_path / "policy", params)
    artifacts.write_manifest(tmp_path / "policy", "policy", {"policy": PolicyConfig().to_dict()},
                             {})
    p, cfg, _ = fitted["ae"]
    e = {"classifier": clf.init_classifier(jax.random.PRNGKey(1)), "ae": p}
    save_editor(tmp_path / "editor", e, EditorConfig(), clf.ClassifierConfig(), None, "fp",
                {"horizon_h": 60, "history_n": 3, "lookahead_m": 10}, strategy_cfg=cfg)
    with pytest.raises(ValueError, match="GRU LCWM only"):
        load_bundle(tmp_path / "policy", tmp_path / "editor")


def test_table1_writes_a_row_per_strategy(setup, tmp_path):
    d, params, _data = setup
    artifacts.save_params(tmp_path / "policy", params)
    artifacts.write_manifest(tmp_path / "policy", "policy", {"policy": PolicyConfig().to_dict()},
                             {})
    fp = ev.policy_fingerprint(params["actor"])
    seeds = list(range(LAE_VALIDATION[0], LAE_VALIDATION[0] + 4))
    sel = ev.Selection(tuple(seeds), tuple([1] * len(seeds)), (seeds[0], seeds[-1] + 1))
    eval_configs.write_configs(tmp_path / "val.json", sel, fp, ENV)
    cfg = PipelineConfig(collect_configs=16, episode_steps=200, horizon_h=60, lookahead_m=10,
                         safe_fraction=0.05, threshold=0.3, batch=8, strategies=SMALL,
                         strategy_fit=FIT, lcwm_fit=FIT, classifier_fit=FIT)
    r = run_table1(tmp_path / "t1", tmp_path / "val.json", policy_dir=tmp_path / "policy",
                   pipeline=cfg, batch=4, progress=False)
    assert tuple(r["rows"]) == ROWS and r["configs"] == 4
    saved = json.loads((tmp_path / "t1" / "table1.json").read_text())
    assert saved["rows"] == json.loads(json.dumps(r["rows"]))
    full = json.loads((tmp_path / "t1" / "strategies.json").read_text())
    assert full["base"]["total_collisions"] == r["rows"]["base"]["total_collisions"]
    for name in ROWS[1:]:
        row = r["rows"][name]
        assert row["fit_seconds"] > 0 and 0.0 <= row["edit_rate"] <= 1.0
        assert set(row["paper"]) >= {"total_collisions", "zero_collision_trajectories"}
        assert ("vs_reference" in row) == (name != "lcwm_gru")
    assert (tmp_path / "t1" / "table1.png").stat().st_size > 0
    text = format_table1(r)
    assert "KD-tree retrieval" in text and "37,749" in text
    # rerun: every fit is read back from the cache
    again = run_table1(tmp_path / "t1", tmp_path / "val.json", policy_dir=tmp_path / "policy",
                       pipeline=cfg, batch=4, progress=False)
    assert all(again["rows"][k]["fit_seconds"] == 0 for k in ROWS)
    assert all(again["rows"][k]["total_collisions"] == r["rows"][k]["total_collisions"]
               for k in ROWS)


def test_a_strategy_hyper_parameter_is_a_sweep_param():
    spec = sweep.param_spec("strategies.sae.scale")
    assert sweep.parse_values("strategies.sae.scale", "0,2.5") == [0.0, 2.5]
    cfg = spec.settings(PipelineConfig(strategy="sae", threshold=0.7), 2.5)
    assert cfg.strategies.sae.scale == 2.5 and cfg.threshold == 0.7 and spec.current(cfg) == 2.5
    assert cfg.strategies.umap == st.UMAPConfig()
    with pytest.raises(ConfigError, match="strategies.<name>.<field>"):
        sweep.parse_values("strategies.sae.bogus", "1")
    with pytest.raises(ConfigError, match="strategies.<name>.<field>"):
        sweep.parse_values("strategies.max_samples", "1")
