"""Portable numerics: the same seed gives the same bits on every x86-64 CPU, whatever its vendor,
vector width or core count.

Left to itself, XLA:CPU tunes its code to the host, and four things made this project's results
depend on the machine (each measured; `docs/determinism.md` has the evidence):

1. Approximate instructions. XLA lowers `rsqrt` (and `x / sqrt(y)`, which it rewrites to one)
   to `vrsqrtps` plus a Newton step; the instruction's table differs between Intel and AMD.
   `--xla_cpu_enable_platform_dependent_math=false` computes `1 / sqrt(x)` in IEEE arithmetic.
2. FMA contraction. XLA always lets LLVM fuse a multiply and an add into one FMA, and whether a
   given pair is fused depends on the shape of the loop around it, which depends on how many
   threads the host has (the parallel task assigner splits loops by core count). On the 2-core
   machine the evaluation of 16 configurations differed between 1 and 2 usable cores from the
   second step on. `--xla_cpu_max_isa=AVX` leaves FMA out of the generated code (and AVX-512
   with it), so every host runs the same IEEE multiplies and adds in the same order.
3. Library kernels that split sums by thread count. XLA hands YNNPACK whole fusions
   (reductions, elementwise chains) that YNNPACK splits between threads:
   `--xla_cpu_experimental_ynn_fusion_type=individual_dot` leaves it single matrix products
   only. Those, and the ones XLA gives Eigen and oneDNN, sum long contractions in pieces that
   depend on the thread count (a 1,024-term weight gradient differed between 2 threads and 1,
   4 or 16), so `lae_jax.invariant` cuts every product into pieces of 16 terms and adds them in
   a fixed order; each piece came out the same with AVX2 and AVX-512 kernels and 1 to 16
   threads. `ONEDNN_MAX_CPU_ISA=AVX2` keeps oneDNN on one kernel family.
4. Two fusion emitters. `--xla_cpu_use_fusion_emitters=false` compiles every fusion with one
   emitter; it was also the fastest of the portable settings (`bench/sim_throughput.py`).

`pin()` is called by each entry point (the `lae` command, the tests' conftest, the
benchmarks; a library user calls it once, before any JAX computation; importing the packages
sets nothing): it puts these flags in front of the user's own `XLA_FLAGS` (a flag the user sets
again wins) and sets `ONEDNN_MAX_CPU_ISA` unless the user did. `LAE_NUMERICS=native` opts out
(XLA's host-tuned code: results then depend on the CPU model and core count).
The floor is x86-64 with AVX2 and FMA (every Intel CPU since 2013, every AMD CPU since 2017);
on other CPUs, and on aarch64, results are deterministic on one machine only. The C library
functions XLA calls (sinf, cosf, atan2f) come from the system's C library: the promise holds
for one glibc release line (the project's is Debian 12's 2.36).
"""

from __future__ import annotations

import os
import platform
import warnings

PORTABLE_XLA_FLAGS = (
    "--xla_cpu_max_isa=AVX",
    "--xla_cpu_enable_platform_dependent_math=false",
    "--xla_cpu_experimental_ynn_fusion_type=individual_dot",
    "--xla_cpu_use_fusion_emitters=false",
)
PORTABLE_ENV = {"ONEDNN_MAX_CPU_ISA": "AVX2"}
REQUIRED_CPU_FLAGS = ("avx", "avx2", "fma")

_state: dict = {}


def _x86() -> bool:
    return platform.machine().lower() in ("x86_64", "amd64")


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge
    except ImportError:  # JAX not installed, or a version without the module: nothing started
        return False
    return bool(xla_bridge.backends_are_initialized())


def mode() -> str:
    """'portable' (the default) or 'native' (LAE_NUMERICS=native)."""
    m = os.environ.get("LAE_NUMERICS", "portable").strip().lower()
    if m not in ("portable", "native"):
        raise ValueError(f"LAE_NUMERICS={m!r}: expected 'portable' (the default) or 'native'")
    return m


def pin() -> dict:
    """Set the portable XLA and oneDNN options for this process (idempotent). Returns `info()`.
    Warns, and changes nothing, when the JAX backend already started without them."""
    if _state:
        return info()
    _state["mode"] = m = mode()
    _state["pinned"] = False
    if m == "native":
        warnings.warn("LAE_NUMERICS=native: XLA's host-tuned numerics; results are this "
                      "machine's, not the portable ones every x86-64 CPU reproduces "
                      "(docs/determinism.md)", RuntimeWarning, stacklevel=3)
    if m == "portable" and _x86():
        current = os.environ.get("XLA_FLAGS", "")
        missing = [f for f in PORTABLE_XLA_FLAGS if f not in current.split()]
        if missing and _backend_started():
            warnings.warn(
                "lae-jax: JAX's CPU backend started before envs.numerics.pin(), so the portable "
                "numerics could not be set; results will match this machine only. Call it "
                "before running any JAX computation.", RuntimeWarning, stacklevel=3)
            return info()
        os.environ["XLA_FLAGS"] = " ".join((*missing, current)).strip()
        for k, v in PORTABLE_ENV.items():
            os.environ.setdefault(k, v)
        _state["pinned"] = True
        voided = overrides()
        if voided:
            warnings.warn(f"{'; '.join(voided)}: results will be this machine's, not the "
                          "portable ones every x86-64 CPU reproduces (docs/determinism.md); "
                          "unset it to keep them portable", RuntimeWarning, stacklevel=3)
        lacking = [f for f in REQUIRED_CPU_FLAGS if f not in _cpu_flags()]
        if lacking and _cpu_flags():
            warnings.warn(f"lae-jax: this CPU lacks {', '.join(lacking)}; results will not match "
                          "those of other machines bitwise", RuntimeWarning, stacklevel=3)
    return info()


def _effective(flags: str) -> dict[str, str]:
    """XLA_FLAGS as {name: value}; a flag given twice takes its last value, as XLA reads it."""
    out = {}
    for item in flags.split():
        name, _, value = item.partition("=")
        out[name] = value
    return out


def overrides() -> list[str]:
    """The settings of the user's environment that void a portable setting, each as
    'XLA_FLAGS sets --name=value over the portable --name=ours' (or ONEDNN_MAX_CPU_ISA)."""
    flags = _effective(os.environ.get("XLA_FLAGS", ""))
    out = []
    for flag in PORTABLE_XLA_FLAGS:
        name, _, ours = flag.partition("=")
        if name in flags and flags[name] != ours:
            out.append(f"XLA_FLAGS sets {name}={flags[name]} over the portable {flag}")
    for k, v in PORTABLE_ENV.items():
        if os.environ.get(k, v) != v:
            out.append(f"{k}={os.environ[k]} is set over the portable {k}={v}")
    return out


def is_portable() -> bool:
    """Whether this process runs with every portable setting in force."""
    flags = _effective(os.environ.get("XLA_FLAGS", ""))
    return (_x86() and bool(_state.get("pinned"))
            and all(flags.get(k) == v for k, v in map(lambda f: f.partition("=")[::2],
                                                      PORTABLE_XLA_FLAGS))
            and all(os.environ.get(k) == v for k, v in PORTABLE_ENV.items()))


def info() -> dict:
    """What this process runs with, for reports and artifacts: {'mode', 'portable',
    'machine'}."""
    return {"mode": _state.get("mode", mode()), "portable": is_portable(),
            "machine": platform.machine()}
