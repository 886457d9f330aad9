"""A small end-to-end `lae pipeline` (few configurations, short episodes) on a random policy."""

import json

import jax
import numpy as np
import pytest

from envs import EnvConfig
from experiments.pipeline import PipelineConfig
from lae_jax.gain_editor import GainConfig
from lae_jax.policy import PolicyConfig, init_policy
from lae_jax.run_artifact import params_fingerprint, save_params, write_manifest
from loops.collect import CollectConfig
from loops.fit import FitConfig

# an LCWM of 8 hidden units (not the default 32): --lcwm_hidden reaches the fit, the gain head
# takes its shapes from it, and both editors load back and evaluate
TINY = PipelineConfig(env=EnvConfig(episode_steps=300), collect_configs=24, eval_configs=6,
                      lcwm_hidden=8,
                      collect=CollectConfig(horizon_h=60, lookahead_m=10, safe_fraction=0.05),
                      gain_configs=6, gain=GainConfig(lookahead=20, every=60),
                      gain_fit=FitConfig(max_epochs=3, patience=3), batch=8)


@pytest.fixture(scope="module")
def random_policy_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("policy")
    save_params(d, init_policy(jax.random.PRNGKey(3)))
    write_manifest(d, "policy", {"policy": PolicyConfig().to_dict()}, {})
    return d


@pytest.fixture(scope="module")
def tiny_run(random_policy_dir, tmp_path_factory):
    """One TINY pipeline from nothing, shared by the end-to-end and the rerun tests."""
    from experiments.pipeline import run_pipeline

    out = tmp_path_factory.mktemp("pipeline") / "report"
    return out, run_pipeline(random_policy_dir, out, TINY, progress=False)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_small_pipeline_end_to_end(tiny_run, random_policy_dir, tmp_path):
    from experiments.pipeline import ship
    from lae_jax import strategies
    from lae_jax.editor_artifact import load_editor
    from lae_jax.lcwm import config_of as lcwm_config_of

    out, result = tiny_run
    saved = json.loads((out / "report.json").read_text())
    assert saved["configs"] == 6 == result["configs"]
    for block in ("base", "edited"):
        for k in ("total_collisions", "zero_collision_trajectories", "success_rate"):
            assert k in saved[block]
    # Selection keeps only colliding configurations: no zero-collision base trajectory.
    assert saved["base"]["zero_collision_trajectories"] == 0
    assert saved["base"]["total_collisions"] >= 6
    assert saved["stats"]["base_matches_selection"] is True
    per = saved["per_config"]
    assert np.sum(per["base_collisions"]) == saved["base"]["total_collisions"]
    for name in ("fig3_base_vs_lae.png", "report.md", "editor/manifest.json",
                 "eval_configs.json", "dataset/manifest.json"):
        assert (out / name).exists(), name
    # The editors are bound to this policy and load back; the gain editor is what was
    # evaluated, and it holds the LCWM editor's LCWM and classifier bit for bit.
    params, ecfg, manifest = load_editor(out / "editor",
                                         policy_fingerprint=saved["policy_fingerprint"])
    assert ecfg.site == "z1_partial" and manifest["config"]["dataset"]["horizon_h"] == 60
    gain, gcfg, gmanifest = load_editor(out / "gain",
                                        policy_fingerprint=saved["policy_fingerprint"])
    assert saved["editor_dir"] == "gain" and gcfg == ecfg
    assert lcwm_config_of(params["lcwm"]).hidden == 8 == lcwm_config_of(gain["gain"]["lcwm"]).hidden
    assert gmanifest["config"]["strategy"]["config"]["lcwm_hidden"] == 8
    assert gmanifest["config"]["strategy"]["name"] == "gain"
    assert saved["fit"]["gain"]["configs"] == 6
    assert (params_fingerprint(strategies.paper_editor(gain))
            == params_fingerprint(params))
    md = (out / "report.md").read_text()
    assert f"{saved['base']['total_collisions']:,}" in md
    # --ship installs the evaluated editor's artifact (not the outcomes it was fitted on)
    # beside its own policy only: into a folder without it, or with another, it refuses
    from envs import ConfigError
    from loops.ship import ship_policy

    with pytest.raises(ConfigError, match="holds no policy; ship that policy there first"):
        ship(out, tmp_path / "assets")
    other = tmp_path / "other"
    save_params(other, init_policy(jax.random.PRNGKey(4)))
    write_manifest(other, "policy", {"policy": PolicyConfig().to_dict()}, {})
    ship_policy(other, tmp_path / "assets" / "policy")
    with pytest.raises(ConfigError, match="holds policy [0-9a-f]+; ship that policy"):
        ship(out, tmp_path / "assets")
    assert not (tmp_path / "assets" / "editor").exists()
    ship_policy(random_policy_dir, tmp_path / "assets" / "policy")
    assets = ship(out, tmp_path / "assets")
    assert (params_fingerprint(load_editor(assets / "editor")[0])
            == params_fingerprint(gain))
    assert not list((assets / "editor").glob("outcomes_*"))
    assert (assets / "eval_configs.json").read_bytes() == (out / "eval_configs.json").read_bytes()


def test_the_gain_stage_runs_where_it_applies_and_is_refused_elsewhere():
    from envs import ConfigError
    from experiments.pipeline import GAIN_CONFIGS, gain_configs
    from lae_jax.policy import Actor

    net = Actor()
    assert gain_configs(PipelineConfig(), net) == GAIN_CONFIGS
    assert gain_configs(PipelineConfig(gain_configs=0), net) == 0
    assert gain_configs(PipelineConfig(strategy="sae"), net) == 0  # by default: skipped
    with pytest.raises(ConfigError, match="strategy 'sae'"):
        gain_configs(PipelineConfig(strategy="sae", gain_configs=10), net)
    with pytest.raises(ConfigError, match="behaviour 'near_speeding'"):
        gain_configs(PipelineConfig(behaviour="near_speeding", gain_configs=10), net)


def test_pipeline_rejects_horizon_shorter_than_lookahead_and_a_short_collected_history():
    from envs import ConfigError
    from lae_jax.editor import EditorConfig

    with pytest.raises(ValueError, match="horizon_h"):
        PipelineConfig(collect=CollectConfig(horizon_h=5, lookahead_m=10))
    with pytest.raises(ConfigError, match="editing.history_n: 5 exceeds the 3"):
        PipelineConfig(editing=EditorConfig(history_n=5))


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_rerun_resumes_after_the_completed_stages(random_policy_dir, tiny_run, capsys):
    """A rerun with the same config and policy (after a kill, say) loads the collected,
    fitted and selected outputs again instead of redoing them, and gives the same report; a
    record of another config restarts, saying so."""
    from experiments.pipeline import STAGES_FILE, done_stages, run_pipeline

    cfg = TINY
    out, first = tiny_run
    assert json.loads((out / STAGES_FILE).read_text())["done"] == ["collect", "fit", "gain",
                                                                   "select"]
    capsys.readouterr()
    again = run_pipeline(random_policy_dir, out, cfg, progress=False)
    assert "resuming" in capsys.readouterr().err
    for k in ("base", "edited", "stats", "per_config", "fit"):
        assert again[k] == first[k], k
    record = json.loads((out / STAGES_FILE).read_text())
    other = {**{k: record[k] for k in ("config", "policy_fingerprint")},
             "policy_fingerprint": "0" * 64}
    assert done_stages(out, other) == []
    assert "another config or policy" in capsys.readouterr().err
