"""`lae table1` on a small collection of a random policy: a row per strategy beside the
paper's and the gain row past it (on the lcwm_gru row's own LCWM), cached fits on a rerun; a
strategy's hyper-parameter as a sweep parameter."""

import json

import jax
import pytest

from envs import ConfigError, EnvConfig
from experiments import sweep_params
from experiments.pipeline import PipelineConfig
from experiments.table1 import ROWS, format_table1, run_table1
from lae_jax import eval_configs
from lae_jax import strategies as st
from lae_jax.editor import EditorConfig
from lae_jax.editor_artifact import load_editor
from lae_jax.gain_editor import GainConfig
from lae_jax.policy import PolicyConfig, init_policy
from lae_jax.policy_artifact import policy_fingerprint
from lae_jax.run_artifact import params_fingerprint, save_params, write_manifest
from lae_jax.seeds import LAE_VALIDATION
from loops import colliding_configs
from loops.collect import CollectConfig
from loops.fit import FitConfig

ENV = EnvConfig(episode_steps=200)
SMALL = st.StrategySettings(kdtree=st.KDTreeConfig(store=256),
                            sae=st.SAEConfig(units=4, scale=3.0),
                            umap=st.UMAPConfig(points=512), max_samples=4000)
FIT = FitConfig(max_epochs=4, patience=4, batch_size=256)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_table1_writes_a_row_per_strategy(tmp_path):
    params = init_policy(jax.random.PRNGKey(3))
    save_params(tmp_path / "policy", params)
    write_manifest(tmp_path / "policy", "policy", {"policy": PolicyConfig().to_dict()},
                   {})
    fp = policy_fingerprint(params["actor"])
    seeds = list(range(LAE_VALIDATION[0], LAE_VALIDATION[0] + 4))
    sel = colliding_configs.Selection(tuple(seeds), tuple([1] * len(seeds)),
                                      (seeds[0], seeds[-1] + 1))
    eval_configs.write_configs(tmp_path / "val.json", sel, fp, ENV)
    cfg = PipelineConfig(collect_configs=16, env=ENV, editing=EditorConfig(threshold=0.3),
                         collect=CollectConfig(horizon_h=60, lookahead_m=10, safe_fraction=0.05),
                         batch=4, strategies=SMALL, strategy_fit=FIT, lcwm_fit=FIT,
                         classifier_fit=FIT, gain_configs=2,
                         gain=GainConfig(lookahead=20, every=60), gain_fit=FIT)
    r = run_table1(tmp_path / "t1", tmp_path / "val.json", policy_dir=tmp_path / "policy",
                   pipeline=cfg, progress=False)
    assert tuple(r["rows"]) == ROWS and r["configs"] == 4
    saved = json.loads((tmp_path / "t1" / "table1.json").read_text())
    assert saved["rows"] == json.loads(json.dumps(r["rows"]))
    full = json.loads((tmp_path / "t1" / "strategies.json").read_text())
    assert full["base"]["total_collisions"] == r["rows"]["base"]["total_collisions"]
    for name in ROWS[1:]:
        row = r["rows"][name]
        assert row["fit_seconds"] > 0 and 0.0 <= row["edit_rate"] <= 1.0
        if name == "gain":
            assert row["paper"] is None
        else:
            assert set(row["paper"]) >= {"total_collisions", "zero_collision_trajectories"}
        assert ("vs_reference" in row) == (name != "lcwm_gru")
    assert (tmp_path / "t1" / "table1.png").stat().st_size > 0
    text = format_table1(r)
    assert "KD-tree retrieval" in text and "37,749" in text
    assert "gain head (ours)" in text and "(not in the paper)" in text
    # the gain row scales the lcwm_gru row's own LCWM: one LCWM fit, shared, bit for bit
    editors = {p.name: p for p in (tmp_path / "t1" / "editors").iterdir()}
    (gain_dir,) = [p for n, p in editors.items() if n.startswith("gain-")]
    gain, _, gm = load_editor(gain_dir, fp)
    assert gm["config"]["strategy"]["name"] == "gain"
    assert gm["config"]["dataset"]["outcomes"]["configs"] == 2
    others = [params_fingerprint(load_editor(p, fp)[0])
              for p in editors.values() if p != gain_dir]
    assert len(others) == len(ROWS) - 2  # a fit per paper row, none twice
    assert others.count(params_fingerprint(st.paper_editor(gain))) == 1
    # its fit block: the head's own loss, and the LCWM's MSE that of the shared LCWM
    gfit, lfit = r["rows"]["gain"]["fit"], r["rows"]["lcwm_gru"]["fit"]
    assert gfit["edit_val_loss"] == gm["metrics"]["gain"]["best_val_loss"]
    assert gfit["lcwm_val_mse"] == lfit["lcwm_val_mse"] > 0
    # rerun: every fit is read back from the cache
    again = run_table1(tmp_path / "t1", tmp_path / "val.json", policy_dir=tmp_path / "policy",
                       pipeline=cfg, progress=False)
    assert all(again["rows"][k]["fit_seconds"] == 0 for k in ROWS)
    assert all(again["rows"][k]["total_collisions"] == r["rows"][k]["total_collisions"]
               for k in ROWS)


def test_an_unknown_strategy_is_a_clear_error():
    with pytest.raises(ConfigError, match="strategy"):
        PipelineConfig(strategy="pca")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="strategy"):
        sweep_params.parse_values("strategy", "kdtree,pca")


def test_a_strategy_hyper_parameter_is_a_sweep_param():
    spec = sweep_params.param_spec("strategies.sae.scale")
    assert sweep_params.parse_values("strategies.sae.scale", "0,2.5") == [0.0, 2.5]
    cfg = sweep_params.settings_of(spec, PipelineConfig(strategy="sae",
                                                        editing=EditorConfig(threshold=0.7)), 2.5)
    assert cfg.strategies.sae.scale == 2.5 and cfg.editing.threshold == 0.7
    assert sweep_params.current_of(spec, cfg) == 2.5
    assert cfg.strategies.umap == st.UMAPConfig()
    with pytest.raises(ConfigError, match="strategies.<name>.<field>"):
        sweep_params.parse_values("strategies.sae.bogus", "1")
    with pytest.raises(ConfigError, match="strategies.<name>.<field>"):
        sweep_params.parse_values("strategies.max_samples", "1")
