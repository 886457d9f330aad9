"""Disjoint seed ranges. A world is its seed (`envs.make_world`), so keeping these ranges apart
is what keeps training and evaluation configurations apart."""

import numpy as np

# [start, stop) of each use. Nothing outside its own range may draw from a range.
POLICY_TRAIN = (1_000_000_000, 2_000_000_000)  # PPO episodes of the base policy
LATENT_COLLECT = (100_000_000, 200_000_000)  # rollouts whose latents train the classifier/LCWM
POLICY_EVAL = (500_000_000, 600_000_000)  # `lae eval-policy` default
LAE_EVAL = (900_000_000, 1_000_000_000)  # `lae select-configs` / `lae evaluate`: the 2,600 configs

RANGES = {
    "policy_train": POLICY_TRAIN,
    "latent_collect": LATENT_COLLECT,
    "policy_eval": POLICY_EVAL,
    "lae_eval": LAE_EVAL,
}


def range_of(seed: int) -> str | None:
    """Name of the range holding `seed`, or None."""
    for name, (lo, hi) in RANGES.items():
        if lo <= seed < hi:
            return name
    return None


def check_eval_seeds(seeds) -> np.ndarray:
    """Seeds as an int64 (B,) array; raise unless every one lies in LAE_EVAL, once each."""
    s = np.asarray(seeds)
    if s.ndim != 1 or s.size == 0 or not np.issubdtype(s.dtype, np.integer):
        raise ValueError(f"seeds: expected a non-empty 1-D sequence of integers, got "
                         f"{s.dtype} {s.shape}")
    s = s.astype(np.int64)
    lo, hi = LAE_EVAL
    bad = s[(s < lo) | (s >= hi)]
    if bad.size:
        raise ValueError(f"seeds: {bad.size} lie outside the evaluation range LAE_EVAL "
                         f"[{lo}, {hi}) (first: {int(bad[0])}); evaluation configurations "
                         "must not overlap training or collection seeds")
    if np.unique(s).size != s.size:
        raise ValueError("seeds: a configuration appears more than once")
    return s
