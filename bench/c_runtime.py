"""Budgets of the C runtime: parameters and bytes, host time and instructions per lae_step,
Cortex-M4F flash and RAM, and (with qemu) Cortex-M4 instructions and cycles per step.

    .venv/bin/python bench/c_runtime.py                       # seeded random stand-in models
    .venv/bin/python bench/c_runtime.py --gen DIR             # headers already exported there

Timed mode is `edit` (every step edited: classifier + GRU over n latents, the worst case);
`mixed` (the golden sequence as it comes) and `base` (editor off) are reported alongside.
The last line printed is one JSON object whose keys lae_params, lae_bytes, step_us_host,
instructions_per_step, step_ms_168mhz_est, flash_bytes, ram_bytes are read by other scripts.
Tools that are missing (valgrind, arm-none-eabi-gcc, qemu-system-arm) give null figures.

The cycle budget (cycles_per_step_best, cycles_per_step_worst, step_ms_168mhz_worst: the edit
step; the same with _base for the editor off) is c_runtime/tools/m4_cycles.py's model: qemu's
instruction trace of lae_step_m as the firmware app calls it (policy and GRU weights in SRAM,
the classifier's in flash, the GRU cache), each instruction charged the Cortex-M4 TRM's cycles
and the STM32F405's 5 flash wait states at 168 MHz; best: P = 1, loads pipelined, every fetch
an ART hit; worst: P = 3, no pipelining, every taken branch an instruction-cache miss. The
steps traced are the ones with the most instructions (qemu -icount) among the edited steps of
the golden sequence (as Algorithm 1 leaves the buffer) and the forced edit steps, and among
the base steps. Not modelled: FPU stalls the TRM does not list, bus contention, interrupts.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from export.c_binding import C_RUNTIME, read_config_macros
from export.c_export import export_c

MODES = ("edit", "mixed", "base")
CLOCK_HZ = 168e6


def _tool(name: str):
    """c_runtime/tools/NAME.py (the cycle model, the stack depth) as a module."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, C_RUNTIME / "tools" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def make(target: str, gen: Path, build: Path, **extra) -> str:
    args = ["make", "-s", "-C", str(C_RUNTIME), target, f"GEN={gen}", f"BUILD={build}"]
    args += [f"{k}={v}" for k, v in extra.items()]
    out = subprocess.run(args, capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        raise RuntimeError(f"make {target} failed:\n{out.stdout[-2000:]}{out.stderr[-2000:]}")
    return out.stdout + out.stderr


def export_random(gen: Path, seed: int) -> None:
    export_c(gen, random_seed=seed)  # what `lae export --random_seed SEED --out GEN` writes


def host_timing(gen: Path, build: Path, steps: int, repeats: int = 5) -> dict[str, float]:
    make(f"{build}/bench_step", gen, build)
    exe = build / "bench_step"
    out = {}
    for mode in MODES:
        best = min(float(re.search(r"us_per_step (\S+)", subprocess.run(
            [str(exe), str(steps), mode], capture_output=True, text=True, check=True).stdout)[1])
            for _ in range(repeats))  # the minimum: least disturbed by the shared machine
        out[mode] = best
    return out


def callgrind(build: Path, steps: int = 1000) -> dict[str, float] | None:
    if shutil.which("valgrind") is None:
        return None
    out = {}
    for mode in MODES:
        cg = build / f"callgrind.{mode}.out"
        run = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={cg}",
                              "--toggle-collect=lae_step", str(build / "bench_step"), str(steps),
                              mode], capture_output=True, text=True, check=True)
        m = re.search(r"Collected\s*:\s*(\d+)", run.stderr)
        out[mode] = int(m[1]) / steps
    return out


