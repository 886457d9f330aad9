"""`lae sweep` on a random policy (few validation configurations, short episodes): the rows
agree with single evaluations, the reference is compared paired, fits are cached."""

import json

import jax
import numpy as np
import pytest

from envs import ConfigError, EnvConfig
from experiments import sweep, sweep_params
from experiments.pipeline import PipelineConfig
from lae_jax import classifier as clf
from lae_jax import eval_configs, lcwm, stats
from lae_jax.editor import EditorConfig
from lae_jax.editor_artifact import save_editor
from lae_jax.policy import PolicyConfig, init_policy
from lae_jax.policy_artifact import policy_fingerprint
from lae_jax.run_artifact import save_params, write_manifest
from lae_jax.seeds import LAE_VALIDATION
from loops import colliding_configs
from loops import evaluate as ev
from loops.collect import CollectConfig

ENV = EnvConfig(episode_steps=200)
SEEDS = list(range(LAE_VALIDATION[0], LAE_VALIDATION[0] + 5))


@pytest.fixture(scope="module")
def dirs(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep")
    params = init_policy(jax.random.PRNGKey(3))
    save_params(d / "policy", params)
    write_manifest(d / "policy", "policy", {"policy": PolicyConfig().to_dict()}, {})
    fp = policy_fingerprint(params["actor"])
    c = clf.init_classifier(jax.random.PRNGKey(1))
    c["params"]["logit"]["bias"] = c["params"]["logit"]["bias"] + 1.3  # fires often
    e = {"classifier": c, "lcwm": lcwm.init_lcwm(jax.random.PRNGKey(2), "gru", 20)}
    save_editor(d / "editor", e, EditorConfig(), clf.ClassifierConfig(),
                lcwm.config_of(e["lcwm"]), fp, {"horizon_h": 60, "history_n": 3,
                                                "lookahead_m": 10})
    sel = colliding_configs.Selection(tuple(SEEDS), tuple([1] * len(SEEDS)),
                                      (SEEDS[0], SEEDS[-1] + 1))
    eval_configs.write_configs(d / "val.json", sel, fp, ENV)
    return d, params["actor"], e


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_threshold_sweep_rows_are_single_evaluations(dirs, tmp_path):
    d, actor, e = dirs
    r = sweep.run_sweep("threshold", [0.2, 0.9999], d / "val.json", tmp_path / "out",
                        policy_dir=d / "policy", editor_dir=d / "editor",
                        pipeline=PipelineConfig(batch=4), progress=False)
    assert r["values"] == [0.5, 0.2, 0.9999] and r["reference"] == 0.5  # the editor's
    assert r["seed_range_name"] == "lae_validation" and r["configs"] == len(SEEDS)
    for row in r["rows"]:
        one = ev.evaluate_lae(actor, e, EditorConfig(threshold=row["value"]), ENV, SEEDS,
                              batch=4, progress=False)
        assert row["total_collisions"] == one.edited["total_collisions"]
        assert row["edit_rate"] == one.edited["edit_rate"]
        red = stats.reduction_ci(one.per_config["base_collisions"],
                                 one.per_config["edited_collisions"])
        assert row["reduction_pct"] == red["reduction_pct"]
        assert red["ci95"][0] <= red["reduction_pct"] <= red["ci95"][1]
        assert ("vs_reference" in row) == (row["value"] != 0.5)
    never = r["rows"][2]
    assert never["edit_rate"] == 0.0 and never["reduction_pct"] == 0.0
    saved = json.loads((tmp_path / "out" / "sweep.json").read_text())
    assert saved["rows"][1]["total_collisions"] == r["rows"][1]["total_collisions"]
    assert (tmp_path / "out" / "sweep.png").stat().st_size > 0
    assert "0.9999" in sweep.format_sweep(r)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_fitted_sweep_refits_per_value_and_reuses_its_fits(dirs, tmp_path, monkeypatch):
    from experiments import editor_cache
    from lae_jax import loading

    d, _actor, _e = dirs
    cfg = PipelineConfig(collect_configs=16, env=ENV, batch=4,
                         collect=CollectConfig(horizon_h=60, lookahead_m=10, safe_fraction=0.05))
    kw = dict(policy_dir=d / "policy", pipeline=cfg, progress=False, cache_dir=tmp_path / "cache")
    r = sweep.run_sweep("history", [1], d / "val.json", tmp_path / "a", **kw)
    assert r["values"] == [3, 1]  # the pipeline's n is the reference
    assert len(list((tmp_path / "cache" / "editors").iterdir())) == 2
    assert len(list((tmp_path / "cache" / "datasets").iterdir())) == 2  # n changes windows
    assert all(row["fit_seconds"] > 0 for row in r["rows"])
    checked = []  # a kept editor is loaded as every command loads one: spec checked too

    def load_editor_for(editor, net, actor, fingerprint):
        checked.append(editor)
        return loading.load_editor_for(editor, net, actor, fingerprint)

    monkeypatch.setattr(editor_cache, "load_editor_for", load_editor_for)
    again = sweep.run_sweep("history", [1], d / "val.json", tmp_path / "b", **kw)
    assert len(checked) == 2 and all(p.parent == tmp_path / "cache" / "editors" for p in checked)
    assert all(row["fit_seconds"] == 0 for row in again["rows"])
    assert [x["total_collisions"] for x in again["rows"]] == \
        [x["total_collisions"] for x in r["rows"]]
    assert r["rows"][0]["paper"]["total_collisions"] == 583  # the paper's n = 3


def test_bad_sweeps_are_clear_errors(dirs, tmp_path):
    d, _a, _e = dirs
    with pytest.raises(ConfigError, match="--param"):
        sweep_params.parse_values("edit_scale", "1,2")
    with pytest.raises(ConfigError, match="--values"):
        sweep_params.parse_values("horizon", "50,abc")
    with pytest.raises(ConfigError, match="repeats"):
        sweep_params.parse_values("horizon", "50,50")
    with pytest.raises(ConfigError, match="lookahead|horizon"):
        sweep.run_sweep("lookahead", [300], d / "val.json", tmp_path, policy_dir=d / "policy",
                        pipeline=PipelineConfig(), progress=False)


def test_reduction_ci():
    b = np.array([2, 3, 1, 4, 2]), np.array([0, 1, 1, 0, 2])
    r = stats.reduction_ci(*b)
    assert r["reduction_pct"] == pytest.approx(100 * 8 / 12)
    assert r["ci95"][0] <= r["reduction_pct"] <= r["ci95"][1] <= 100
    assert stats.reduction_ci([0, 0], [1, 0])["reduction_pct"] is None
    with pytest.raises(ValueError):
        stats.reduction_ci([1, 2], [1])
