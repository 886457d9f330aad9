"""The one locator of the shipped assets in `lae_jax/assets/`: what every command uses when it
is not given a policy, an editor or evaluation configurations of its own.

    shipped("policy")                 # the base policy run directory
    shipped("editor")                 # the classifier + LCWM (+ gain head) fitted on that policy
    shipped("eval_configs")           # the 2,600 evaluation configurations selected for it
    shipped("policy", regime="paper") # the same three of the paper's regime, in assets/paper/

Two regimes ship, each a policy with the editor `lae pipeline` fitted on it and its own 2,600
colliding evaluation configurations: `default`, the strong policy LAE is developed on, and
`paper`, a policy as weak as the paper's base policy by success and collisions per colliding
configuration (docs/lae-diagnosis.md, "The paper's regime").
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Literal, get_args

ASSETS = {"policy": "policy", "editor": "editor", "eval_configs": "eval_configs.json"}
Regime = Literal["default", "paper"]  # the type of every command's --regime
REGIMES = {"default": ".", "paper": "paper"}  # regime -> its folder under lae_jax/assets/
assert tuple(REGIMES) == get_args(Regime)


def assets_dir(regime: str = "default") -> Path:
    """`lae_jax/assets/` of the installed package, or the folder of `regime` in it."""
    if regime not in REGIMES:
        raise KeyError(f"no shipped regime {regime!r}; there are {', '.join(REGIMES)}")
    root = Path(str(resources.files("lae_jax") / "assets"))
    return root if REGIMES[regime] == "." else root / REGIMES[regime]


def shipped(name: str, regime: str = "default") -> Path:
    """The path of one shipped asset of `regime`: 'policy', 'editor' or 'eval_configs'."""
    if name not in ASSETS:
        raise KeyError(f"no shipped asset {name!r}; there are {', '.join(ASSETS)}")
    return assets_dir(regime) / ASSETS[name]