def arm_size(gen: Path, build: Path) -> dict | None:
    if shutil.which("arm-none-eabi-gcc") is None:
        return None
    text = make("arm", gen, build)
    m = re.search(r"^\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+\w+\s+\S*lae_m4_min\.elf", text, re.M)
    o = re.search(r"^\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+\w+\s+\S*lae\.o", text, re.M)
    # the deepest call chain of lae_step_m (as the firmware calls it: bench_m4.elf), from the
    # runtime's -fstack-usage file and the image's calls
    make(f"{build}/arm/bench_m4.elf", gen, build)
    sd = _tool("stack_depth")
    graph, _ = sd.calls(str(build / "arm" / "bench_m4.elf"))
    stack, chain, _ = sd.deepest("lae_step_m", graph, sd.frames(build / "arm"), {})
    text_b, data_b, bss_b = int(m[1]), int(m[2]), int(m[3])
    opt = re.search(r"^ARM_OPT \?= (.+)$", (C_RUNTIME / "Makefile").read_text(), re.M)[1]
    return {"flash_bytes": text_b + data_b, "ram_static_bytes": data_b + bss_b,
            "stack_bytes_est": stack, "stack_chain": list(chain),
            "runtime_object_bytes": int(o[1]) + int(o[2]),
            "flags": f"-mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard {opt} (lae.c)"}


def qemu_counts(gen: Path, build: Path) -> dict | None:
    if shutil.which("arm-none-eabi-gcc") is None or shutil.which("qemu-system-arm") is None:
        return None
    text = make("qemu", gen, build)
    if "PASS" not in text:
        raise RuntimeError("golden vectors failed on the emulated STM32F405:\n" + text[-2000:])
    per_insn = int(re.search(r"calib_ticks_100000_insns (\d+)", text)[1]) / 100000
    out = {"ticks_per_instruction": per_insn}
    for mode in MODES:
        m = re.search(rf"timing {mode} steps (\d+) ticks_total (\d+) ticks_max (\d+)", text)
        out[mode] = {"mean": int(m[2]) / int(m[1]) / per_insn, "max": int(m[3]) / per_insn}
    return out


