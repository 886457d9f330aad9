"""Same seeds, same bits on every x86-64 CPU: the pinned numerics (`envs.numerics`) against a
golden made on another CPU kind, and with the machine's core count faked."""

from __future__ import annotations

import json
import os
import platform
import re
import shutil
import subprocess
import sys
from pathlib import Path

import cross_cpu
import pytest

from envs import numerics

X86 = platform.machine().lower() in ("x86_64", "amd64")
pytestmark = pytest.mark.skipif(not X86, reason="the portable numerics are x86-64 only")
GOLDEN = json.loads(cross_cpu.GOLDEN.read_text())

# Reports the number of CPUs in FAKE_CPUS to sched_getaffinity and get_nprocs, which is what
# XLA reads to size its thread pool and to split loops between threads.
FAKE_CPUS_C = r"""
#define _GNU_SOURCE
#include <sched.h>
#include <stdlib.h>
#include <string.h>
static int fake(void) { const char *s = getenv("FAKE_CPUS"); return s ? atoi(s) : 1; }
int sched_getaffinity(pid_t pid, size_t size, cpu_set_t *set) {
  (void)pid; memset(set, 0, size);
  for (int i = 0; i < fake() && i < (int)(size * 8); i++) CPU_SET_S(i, size, set);
  return 0;
}
int get_nprocs(void) { return fake(); }
int get_nprocs_conf(void) { return fake(); }
"""


def test_numerics_are_pinned_for_the_tests():  # by conftest.py, as the `lae` command pins them
    info = numerics.info()
    assert info["mode"] == "portable" and info["portable"], info
    for flag in numerics.PORTABLE_XLA_FLAGS:
        assert flag in os.environ["XLA_FLAGS"].split()


def test_importing_the_packages_changes_no_process_setting():
    """A program that imports the library keeps its own XLA flags until it calls
    `envs.numerics.pin()`; the `lae` command pins them itself."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "ONEDNN_MAX_CPU_ISA")}
    env["XLA_FLAGS"] = "--xla_cpu_enable_fast_math=false"
    probe = ("import os, envs, lae_jax, loops, export, experiments, lae_jax.loading\n"
             "print(os.environ['XLA_FLAGS']); print(os.environ.get('ONEDNN_MAX_CPU_ISA'))\n"
             "print(envs.numerics.info()['portable'])\n"
             "envs.numerics.pin(); print(envs.numerics.info()['portable'])")
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True,
                         timeout=120, cwd=Path(__file__).resolve().parents[2])
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:4] == ["--xla_cpu_enable_fast_math=false", "None", "False",
                                           "True"], out.stdout


def test_evaluation_matches_the_golden():
    assert cross_cpu.evaluation() == GOLDEN["evaluation"]


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_first_training_chunk_matches_the_golden():
    assert cross_cpu.training() == GOLDEN["training"]


def _dot_contractions(jaxpr) -> list[int]:
    """The number of terms each dot_general in a (nested) jaxpr sums."""
    from jax.extend import core

    sizes = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            (lc, _), _ = eqn.params["dimension_numbers"]
            shape = eqn.invars[0].aval.shape
            k = 1
            for d in lc:
                k *= shape[d]
            sizes.append(k)
        for sub in core.jaxprs_in_params(eqn.params):
            sizes += _dot_contractions(sub)
    return sizes


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_no_library_product_sums_more_than_a_piece():
    """Every matrix product of a PPO iteration (rollout, loss, gradients) contracts at most
    `invariant.CHUNK` terms: Eigen and oneDNN split longer sums by cache size and thread count.
    The iteration's minibatches hold 1,024 samples, so a plain weight gradient would sum 1,024."""
    import jax

    from lae_jax import invariant
    from loops import ppo

    cfg = cross_cpu.training_config()
    jaxpr = jax.make_jaxpr(lambda ts: ppo.iteration(cfg, ts))(ppo.init_train_state(cfg))
    sizes = _dot_contractions(jaxpr.jaxpr)
    assert len(sizes) > 20, "expected the PPO iteration's matrix products"
    assert max(sizes) <= invariant.CHUNK, sorted(set(sizes))


def _ynn_fused_ops(hlo: str) -> set[str]:
    """The HLO ops inside the computations that XLA hands YNNPACK as one fusion."""
    called = set(re.findall(r"calls=(%[\w.-]+)[^\n]*__ynn_fusion", hlo))
    ops, inside = set(), False
    for line in hlo.splitlines():
        head = re.match(r"(?:ENTRY )?(%[\w.-]+) \(.*\{$", line.rstrip())
        if head:
            inside = head.group(1) in called
        elif line.startswith("}"):
            inside = False
        elif inside and " = " in line:
            ops.add(re.search(r" = (?:\([^)]*\)|\S+) ([a-z-]+)\(", line).group(1))
    return ops


def test_ynnpack_gets_single_products_only():
    """YNNPACK splits the reductions and elementwise chains of a fusion between threads; the
    portable numerics leave it single matrix products (which `lae_jax.invariant` keeps short)."""
    import jax
    import jax.numpy as jnp

    hlo = jax.jit(lambda a, b: jnp.sum(jnp.tanh(a @ b), axis=0)).lower(
        jnp.ones((256, 30)), jnp.ones((30, 30))).compile().as_text()
    assert _ynn_fused_ops(hlo) <= {"parameter", "dot"}, _ynn_fused_ops(hlo)


# One core (the farthest from this machine's two) and five: long proofs, `-m slow`.
@pytest.mark.parametrize("cpus", [pytest.param(1, marks=pytest.mark.slow),
                                  pytest.param(5, marks=pytest.mark.slow)])
def test_results_do_not_depend_on_the_core_count(cpus, tmp_path):
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler to build the core-count shim")
    src, lib = tmp_path / "fake_cpus.c", tmp_path / "fake_cpus.so"
    src.write_text(FAKE_CPUS_C)
    subprocess.run([cc, "-shared", "-fPIC", "-O2", "-o", str(lib), str(src)], check=True)
    env = {**os.environ, "LD_PRELOAD": str(lib), "FAKE_CPUS": str(cpus)}
    env.pop("XLA_FLAGS", None)  # the child pins its own numerics, as any `lae` process does
    out = subprocess.run([sys.executable, str(Path(cross_cpu.__file__))], env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout)
    assert got["evaluation"] == GOLDEN["evaluation"]
    assert got["training"] == GOLDEN["training"]
