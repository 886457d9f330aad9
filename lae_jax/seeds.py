"""Disjoint seed ranges. A world is its seed (`envs.make_world`), so keeping these ranges apart
is what keeps training and evaluation configurations apart."""

# [start, stop) of each use. Nothing outside its own range may draw from a range.
POLICY_TRAIN = (1_000_000_000, 2_000_000_000)  # PPO episodes of the base policy
LATENT_COLLECT = (100_000_000, 200_000_000)  # rollouts whose latents train the classifier/LCWM
POLICY_EVAL = (500_000_000, 600_000_000)  # `lae eval-policy` default
LAE_EVAL = (900_000_000, 1_000_000_000)  # `lae select` / `lae evaluate`: the 2,600 configs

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
