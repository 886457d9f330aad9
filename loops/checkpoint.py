"""Orbax checkpoints of a whole training state, for a bitwise-exact `--resume`.

    run_dir/checkpoints/chunk_000012/state/          every leaf of the TrainState
    run_dir/checkpoints/chunk_000012/host.json       chunk index, wall time so far, ...
    run_dir/checkpoints/chunk_000012/manifest.json   written last: it marks the checkpoint
                                                     complete and records the checksums

Orbax's `CheckpointManager` writes each step (atomically: a temporary directory renamed once
whole) and keeps the newest `keep`; this module adds what Orbax does not know: the host file,
the manifest with its checksums, and the rule that a step without a manifest (a run killed
between the two) is incomplete: ignored by `checkpoint_dirs`, deleted before its step is
written again.

The TrainState (parameters, optimiser state, worlds, snapshots, replay buffer, PRNG key,
counters) is saved leaf by leaf in tree order and restored into the structure of a freshly
initialised state of the same config, so a resumed run continues with exactly the arrays the
killed run had.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import numpy as np

from lae_jax.errors import ArtifactError, WriteError
from lae_jax.files import check_fields, check_room, read_json, write_atomic
from lae_jax.run_artifact import (
    MANIFEST,
    check_manifest,
    read_manifest,
    remove_orbax_temporaries,
    verify_files,
    write_manifest,
)

CKPT_DIR = "checkpoints"
KIND = "ppo-checkpoint"


def _ckpt():
    import orbax.checkpoint as ocp

    return ocp.StandardCheckpointer()


def _manager(run_dir, keep: int):
    import orbax.checkpoint as ocp

    options = ocp.CheckpointManagerOptions(
        max_to_keep=keep, step_prefix="chunk", step_format_fixed_length=6, create=True,
        enable_async_checkpointing=False)  # synchronous: a returned save is on disk
    return ocp.CheckpointManager((Path(run_dir) / CKPT_DIR).resolve(), options=options,
                                 item_names=("state",))


def checkpoint_dirs(run_dir) -> list[Path]:
    """Complete checkpoints of `run_dir`, oldest first."""
    root = Path(run_dir) / CKPT_DIR
    if not root.is_dir():
        return []
    return sorted(p for p in root.glob("chunk_*") if (p / MANIFEST).is_file())


def save(run_dir, chunk: int, ts: Any, host: dict, config: dict, metrics: dict,
         keep: int = 2) -> Path:
    """Checkpoint `ts` after `chunk` chunks; keep the newest `keep` checkpoints."""
    import orbax.checkpoint as ocp

    root = (Path(run_dir) / CKPT_DIR).resolve()
    path = root / f"chunk_{chunk:06d}"
    leaves = jax.tree_util.tree_leaves(jax.device_get(ts))
    remove_orbax_temporaries(root)  # an interrupted save's leftovers: never complete
    root.mkdir(parents=True, exist_ok=True)
    check_room(root, sum(np.asarray(x).nbytes for x in leaves) + (64 << 10))
    manager = _manager(run_dir, keep)
    try:
        for step in manager.all_steps():  # a killed run's incomplete or later steps
            if step >= chunk or not (root / f"chunk_{step:06d}" / MANIFEST).is_file():
                manager.delete(step)
        manager.save(chunk, args=ocp.args.Composite(state=ocp.args.StandardSave(
            {f"{i:05d}": np.asarray(x) for i, x in enumerate(leaves)})))
        manager.wait_until_finished()
    except BaseException as e:  # a full disk, Ctrl-C: leave no half-written step behind
        remove_orbax_temporaries(root)
        if isinstance(e, Exception):
            raise WriteError(path, e) from e
        raise
    finally:
        manager.close()
    write_atomic(path / "host.json", json.dumps(dict(host, chunk=chunk), indent=2) + "\n")
    write_manifest(path, KIND, config, metrics, {"chunk": chunk})  # last: marks it complete
    return path


def restore(path, like: Any, expected_config: dict) -> tuple[Any, dict]:
    """Restore checkpoint `path` into the structure of `like` (a TrainState of the same config).
    Raises ArtifactError naming the mismatching config field or leaf."""
    path = Path(path).resolve()
    manifest = read_manifest(path)
    verify_files(path, manifest)
    check_manifest(manifest, KIND, expected_config)
    leaves, treedef = jax.tree_util.tree_flatten(like)
    target = {f"{i:05d}": jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype)
              for i, x in enumerate(leaves)}
    ckpt = _ckpt()
    try:
        meta = ckpt.metadata(path / "state")
        meta = getattr(meta, "item_metadata", meta)
        meta = getattr(meta, "tree", meta)
        if set(meta) != set(target):
            raise ArtifactError(f"{path}: checkpoint holds {len(meta)} arrays, this config's "
                                f"training state has {len(target)}")
        for k, t in target.items():
            if tuple(meta[k].shape) != tuple(t.shape):
                raise ArtifactError(f"{path}: array {k} has shape {tuple(meta[k].shape)}, this "
                                    f"config's training state expects {tuple(t.shape)}")
        restored = ckpt.restore(path / "state", target)
    except ArtifactError:
        raise
    except Exception as e:  # noqa: BLE001 - Orbax/TensorStore raise many kinds on bad data
        raise ArtifactError(f"{path}: the checkpoint cannot be read ({type(e).__name__})") from e
    finally:
        ckpt.close()
    ts = jax.tree_util.tree_unflatten(treedef, [restored[f"{i:05d}"] for i in range(len(leaves))])
    host = check_fields(read_json(path / "host.json", "a checkpoint's host state"),
                        path / "host.json", {})
    return ts, host
