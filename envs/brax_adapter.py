"""Brax adapter: the swarm as a `brax.envs.Env`, registered as "lae_quadswarm".

    from envs.brax_adapter import BraxQuadSwarm          # needs the `brax` extra
    env = brax.envs.get_environment("lae_quadswarm", config=EnvConfig())
    env = brax.envs.wrappers.training.VmapWrapper(
        brax.envs.wrappers.training.EpisodeWrapper(env, episode_length=1500, action_repeat=1))

Brax's wrappers and trainers are single-agent: they expect flat observations and actions and a
scalar reward per environment. The adapter therefore flattens the swarm: observation
(n_drones * 40,), action (n_drones * 4,), reward = mean over drones (the per-drone rewards are
in `info["drone_reward"]`), metrics cast to float32. The world of a Brax `reset(rng)` is the
configuration whose seed is the first 32 random bits of `rng`. The core (`envs.env`) never
imports Brax; only this module does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs import register_environment
from brax.envs.base import Env, State

from envs import env as _env
from envs.config import EnvConfig


class BraxQuadSwarm(Env):
    def __init__(self, config: EnvConfig | None = None, **kwargs):
        self.config = config or EnvConfig(**kwargs)

    def _wrap(self, core: _env.State, info: dict) -> State:
        info = dict(info)
        info["drone_reward"] = core.reward
        return State(
            pipeline_state=core.pipeline_state,
            obs=core.obs.reshape(-1),
            reward=jnp.mean(core.reward),
            done=core.done,
            metrics={k: v.astype(jnp.float32) for k, v in core.metrics.items()},
            info=info,
        )

    def _unwrap(self, state: State) -> _env.State:
        n = self.config.n_drones
        return _env.State(
            pipeline_state=state.pipeline_state,
            obs=state.obs.reshape(n, self.config.obs_size),
            reward=state.info["drone_reward"],
            done=state.done,
            metrics={},
            info={},
        )

    def reset(self, rng: jax.Array) -> State:
        seed = jax.random.bits(rng, dtype=jnp.uint32)
        return self._wrap(_env.reset(self.config, seed), {})

    def step(self, state: State, action: jax.Array) -> State:
        action = action.reshape(self.config.n_drones, 4)
        core = _env.step(self.config, self._unwrap(state), action)
        return self._wrap(core, state.info)

    @property
    def observation_size(self) -> int:
        return self.config.n_drones * self.config.obs_size

    @property
    def action_size(self) -> int:
        return self.config.n_drones * 4

    @property
    def backend(self) -> str:
        return "jax"


register_environment("lae_quadswarm", BraxQuadSwarm)
