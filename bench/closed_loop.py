"""The shipped policy and editor, exported to C, fly the first shipped evaluation configurations
in the JAX simulator; the JAX policy flies the same worlds (`export.closed_loop`).

    .venv/bin/python bench/closed_loop.py [--configs 20] [--steps 1500]

Prints, for the base policy and with LAE, how many configurations' collision counts agree
between C and JAX, the total collisions of each, how many trajectories part (> 1 mm) and the
earliest step they do, the JAX-vs-JAX control (loop vs scan compilation) and the edit rates;
the last line is one JSON object. Needs a C compiler.
"""

from __future__ import annotations

import argparse
import json
import tempfile

import numpy as np

from envs import EnvConfig
from export.bundle import load_bundle
from export.c_binding import compiler, runtime_for
from export.closed_loop import compare_closed_loop
from lae_jax.assets import shipped
from lae_jax.loading import load


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="bench/closed_loop.py")
    p.add_argument("--configs", type=int, default=20)
    p.add_argument("--steps", type=int, default=1500)
    a = p.parse_args(argv)
    if a.configs < 1 or a.steps < 1:
        p.error("--configs and --steps must be >= 1")
    if compiler() is None:
        raise SystemExit("bench/closed_loop.py: no C compiler (cc, gcc or clang) on PATH")
    seeds = np.asarray(load(with_editor=False, limit=a.configs).seeds)
    bundle = load_bundle(shipped("policy"), shipped("editor"))
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        lib = runtime_for(bundle, tmp)
        for name, editor in (("base", False), ("edited", True)):
            rep = compare_closed_loop(EnvConfig(), bundle, lib, seeds, a.steps, editor,
                                      control=True)
            parted = [c["diverged_at_step"] for c in rep["configs"]
                      if c["diverged_at_step"] is not None]
            out[name] = {k: rep[k] for k in ("n", "agree", "total_collisions_c",
                                             "total_collisions_jax", "control_jax_loop_agree",
                                             "edited_fraction_c", "edited_fraction_jax")
                         if k in rep}
            out[name].update(parted=len(parted), first_parting_step=min(parted, default=None))
            print(f"{name}: collision counts agree in {rep['agree']}/{rep['n']} configurations "
                  f"(JAX loop vs JAX scan: {rep['control_jax_loop_agree']}/{rep['n']}); "
                  f"{len(parted)} trajectories part, the earliest at step "
                  f"{min(parted, default=None)}")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    from envs import numerics

    numerics.pin()  # the portable numerics, before the first JAX computation
    raise SystemExit(main())
