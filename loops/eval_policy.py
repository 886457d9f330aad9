"""Batched, deterministic evaluation of a policy over a range of configuration seeds.

    metrics = evaluate_policy(actor_params, env_config, seeds)    # seeds: ints, one per world
    metrics = evaluate_policy(actor_params, env_config, seeds, net)   # another network

`policy_cfg` is the shipped network's `PolicyConfig` or any policy network (a Flax module,
`lae_jax.networks`).

Every world runs a full episode with the action mean (the deployed action) in one jitted scan
(`envs.rollout`), `batch` worlds at a time over every device (`loops.batch_run`); the per-drone
episode metrics are summarised with `envs.summarise`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from envs import EnvConfig, make_worlds, rollout, summarise
from lae_jax import act_fns
from lae_jax.figures_io import save_figure
from lae_jax.policy import PolicyConfig
from loops import batch_run

# The keys `lae eval-policy --json` prints.
JSON_KEYS = ("success_rate", "success_ever_rate", "reached_goal_rate", "reached_ever_rate",
             "collision_rate", "collisions_per_episode", "fraction_configs_with_collision",
             "mean_final_distance")


@dataclasses.dataclass(frozen=True)
class _Metrics:
    """(actor, worlds (B,)) -> per-drone episode metrics (B, N) (`loops.batch_run`'s fly)."""

    env_cfg: EnvConfig
    policy_cfg: Any
    steps: int

    def __call__(self, actor, worlds):
        return rollout(self.env_cfg, act_fns.base(self.policy_cfg), actor, worlds,
                       self.steps).metrics


def evaluate_per_drone(actor_params, env_cfg: EnvConfig, seeds,
                       policy_cfg=None, batch: int = 500,
                       steps: int | None = None, noise_seed: int = 0, mesh=None,
                       progress: bool = False) -> dict[str, np.ndarray]:
    """Per-drone episode metrics (n_seeds, N) of the deterministic policy on worlds `seeds`."""
    policy_cfg = PolicyConfig() if policy_cfg is None else policy_cfg
    steps = env_cfg.episode_steps if steps is None else steps
    out, _ = batch_run.run_seeds(_Metrics(env_cfg, policy_cfg, steps), (actor_params,),
                                 env_cfg, seeds, noise_seed=noise_seed, batch=batch, mesh=mesh,
                                 progress=progress, desc="eval-policy")
    return out


def evaluate_policy(actor_params, env_cfg: EnvConfig, seeds,
                    policy_cfg=None, batch: int = 500) -> dict[str, float]:
    """Summary metrics (`envs.summarise`: success_rate, collision_rate per drone,
    collisions_per_episode, fraction_configs_with_collision, mean_final_distance, ...)."""
    per_drone = evaluate_per_drone(actor_params, env_cfg, seeds, policy_cfg, batch)
    return summarise(per_drone)


def trajectory_figure(actor, pcfg, env_cfg, seeds, path) -> None:
    """Top-down trajectories of a few configurations, side by side, saved to `path`."""
    import numpy as np
    from matplotlib.figure import Figure

    from envs import rollout
    from envs.plots import draw_top_down, world_trace

    worlds = make_worlds(env_cfg, np.asarray(seeds, np.uint32))
    res = rollout(env_cfg, act_fns.base(pcfg), actor, worlds, env_cfg.episode_steps,
                  record=True)
    fig = Figure(figsize=(5.2 * len(seeds), 5.2), layout="constrained")
    for b, seed in enumerate(seeds):
        ax = fig.add_subplot(1, len(seeds), b + 1)
        tr = world_trace(res, b, worlds)
        draw_top_down(ax, env_cfg, tr)
        counted = env_cfg.counted(np.arange(tr.events.shape[0]))
        n = int(tr.events[counted][..., :2].sum())
        ok = int(np.asarray(res.metrics["success"][b]).sum())
        ax.set_title(f"configuration {seed}: {ok}/{env_cfg.n_drones} succeed, {n} collisions",
                     fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=110)
