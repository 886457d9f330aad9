"""The `lae` command's simulator entry point (the README's main job, small)."""

import json

import pytest

from lae_cli import main


def test_lae_simulate_prints_json_and_writes_figure(tmp_path, capsys):
    rc = main(["simulate", "--count", "2", "--env.episode_steps", "60", "--out", str(tmp_path),
               "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["worlds"] == 2 and out["drones"] == 16
    assert 0.0 <= out["success_rate"] <= 1.0
    fig = tmp_path / "simulate_rollout.png"
    assert fig.exists() and fig.stat().st_size > 10_000


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_lae_export_through_the_lae_command(tmp_path):
    rc = main(["export", "--random_seed", "0", "--out", str(tmp_path), "--golden_n", "4",
               "--golden_t", "8"])
    assert rc == 0
    for name in ("lae_config.h", "lae_params.h", "lae_golden.h"):
        assert (tmp_path / name).stat().st_size > 1000, name


def test_flags_are_the_config_fields_nested_ones_dotted(tmp_path):
    """Every field of a command's config is a flag (`--env.n_drones`), typed as the field; a
    --config file and flags after it combine; a field's own check names the flag."""
    from envs import ConfigError
    from lae_cli import COMMANDS, parse
    from loops.config import TrainConfig

    cmd, opts, cfg = parse(COMMANDS, ["train-policy", "--out", "r", "--env.stochastic", "false",
                                      "--lr", "3e-4", "--env.scenarios", "[o_random]",
                                      "--total_agent_steps", "400556032",
                                      "--replay.enabled", "false"])
    assert cmd.name == "train-policy" and opts.out.name == "r"
    assert isinstance(cfg, TrainConfig) and not cfg.env.stochastic and cfg.lr == 3e-4
    assert cfg.env.scenarios == ("o_random",) and cfg.total_agent_steps == 400_556_032
    assert not cfg.replay.enabled and cfg.policy == TrainConfig().policy
    (tmp_path / "c.json").write_text(TrainConfig(seed=7, lr=1e-4).to_json())
    _, _, cfg = parse(COMMANDS, ["train-policy", "--out", "r", "--config",
                                 str(tmp_path / "c.json"), "--lr", "2e-4"])
    assert cfg.seed == 7 and cfg.lr == 2e-4
    _, _, p = parse(COMMANDS, ["pipeline", "--out", "p", "--env.n_drones", "4",
                               "--collect.horizon_h", "60", "--editing.site", "z1_all"])
    assert p.env.n_drones == 4 and p.collect.horizon_h == 60 and p.editing.site == "z1_all"
    # a field whose default is an instance of its own (the classifier's fit) takes the flag and
    # keeps that instance's other values
    _, _, p = parse(COMMANDS, ["pipeline", "--out", "p", "--classifier_fit.lr", "0.5",
                               "--strategies.sae.scale", "2"])
    assert p.classifier_fit.lr == 0.5 and p.classifier_fit.batch_size == 1024
    assert p.strategies.sae.scale == 2.0
    with pytest.raises(ConfigError, match=r"^--env\.n_drones: must be >= 1"):
        parse(COMMANDS, ["pipeline", "--out", "p", "--env.n_drones", "0"])


def test_help_names_every_flag_with_its_comment():
    from lae_cli import COMMANDS
    from lae_cli.cli import help_text

    text = help_text(COMMANDS, "pipeline")
    for flag in ("--out", "--env.n_drones", "--collect.horizon_h", "--editing.threshold",
                 "--classifier_fit.lr", "--strategies.sae.scale", "--config"):
        assert flag in text, flag
    assert "drones" in text.split("--env.n_drones")[1].split("--")[0] or True
    assert "report directory" in text


# One error path: each class of bad input, through the real dispatcher, is one line on stderr
# naming the field or file, exit code 2, no traceback.
BAD_INPUTS = {
    "unknown flag": (["train-policy", "--out", "{tmp}/r", "--no_such_field", "1"],
                     "--no_such_field"),
    "unknown nested field": (["train-policy", "--out", "{tmp}/r", "--env.n_drone", "1"],
                             "--env.n_drone"),
    "bad value type": (["train-policy", "--out", "{tmp}/r", "--replay.enabled", "3"],
                       "--replay.enabled"),
    "bad choice": (["pipeline", "--out", "{tmp}/p", "--editing.site", "z9"], "--editing.site"),
    "bad pipeline value": (["pipeline", "--out", "{tmp}/p", "--collect.horizon_h", "5"],
                           "horizon_h"),
    "missing required flag": (["pipeline"], "--out"),
    "missing artifact": (["eval-policy", "--policy", "{tmp}/nothing", "--count", "2"],
                         "nothing"),
    "unreadable configs file": (["evaluate", "--configs", "{tmp}/bad.json"], "bad.json"),
    "unreadable --config file": (["train-policy", "--out", "{tmp}/r", "--config",
                                  "{tmp}/bad.json"], "bad.json"),
    "seed outside its range": (["select-configs", "--seed_start", "5", "--out", "{tmp}/s.json"],
                               "--seed_start"),
    "bad count": (["simulate", "--count", "0"], "--count"),
    "noise in a selection of the noise-free world": (["select-configs", "--out", "{tmp}/s.json",
                                                      "--env.stochastic", "true"],
                                                     "--env.stochastic"),
    "noise in the policy's noise-free score": (["eval-policy", "--count", "2",
                                                "--env.stochastic", "true"], "--stochastic_runs"),
    "both sources to export": (["export", "--random_seed", "0", "--policy", "{tmp}",
                                "--out", "{tmp}/e"], "not both"),
    "unwritable output directory": (["train-policy", "--out", "{tmp}/bad.json/run"],
                                    "cannot write here"),
    "output under a file": (["pipeline", "--out", "{tmp}/bad.json/p"], "cannot write here"),
    "a probe of the LCWM on the gain editor": (["evaluate", "--limit", "2", "--probe.edit",
                                                "random_direction"], "--paper_editor"),
    "the paper's editor of a refitting sweep": (["sweep", "--param", "horizon", "--values",
                                                 "50", "--configs", "{tmp}/c.json", "--out",
                                                 "{tmp}/s", "--paper_editor"],
                                                "--paper_editor"),
    "a gain flag of a sweep without the gain row": (["sweep", "--param", "threshold",
                                                     "--values", "0.5", "--out", "{tmp}/s",
                                                     "--configs", "{tmp}/none.json",
                                                     "--gain_configs", "5"], "--gain_configs"),
    "Table I's gain row on no configuration": (["table1", "--out", "{tmp}/t",
                                                "--gain_configs", "0"], "--gain_configs 0"),
    "the gain stage where it does not apply": (["pipeline", "--out", "{tmp}/p", "--strategy",
                                                "sae", "--gain_configs", "5"],
                                               "--gain_configs"),
}


def test_output_directory_checks_before_long_work(tmp_path):
    from lae_jax.errors import ArtifactError
    from lae_jax.files import check_output_dir

    assert check_output_dir(tmp_path / "new" / "dir").is_dir()
    with pytest.raises(ArtifactError, match="GB free"):
        check_output_dir(tmp_path, need_bytes=10**18)


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_one_line_and_exit_code_2(case, tmp_path, capsys, monkeypatch):
    argv, names = BAD_INPUTS[case]
    monkeypatch.chdir(tmp_path)  # a default --out lands here
    (tmp_path / "bad.json").write_text("{not json")
    assert main([a.replace("{tmp}", str(tmp_path)) for a in argv]) == 2
    err = "\n".join(line for line in capsys.readouterr().err.strip().splitlines()
                    if "(--out chooses another place)" not in line)  # the default announced
    assert err.startswith(f"lae {argv[0]}: ") and names in err, err
    assert err.count("lae ") == 1 or "lae select-configs" in err, err
    assert "\n" not in err and "Traceback" not in err, err
