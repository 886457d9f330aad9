"""Policy networks by name: what a policy artifact records so that it loads back.

    net = build("mlp", {"hidden": [64, 64]})          # a Flax module
    name, config = describe(net)                        # ("mlp", {...}), written in manifests
    params = init(net, key)                             # its actor parameters

Built in: "attention" (the shipped network, `lae_jax.policy.Actor` with its `PolicyConfig`)
and "mlp" (`lae_jax.mlp_policy.MLPActor`). Another Flax network is a plug-in:
`register(name, module_cls, config_cls)`, where the module takes its config as the field `cfg`
(a frozen dataclass with `obs_dim`) and its `__call__` maps observations (..., obs_dim) to
actions. LAE needs nothing else of it: its sites are found by name (`lae_jax.sites`).
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from lae_jax.mlp_policy import MLPActor, MLPConfig
from lae_jax.policy import Actor, PolicyConfig

_REGISTRY: dict[str, tuple[type, type]] = {"attention": (Actor, PolicyConfig),
                                            "mlp": (MLPActor, MLPConfig)}


def register(name: str, module_cls: type, config_cls: type) -> None:
    """Make `name` a policy network: `module_cls(cfg=config_cls(**config))`."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"network name: expected a non-empty string, got {name!r}")
    if _REGISTRY.get(name, (module_cls, config_cls)) != (module_cls, config_cls):
        raise ValueError(f"network {name!r} is registered already")
    _REGISTRY[name] = (module_cls, config_cls)


def names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def build(name: str, config: dict | None = None) -> nn.Module:
    if name not in _REGISTRY:
        raise ValueError(f"network {name!r}: not one of {names()} (register it with "
                         "lae_jax.networks.register)")
    module_cls, config_cls = _REGISTRY[name]
    return module_cls(cfg=config_cls(**(config or {})))


def describe(net: nn.Module) -> tuple[str, dict]:
    """(name, config dict) of a registered network's instance."""
    for name, (module_cls, _) in _REGISTRY.items():
        if type(net) is module_cls:
            cfg = net.cfg
            return name, (cfg.to_dict() if hasattr(cfg, "to_dict") else dataclasses.asdict(cfg))
    raise ValueError(f"network {type(net).__name__}: not registered (lae_jax.networks.register)")


def obs_dim(net: nn.Module) -> int:
    return int(net.cfg.obs_dim)


def init(net: nn.Module, key: jax.Array):
    """Fresh actor parameters of `net`."""
    return net.init(key, jnp.zeros((1, obs_dim(net)), jnp.float32))["params"]


def is_attention(net) -> bool:
    return isinstance(net, Actor)
