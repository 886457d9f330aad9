"""`lae fit-gain` at a tiny size on the shipped policy and editor, a rerun that reads its
outcomes back, and the editor it writes through the loader and `lae export`."""

import json

import numpy as np
import pytest

from lae_cli import main
from lae_jax.assets import shipped
from lae_jax.loading import load
from lae_jax.run_artifact import read_manifest


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_fit_gain_writes_an_editor_that_evaluates_and_exports(tmp_path, capsys):
    out = tmp_path / "gain"
    argv = ["fit-gain", "--out", str(out), "--configs", "20", "--gain.every", "100",
            "--gain.lookahead", "3", "--gain.penalty", "0", "--fit.max_epochs", "3",
            "--no_progress", "--json"]
    assert main(argv) == 0
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rep["samples"] > 20 and rep["val_samples"] > 0 and rep["head_params"] < 2000
    assert rep["val_choice_before"]["chosen_gain_fraction"]["1"] == 1.0
    manifest = read_manifest(out)
    assert manifest["config"]["strategy"]["name"] == "gain"
    # a rerun reads the outcomes back instead of flying them again: the same editor, bit for bit
    with np.load(out / "outcomes_1.npz") as f:
        record = str(f["record"])
    first = manifest["params_fingerprint"]
    assert main(argv) == 0
    capsys.readouterr()
    assert read_manifest(out)["params_fingerprint"] == first
    with np.load(out / "outcomes_1.npz") as f:
        assert str(f["record"]) == record
    # the editor loads onto the shipped policy through the one loader (what `lae evaluate
    # --editor` runs; the gain strategy in the loop: tests/loops/test_gain.py) and exports
    run = load(editor=out, with_configs=False)
    assert set(run.editor_params) == {"classifier", "gain"}
    assert main(["export", "--policy", str(shipped("policy")), "--classifier", str(out),
                 "--out", str(tmp_path / "c"), "--golden_n", "4", "--golden_t", "8"]) == 0
    config_h = (tmp_path / "c" / "lae_config.h").read_text()
    assert "#define LAE_GAIN_HEAD 1" in config_h
    assert "LAE_GAIN_W0" in (tmp_path / "c" / "lae_params.h").read_text()


def test_fit_gain_refuses_a_head_sized_for_another_lcwm(tmp_path, capsys):
    # the head's artifact records its LCWM's size: a flag that disagrees is refused before any
    # outcome is flown (the shipped LCWM has 32 hidden units; the default is taken from it)
    out = tmp_path / "gain"
    assert main(["fit-gain", "--out", str(out), "--configs", "2", "--gain.lcwm_hidden", "24",
                 "--no_progress"]) == 2
    err = capsys.readouterr().err
    assert "--gain.lcwm_hidden 24" in err and "32 hidden units" in err
    assert not list(out.glob("outcomes_*.npz"))
