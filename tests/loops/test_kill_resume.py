"""Kill -9 anywhere, lose nothing: `lae train-policy` killed in the middle of a checkpoint write
and in the middle of a chunk, then resumed, ends bitwise where the uninterrupted run ends; a
half-written checkpoint is never picked up."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import jax
import pytest
from tiny_runs import TINY

from lae_jax.run_artifact import read_manifest
from loops.checkpoint import checkpoint_dirs
from loops.loop import train

# Runs `lae` with a SIGKILL planted at the n-th call of a function: `write_manifest` in
# loops.checkpoint (its state/ and host.json are on disk, the manifest not yet), or `chunk_row`
# in loops.loop (a chunk computed, nothing of it written).
KILLER = r"""
import os, signal, sys
import loops.checkpoint, loops.loop
where, n = sys.argv[1], int(sys.argv[2])
module, name = {"checkpoint": (loops.checkpoint, "write_manifest"),
                "chunk": (loops.loop, "chunk_row"), "none": (None, None)}[where]
if module is not None:
    real, calls = getattr(module, name), [0]
    def planted(*a, **k):
        calls[0] += 1
        if calls[0] == n:
            os.kill(os.getpid(), signal.SIGKILL)
        return real(*a, **k)
    setattr(module, name, planted)
from lae_cli import main
sys.exit(main(sys.argv[3:]))
"""

TIMING = ("chunk_s", "steps_per_s", "wall_s", "prev_sha256")  # the chain hashes the timings
CACHE = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")


def _lae(tmp_path, where: str, n: int, *argv) -> int:
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "jax_cache"),
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    out = subprocess.run([sys.executable, "-c", KILLER, where, str(n), *argv], env=env,
                         capture_output=True, text=True, timeout=300)
    return out.returncode


def _rows(run):
    return [{k: v for k, v in json.loads(line).items() if k not in TIMING}
            for line in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_killed_twice_then_resumed_is_the_uninterrupted_run(tmp_path):
    ref = tmp_path / "ref"
    # The reference run fills the compilation cache the killed processes then read.
    saved = {k: getattr(jax.config, k) for k in CACHE}
    try:
        jax.config.update("jax_compilation_cache_dir", str(tmp_path / "jax_cache"))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        train(TINY, ref, progress=False)
    finally:
        for k, v in saved.items():
            jax.config.update(k, v)
    (tmp_path / "tiny.json").write_text(TINY.to_json())
    run = tmp_path / "run"
    start = ["train-policy", "--out", str(run), "--config", str(tmp_path / "tiny.json"),
             "--no_progress"]
    # Killed while writing the second checkpoint: it is on disk without its manifest.
    assert _lae(tmp_path, "checkpoint", 2, *start) == -signal.SIGKILL
    assert [p.name for p in checkpoint_dirs(run)] == ["chunk_000001"]
    assert (run / "checkpoints" / "chunk_000002" / "state").exists()
    # Resumed from chunk 1, killed after computing its second chunk (chunk 2), unwritten.
    assert _lae(tmp_path, "chunk", 2, *start, "--resume") == -signal.SIGKILL
    assert [p.name for p in checkpoint_dirs(run)][-1] == "chunk_000002"
    # Resumed to the end.
    assert _lae(tmp_path, "none", 0, *start, "--resume") == 0
    assert read_manifest(run)["params_fingerprint"] == read_manifest(ref)["params_fingerprint"]
    assert _rows(run) == _rows(ref)
