"""The `lae` command's persistent compilation cache (lae_cli.compile_cache): on by default, moved
or turned off by LAE_CACHE_DIR, and keyed so that a change of code, flags or numerics never
reads a program compiled before it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from lae_cli import compile_cache


def _tree(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()}


@pytest.mark.parametrize("value,expected", [("off", None), ("0", None), ("None", None),
                                            ("", None), ("{tmp}/c", "{tmp}/c")])
def test_lae_cache_dir_moves_or_turns_off_the_cache(value, expected, tmp_path, monkeypatch):
    monkeypatch.setenv("LAE_CACHE_DIR", value.replace("{tmp}", str(tmp_path)))
    got = compile_cache.base_dir()
    assert got == (None if expected is None else Path(expected.replace("{tmp}", str(tmp_path))))


def test_the_default_cache_is_under_the_users_cache_directory(tmp_path, monkeypatch):
    monkeypatch.delenv("LAE_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compile_cache.base_dir() == tmp_path / "lae-jax"


def test_the_key_moves_with_the_code_the_flags_and_the_numerics(tmp_path, monkeypatch):
    for pkg in compile_cache.PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "m.py").write_text(f"X = '{pkg}'\n")
    same = compile_cache.key(tmp_path)
    assert compile_cache.key(tmp_path) == same  # nothing changed: the programs are reused
    (tmp_path / "envs" / "m.py").write_text("X = 'changed'\n")
    code = compile_cache.key(tmp_path)
    assert code != same
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", "") + " --xla_cpu_max_isa=SSE4_2")
    flags = compile_cache.key(tmp_path)
    assert flags != code
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX512_CORE")
    onednn = compile_cache.key(tmp_path)
    assert onednn != flags
    monkeypatch.setattr(compile_cache, "_cores", lambda: 97)  # another machine's core count
    assert compile_cache.key(tmp_path) != onednn


def test_enable_points_jax_at_the_keyed_directory_or_warns_and_runs_without(tmp_path,
                                                                            monkeypatch):
    import jax

    calls = {}
    monkeypatch.setattr(jax.config, "update", lambda k, v: calls.__setitem__(k, v))
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.delenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", raising=False)
    monkeypatch.setenv("LAE_CACHE_DIR", str(tmp_path / "c"))
    path = compile_cache.enable()
    assert path.parent == tmp_path / "c" and path.is_dir()
    assert calls["jax_compilation_cache_dir"] == str(path)
    for i in range(compile_cache.KEEP + 2):  # older keys: only the most recent are kept
        (tmp_path / "c" / f"old{i}").mkdir()
        os.utime(tmp_path / "c" / f"old{i}", (i, i))
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    assert compile_cache.enable() == path
    kept = {d.name for d in (tmp_path / "c").iterdir()}
    assert kept == {path.name} | {f"old{i}" for i in range(3, compile_cache.KEEP + 2)}, kept
    assert os.environ["JAX_COMPILATION_CACHE_DIR"] == str(path)  # the processes it starts
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("LAE_CACHE_DIR", str(tmp_path / "file" / "c"))  # under a file
    with pytest.warns(RuntimeWarning, match="compiling without a cache"):
        assert compile_cache.enable() is None
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "theirs"))
    monkeypatch.setenv("LAE_CACHE_DIR", str(tmp_path / "c2"))
    assert compile_cache.enable() is None and not (tmp_path / "c2").exists()  # the user's own


@pytest.mark.slow  # three `lae simulate` processes (about a minute): CI's second step
def test_a_second_run_reads_back_every_program_and_other_flags_never_do(tmp_path):
    env = {k: v for k, v in os.environ.items()
           if k not in ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS")}
    env["LAE_CACHE_DIR"] = str(tmp_path / "cache")
    lae = [sys.executable, "-c", "from lae_cli import entry; entry()", "simulate", "--count",
           "2", "--env.episode_steps", "20", "--out", str(tmp_path / "o"), "--json"]

    def run(**extra):
        proc = subprocess.run(lae, env={**env, **extra}, capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 0, proc.stderr
        out = json.loads(proc.stdout.strip().splitlines()[-1])
        return {k: v for k, v in out.items() if not k.startswith("seconds")}

    first = run()
    after_first = _tree(tmp_path / "cache")
    assert len(after_first) >= 1, after_first
    assert run() == first  # the same results, from the programs read back
    assert _tree(tmp_path / "cache") == after_first  # nothing compiled again
    # another XLA flag: another key, its own programs, the first ones untouched
    run(XLA_FLAGS=os.environ.get("XLA_FLAGS", "") + " --xla_cpu_enable_fast_min_max=false")
    keys = {p.name for p in (tmp_path / "cache").iterdir()}
    assert len(keys) == 2, keys
    shutil.rmtree(tmp_path / "cache")
