"""The one locator of the shipped assets in `lae_jax/assets/`: what every command uses when it
is not given a policy, an editor or evaluation configurations of its own.

    shipped("policy")        # the base policy run directory
    shipped("editor")        # the classifier + LCWM artifact fitted on that policy
    shipped("eval_configs")  # the 2,600 evaluation configurations selected for it
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

ASSETS = {"policy": "policy", "editor": "editor", "eval_configs": "eval_configs.json"}


def assets_dir() -> Path:
    """`lae_jax/assets/` of the installed package."""
    return Path(str(resources.files("lae_jax") / "assets"))


def shipped(name: str) -> Path:
    """The path of one shipped asset: 'policy', 'editor' or 'eval_configs'."""
    if name not in ASSETS:
        raise KeyError(f"no shipped asset {name!r}; there are {', '.join(ASSETS)}")
    return assets_dir() / ASSETS[name]
