"""`lae distill-policy` at a tiny size: an MLP imitating a (random) attention teacher in a short
two-drone world, with a DAgger round flown by the student; the run loads as a policy of
network "mlp", its fit lowers its own held-out error, and it is bitwise the same when rerun."""

import json

import jax
import numpy as np
import pytest

from envs import ConfigError, EnvConfig
from lae_cli import main
from lae_jax.mlp_policy import MLPActor
from lae_jax.policy import PolicyConfig, init_policy
from lae_jax.policy_artifact import load_policy_network, policy_fingerprint
from lae_jax.run_artifact import save_params, write_manifest
from loops.distill import DistillConfig, distill
from loops.fit import FitConfig

ENV = EnvConfig(n_drones=2, episode_steps=100)


@pytest.fixture(scope="module")
def teacher(tmp_path_factory):
    d = tmp_path_factory.mktemp("teacher")
    save_params(d, init_policy(jax.random.PRNGKey(3)))
    write_manifest(d, "policy", {"policy": PolicyConfig().to_dict(),
                                 "env": ENV.to_dict()}, {})
    return d


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_distill_policy_writes_an_mlp_policy_that_learned(teacher, tmp_path, capsys):
    out = tmp_path / "mlp"
    argv = ["distill-policy", "--teacher", str(teacher), "--out", str(out), "--configs", "10",
            "--rounds", "2", "--every", "4", "--hidden", "[16, 16]", "--fit.max_epochs", "3",
            "--fit.batch_size", "256", "--batch", "10", "--no_progress", "--json"]
    assert main(argv) == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    actor, net, manifest = load_policy_network(out)
    assert isinstance(net, MLPActor) and net.cfg.hidden == (16, 16)
    assert m["fingerprint"] == policy_fingerprint(actor)
    assert EnvConfig.from_dict(manifest["config"]["env"]) == ENV  # the teacher's world
    t_actor, _, _ = load_policy_network(teacher)
    assert manifest["config"]["teacher_fingerprint"] == policy_fingerprint(t_actor)
    r1, r2 = m["rounds"]
    assert (r1["flown"], r2["flown"]) == ("teacher", "student")
    assert r1["samples"] == 10 * 25 * 2 and r2["samples"] == 2 * r1["samples"]
    assert r1["val_mse"] < r1["val_mse_initial"]  # the fit lowers its own held-out error
    # the standardisation is round 1's, held fixed by the fit
    assert np.all(np.asarray(actor["obs_std"]) >= 1e-3)
    # the same settings again: bitwise the same policy
    again = distill(tmp_path / "again", DistillConfig(
        configs=10, rounds=2, every=4, hidden=(16, 16), batch=5,
        fit=FitConfig(lr=1e-3, batch_size=256, max_epochs=3, patience=5)), teacher,
        progress=False)
    assert again["fingerprint"] == m["fingerprint"]
    # its own evaluation runs on it as on any policy
    assert main(["eval-policy", "--policy", str(out), "--count", "2", "--env.n_drones", "2",
                 "--env.episode_steps", "100", "--figure", "", "--json"]) == 0
    ev = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert 0.0 <= ev["success_rate"] <= 1.0


def test_bad_distill_settings_are_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match="POLICY_TRAIN"):
        DistillConfig(seed_start=900_000_000)
    with pytest.raises(ConfigError, match="configs"):
        DistillConfig(configs=1)
