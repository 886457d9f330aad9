"""Shared by every test folder: this file puts tests/ on the import path (pytest's rootdir
rule), so the helpers in tests/tiny_runs.py are one import away from any test.

It also gives the whole run one JAX compilation cache (a fresh directory, removed at the end):
the suite's two workers and the `lae` processes its tests start compile many of the same
programs (the evaluation of a few shipped configurations, a tiny training chunk), and a program
compiled once is read back instead of compiled again. A cached executable is the one XLA built,
so results are the same bits (the golden and the determinism tests run under it too). A cache
already named in the environment is used as it is. (JAX writes an entry in place, unlocked
without its optional `filelock`: a process that reads one mid-write gets a decompression
warning and compiles the program itself, never a wrong executable.) Every program is kept, as
the `lae` command keeps them (lae_cli/compile_cache.py), not only those over JAX's 1 s."""

from __future__ import annotations

import fcntl
import os
import shutil
import tempfile
from pathlib import Path

import jax
import pytest

from envs import numerics

numerics.pin()  # the portable numerics for every test, before the first JAX computation

_OWN_CACHE = None
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # the first process: pytest, or its controller
    _OWN_CACHE = os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(
        prefix="lae-tests-jax-cache-")
# Every program, however fast it compiles (JAX's default keeps only those over 1 s): the tests
# run at tiny sizes, where most programs compile in under a second and many recur across tests,
# workers and the two steps of CI (tests/experiments/test_search.py alone: 170 -> 140 s).
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
# JAX read its variables when `envs` imported it: this process is told too (the workers and the
# processes the tests start inherit the variables).
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))


def pytest_unconfigure(config) -> None:
    if _OWN_CACHE is not None:  # the workers inherit the variable and never own it
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def _tiny_run_built(tmp_path_factory) -> Path:
    """`train(TINY)` to its end, once per test run: the base temp's parent is shared by the
    workers, and a lock makes the first one train while the others wait for it."""
    from tiny_runs import TINY

    from loops.loop import train

    root = tmp_path_factory.getbasetemp().parent
    run = root / "tiny_run"
    with open(root / "tiny_run.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (run / "manifest.json").is_file():
            shutil.rmtree(run, ignore_errors=True)
            train(TINY, run, progress=False)
    return run


@pytest.fixture
def tiny_run(_tiny_run_built, tmp_path) -> Path:
    """A finished TINY run (tests/tiny_runs.py) of the tests' own: a copy, to read or write."""
    return Path(shutil.copytree(_tiny_run_built, tmp_path / "tiny_run"))