def m4_cycles(gen: Path, build: Path, top: int = 2) -> dict | None:
    """The cycle model on the steps with the most instructions: (best, worst, nocache) of the
    edit step (the worst of the mixed sequence's edited steps and of the forced edit steps)
    and of the base step."""
    if shutil.which("arm-none-eabi-gcc") is None or shutil.which("qemu-system-arm") is None:
        return None
    text = make("bench-m4", gen, build)
    counts = {m: [] for m in MODES}
    for mode, idx, ticks in re.findall(r"^step (\w+) (\d+) (\d+)$", text, re.M):
        counts[mode].append((int(ticks), int(idx)))
    # a mixed step is an edit step when its count is near the forced edit steps'
    edit_floor = 0.8 * max(t for t, _ in counts["edit"])
    picks = {"edit": [(0, i) for _, i in sorted(counts["edit"])[-top:]] +
                     [(1, i) for t, i in sorted(counts["mixed"])[-top:] if t > edit_floor],
             "base": [(2, i) for _, i in sorted(counts["base"])[-top:]]}
    model = _tool("m4_cycles")
    out = {}
    for kind, steps in picks.items():
        runs = []
        for mode, idx in steps:
            make(f"{build}/arm/bench_m4.elf", gen, build, TRACE_STEPS=f"{{{{{mode},{idx}}}}}")
            r = model.trace_steps(str(build / "arm" / "bench_m4.elf"))[-1]  # the step itself
            runs.append({"mode": MODES[mode], "index": idx, **r.as_dict()})
        out[kind] = max(runs, key=lambda r: r["worst"])
        out[kind]["traced"] = [(r["mode"], r["index"], r["best"], r["worst"]) for r in runs]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gen", type=Path, help="headers from `lae export` (default: stand-ins)")
    ap.add_argument("--seed", type=int, default=0, help="stand-in seed")
    ap.add_argument("--steps", type=int, default=20000, help="host timing steps")
    args = ap.parse_args(argv)
    if args.gen and not (args.gen / "lae_config.h").is_file():
        ap.error(f"--gen {args.gen}: no lae_config.h there; write the headers first with "
                 f"`lae export --policy POLICY --classifier EDITOR --out {args.gen}`")
    work = Path(tempfile.mkdtemp(prefix="lae_bench_"))
    gen = args.gen.resolve() if args.gen else work / "gen"
    if not args.gen:
        export_random(gen, args.seed)
    build = work / "build"
    cfg = read_config_macros(gen / "lae_config.h")
    lae_params = int(cfg["LAE_PARAMS_CLASSIFIER"]) + int(cfg["LAE_PARAMS_GRU"])

    host = host_timing(gen, build, args.steps)
    cg = callgrind(build)
    arm = arm_size(gen, build)
    m4 = qemu_counts(gen, build)
    cyc = m4_cycles(gen, build)
    print("host us/step:", json.dumps(host))
    print("callgrind instructions/step (x86-64):", json.dumps(cg))
    print("Cortex-M4F size:", json.dumps(arm))
    print("Cortex-M4 (qemu) instructions/step:", json.dumps(m4))
    if cyc:
        for kind in ("edit", "base"):
            c = cyc[kind]
            print(f"Cortex-M4 cycles/step, {kind} ({c['mode']} step {c['index']}, "
                  f"{c['instructions']} instructions): best {c['best']}, worst {c['worst']} "
                  f"(every taken branch missing the cache), nocache {c['nocache']}; "
                  f"{c['ms_168mhz_best']:.3f} .. {c['ms_168mhz_worst']:.3f} ms at 168 MHz")
            print("  by function (instructions, best, worst, taken branches, calls):",
                  json.dumps(dict(list(c["by_function"].items())[:8])))
    # the 168 MHz estimate at one instruction per cycle: from the Cortex-M4 count when qemu
    # ran (the target's own instruction set), else from the host's count
    basis = ("qemu_cortex_m4", m4["edit"]["max"]) if m4 else \
        (("callgrind_x86_64", cg["edit"]) if cg else (None, None))
    result = {
        "lae_params": lae_params,
        "lae_bytes": 4 * lae_params,
        "policy_params": int(cfg["LAE_PARAMS_POLICY"]),
        "site": cfg["LAE_SITE_NAME"], "history_n": int(cfg["LAE_HISTORY_N"]),
        "model_fingerprint": cfg["LAE_MODEL_FINGERPRINT"],
        "step_us_host": host["edit"],
        "step_us_host_mixed": host["mixed"], "step_us_host_base": host["base"],
        "instructions_per_step": cg["edit"] if cg else None,
        "instructions_per_step_mixed": cg["mixed"] if cg else None,
        "instructions_per_step_base": cg["base"] if cg else None,
        "instructions_per_step_m4_qemu": m4["edit"]["max"] if m4 else None,
        "instructions_per_step_m4_qemu_mixed": m4["mixed"]["mean"] if m4 else None,
        "instructions_per_step_m4_qemu_base": m4["base"]["max"] if m4 else None,
        "step_ms_168mhz_est": basis[1] / CLOCK_HZ * 1e3 if basis[1] else None,
        "step_ms_168mhz_basis": basis[0],
        "cycles_per_step_best": cyc["edit"]["best"] if cyc else None,
        "cycles_per_step_worst": cyc["edit"]["worst"] if cyc else None,
        "cycles_per_step_nocache": cyc["edit"]["nocache"] if cyc else None,
        "step_ms_168mhz_best": cyc["edit"]["ms_168mhz_best"] if cyc else None,
        "step_ms_168mhz_worst": cyc["edit"]["ms_168mhz_worst"] if cyc else None,
        "instructions_per_step_m4_traced": cyc["edit"]["instructions"] if cyc else None,
        "cycles_per_step_base_best": cyc["base"]["best"] if cyc else None,
        "cycles_per_step_base_worst": cyc["base"]["worst"] if cyc else None,
        "step_ms_168mhz_base_worst": cyc["base"]["ms_168mhz_worst"] if cyc else None,
        "cycle_method": ("qemu instruction trace x Cortex-M4 TRM cycles + 5 flash wait states "
                         "at 168 MHz (c_runtime/tools/m4_cycles.py); best: ART hits, P=1, "
                         "pipelined loads; worst: every taken branch misses, P=3") if cyc else None,
        "flash_bytes": arm["flash_bytes"] if arm else None,
        "ram_bytes": arm["ram_static_bytes"] + arm["stack_bytes_est"] if arm else None,
        "ram_static_bytes": arm["ram_static_bytes"] if arm else None,
        "stack_bytes_est": arm["stack_bytes_est"] if arm else None,
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    from envs import numerics

    numerics.pin()  # the portable numerics, before the first JAX computation
    raise SystemExit(main())
