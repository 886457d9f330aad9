"""Hover trim: cancel the constant offset at which a trained policy holds its goal.

A PPO policy of this stack does not hover on its goal: deterministic and stochastic alike, its
drones come to rest a few decimetres from it, and the offset is one vector in the world frame,
the same whatever the direction the drones came from (for checkpoint 440 of the README's
390M+90M run, (-0.41, +0.13, +0.11) m, with 0.14 m of scatter about it; along the approach
direction it averages -0.05 m). Its size wanders from checkpoint to checkpoint (0.2 m to 0.5 m
in that run's last 12), and against o_random's 0.5 m goal radius that is what made validation
success swing between 0.57 and 0.85 between neighbouring checkpoints. It is a trim error, as on
a real vehicle: the network's equilibrium, not its steering.

The trim shifts the policy's goal input by that vector. The offset c is the median, over the
o_random drones that end within `radius` of their goal, of their mean position minus goal over
the last `tail_s` of a deterministic episode; the trimmed network reads (p - g) + c where it
read p - g, so at the goal it sees what it saw at its old resting point. That is folded into the
self encoders' biases (b += c W[rel_goal rows], actor and critic alike), so the trimmed policy
is the same network, at no cost at run time, and the C export needs nothing new. One pass
left a residual of 2-3 cm on the checkpoints measured (README).

The offset is measured on `TRIM_CONFIGS` worlds at the top of the reserved validation range,
disjoint from the worlds `lae pick-checkpoint` scores on (the bottom of that range), from
`lae eval-policy`'s held-out range and from every training world.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs import EnvConfig, rollout
from envs.config import SCENARIOS
from envs.observation import obs_layout
from lae_jax import act_fns
from lae_jax.policy import PolicyConfig
from loops import batch_run

TRIM_CONFIGS = 200  # worlds measured per trim
RADIUS = 1.5  # m: drones that end farther than this from their goal do not count
TAIL_S = 3.0  # s: the resting position is the mean over the last TAIL_S of the episode


def trim_seeds(validation_seed_start: int, validation_seeds: int,
               n: int = TRIM_CONFIGS) -> np.ndarray:
    """The trim's worlds: the top `n` seeds of the reserved validation range."""
    if not 1 <= n <= validation_seeds:
        raise ValueError(f"trim configs must lie in [1, {validation_seeds}], got {n}")
    return validation_seed_start + validation_seeds - n + np.arange(n)


@dataclasses.dataclass(frozen=True)
class _Tail:
    """(actor, worlds (B,)) -> the last `tail` positions (B, tail, N, 3), goals, scenarios."""

    env_cfg: EnvConfig
    policy_cfg: PolicyConfig
    tail: int

    def __call__(self, actor, worlds):
        env_cfg = self.env_cfg
        res = rollout(env_cfg, act_fns.base(self.policy_cfg), actor, worlds,
                      env_cfg.episode_steps, record=True)
        w = res.state.pipeline_state
        return {"pos": jnp.swapaxes(res.trace["pos"][-self.tail:], 0, 1), "goal": w.goal,
                "scenario": w.scenario}


def hover_offset(actor_params, env_cfg: EnvConfig, seeds, policy_cfg: PolicyConfig,
                 radius: float = RADIUS, tail_s: float | None = None, batch: int = 200) -> dict:
    """{'offset': (3,) m, 'drones': count}: the median resting position minus goal of the drones
    that end within `radius` of their goal, over deterministic episodes of worlds `seeds`.

    Only o_random drones count when the config has that scenario: with a shared goal the drones
    spread around it, so each one's own offset is not the policy's. No drone near its goal:
    offset 0, drones 0 (nothing to trim). `tail_s` default: TAIL_S, or half the episode if
    that is shorter."""
    episode_s = env_cfg.episode_steps * env_cfg.policy_dt
    tail_s = min(TAIL_S, episode_s / 2) if tail_s is None else tail_s
    if not radius > 0 or not 0 < tail_s <= episode_s:
        raise ValueError(f"need radius > 0 and 0 < tail_s <= the episode, got {radius}, {tail_s}")
    tail = max(1, int(round(tail_s / env_cfg.policy_dt)))
    own = SCENARIOS.index("o_random") if "o_random" in env_cfg.scenarios else None

    def keep(out, _seeds, _index):
        # The trace comes as (B, tail, N, 3); the mean over time is taken in (tail, B, N, 3)
        # order, as numpy sums the outer axis.
        pos = np.ascontiguousarray(np.swapaxes(out["pos"], 0, 1)).mean(0)  # (B, N, 3)
        off = pos - out["goal"]
        near = np.linalg.norm(off, axis=-1) < radius
        if own is not None:
            near &= (out["scenario"] == own)[:, None]
        return off[near]

    rest, _ = batch_run.run_seeds(_Tail(env_cfg, policy_cfg, tail), (actor_params,), env_cfg,
                                  seeds, batch=batch, progress=False, consume=keep)
    rest = np.concatenate(rest) if rest else np.zeros((0, 3))
    offset = np.median(rest, axis=0) if len(rest) else np.zeros(3)
    return {"offset": offset.astype(np.float32), "drones": int(len(rest)),
            "radius_m": float(radius), "tail_s": float(tail_s)}


def apply_trim(params: dict, offset, env_cfg: EnvConfig | None = None) -> dict:
    """A copy of `params` (an actor, or {'actor', 'critic'}) whose goal input is shifted by
    `offset` (3,): every self encoder's bias += offset @ kernel[rel_goal rows]."""
    offset = np.asarray(offset, np.float32)
    if offset.shape != (3,) or not np.isfinite(offset).all():
        raise ValueError(f"trim offset: expected 3 finite values, got {offset!r}")
    rows = obs_layout(env_cfg or EnvConfig())["rel_goal"]
    out = jax.tree_util.tree_map(lambda x: np.array(x, copy=True), params)
    nets = [out[k] for k in ("actor", "critic") if k in out] or [out]
    for net in nets:
        enc = net["trunk"]["self_encoder"]
        enc["bias"] = enc["bias"] + (offset @ enc["kernel"][rows]).astype(enc["bias"].dtype)
    return out


def trim(params: dict, env_cfg: EnvConfig, seeds, policy_cfg: PolicyConfig) -> tuple[dict, dict]:
    """(trimmed params, {'offset': [x, y, z], 'drones': n, 'configs': len(seeds),
    'seed_start': first seed, 'radius_m', 'tail_s'}) for `params` ({'actor', 'critic'} or an
    actor)."""
    actor = params["actor"] if "actor" in params else params
    m = hover_offset(actor, env_cfg, seeds, policy_cfg)
    info = {"offset": [round(float(x), 4) for x in m["offset"]], "drones": m["drones"],
            "configs": int(len(seeds)), "seed_start": int(np.asarray(seeds)[0]),
            "radius_m": m["radius_m"], "tail_s": m["tail_s"]}
    return apply_trim(params, m["offset"], env_cfg), info
