"""Disjoint seed ranges. A world is its seed (`envs.make_world`), so keeping these ranges apart
is what keeps training and evaluation configurations apart."""

import numpy as np

# [start, stop) of each use. Nothing outside its own range may draw from a range.
POLICY_TRAIN = (1_000_000_000, 2_000_000_000)  # PPO episodes of the base policy
LATENT_COLLECT = (100_000_000, 200_000_000)  # rollouts whose latents train the classifier/LCWM
POLICY_EVAL = (500_000_000, 600_000_000)  # `lae eval-policy` default
LAE_EVAL = (900_000_000, 1_000_000_000)  # `lae select-configs` / `lae evaluate`: the 2,600 configs
# Colliding configurations on which every choice about the editor is made (threshold, H, m, n,
# site, what is edited): `lae select-configs --seed-start 800000000`, `lae sweep`. Never the
# evaluation configurations, which are read once, at the end.
LAE_VALIDATION = (800_000_000, 900_000_000)

RANGES = {
    "policy_train": POLICY_TRAIN,
    "latent_collect": LATENT_COLLECT,
    "policy_eval": POLICY_EVAL,
    "lae_eval": LAE_EVAL,
    "lae_validation": LAE_VALIDATION,
}
# The ranges whose configurations `lae select-configs` / `lae evaluate` may replay.
REPLAY_RANGES = ("lae_eval", "lae_validation")


def range_of(seed: int) -> str | None:
    """Name of the range holding `seed`, or None."""
    for name, (lo, hi) in RANGES.items():
        if lo <= seed < hi:
            return name
    return None


def replay_range(seed_start: int) -> tuple[int, int]:
    """The range (LAE_EVAL or LAE_VALIDATION) a selection starting at `seed_start` scans."""
    name = range_of(int(seed_start))
    if name not in REPLAY_RANGES:
        raise ValueError(f"seed_start {seed_start} lies outside the evaluation range LAE_EVAL "
                         f"{list(LAE_EVAL)} and the validation range LAE_VALIDATION "
                         f"{list(LAE_VALIDATION)}")
    return RANGES[name]


def check_eval_seeds(seeds) -> np.ndarray:
    """Seeds as an int64 (B,) array; raise unless they all lie in LAE_EVAL, or all in
    LAE_VALIDATION, once each."""
    s = np.asarray(seeds)
    if s.ndim != 1 or s.size == 0 or not np.issubdtype(s.dtype, np.integer):
        raise ValueError(f"seeds: expected a non-empty 1-D sequence of integers, got "
                         f"{s.dtype} {s.shape}")
    s = s.astype(np.int64)
    name = range_of(int(s[0]))
    lo, hi = RANGES[name] if name in REPLAY_RANGES else LAE_EVAL
    bad = s[(s < lo) | (s >= hi)]
    if bad.size:
        raise ValueError(f"seeds: {bad.size} lie outside the evaluation range LAE_EVAL "
                         f"[{LAE_EVAL[0]}, {LAE_EVAL[1]}) (first: {int(bad[0])}) or, all of "
                         f"them, the validation range LAE_VALIDATION [{LAE_VALIDATION[0]}, "
                         f"{LAE_VALIDATION[1]}); evaluation configurations must not overlap "
                         "training or collection seeds")
    if np.unique(s).size != s.size:
        raise ValueError("seeds: a configuration appears more than once")
    return s
