"""Running observation normalisation for training, folded into the encoders for deployment.

The reference's observation is not normalised: position-to-goal spans metres, body rates reach
tens of rad/s after a spin kick, rotation entries stay within +-1, and the 3 x 3 obstacle grid
encodes the direction to a column in differences of a few centimetres. With Adam, a weight on
a large input moves the pre-activation far more per step than one on a small input. With
`TrainConfig.obs_norm`, the actor and critic see `(obs - mean) / std` during training, with the
per-feature mean and variance of every observation seen so far (merged once per PPO iteration,
after its update, so the rollout and its update use the same statistics).

The normalisation is affine and per feature, and every feature enters exactly one encoder's
first `Dense`, so `fold` writes it into that layer's kernel and bias:

    W' = W / std[:, None],   b' = b - (mean / std) @ W

The folded network is the reference architecture on raw observations, with the same Z1 and Z2
up to float rounding. Every policy written from a run (validation, checkpoints selected for
shipping, the final params/) is folded, so nothing downstream knows the normaliser existed.
No clipping of the normalised values: a clip could not be folded.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from lae_jax.policy import PolicyConfig

VAR_FLOOR = 1e-3  # std >= 0.03: a feature that barely moved so far is not blown up


@struct.dataclass
class ObsStats:
    count: jnp.ndarray  # () float32 observations merged so far
    mean: jnp.ndarray  # (O,)
    var: jnp.ndarray  # (O,) population variance


def init(obs_dim: int) -> ObsStats:
    """Identity statistics: before the first merge the networks see raw observations."""
    return ObsStats(count=jnp.float32(0.0), mean=jnp.zeros((obs_dim,), jnp.float32),
                    var=jnp.ones((obs_dim,), jnp.float32) - VAR_FLOOR)


def std(stats: ObsStats) -> jnp.ndarray:
    return jnp.sqrt(stats.var + VAR_FLOOR)


def normalise(stats: ObsStats | None, obs: jnp.ndarray) -> jnp.ndarray:
    """(..., O) -> (..., O); the identity when `stats` is None (normalisation off)."""
    if stats is None:
        return obs
    return (obs - stats.mean) / std(stats)


def merge(stats: ObsStats, obs: jnp.ndarray) -> ObsStats:
    """Merge a batch (..., O) into the running statistics (Chan et al.'s pairwise update)."""
    x = obs.reshape((-1, obs.shape[-1])).astype(jnp.float32)
    m = jnp.float32(x.shape[0])
    b_mean = jnp.mean(x, axis=0)
    b_var = jnp.mean(jnp.square(x - b_mean), axis=0)
    n = stats.count
    tot = n + m
    delta = b_mean - stats.mean
    mean = stats.mean + delta * (m / tot)
    var = (n * stats.var + m * b_var + jnp.square(delta) * (n * m / tot)) / tot
    return ObsStats(count=tot, mean=mean, var=var)


_ENCODERS = (("self_encoder", "self_dim"), ("neighbour_encoder", "neigh_dim"),
             ("obstacle_encoder", "obst_dim"))


def fold(net_params: dict, stats: ObsStats | None, cfg: PolicyConfig | None = None) -> dict:
    """An actor or critic parameter tree trained on normalised observations -> the same
    network on raw observations (see the module docstring). `stats` None: returned as is."""
    if stats is None:
        return net_params
    cfg = PolicyConfig() if cfg is None else cfg
    mean, sd = jnp.asarray(stats.mean), std(stats)
    trunk = dict(net_params["trunk"])
    lo = 0
    for name, dim_field in _ENCODERS:
        hi = lo + int(getattr(cfg, dim_field))
        layer = trunk[name]
        k, b = jnp.asarray(layer["kernel"]), jnp.asarray(layer["bias"])
        if k.shape[0] != hi - lo:
            raise ValueError(f"{name}: kernel has {k.shape[0]} inputs, the policy config "
                             f"gives {hi - lo}")
        trunk[name] = {**layer, "kernel": k / sd[lo:hi, None],
                       "bias": b - (mean[lo:hi] / sd[lo:hi]) @ k}
        lo = hi
    if lo != mean.shape[0]:
        raise ValueError(f"statistics have {mean.shape[0]} features, the encoders {lo}")
    return {**net_params, "trunk": trunk}


def fold_all(params: dict, stats: ObsStats | None, cfg: PolicyConfig | None = None) -> dict:
    """{'actor', 'critic'} -> both folded."""
    return {k: fold(params[k], stats, cfg) for k in ("actor", "critic")}
