"""A second policy network, written with no thought of LAE: a plain MLP, Brax-style.

    obs (40) -- standardise -- Dense(64) tanh -- Dense(64) tanh -- Dense(4) --> action mean
             (obs_mean, obs_std)   hidden_0         hidden_1         action

No split points, no named latents: it is a stack of Flax `Dense` layers in a compact
`__call__`, as Brax's PPO networks are (`hidden_0`, `hidden_1`, ... then the output layer).
LAE edits it by the name of a site (`lae_jax.sites`), e.g. `hidden_1:__call__`: the second
hidden layer's Dense output (its 64 pre-activations). The observation's mean and spread are
parameters set once from data (`loops.distill`) and held fixed (a gradient never reaches
them). At inference the layers are the batch-invariant ones (`lae_jax.invariant`), as every
network here; training uses GEMMs with the same parameters.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from envs.checks import ConfigError, check, field
from lae_jax import invariant


@dataclasses.dataclass(frozen=True)
class MLPConfig:
    """The MLP policy's sizes."""

    obs_dim: int = field(40, ge=1)
    hidden: tuple[int, ...] = field((64, 64), ge=1)  # widths of the tanh hidden layers
    action_dim: int = field(4, ge=1)

    def __post_init__(self) -> None:
        if isinstance(self.hidden, list):
            object.__setattr__(self, "hidden", tuple(self.hidden))
        check(self)
        if not self.hidden:
            raise ConfigError("MLPConfig.hidden: expected one or more widths >= 1, got ()")

    def to_dict(self) -> dict:
        return {**dataclasses.asdict(self), "hidden": list(self.hidden)}


class MLPActor(nn.Module):
    """Observations (..., obs_dim) -> action means (..., action_dim)."""

    cfg: MLPConfig = MLPConfig()
    batch_invariant: bool = True  # False for training: GEMM layers, same parameters

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        c = self.cfg
        mean = self.param("obs_mean", nn.initializers.zeros, (c.obs_dim,))
        std = self.param("obs_std", nn.initializers.ones, (c.obs_dim,))
        x = (obs - jax.lax.stop_gradient(mean)) / jax.lax.stop_gradient(std)
        dense = invariant.dense_factory(self.batch_invariant)
        for i, width in enumerate(c.hidden):
            x = jnp.tanh(dense(width, name=f"hidden_{i}")(x))
        return dense(c.action_dim, name="action", kernel_init=nn.initializers.variance_scaling(
            0.01, "fan_avg", "uniform"))(x)


def init_mlp(key: jax.Array, cfg: MLPConfig = MLPConfig()) -> dict:
    """The actor parameters of an MLP policy."""
    return MLPActor(cfg).init(key, jnp.zeros((1, cfg.obs_dim), jnp.float32))["params"]
