"""Batched, deterministic evaluation of a policy over a range of configuration seeds.

    metrics = evaluate_policy(actor_params, env_config, seeds)    # seeds: ints, one per world

Every world runs a full episode with the action mean (the deployed action) in one jitted scan
(`envs.rollout`), `batch` worlds at a time; the per-drone episode metrics are concatenated and
summarised with `envs.summarise`.
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs import EnvConfig, make_worlds, rollout, summarise
from lae_jax.policy import Actor, PolicyConfig

# The keys `lae eval-policy --json` prints.
JSON_KEYS = ("success_rate", "collision_rate", "collisions_per_episode",
             "fraction_configs_with_collision", "mean_final_distance")


@functools.lru_cache(maxsize=8)
def deterministic_act_fn(policy_cfg: PolicyConfig):
    """act_fn(actor_params, obs (B, N, 40)) -> (actor_params, action mean (B, N, 4), None).
    Cached per config so `rollout` reuses its compilation."""
    actor = Actor(policy_cfg)

    def act(params, obs):
        return params, actor.apply({"params": params}, obs), None

    return act


def evaluate_per_drone(actor_params, env_cfg: EnvConfig, seeds,
                       policy_cfg: PolicyConfig | None = None, batch: int = 500,
                       steps: int | None = None, noise_seed: int = 0) -> dict[str, np.ndarray]:
    """Per-drone episode metrics (n_seeds, N) of the deterministic policy on worlds `seeds`."""
    policy_cfg = policy_cfg or PolicyConfig()
    seeds = np.asarray(seeds, dtype=np.int64)
    steps = env_cfg.episode_steps if steps is None else steps
    act = deterministic_act_fn(policy_cfg)
    params = jax.tree_util.tree_map(jnp.asarray, actor_params)
    parts = []
    for i in range(0, len(seeds), batch):
        s = seeds[i:i + batch]
        if len(s) < batch and len(seeds) > batch:  # pad the last batch: one compilation only
            s = np.concatenate([s, np.full(batch - len(s), s[-1])])
        worlds = make_worlds(env_cfg, s.astype(np.uint32), noise_seed)
        res = rollout(env_cfg, act, params, worlds, steps)
        parts.append(jax.tree_util.tree_map(np.asarray, res.metrics))
    out = {k: np.concatenate([p[k] for p in parts])[: len(seeds)] for k in parts[0]}
    return out


def evaluate_policy(actor_params, env_cfg: EnvConfig, seeds,
                    policy_cfg: PolicyConfig | None = None, batch: int = 500) -> dict[str, float]:
    """Summary metrics (`envs.summarise`: success_rate, collision_rate per drone,
    collisions_per_episode, fraction_configs_with_collision, mean_final_distance, ...)."""
    per_drone = evaluate_per_drone(actor_params, env_cfg, seeds, policy_cfg, batch)
    return summarise(per_drone)


def trajectory_figure(actor, pcfg, env_cfg, seeds, path) -> None:
    """Top-down trajectories of a few configurations, side by side, saved to `path`."""
    import numpy as np
    from matplotlib.figure import Figure

    from envs import make_worlds, rollout
    from envs.plots import draw_top_down, world_trace

    worlds = make_worlds(env_cfg, np.asarray(seeds, np.uint32))
    res = rollout(env_cfg, deterministic_act_fn(pcfg), actor, worlds, env_cfg.episode_steps,
                  record=True)
    fig = Figure(figsize=(5.2 * len(seeds), 5.2), layout="constrained")
    for b, seed in enumerate(seeds):
        ax = fig.add_subplot(1, len(seeds), b + 1)
        tr = world_trace(res, b, worlds)
        draw_top_down(ax, env_cfg, tr)
        n = int(tr.events[env_cfg.grace_steps:, :, :2].sum())
        ok = int(np.asarray(res.metrics["success"][b]).sum())
        ax.set_title(f"configuration {seed}: {ok}/{env_cfg.n_drones} succeed, {n} collisions",
                     fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
