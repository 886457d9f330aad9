"""The `lae` command's simulator entry point (the README's main job, small)."""

import json

import pytest

from lae_jax.cli import main


def test_lae_simulate_prints_json_and_writes_figure(tmp_path, capsys):
    rc = main(["simulate", "--configs", "2", "--steps", "60", "--out", str(tmp_path), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["worlds"] == 2 and out["drones"] == 16
    assert 0.0 <= out["success_rate"] <= 1.0
    fig = tmp_path / "simulate_rollout.png"
    assert fig.exists() and fig.stat().st_size > 10_000


def test_lae_export_through_the_lae_command(tmp_path):
    rc = main(["export", "--random-seed", "0", "--out", str(tmp_path), "--golden-n", "4",
               "--golden-t", "8"])
    assert rc == 0
    for name in ("lae_config.h", "lae_params.h", "lae_golden.h"):
        assert (tmp_path / name).stat().st_size > 1000, name


def test_set_overrides_parse_json_values_and_refuse_bad_items():
    from train.cli import parse_overrides
    from train.config import TrainConfig, TrainConfigError, with_overrides

    over = parse_overrides(["env.progress_geodesic=true", "lr=3e-4",
                            'env.scenarios=["o_random"]'])
    assert over == {"env.progress_geodesic": True, "lr": 3e-4, "env.scenarios": ["o_random"]}
    cfg = with_overrides(TrainConfig(), over)
    assert cfg.env.progress_geodesic and cfg.lr == 3e-4 and cfg.env.scenarios == ("o_random",)
    with pytest.raises(SystemExit, match="FIELD=VALUE"):
        parse_overrides(["lr"])
    with pytest.raises(TrainConfigError, match="env.no_such_field"):
        with_overrides(TrainConfig(), parse_overrides(["env.no_such_field=1"]))
