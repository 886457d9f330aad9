"""`lae sensitivity` as docs/lae.md and docs/lae-diagnosis.md run it, at a tiny size: a small
collection of the shipped policy, then the command on it with the shipped (gain) editor, whose
own LCWM's edits it measures."""

import json

import numpy as np
import pytest

from envs import EnvConfig
from lae_cli import main
from lae_jax.loading import load
from loops.collect import CollectConfig, collect_latents


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_sensitivity_runs_on_a_collected_dataset_with_the_shipped_editor(tmp_path, capsys):
    run = load(with_configs=False)
    data = tmp_path / "dataset"
    collect_latents(run.actor, EnvConfig(episode_steps=600), data,
                    np.arange(100_000_000, 100_000_030),
                    CollectConfig(horizon_h=60, lookahead_m=10, safe_fraction=0.05),
                    policy_fingerprint=run.fingerprint, progress=False,
                    site=run.editor_cfg.site_spec)
    assert main(["sensitivity", "--dataset", str(data), "--windows", "40", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert 1 <= out["windows"] <= 40
    lc = out["latent_change"]
    assert np.isfinite(lc["neighbour"]) and lc["neighbour"] + lc["obstacle"] > 0
    # the table as the docs show it
    assert main(["sensitivity", "--dataset", str(data), "--windows", "40"]) == 0
    assert "held-out LCWM windows" in capsys.readouterr().out
    # a directory without a dataset: one line naming it, exit code 2
    assert main(["sensitivity", "--dataset", str(tmp_path / "none")]) == 2
    assert str(tmp_path / "none") in capsys.readouterr().err
