"""Batched worlds and the generic scanned rollout.

    worlds = make_worlds(config, seeds)                  # State with a leading batch axis B
    worlds = make_worlds(config, seeds, params=params)   # each world flies its own EnvParams
    result = rollout(config, act_fn, carry, worlds, steps, record=True)

`act_fn(carry, obs) -> (carry, actions, extras)` sees the whole batch: obs (B, N, obs_size),
actions (B, N, 4). `carry` is any pytree the caller threads through the scan (policy
parameters, an editor's per-drone history buffer, RNG keys ...); `extras` is any pytree of
per-step outputs (latents, edit flags ...), stacked over time only when `record=True`.
An act_fn with the attribute `sees_world = True` gets the batched world `State` in place of
obs (the searches of `experiments.search`, which fly candidates ahead from it); every other
act_fn sees only what a drone observes.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs import env as _env
from envs.collisions import draw_row, draws
from envs.config import EnvConfig
from envs.ops import on_rows
from envs.params import EnvParams, broadcast, check_params
from envs.state import State

ActFn = Callable[[Any, jax.Array], tuple[Any, jax.Array, Any]]


@struct.dataclass
class RolloutResult:
    state: State  # batched final state
    carry: Any  # the act_fn carry after the last step
    metrics: dict[str, jax.Array]  # per-drone episode metrics, (B, N)
    trace: dict[str, Any] | None  # with record=True: pos/vel (T, B, N, 3), events (T, B, N, 4),
    # reward (T, B, N), obs (T, B, N, obs_size) if record_obs, and extras stacked on axis 0


def make_worlds(config: EnvConfig, seeds, noise_seed=0, params: EnvParams | None = None
                ) -> State:
    """A batch of worlds, one per seed: State with leading axis B = len(seeds). `params`: None
    flies the config's numbers in every world; one world's `EnvParams` flies them in every
    world; a batch (leading axis B) flies row b in world b (`envs.params.randomise`)."""
    seeds = np.asarray(seeds)
    if seeds.ndim != 1 or seeds.size == 0:
        raise ValueError(f"seeds: expected a non-empty 1-D sequence, got shape {seeds.shape}")
    if np.any(seeds < 0) or np.any(seeds >= 2**32):
        raise ValueError("seeds: configuration seeds must lie in [0, 2**32)")
    seeds = jnp.asarray(seeds.astype(np.uint32))
    noise = jnp.broadcast_to(jnp.asarray(noise_seed, jnp.uint32), seeds.shape)
    if params is not None:
        check_params(params, seeds.size)
        if not params.batch_shape:
            params = broadcast(params, seeds.size)
    return _make_worlds(config, seeds, noise, params)


@functools.partial(jax.jit, static_argnames=("config",))
def _make_worlds(config: EnvConfig, seeds: jax.Array, noise: jax.Array,
                 params: EnvParams | None) -> State:
    return reset_batch(config, seeds, noise, params)


def reset_batch(config: EnvConfig, seeds: jax.Array, noise: jax.Array,
                params: EnvParams | None = None) -> State:
    """The traced core of `make_worlds`, for code that draws its seeds inside `jit` (PPO's
    fresh worlds): seeds and noise seeds (B,) uint32, params None or a batch (B,)."""
    if params is None:
        return jax.vmap(lambda s, k: _env.reset(config, s, k))(seeds, noise)
    return jax.vmap(lambda s, k, p: _env.reset(config, s, k, p))(seeds, noise, params)


def check_batch(config: EnvConfig, worlds: State) -> None:
    """Raise a clear error when `worlds` is not a batch of worlds of `config`."""
    expected = (config.n_drones, config.obs_size)
    shape = tuple(worlds.obs.shape)
    if len(shape) != 3 or shape[1:] != expected:
        raise ValueError(
            f"worlds: expected a batch of states with obs shaped (B, {expected[0]}, "
            f"{expected[1]}) for this EnvConfig, got {shape}; build it with make_worlds"
        )
    pos = tuple(worlds.pipeline_state.pos.shape)
    if pos != (shape[0], config.n_drones, 3):
        raise ValueError(f"worlds.pipeline_state.pos: expected {(shape[0], config.n_drones, 3)}, "
                         f"got {pos}")


def draw_capacity(n_drones: int) -> int:
    """Rows of random draws a batch of `n_drones` drones makes in one step without falling back
    to drawing all of them: 1/16 of the drones (at least 8). A drone needs its draws only in the
    step it starts a contact (downwash draws its own slots densely), well under 1% of its steps
    in the evaluation."""
    return max(8, -(-n_drones // 16))


def sparse_draws(config: EnvConfig, keys: jax.Array, needs: jax.Array):
    """The batch's collision-response draws (B, N, N_UNIFORMS), (B, N, 18), made only for the
    drones in `needs` (B, N) (the others hold zeros, which nothing reads): each row bitwise the
    world's own `envs.collisions.draws`, so the result is that of every world stepped alone. When
    more drones need draws than `draw_capacity` rows, every row is drawn."""
    b, n = needs.shape

    def dense():
        u, g = jax.vmap(lambda k: draws(k, n))(keys)
        return u.reshape(b * n, -1), g.reshape(b * n, -1)

    def rows(idx):
        return jax.vmap(draw_row)(keys[idx // n], (idx % n).astype(jnp.uint32))

    u, g = on_rows(needs.reshape(-1), draw_capacity(b * n), dense, rows)
    return u.reshape(b, n, -1), g.reshape(b, n, -1)


def batched_step(config: EnvConfig, state: State, actions: jax.Array) -> State:
    """`envs.env.step` over a batch of worlds (B, ...), bitwise each world's own step; the
    collision responses' random draws are made only for the drones that read them."""
    adv = jax.vmap(lambda s, a: _env.advance(config, s, a))(state, actions)
    keys = jax.vmap(_env.response_key)(state.pipeline_state)
    u, g = sparse_draws(config, keys, adv.contacts.needs_draws)
    return jax.vmap(lambda s, a, uu, gg: _env.finish(config, s, a, uu, gg))(state, adv, u, g)


