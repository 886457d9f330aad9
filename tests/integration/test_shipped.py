"""The artifacts shipped in lae_jax/assets belong together, and `lae demo` runs on them."""

import json

import numpy as np

from lae_cli import main


def test_shipped_artifacts_are_bound_to_the_shipped_policy():
    from lae_jax.editor_artifact import load_editor
    from lae_jax.eval_configs import read_configs
    from lae_jax.policy_artifact import load_policy
    from train import evaluate as ev

    actor, _, manifest = load_policy(None)
    fp = ev.policy_fingerprint(actor)
    _, editor_cfg, emanifest = load_editor(None, policy_fingerprint=fp)
    sel = read_configs(None, policy_fingerprint=fp)
    assert sel["count"] == len(sel["seeds"]) >= 2600
    assert np.all(np.diff(sel["seeds"]) > 0)
    assert min(sel["base_collisions"]) >= 1  # every shipped configuration collides
    assert editor_cfg.site == "z1_partial" and editor_cfg.history_n == 3
    assert emanifest["config"]["dataset"]["horizon_h"] >= emanifest["config"]["dataset"][
        "lookahead_m"]
    assert manifest["kind"] == "policy"


def test_lae_demo_on_the_first_shipped_configurations(tmp_path, capsys):
    rc = main(["demo", "--configs", "3", "--out", str(tmp_path), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["configs"] == 3
    # Replaying the shipped configurations reproduces the selection's base collisions exactly.
    assert out["stats"]["base_matches_selection"] is True
    assert (tmp_path / "fig3_base_vs_lae.png").exists()
