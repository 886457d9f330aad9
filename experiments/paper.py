"""The paper's numbers, read from `experiments/paper.json` (transcribed from its Sec. V), for
the tables and figures that put ours beside them.

    PAPER["base"]["total_collisions"]        # 5,623 on its 2,600 configurations
    table1()["sae"]                          # {'label', 'total_collisions', ...}
    ablation("horizon", int)                 # {50: (1124, 1755, None), ...}
"""

from __future__ import annotations

import json
from collections.abc import Callable
from importlib import resources

PAPER: dict = json.loads((resources.files("experiments") / "paper.json").read_text())
BASE_COLLISIONS: int = PAPER["base"]["total_collisions"]
CONFIGS: int = PAPER["configs"]


def table1() -> dict[str, dict]:
    """Table I's rows by our stable names (kdtree, sae, umap, barlow, ae, lcwm_transformer,
    lcwm_gru), each {'label', 'total_collisions', 'zero_collision_trajectories',
    'success_rate'}."""
    return PAPER["table1"]


def label(name: str) -> str:
    """The printed name of a Table I row ('base' included)."""
    if name == "gain":  # past the paper: experiments.sweep_params.GAIN_ROW
        return "LCWM GRU + gain head (ours)"
    return "base policy" if name == "base" else PAPER["table1"][name]["label"]


def ablation(param: str, parse: Callable = str) -> dict:
    """The paper's (collisions, zero-collision trajectories, success) per value of a swept
    setting (Sec. V-D), keys parsed with `parse`; None where the paper gives no number."""
    return {parse(k): tuple(v) for k, v in PAPER["ablations"].get(param, {}).items()}


def triple(row: dict) -> tuple:
    return (row["total_collisions"], row["zero_collision_trajectories"], row["success_rate"])
