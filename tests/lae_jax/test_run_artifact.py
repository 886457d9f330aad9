"""Manifests and parameter I/O of run directories (lae_jax/run_artifact.py)."""

import json

import jax
import numpy as np
import pytest

from lae_jax.errors import ArtifactError
from lae_jax.policy import PolicyConfig, init_policy
from lae_jax.run_artifact import (
    check_manifest,
    load_params,
    params_fingerprint,
    read_manifest,
    save_params,
    write_manifest,
)


@pytest.fixture(scope="module")
def params():
    return init_policy(jax.random.PRNGKey(0))


def test_params_round_trip_and_fingerprint(tmp_path, params):
    save_params(tmp_path, params)
    write_manifest(tmp_path, "policy", {}, {})
    back = load_params(tmp_path, like=params)
    assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(params)
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(params),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    assert params_fingerprint(back) == params_fingerprint(params)
    assert params_fingerprint(load_params(tmp_path)) == params_fingerprint(params)


def test_fingerprint_sees_a_single_bit(params):
    leaves, tree = jax.tree_util.tree_flatten(params)
    leaves = [np.array(x) for x in leaves]
    leaves[0].reshape(-1).view(np.uint32)[0] ^= 1
    assert params_fingerprint(jax.tree_util.tree_unflatten(tree, leaves)) != \
        params_fingerprint(params)


def test_manifest_fields_and_check(tmp_path, params):
    save_params(tmp_path, params)
    cfg = {"policy": PolicyConfig().to_dict(), "seed": 3}
    write_manifest(tmp_path, "policy", cfg, {"success_rate": np.float32(0.5)}, {"note": (1, 2)})
    m = read_manifest(tmp_path)
    assert json.loads((tmp_path / "manifest.json").read_text()) == m
    for k in ("kind", "config", "versions", "git_commit", "created", "metrics",
              "params_fingerprint", "files", "manifest_sha256"):
        assert k in m
    assert m["params_fingerprint"] == params_fingerprint(params)
    assert m["note"] == [1, 2] and m["metrics"]["success_rate"] == 0.5
    check_manifest(m, "policy", cfg)
    check_manifest(m, "policy", {"seed": 3})  # only the expected fields are compared
    with pytest.raises(ArtifactError, match="policy.width"):
        check_manifest(m, "policy", {"policy": PolicyConfig(width=12).to_dict()})
    with pytest.raises(ArtifactError, match="kind"):
        check_manifest(m, "classifier", cfg)
    with pytest.raises(ArtifactError, match="missing_field"):
        check_manifest(m, "policy", {"missing_field": 1})


def test_load_with_wrong_template_names_the_parameter(tmp_path, params):
    save_params(tmp_path, params)
    write_manifest(tmp_path, "policy", {}, {})
    other = init_policy(jax.random.PRNGKey(0), PolicyConfig(width=12))
    with pytest.raises(ArtifactError, match="shape"):
        load_params(tmp_path, like=other)


def test_missing_run_dir(tmp_path):
    with pytest.raises(ArtifactError, match="no manifest"):
        read_manifest(tmp_path)
    with pytest.raises(ArtifactError, match="no saved parameters"):
        load_params(tmp_path)
