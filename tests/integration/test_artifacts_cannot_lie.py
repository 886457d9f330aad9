"""Every saved artifact is checked before it is used: one flipped byte in any data file, or in
its manifest, is an ArtifactError naming the file, never a run on wrong numbers."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest

from envs import EnvConfig
from lae_jax.assets import shipped
from lae_jax.editor_artifact import load_editor
from lae_jax.errors import ArtifactError
from lae_jax.eval_configs import read_configs
from lae_jax.policy_artifact import load_policy
from lae_jax.run_artifact import MANIFEST, read_manifest
from lae_jax.seeds import LATENT_COLLECT
from loops import checkpoint, ppo
from loops.collect import CollectConfig, collect_latents, load_dataset
from loops.config import ReplayConfig, TrainConfig
from loops.loop import train

TINY = TrainConfig(
    env=EnvConfig(n_drones=2, obstacle_density=0.8, episode_steps=60, grace_steps=10),
    replay=ReplayConfig(capacity=4, snapshot_every=20, lookback=40, min_gap=40),
    n_worlds=2, rollout_len=20, iters_per_chunk=1, total_agent_steps=2 * 2 * 20 * 2,
    epochs=1, minibatches=2, eval_worlds=2, eval_every=1, checkpoint_every=1)


def _flip(path: Path, at: float = 0.5) -> None:
    data = bytearray(path.read_bytes())
    data[int(len(data) * at) if len(data) > 1 else 0] ^= 0x10
    path.write_bytes(bytes(data))


def _each_file_flipped(src: Path, tmp: Path, load) -> list[str]:
    """Flip one byte of every data file of `src` and of its manifest, each in a fresh copy;
    returns the files whose damage was not caught."""
    manifest = read_manifest(src)
    names = sorted(manifest["files"]) + [MANIFEST]
    assert len(names) > 1
    missed = []
    for i, name in enumerate(names):
        copy = tmp / f"copy{i}"
        shutil.copytree(src, copy)
        _flip(copy / name)
        try:
            load(copy)
        except ArtifactError as e:
            assert str(copy / name) in str(e) or MANIFEST in str(e), str(e)
            continue
        missed.append(name)
    return missed


def test_policy_and_editor(tmp_path):
    assert _each_file_flipped(shipped("policy"), tmp_path / "p", load_policy) == []
    assert _each_file_flipped(shipped("editor"), tmp_path / "e", load_editor) == []


def test_evaluation_configurations(tmp_path):
    for at in (0.1, 0.5, 0.9):  # one digit inside a number, the file still valid JSON
        copy = tmp_path / f"configs{at}.json"
        shutil.copy(shipped("eval_configs"), copy)
        text = copy.read_text()
        i = int(len(text) * at)
        while not (text[i].isdigit() and text[i - 1].isdigit()):
            i += 1
        copy.write_text(text[:i] + str((int(text[i]) + 1) % 10) + text[i + 1:])
        with pytest.raises(ArtifactError, match=str(copy)):
            read_configs(copy)
    # A change that leaves every field plausible is caught by the checksum alone.
    doc = json.loads(shipped("eval_configs").read_text())
    doc["base_collisions"][0] += 1
    (tmp_path / "plausible.json").write_text(json.dumps(doc))
    with pytest.raises(ArtifactError, match="damaged or was edited"):
        read_configs(tmp_path / "plausible.json")


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_checkpoint(tmp_path):
    train(TINY, tmp_path / "run", progress=False, stop_after=1)
    (src,) = checkpoint.checkpoint_dirs(tmp_path / "run")
    like = ppo.init_train_state(TINY)
    missed = _each_file_flipped(src, tmp_path / "c",
                                lambda d: checkpoint.restore(d, like, TINY.to_dict()))
    assert missed == []


def test_latent_dataset(tmp_path):
    actor = jax.device_get(load_policy(None)[0])
    env = dataclasses.replace(EnvConfig(), episode_steps=300, grace_steps=50)
    cfg = CollectConfig(horizon_h=50, worlds_per_chunk=2)
    collect_latents(actor, env, tmp_path / "ds", np.arange(4) + LATENT_COLLECT[0], cfg,
                    policy_fingerprint="f" * 64, progress=False)
    assert _each_file_flipped(tmp_path / "ds", tmp_path / "d", load_dataset) == []
    (tmp_path / "ds" / "shard_00099.npz").write_bytes(b"stray")
    with pytest.raises(ArtifactError, match="does not record"):
        load_dataset(tmp_path / "ds")


def test_a_manifest_without_checksums_is_refused(tmp_path):
    copy = tmp_path / "policy"
    shutil.copytree(shipped("policy"), copy)
    m = json.loads((copy / MANIFEST).read_text())
    del m["files"], m["manifest_sha256"]
    (copy / MANIFEST).write_text(json.dumps(m))
    with pytest.raises(ArtifactError, match="older lae-jax"):
        load_policy(copy)


def test_every_loader_goes_through_the_checks():
    """Only the checked loaders read saved data: Orbax restores happen in
    run_artifact.load_params and checkpoint.restore, .npz reads in collect.load_dataset, and each
    of those calls verify_files first (the tests above)."""
    import ast

    root = Path(__file__).resolve().parents[2]
    allowed = {("lae_jax/run_artifact.py", "restore"), ("loops/checkpoint.py", "restore"),
               ("loops/collect.py", "load")}
    found = set()
    for package in ("envs", "lae_jax", "loops", "export", "lae_cli"):
        for path in (root / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
                    continue
                f = node.func
                orbax = f.attr == "restore" and getattr(f.value, "id", "") == "ckpt"
                npz = f.attr == "load" and getattr(f.value, "id", "") == "np"
                if orbax or npz:
                    found.add((path.relative_to(root).as_posix(), f.attr))
    assert found == allowed, found ^ allowed