@functools.partial(
    jax.jit, static_argnames=("config", "act_fn", "steps", "record", "record_obs")
)
def rollout(
    config: EnvConfig,
    act_fn: ActFn,
    carry: Any,
    worlds: State,
    steps: int,
    record: bool = False,
    record_obs: bool = False,
) -> RolloutResult:
    """Run `steps` policy steps of every world in `worlds` under `act_fn` (one jitted scan).

    `act_fn` is a static argument: pass the same function object to reuse the compilation.
    """
    check_batch(config, worlds)

    def body(c, _):
        carry, state = c
        seen = state if getattr(act_fn, "sees_world", False) else state.obs
        carry, actions, extras = act_fn(carry, seen)
        nxt = batched_step(config, state, actions)
        if not record:
            return (carry, nxt), None
        w = nxt.pipeline_state
        out = {"pos": w.pos, "vel": w.vel, "events": w.events, "reward": nxt.reward,
               "extras": extras}
        if record_obs:
            out["obs"] = state.obs
        return (carry, nxt), out

    (carry, final), trace = jax.lax.scan(body, (carry, worlds), None, length=steps)
    metrics = _env.episode_metrics(config, final.pipeline_state)
    return RolloutResult(final, carry, metrics, trace)


def summarise(metrics: dict[str, jax.Array]) -> dict[str, float]:
    """Scalar summary of per-drone episode metrics (B, N)."""
    coll = jnp.asarray(metrics["collisions"])
    return {
        "worlds": int(coll.shape[0]),
        "drones": int(coll.size),
        "success_rate": float(jnp.mean(metrics["success"])),
        "reached_goal_rate": float(jnp.mean(metrics["reached_goal"])),
        # The reference's (Huang et al.'s) success: the goal reached at some time, no collision.
        "success_ever_rate": float(jnp.mean(metrics["success_ever"])),
        "reached_ever_rate": float(jnp.mean(metrics["reached_ever"])),
        "collision_rate": float(jnp.mean(coll > 0)),
        "collisions_per_episode": float(jnp.mean(jnp.sum(coll, axis=-1))),
        "total_collisions": int(jnp.sum(coll)),
        "fraction_configs_with_collision": float(jnp.mean(jnp.sum(coll, -1) > 0)),
        "floor_collisions": int(jnp.sum(metrics["floor_collisions"])),
        "wall_collisions": int(jnp.sum(metrics["wall_collisions"])),
        "mean_final_distance": float(jnp.mean(metrics["final_distance"])),
        "nonfinite_actions": int(jnp.sum(metrics["nonfinite_actions"])),
    }
