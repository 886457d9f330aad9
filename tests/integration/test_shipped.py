"""The artifacts shipped in lae_jax/assets belong together, and `lae demo` runs on them."""

import json

import numpy as np
import pytest

from lae_cli import main


def test_shipped_artifacts_are_bound_to_the_shipped_policy():
    from lae_jax.loading import load

    run = load()  # checks the editor and the configurations against the policy
    manifest, editor_cfg, emanifest, sel = (run.policy_manifest, run.editor_cfg,
                                            run.editor_manifest, run.configs)
    assert sel["count"] == len(sel["seeds"]) >= 2600
    assert np.all(np.diff(sel["seeds"]) > 0)
    assert min(sel["base_collisions"]) >= 1  # every shipped configuration collides
    assert editor_cfg.site == "z1_partial" and editor_cfg.history_n == 3
    assert emanifest["config"]["dataset"]["horizon_h"] >= emanifest["config"]["dataset"][
        "lookahead_m"]
    assert manifest["kind"] == "policy"


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_lae_demo_on_the_first_shipped_configurations(tmp_path, capsys):
    rc = main(["demo", "--limit", "3", "--out", str(tmp_path), "--json", "--no_progress"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["configs"] == 3 and out["editor"]["strategy"] == "gain"
    # Replaying the shipped configurations reproduces the selection's base collisions exactly.
    assert out["stats"]["base_matches_selection"] is True
    assert (tmp_path / "fig3_base_vs_lae.png").exists()


def test_the_shipped_editor_is_the_gain_editor_and_the_papers_is_one_flag_away():
    from lae_jax.loading import load
    from lae_jax.run_artifact import params_fingerprint

    run = load(with_configs=False)
    paper = load(with_configs=False, paper_editor=True)
    assert run.edit_spec.strategy == "gain" and paper.edit_spec.strategy == "lcwm"
    assert set(paper.editor_params) == {"classifier", "lcwm"} and paper.editor_cfg == run.editor_cfg
    assert paper.edit_spec.editor_fingerprint == params_fingerprint(paper.editor_params)
    assert (params_fingerprint(paper.editor_params["lcwm"])
            == params_fingerprint(run.editor_params["gain"]["lcwm"]))
    # it was fitted by the pipeline's gain stage on the collection range, 500 configurations
    outcomes = run.editor_manifest["config"]["dataset"]["outcomes"]
    assert outcomes == {"configs": 500, "seed_start": 100_000_000, "rounds": 1}


def test_the_papers_regime_ships_its_own_policy_editor_and_configurations():
    """`lae_jax/assets/paper/`: a second policy (weaker, the paper's kind), the editor `lae
    pipeline` fitted on it and 2,600 colliding configurations of the evaluation range selected
    for it, bound to it as the default regime's are, and the paper's editor one flag away."""
    from lae_jax.assets import shipped
    from lae_jax.loading import load
    from lae_jax.run_artifact import params_fingerprint
    from lae_jax.seeds import LAE_EVAL

    paths = [shipped(name, "paper") for name in ("policy", "editor", "eval_configs")]
    assert [p.relative_to(shipped("policy").parent).as_posix() for p in paths] == [
        "paper/policy", "paper/editor", "paper/eval_configs.json"]
    run = load(*paths)  # each checked against the paper's-regime policy
    default = load(with_editor=False, with_configs=False)
    assert run.fingerprint != default.fingerprint
    sel = run.configs
    assert sel["count"] == len(sel["seeds"]) == 2600 and min(sel["base_collisions"]) >= 1
    assert LAE_EVAL[0] <= min(sel["seeds"]) and max(sel["seeds"]) < LAE_EVAL[1]
    assert run.edit_spec.strategy == "gain" and run.policy_manifest["regime"] == "paper"
    # weak the way the paper's is, held out: success about 0.6, few collisions per config
    held_out = run.policy_manifest["eval"]
    assert held_out["worlds"] == 1000 and held_out["success_rate"] < 0.7
    paper = load(*paths, paper_editor=True)
    assert (params_fingerprint(paper.editor_params["lcwm"])
            == params_fingerprint(run.editor_params["gain"]["lcwm"]))
    with pytest.raises(KeyError, match="no shipped regime 'weak'"):
        shipped("policy", "weak")


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_lae_demo_runs_the_papers_regime(tmp_path, capsys):
    # (the default demo's test flies 3 configurations with the same kind of editor: the same
    # programs, compiled once)
    rc = main(["demo", "--regime", "paper", "--limit", "3", "--out", str(tmp_path), "--json",
               "--no_progress"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["regime"] == "paper" and out["editor"]["strategy"] == "gain"
    assert out["stats"]["base_matches_selection"] is True  # its own configurations, replayed
    assert main(["demo", "--regime", "weak", "--limit", "2", "--out", str(tmp_path)]) == 2
    assert "--regime" in capsys.readouterr().err


def test_shipping_into_a_regime_names_one_destination(tmp_path, capsys):
    assert main(["ship-policy", "--run", str(tmp_path), "--regime", "paper", "--dest",
                 str(tmp_path / "d")]) == 2
    assert "--dest and --regime" in capsys.readouterr().err
    assert main(["pipeline", "--out", str(tmp_path / "p"), "--regime", "paper"]) == 2
    assert "give --ship too" in capsys.readouterr().err


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_evaluate_pairs_the_shipped_editor_against_the_papers(tmp_path, capsys):
    """`lae evaluate --against` (the README's comparison column): the paper's editor's run,
    then the shipped editor's paired against it on the same configurations."""
    argv = ["evaluate", "--limit", "2", "--no_figures", "--no_progress", "--json"]
    paper = tmp_path / "paper"
    assert main([*argv, "--paper_editor", "--out", str(paper)]) == 0
    first = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert first["editor"]["strategy"] == "lcwm"
    assert main([*argv, "--out", str(tmp_path / "gain"), "--against",
                 str(paper / "evaluation.json")]) == 0
    second = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    a = second["against"]
    assert second["editor"]["strategy"] == "gain"
    assert a["other_total_collisions"] == first["edited"]["total_collisions"]
    assert a["total_collisions"] == second["edited"]["total_collisions"]
    assert a["mean_reduction"] == (a["other_total_collisions"] - a["total_collisions"]) / 2
    # other configurations are refused before anything runs, naming the flag
    assert main(["evaluate", "--limit", "3", "--out", str(tmp_path / "x"), "--against",
                 str(paper / "evaluation.json")]) == 2
    assert "--against" in capsys.readouterr().err


def test_export_bundle_takes_the_editor_settings_from_an_editor_artifact(tmp_path):
    """An editor directory nests its settings under config.editor: the C export must use them
    (a threshold or site other than the defaults), not the defaults."""
    import jax

    from export.bundle import load_bundle
    from lae_jax import classifier as clf
    from lae_jax import lcwm
    from lae_jax.editor import EditorConfig
    from lae_jax.editor_artifact import save_editor
    from lae_jax.policy import PolicyConfig, init_policy
    from lae_jax.policy_artifact import policy_fingerprint
    from lae_jax.run_artifact import save_params, write_manifest

    policy = init_policy(jax.random.PRNGKey(3))
    save_params(tmp_path / "policy", policy)
    write_manifest(tmp_path / "policy", "policy",
                   {"policy": PolicyConfig().to_dict()}, {})
    cfg = EditorConfig(site="z1_all", history_n=2, threshold=0.7, gain=1.5)
    e = {"classifier": clf.init_classifier(jax.random.PRNGKey(1)),
         "lcwm": lcwm.init_lcwm(jax.random.PRNGKey(2), "gru", 30, 2)}
    save_editor(tmp_path / "editor", e, cfg, clf.ClassifierConfig(), lcwm.config_of(e["lcwm"]),
                policy_fingerprint(policy["actor"] if "actor" in policy else policy),
                {"horizon_h": 60, "history_n": 2, "lookahead_m": 10})
    assert load_bundle(tmp_path / "policy", tmp_path / "editor").editor == cfg
