"""The edit spec (lae_jax/edit_spec.py): saved beside the editor's params, loaded back, and a
policy whose site is missing or of another width, another policy, or a damaged spec is refused
in one line."""

import json

import jax
import numpy as np
import pytest

from lae_jax import classifier as clf
from lae_jax import edit_spec, lcwm
from lae_jax.assets import assets_dir
from lae_jax.behaviours import NearSpeeding
from lae_jax.editor import EditorConfig
from lae_jax.editor_artifact import load_editor_onto, save_editor
from lae_jax.errors import ArtifactError
from lae_jax.loading import load
from lae_jax.mlp_policy import MLPActor, MLPConfig, init_mlp
from lae_jax.policy_artifact import policy_fingerprint, save_network_policy
from lae_jax.run_artifact import params_fingerprint

DATASET = {"horizon_h": 60, "history_n": 3, "lookahead_m": 10}


def _mlp_run(path, hidden=(64, 64), seed=0):
    net = MLPActor(MLPConfig(hidden=hidden))
    actor = jax.tree_util.tree_map(np.asarray, init_mlp(jax.random.PRNGKey(seed), net.cfg))
    save_network_policy(path, actor, net, {}, {})
    return actor, net


def _editor(path, width, fp, net, site="hidden_1:__call__[0:64]", behaviour=None):
    cfg = EditorConfig(site=site)
    params = {"classifier": clf.init_classifier(jax.random.PRNGKey(1),
                                                clf.ClassifierConfig(in_dim=width)),
              "lcwm": lcwm.init_lcwm(jax.random.PRNGKey(2), "gru", cfg.edit_dim)}
    params = jax.tree_util.tree_map(np.asarray, params)
    save_editor(path, params, cfg, clf.ClassifierConfig(in_dim=width),
                lcwm.config_of(params["lcwm"]), fp, DATASET, net=net, behaviour=behaviour)
    return params, cfg


def test_the_spec_saves_loads_and_names_everything(tmp_path):
    actor, net = _mlp_run(tmp_path / "mlp")
    fp = policy_fingerprint(actor)
    params, cfg = _editor(tmp_path / "ed", 64, fp, net, behaviour=NearSpeeding(1.0, 0.4))
    doc = json.loads((tmp_path / "ed" / edit_spec.FILE).read_text())
    assert doc["format"] == edit_spec.FORMAT and doc["trigger"] == "classifier"
    assert doc["strategy"] == "lcwm" and doc["policy_fingerprint"] == fp
    assert doc["site"] == {"name": "hidden_1:__call__[0:64]", "module": "hidden_1",
                           "method": "__call__", "start": 0, "stop": 64, "width": 64}
    assert doc["network"]["name"] == "mlp" and doc["network"]["config"]["hidden"] == [64, 64]
    assert doc["behaviour"] == {"name": "near_speeding",
                                "config": {"speed_limit": 1.0, "distance": 0.4}}
    assert doc["editor_fingerprint"] == params_fingerprint(params)
    # the editor's manifest records the spec's checksum too
    manifest = json.loads((tmp_path / "ed" / "manifest.json").read_text())
    assert edit_spec.FILE in manifest["files"]
    # loads onto its policy, through the one loader too
    got, ecfg, _, spec = load_editor_onto(tmp_path / "ed", net, actor, fp)
    assert ecfg == cfg and spec.behaviour_obj() == NearSpeeding(1.0, 0.4)
    run = load(tmp_path / "mlp", tmp_path / "ed", with_configs=False)
    assert isinstance(run.net, MLPActor) and run.editor_cfg.site == "hidden_1:__call__[0:64]"
    assert run.behaviour == NearSpeeding(1.0, 0.4) and run.policy_cfg is None


def test_a_wrong_policy_is_refused_in_one_line(tmp_path):
    actor, net = _mlp_run(tmp_path / "mlp")
    _editor(tmp_path / "ed", 64, policy_fingerprint(actor), net)

    def refused(policy_dir, editor_dir=tmp_path / "ed"):
        with pytest.raises(ArtifactError) as e:
            load(policy_dir, editor_dir, with_configs=False)
        msg = str(e.value)
        named = editor_dir if editor_dir is not None else assets_dir() / "editor"
        assert "\n" not in msg and str(named) in msg, msg
        return msg

    # the shipped (attention) policy has no hidden_1
    assert ("edits a policy of network 'mlp' at hidden_1:__call__, not one of network "
            "'attention'") in refused(None)
    # the same network with another width at the site
    _mlp_run(tmp_path / "narrow", hidden=(64, 32))
    assert "gives 32 values there, the editor was fitted on 64" in refused(tmp_path / "narrow")
    # the same shapes, another policy
    _mlp_run(tmp_path / "other", seed=5)
    assert "fitted on the latents of policy" in refused(tmp_path / "other")
    # a site the network lacks
    _editor(tmp_path / "ed2", 64, policy_fingerprint(actor), net, site="hidden_7:__call__[0:64]")
    assert "hidden_7:__call__: MLPActor makes no such call; its sites:" in refused(
        tmp_path / "mlp", tmp_path / "ed2")
    # the shipped editor (no spec: its manifest implies one) on the MLP policy
    msg = refused(tmp_path / "mlp", None)
    assert ("edits a policy of network 'attention' at trunk:encode, not one of network "
            "'mlp'") in msg


def test_a_damaged_spec_or_another_editor_s_params_are_refused(tmp_path):
    import dataclasses

    actor, net = _mlp_run(tmp_path / "mlp")
    fp = policy_fingerprint(actor)
    params, _ = _editor(tmp_path / "ed", 64, fp, net)
    spec = edit_spec.read(tmp_path / "ed")
    edit_spec.check(spec, net, actor, fp, params)  # as saved: fine
    with pytest.raises(ArtifactError, match="editor_fingerprint differs"):
        edit_spec.check(dataclasses.replace(spec, editor_fingerprint="0" * 64), net, actor, fp,
                        params)
    path = tmp_path / "ed" / edit_spec.FILE
    doc = json.loads(path.read_text())
    path.write_text(json.dumps({**doc, "site": {**doc["site"], "stop": 32}}))
    with pytest.raises(ArtifactError, match="damaged"):
        load(tmp_path / "mlp", tmp_path / "ed", with_configs=False)
    with pytest.raises(ArtifactError, match="checksum does not match"):
        edit_spec.read(tmp_path / "ed")


def test_an_editor_saved_before_specs_gets_the_one_its_manifest_implies():
    run = load(with_configs=False)
    spec = run.edit_spec
    assert spec.site["name"] == "z1_partial" and spec.site["module"] == "trunk"
    assert (spec.site["start"], spec.site["stop"], spec.site["width"]) == (10, 30, 30)
    assert spec.network["name"] == "attention" and spec.behaviour["name"] == "collision"
    assert spec.policy_fingerprint == run.fingerprint
    assert spec.editor_fingerprint == params_fingerprint(run.editor_params)
