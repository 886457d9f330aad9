"""Budgets of the C runtime: parameters and bytes, host time and instructions per lae_step,
a 168 MHz estimate, Cortex-M4F flash and RAM, and (with qemu) Cortex-M4 instructions per step.

    .venv/bin/python bench/c_runtime.py                       # seeded random stand-in models
    .venv/bin/python bench/c_runtime.py --gen DIR             # headers already exported there

Timed mode is `edit` (every step edited: classifier + GRU over n latents, the worst case);
`mixed` (the golden sequence as it comes) and `base` (editor off) are reported alongside.
The last line printed is one JSON object whose keys lae_params, lae_bytes, step_us_host,
instructions_per_step, step_ms_168mhz_est, flash_bytes, ram_bytes are read by other scripts.
Tools that are missing (valgrind, arm-none-eabi-gcc, qemu-system-arm) give null figures.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from export.c_binding import C_RUNTIME, read_config_macros
from export.c_export import export_c

MODES = ("edit", "mixed", "base")
CLOCK_HZ = 168e6


def make(target: str, gen: Path, build: Path, **extra) -> str:
    args = ["make", "-s", "-C", str(C_RUNTIME), target, f"GEN={gen}", f"BUILD={build}"]
    args += [f"{k}={v}" for k, v in extra.items()]
    out = subprocess.run(args, capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        raise RuntimeError(f"make {target} failed:\n{out.stdout[-2000:]}{out.stderr[-2000:]}")
    return out.stdout + out.stderr


def export_random(gen: Path, seed: int) -> None:
    export_c(gen, random_seed=seed)  # what `lae export --random-seed SEED --out GEN` writes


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
    su = {}
    for line in (build / "arm" / "lae.su").read_text().splitlines():
        name, size = line.split("\t")[0].split(":")[-1], int(line.split("\t")[1])
        su[name] = max(su.get(name, 0), size)
    # deepest call chains of lae_step (the editor's GRU path and the encoder path)
    chains = [["lae_step", "lae_step_ex", "lae_step_ex.part.0", "lae_lcwm_predict",
               "lae_gru_step", "dense"],
              ["lae_step", "lae_step_ex", "lae_step_ex.part.0", "lae_policy_encode", "dense"],
              ["lae_step", "lae_step_ex", "lae_step_ex.part.0", "lae_classifier_logit", "dense"]]
    stack = max(sum(su.get(f, 0) for f in c) for c in chains)
    text_b, data_b, bss_b = int(m[1]), int(m[2]), int(m[3])
    return {"flash_bytes": text_b + data_b, "ram_static_bytes": data_b + bss_b,
            "stack_bytes_est": stack, "runtime_object_bytes": int(o[1]) + int(o[2]),
            "flags": "-mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard -Os"}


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gen", type=Path, help="headers from `lae export` (default: stand-ins)")
    ap.add_argument("--seed", type=int, default=0, help="stand-in seed")
    ap.add_argument("--steps", type=int, default=20000, help="host timing steps")
    args = ap.parse_args(argv)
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
    print("host us/step:", json.dumps(host))
    print("callgrind instructions/step (x86-64):", json.dumps(cg))
    print("Cortex-M4F size:", json.dumps(arm))
    print("Cortex-M4 (qemu) instructions/step:", json.dumps(m4))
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
        "flash_bytes": arm["flash_bytes"] if arm else None,
        "ram_bytes": arm["ram_static_bytes"] + arm["stack_bytes_est"] if arm else None,
        "ram_static_bytes": arm["ram_static_bytes"] if arm else None,
        "stack_bytes_est": arm["stack_bytes_est"] if arm else None,
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
