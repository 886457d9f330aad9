"""docs/library.md's commands at a tiny size: `lae pipeline` on a network not written for LAE
(the plain MLP, edited at a hidden layer by name) and on a second behaviour (near_speeding),
through the command line; the edit spec that comes out names the network, the site and the
behaviour, and the report holds the behaviour block with its paired statistics; `lae sweep`
flies such an editor on its own network and counts its behaviour."""

import json

import jax
import numpy as np
import pytest

from envs import EnvConfig
from lae_cli import main
from lae_jax import edit_spec
from lae_jax.mlp_policy import MLPActor, MLPConfig, init_mlp
from lae_jax.policy import PolicyConfig, init_policy
from lae_jax.policy_artifact import save_network_policy
from lae_jax.run_artifact import save_params, write_manifest

ENV = EnvConfig(episode_steps=300, obstacle_density=0.8)  # a dense forest: collisions
TINY = ["--env.episode_steps", "300", "--env.obstacle_density", "0.8", "--collect_configs", "24",
        "--eval_configs", "6",
        "--collect.horizon_h", "60", "--collect.safe_fraction", "0.05", "--batch", "8",
        "--classifier_fit.max_epochs", "3", "--lcwm_fit.max_epochs", "3", "--no_progress",
        "--json"]


@pytest.fixture(scope="module")
def mlp_dir(tmp_path_factory):
    """A random MLP whose action layer is scaled up, so that its drones fly hard and collide."""
    d = tmp_path_factory.mktemp("mlp")
    net = MLPActor(MLPConfig())
    actor = jax.tree_util.tree_map(np.asarray, init_mlp(jax.random.PRNGKey(2), net.cfg))
    actor["action"] = {**actor["action"], "kernel": actor["action"]["kernel"] * 100.0}
    save_network_policy(d, actor, net, {"env": ENV.to_dict()}, {})
    return d


def _report(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_pipeline_on_an_mlp_by_site_name(mlp_dir, tmp_path, capsys):
    out = tmp_path / "P"
    assert main(["pipeline", "--policy", str(mlp_dir), "--editing.site", "hidden_1:__call__",
                 "--out", str(out), *TINY]) == 0
    r = _report(capsys)
    assert r["configs"] == 6 and r["base"]["total_collisions"] >= 6
    assert r["stats"]["base_matches_selection"] is True
    assert r["editor_dir"] == "editor"  # no gain stage off the attention network
    spec = json.loads((out / "editor" / edit_spec.FILE).read_text())
    assert spec["network"]["name"] == "mlp"
    assert spec["site"]["module"] == "hidden_1" and spec["site"]["width"] == 64
    # the editor loads onto its own policy only, checked by lae evaluate before it runs
    assert main(["evaluate", "--policy", str(mlp_dir), "--editor", str(out / "editor"),
                 "--configs", str(out / "eval_configs.json"), "--no_figures", "--json",
                 "--no_progress", "--batch", "8", "--out", str(tmp_path / "E")]) == 0
    again = _report(capsys)
    assert again["edited"]["total_collisions"] == r["edited"]["total_collisions"]
    assert main(["evaluate", "--editor", str(out / "editor"), "--limit", "2",
                 "--no_figures", "--no_progress", "--out", str(tmp_path / "F")]) == 2
    assert "network 'mlp' at hidden_1:__call__" in capsys.readouterr().err  # not the shipped
    # lae select-configs on that network (its base run reads the site) picks the same ones
    assert main(["select-configs", "--policy", str(mlp_dir), "--site", "hidden_1:__call__",
                 "--count", "2", "--batch", "8", "--no_progress", *TINY[:4],
                 "--out", str(tmp_path / "sel.json")]) == 0
    picked = json.loads((tmp_path / "sel.json").read_text())["seeds"]
    assert picked == json.loads((out / "eval_configs.json").read_text())["seeds"][:2]
    assert "trained in another world" not in capsys.readouterr().err  # the manifest's world
    assert main(["select-configs", "--policy", str(mlp_dir), "--site", "hidden_1:__call__",
                 "--count", "1", "--batch", "2", "--no_progress", "--env.episode_steps", "300",
                 "--out", str(tmp_path / "sel2.json")]) == 0
    assert "another world (obstacle_density=0.8)" in capsys.readouterr().err  # said, not silent
    # lae sweep flies the editor's own network: its gain 1 is the pipeline's run, bit for bit
    sweep = ["sweep", "--policy", str(mlp_dir), "--configs", str(out / "eval_configs.json"),
             "--batch", "8", "--no_progress", "--json"]
    assert main([*sweep, "--editor", str(out / "editor"), "--param", "gain", "--values", "0.5,1",
                 "--out", str(tmp_path / "SW")]) == 0
    rows = {row["value"]: row for row in _report(capsys)["rows"]}
    assert rows[1.0]["total_collisions"] == r["edited"]["total_collisions"]
    # its base run reads the editor's site, so a sweep over sites is one line, before any run
    assert main([*sweep, "--param", "site", "--values", "hidden_0:__call__,hidden_1:__call__",
                 "--out", str(tmp_path / "SW2")]) == 2
    assert "run lae pipeline once per site" in capsys.readouterr().err


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_pipeline_on_a_second_behaviour(tmp_path, capsys):
    policy = tmp_path / "policy"
    save_params(policy, init_policy(jax.random.PRNGKey(3)))
    write_manifest(policy, "policy", {"policy": PolicyConfig().to_dict()}, {})
    out = tmp_path / "S"
    assert main(["pipeline", "--policy", str(policy), "--behaviour", "near_speeding",
                 "--out", str(out), *TINY]) == 0
    r = _report(capsys)
    bh = r["behaviour"]
    assert bh["name"] == "near_speeding"
    assert bh["steps"]["base"] > 0 and bh["steps"]["configs_without_base"] == 0  # selected
    for key in ("steps", "onsets"):
        assert set(bh[key]["paired"]) >= {"mean_reduction", "ci95", "p_text"}
        assert len(bh[key]["reduction"]["ci95"]) == 2
    assert set(bh["collisions"]) >= {"base", "edited", "paired"}
    assert 0.0 <= bh["success"]["edited_rate"] <= 1.0
    spec = json.loads((out / "editor" / edit_spec.FILE).read_text())
    assert spec["behaviour"]["name"] == "near_speeding"
    # a sweep of that editor counts its behaviour too, each row as the pipeline's report
    assert main(["sweep", "--policy", str(policy), "--editor", str(out / "editor"),
                 "--configs", str(out / "eval_configs.json"), "--param", "threshold",
                 "--values", "0.5", "--batch", "8", "--no_progress", "--json",
                 "--out", str(tmp_path / "SW")]) == 0
    (row,) = _report(capsys)["rows"]
    assert row["behaviour"]["steps"] == bh["steps"] and row["behaviour"]["name"] == bh["name"]
