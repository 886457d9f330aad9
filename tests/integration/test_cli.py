"""The `lae` command's simulator entry point (the README's main job, small)."""

import json

import pytest

from lae_cli import main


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
    from envs import ConfigError
    from lae_jax import overrides
    from train.config import TrainConfig

    over = overrides.parse(["env.stochastic=true", "lr=3e-4",
                            'env.scenarios=["o_random"]', "total_agent_steps=4e8"])
    assert over == {"env.stochastic": True, "lr": 3e-4, "env.scenarios": ["o_random"],
                    "total_agent_steps": 4e8}
    cfg = overrides.apply(TrainConfig(), over)
    assert cfg.env.stochastic and cfg.lr == 3e-4 and cfg.env.scenarios == ("o_random",)
    assert cfg.total_agent_steps == 400_000_000 and isinstance(cfg.total_agent_steps, int)
    with pytest.raises(ConfigError, match="FIELD=VALUE"):
        overrides.parse(["lr"])
    with pytest.raises(ConfigError, match="no field 'no_such_field'"):
        overrides.apply(TrainConfig(), overrides.parse(["env.no_such_field=1"]))
    with pytest.raises(ConfigError, match="did you mean n_drones"):
        overrides.apply(TrainConfig(), overrides.parse(["env.n_drone=1"]))
    with pytest.raises(ConfigError, match="true or false"):
        overrides.apply(TrainConfig(), overrides.parse(["replay.enabled=3"]))
    with pytest.raises(ConfigError, match="n_drones"):
        overrides.apply(TrainConfig(), overrides.parse(["env.n_drones=-1"]))


# One error path: each class of bad input, through the real dispatcher, is one line on stderr
# naming the field or file, exit code 2, no traceback.
BAD_INPUTS = {
    "unknown --set field": (["train-policy", "--out", "{tmp}/r", "--set", "no_such_field=1"],
                            "no_such_field"),
    "bad --set value": (["train-policy", "--out", "{tmp}/r", "--set", "replay.enabled=3"],
                        "replay.enabled"),
    "malformed --set item": (["pipeline", "--out", "{tmp}/p", "--set", "threshold"],
                             "FIELD=VALUE"),
    "bad pipeline value": (["pipeline", "--out", "{tmp}/p", "--horizon", "5"], "--horizon 5"),
    "missing artifact": (["eval-policy", "--policy", "{tmp}/nothing", "--configs", "2"],
                         "nothing"),
    "unreadable configs file": (["evaluate", "--configs", "{tmp}/bad.json"], "bad.json"),
    "seed outside its range": (["select-configs", "--seed-start", "5", "--out", "{tmp}/s.json"],
                               "--seed-start"),
    "bad count": (["simulate", "--configs", "0"], "--configs"),
    "both sources to export": (["export", "--random-seed", "0", "--policy", "{tmp}",
                                "--out", "{tmp}/e"], "not both"),
    "unwritable output directory": (["train-policy", "--out", "{tmp}/bad.json/run"],
                                    "cannot write here"),
    "output under a file": (["pipeline", "--out", "{tmp}/bad.json/p"], "cannot write here"),
}


def test_output_directory_checks_before_long_work(tmp_path):
    from lae_jax.artifacts import ArtifactError, check_output_dir

    assert check_output_dir(tmp_path / "new" / "dir").is_dir()
    with pytest.raises(ArtifactError, match="GB free"):
        check_output_dir(tmp_path, need_bytes=10**18)


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_one_line_and_exit_code_2(case, tmp_path, capsys):
    argv, names = BAD_INPUTS[case]
    (tmp_path / "bad.json").write_text("{not json")
    assert main([a.replace("{tmp}", str(tmp_path)) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"lae {argv[0]}: ") and names in err, err
    assert "\n" not in err and "Traceback" not in err, err
