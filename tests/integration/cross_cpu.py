"""The cross-CPU golden: a few evaluation configurations and the first chunk of a small PPO run,
reduced to numbers and hashes that must be the same on every x86-64 CPU (`envs.numerics`).

    python tests/integration/cross_cpu.py            # print this machine's values as JSON
    python tests/integration/cross_cpu.py --write    # rewrite data/cross_cpu_golden.json

Only rewrite the golden on purpose (a change of numerics, policy or editor), and then check the
new values on a second CPU kind (`docs/determinism.md` says how: an AMD host, or
`qemu-x86_64 -cpu Skylake-Client`, which has no AVX-512). `test_cross_cpu.py` compares against
it, also with the machine's core count faked to other values.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
from pathlib import Path

GOLDEN = Path(__file__).parent / "data" / "cross_cpu_golden.json"
# Evaluation configurations in which the shipped policy collides (fixed, so that reselecting the
# shipped ones does not move the golden).
EVAL_SEEDS = (900000008, 900000011, 900000022, 900000023, 900000025, 900000029)


def _digest(*arrays) -> str:
    import numpy as np

    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(np.asarray(a)).tobytes())
    return h.hexdigest()


def evaluation() -> dict:
    """Base, LAE (shipped policy and editor: the gain editor) and the paper's editor inside it
    (`--paper_editor`: its LCWM alone) on EVAL_SEEDS: per-configuration collisions and a hash
    of every drone's final position and velocity."""
    from envs import EnvConfig
    from lae_jax import stats
    from lae_jax.loading import load
    from lae_jax.strategies import paper_editor
    from loops import lae_runs

    run = load(with_configs=False)
    actor, editor_params, editor_cfg = run.actor, run.editor_params, run.editor_cfg
    seeds = list(EVAL_SEEDS)
    env = EnvConfig()
    out = {"seeds": seeds}
    for name, params, cfg in (("base", None, None), ("lae", editor_params, editor_cfg),
                              ("paper_editor", paper_editor(editor_params), editor_cfg)):
        res, _ = lae_runs.run_worlds(actor, params, cfg, env, seeds, progress=False)
        out[name] = {"collisions": stats.config_collisions(res["collisions"]).tolist(),
                     "final_state_sha256": _digest(res["final_pos"], res["final_vel"])}
    return out


def training_config():
    """A small run of the shipped training configuration: 16 worlds of 8 drones, one PPO
    iteration of 32 steps, 4 minibatches of 1,024 samples (so each weight gradient sums 1,024
    terms in pieces)."""
    from loops.config import TrainConfig

    return dataclasses.replace(TrainConfig(), n_worlds=16, rollout_len=32, iters_per_chunk=1,
                               minibatches=4, seed=7)


def training() -> dict:
    """The first chunk of that run: its metrics row and a hash of the parameters after it."""
    import jax

    from lae_jax.run_artifact import params_fingerprint
    from loops import ppo
    from loops.loop import chunk_row

    cfg = training_config()
    ts, stats = ppo.chunk_fn(cfg)(ppo.init_train_state(cfg))
    return {"metrics": chunk_row(jax.device_get(stats), cfg),
            "params_fingerprint": params_fingerprint(jax.device_get(ts.params))}


def compute() -> dict:
    from envs import numerics

    return {"numerics": numerics.info(),
            "evaluation": evaluation(), "training": training()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--write", action="store_true", help=f"rewrite {GOLDEN}")
    args = p.parse_args(argv)
    result = compute()
    text = json.dumps(result, indent=1) + "\n"
    if args.write:
        GOLDEN.parent.mkdir(parents=True, exist_ok=True)
        GOLDEN.write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    from envs import numerics

    numerics.pin()  # the portable numerics, before the first JAX computation
    raise SystemExit(main())
