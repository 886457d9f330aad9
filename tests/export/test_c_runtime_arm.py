"""Cortex-M4F build (arm-none-eabi-gcc) and the golden vectors on an emulated STM32F405
(qemu-system-arm, netduinoplus2, semihosting). Each test skips when its tool is missing;
`c_runtime/INSTALL-DEPS.sh` installs them on Debian."""

import re
import shutil
import subprocess

import jax
import pytest

from export.bundle import random_bundle, random_observations, random_walk_observations
from export.c_binding import C_RUNTIME
from export.golden import golden_vectors
from export.headers import write_headers
from lae_jax.editor import EditorConfig

need_arm = pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                              reason="arm-none-eabi-gcc not installed (c_runtime/INSTALL-DEPS.sh)")
need_qemu = pytest.mark.skipif(shutil.which("qemu-system-arm") is None,
                               reason="qemu-system-arm not installed (c_runtime/INSTALL-DEPS.sh)")


@pytest.fixture(scope="module")
def gen(tmp_path_factory):
    d = tmp_path_factory.mktemp("arm")
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    walk = random_walk_observations(k2, 48)
    bundle = random_bundle(2, EditorConfig(site="z1_partial"), calibration_obs=walk)
    write_headers(bundle, d / "gen", golden_vectors(bundle, random_observations(k1, 4), walk))
    return d


def _make(gen, target, timeout=300):
    out = subprocess.run(["make", "-C", str(C_RUNTIME), target, f"GEN={gen / 'gen'}",
                          f"BUILD={gen / 'build'}"], capture_output=True, text=True,
                         timeout=timeout)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out.stdout + out.stderr  # qemu writes semihosting output to stderr


@need_arm
def test_cortex_m4_build_and_size(gen):
    text = _make(gen, "arm")
    m = re.search(r"^\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+\w+\s+\S*lae_m4_min\.elf", text, re.M)
    assert m, text
    flash, ram = int(m[1]) + int(m[2]), int(m[2]) + int(m[3])
    assert 38_000 < flash < 64_000  # ~39 kB of weights + code + libm
    assert ram < 2048  # one drone's state plus libc's few bytes; the stack is extra


@need_arm
@need_qemu
def test_golden_vectors_on_emulated_stm32f405(gen):
    text = _make(gen, "qemu")
    assert "PASS" in text and "failed 0" in text, text
    calib = int(re.search(r"calib_ticks_100000_insns (\d+)", text)[1])
    assert abs(calib - 16800) < 200  # SysTick at 168 MHz, 1 ns of virtual time per insn
