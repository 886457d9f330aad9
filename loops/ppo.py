"""Independent PPO with one shared policy for all drones, as one jitted scan per chunk.

Every drone is an agent with its own reward, value, advantage and clipped ratio; all drones of
all worlds share the actor and critic of `lae_jax.policy`. A chunk is `iters_per_chunk` PPO
iterations, each a `rollout_len`-step rollout of `n_worlds` worlds followed by `epochs` passes of
`minibatches` minibatch updates, all in one `lax.scan`; the host only logs and checkpoints.

Episodes are reset inside the scan. All worlds share their step count modulo
`replay.snapshot_every` (episodes start at multiples of it and last `episode_steps`, also a
multiple), so episode ends, resets and world snapshots happen only on those "boundary" steps,
under one `lax.cond`. The time limit is a truncation: its step bootstraps from the critic's
value of the final observation.

Shapes: B worlds, N drones, T rollout steps, O = 40 observation values, A = 4 actions.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from envs import env as _env
from envs.runner import batched_step, reset_batch
from envs.state import DRONE, OBSTACLE, State
from lae_jax import policy as _policy
from loops import replay as replay_buffer
from loops.config import TrainConfig

# log(2 pi) rounded to float32, the value jnp.log gives; computed here in Python, not by JAX:
# a JAX computation at import would start the backend before the caller's numerics.pin().
LOG_2PI = float(np.float32(math.log(2.0 * math.pi)))


@struct.dataclass
class TrainState:
    params: dict  # {'actor', 'critic'}
    opt_state: Any
    env: State  # (B,) worlds
    snapshots: State  # (S, B) recent snapshots of every world, slot (step // every) % S
    last_insert: jax.Array  # (B,) int32 step of this episode's last stored collision
    counted: jax.Array  # (B,) bool: the episode started fresh at step 0 (counts in metrics)
    ep_return: jax.Array  # (B, N) float32 return of the running episode
    buffer: replay_buffer.ReplayBuffer
    key: jax.Array  # (2,) uint32
    iteration: jax.Array  # () int32 PPO iterations done


@struct.dataclass
class Transition:
    """One rollout step of every drone, stacked over the rollout: (T, B, N, ...) arrays."""

    obs: jax.Array  # (T, B, N, O) observation the action was taken on
    action: jax.Array  # (T, B, N, A) the sampled action
    logp: jax.Array  # (T, B, N) its log-density under the rollout's policy
    reward: jax.Array  # (T, B, N)
    done: jax.Array  # (T, B, N) 1.0 where the episode ended with this step (a truncation)
    v_term: jax.Array  # (T, B, N) the critic's value of the final observation where done, else 0


@struct.dataclass
class Batch:
    """A rollout with the critic's values and the advantages: what an update trains on."""

    transition: Transition
    value: jax.Array  # (T, B, N) critic's value of obs
    adv: jax.Array  # (T, B, N) GAE advantages
    ret: jax.Array  # (T, B, N) returns, adv + value


# ---- pure PPO pieces (tested against numpy) -----------------------------------------------
def gae(rewards, values, next_values, dones, gamma: float, lam: float):
    """Generalised advantage estimation along axis 0.

    rewards, values, next_values: (T, ...); dones: (T, ...) 1.0 where the episode ended at t
    (then `next_values[t]` is the bootstrap of the truncated episode and the recursion restarts).
    Returns (advantages, returns), both (T, ...).
    """
    deltas = rewards + gamma * next_values - values
    cont = gamma * lam * (1.0 - dones)

    def back(a_next, x):
        delta, c = x
        a = delta + c * a_next
        return a, a

    _, adv = jax.lax.scan(back, jnp.zeros_like(deltas[0]), (deltas, cont), reverse=True)
    return adv, adv + values


def gaussian_logp(x, mean, log_std):
    """Diagonal Gaussian log-density, summed over the last axis: (..., A) -> (...)."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * LOG_2PI, axis=-1)


def ppo_loss(new_logp, old_logp, adv, new_v, old_v, ret, entropy, cfg: TrainConfig):
    """Clipped PPO objective over a flat minibatch (M,). Advantages are normalised here.
    Returns (loss, aux dict of scalars)."""
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    log_ratio = new_logp - old_logp
    ratio = jnp.exp(log_ratio)
    pg = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - cfg.clip, 1.0 + cfg.clip) * adv).mean()
    v_clipped = old_v + jnp.clip(new_v - old_v, -cfg.value_clip, cfg.value_clip)
    vf = 0.5 * jnp.maximum((new_v - ret) ** 2, (v_clipped - ret) ** 2).mean()
    loss = pg + cfg.vf_coef * vf - cfg.ent_coef * entropy
    aux = {
        "policy_loss": pg,
        "value_loss": vf,
        "entropy": entropy,
        "approx_kl": ((ratio - 1.0) - log_ratio).mean(),
        "clip_fraction": (jnp.abs(ratio - 1.0) > cfg.clip).mean(),
    }
    return loss, aux


def action_mean(cfg: TrainConfig, actor_params, obs) -> jax.Array:
    """The actor's mean on training inputs: (..., O) -> (..., A), computed feature-major
    (`lae_jax.policy.train_action_mean`: the same function as `Actor` to rounding)."""
    return _policy.train_action_mean(actor_params, obs, cfg.policy)


def value(cfg: TrainConfig, critic_params, obs) -> jax.Array:
    """The critic on training inputs: (..., O) -> (...)."""
    return _policy.train_value(critic_params, obs, cfg.policy)


# ---- set-up -------------------------------------------------------------------------------
def lr_schedule(cfg: TrainConfig) -> optax.Schedule:
    """Learning rate by Adam step: linear from `lr` to `lr * lr_final_fraction` over the
    schedule's updates (the whole run, or `schedule_agent_steps`), then held."""
    iters = cfg.n_iters if not cfg.schedule_agent_steps else max(
        1, cfg.schedule_agent_steps // cfg.steps_per_iter)
    n_updates = iters * cfg.epochs * cfg.minibatches
    return optax.linear_schedule(cfg.lr, cfg.lr * cfg.lr_final_fraction, n_updates)


def make_optimizer(cfg: TrainConfig) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                       optax.adam(lr_schedule(cfg), eps=cfg.adam_eps))


def n_snapshot_slots(cfg: TrainConfig) -> int:
    return cfg.replay.lookback // cfg.replay.snapshot_every + 1


def fresh_worlds(cfg: TrainConfig, key: jax.Array) -> State:
    """B new worlds with seeds drawn from the training part of POLICY_TRAIN."""
    lo, hi = cfg.train_seed_range
    seeds = jax.random.randint(key, (cfg.n_worlds,), lo, hi, dtype=jnp.int32)
    noise = jax.random.randint(jax.random.fold_in(key, 1), (cfg.n_worlds,), 0,
                               jnp.iinfo(jnp.int32).max, dtype=jnp.int32)
    return reset_batch(cfg.env, seeds.astype(jnp.uint32), noise.astype(jnp.uint32))


def _set_step(state: State, step: jax.Array) -> State:
    return state.replace(pipeline_state=state.pipeline_state.replace(step=step))


def init_train_state(cfg: TrainConfig, params: dict | None = None) -> TrainState:
    """Initial state of run `cfg.seed`. Worlds start at staggered multiples of the snapshot
    interval (their first, shorter, episode is not counted in metrics) so that episode ends are
    spread over iterations."""
    from lae_jax.policy import init_policy

    key = jax.random.PRNGKey(cfg.seed)
    key, k_pol, k_env, k_off = jax.random.split(key, 4)
    if params is None:
        params = init_policy(k_pol, cfg.policy)
        log_std = jnp.full_like(params["actor"]["log_std"], cfg.init_log_std)
        params = {"actor": {**params["actor"], "log_std": log_std}, "critic": params["critic"]}
    every = cfg.replay.snapshot_every
    worlds = fresh_worlds(cfg, k_env)
    offset = every * jax.random.randint(k_off, (cfg.n_worlds,), 0,
                                        cfg.env.episode_steps // every)
    worlds = _set_step(worlds, offset.astype(jnp.int32))
    s = n_snapshot_slots(cfg)
    snapshots = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (s,) + x.shape), worlds)
    example = jax.tree_util.tree_map(lambda x: x[0], worlds)
    return TrainState(
        params=params,
        opt_state=make_optimizer(cfg).init(params),
        env=worlds,
        snapshots=snapshots,
        last_insert=jnp.full((cfg.n_worlds,), -(10**6), jnp.int32),
        counted=offset == 0,
        ep_return=jnp.zeros((cfg.n_worlds, cfg.env.n_drones), jnp.float32),
        buffer=replay_buffer.init(example, cfg.replay.capacity),
        key=key,
        iteration=jnp.int32(0),
    )


# ---- the rollout --------------------------------------------------------------------------
def _where_world(mask, a, b):
    """Per-world select over a batched pytree: mask (B,)."""
    return jax.tree_util.tree_map(
        lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y), a, b)


def _progress(cfg: TrainConfig, iteration) -> jax.Array:
    """Fraction of the schedule done (beyond 1 past `schedule_agent_steps`)."""
    return iteration.astype(jnp.float32) * cfg.steps_per_iter / float(cfg.schedule_steps)


def _boundary(cfg: TrainConfig, ts: TrainState, nxt: State, key, penalty, replay_on, critic_p):
    """On a snapshot boundary: end finished episodes (metrics, bootstrap values), restart them
    fresh or from the replay buffer, and write this step's snapshot of every world."""
    rc = cfg.replay
    every, s = rc.snapshot_every, n_snapshot_slots(cfg)
    done = nxt.done > 0.5
    k_fresh, k_pick, k_u, k_dyn = jax.random.split(key, 4)
    v_term = value(cfg, critic_p, nxt.obs)  # (B, N)
    # Episode metrics of the worlds that finish now (fresh episodes only).
    em = _env.episode_metrics(cfg.env, nxt.pipeline_state)
    ended = done & ts.counted
    w = ended.astype(jnp.float32)[:, None]
    ep = {
        "episodes": jnp.sum(ended.astype(jnp.float32)),
        "success": jnp.sum(w * em["success"]),
        "collided": jnp.sum(w * (em["collisions"] > 0)),
        "collisions": jnp.sum(w * em["collisions"]),
        "final_distance": jnp.sum(w * em["final_distance"]),
        "return": jnp.sum(w * ts.ep_return),
    }
    # Restarts.
    fresh = fresh_worlds(cfg, k_fresh)
    want = done & replay_on & (jax.random.uniform(k_u, done.shape) < rc.prob)
    buffer, picked, _, hit = replay_buffer.sample(ts.buffer, k_pick, want, rc.max_replays)
    dyn_keys = jax.random.split(k_dyn, cfg.n_worlds)
    picked = picked.replace(
        done=jnp.zeros_like(picked.done),
        pipeline_state=picked.pipeline_state.replace(key=dyn_keys))
    restart = _where_world(hit, picked, fresh)
    env = _where_world(done, restart, nxt)
    env = env.replace(pipeline_state=env.pipeline_state.replace(
        penalty_scale=jnp.full_like(env.pipeline_state.penalty_scale, penalty)))
    # Snapshots: this step's slot for every world; all slots for restarted worlds, so that an
    # episode never reads a snapshot of the one before it.
    slot = (env.pipeline_state.step[0] // every) % s
    snaps = jax.tree_util.tree_map(
        lambda h, x: jnp.where(
            (done[None, :] | (jnp.arange(s) == slot)[:, None]).reshape(
                (s, -1) + (1,) * (x.ndim - 1)), x[None], h),
        ts.snapshots, env)
    ts = ts.replace(
        env=env, snapshots=snaps, buffer=buffer,
        last_insert=jnp.where(done, -(10**6), ts.last_insert),
        counted=jnp.where(done, ~hit, ts.counted),
        ep_return=jnp.where(done[:, None], 0.0, ts.ep_return),
    )
    ep["replayed_starts"] = jnp.sum(hit.astype(jnp.float32))
    return ts, v_term * done[:, None], ep


def _insert_collisions(cfg: TrainConfig, ts: TrainState, nxt: State, replay_on) -> TrainState:
    """Store the snapshot from >= `lookback` steps before each new collision (one per
    `min_gap` steps per episode)."""
    rc = cfg.replay
    w = nxt.pipeline_state
    t = w.step  # (B,) after this step
    hit = jnp.any(w.events[:, :, DRONE] | w.events[:, :, OBSTACLE], axis=-1)
    mask = (replay_on & hit & cfg.env.counted(t - 1)  # t - 1: the step whose events these are
            & (t - ts.last_insert >= rc.min_gap))
    s = n_snapshot_slots(cfg)
    slot = (t[0] // rc.snapshot_every - (s - 1)) % s

    def do(ts):
        old = jax.tree_util.tree_map(lambda h: h[slot], ts.snapshots)
        return ts.replace(buffer=replay_buffer.insert(ts.buffer, old, mask),
                          last_insert=jnp.where(mask, t, ts.last_insert))

    return jax.lax.cond(jnp.any(mask), do, lambda ts: ts, ts)


def _step_key(key: jax.Array):
    """A rollout step's split of the state's key: (the next state key, the action's, the
    boundary's)."""
    return jax.random.split(key, 3)


def key_after_rollout(cfg: TrainConfig, key: jax.Array) -> jax.Array:
    """The state's key at the end of `rollout(cfg, ts)` when `ts.key` is `key`."""
    return jax.lax.fori_loop(0, cfg.rollout_len, lambda _, k: _step_key(k)[0], key)


def rollout(cfg: TrainConfig, ts: TrainState):
    """One rollout of `rollout_len` steps. Returns (state, `Batch` of (T, B, N, ...) arrays,
    episode statistics summed over the rollout)."""
    params = ts.params
    progress = _progress(cfg, ts.iteration)
    penalty = jnp.clip(progress / max(cfg.penalty_ramp_fraction, 1e-9), 0.0, 1.0)
    replay_on = jnp.asarray(cfg.replay.enabled) & (progress >= cfg.replay.start_fraction)
    every = cfg.replay.snapshot_every

    def body(ts: TrainState, _):
        key, k_act, k_b = _step_key(ts.key)
        obs = ts.env.obs  # (B, N, O)
        mean = action_mean(cfg, params["actor"], obs)
        log_std = params["actor"]["log_std"]
        eps = jax.random.normal(k_act, mean.shape)
        action = mean + jnp.exp(log_std) * eps
        logp = gaussian_logp(action, mean, log_std)
        nxt = batched_step(cfg.env, ts.env, action)
        ts = ts.replace(key=key, ep_return=ts.ep_return + nxt.reward)
        ts = _insert_collisions(cfg, ts, nxt, replay_on)
        zeros_ep = {k: jnp.float32(0.0) for k in ("episodes", "success", "collided", "collisions",
                                                  "final_distance", "return", "replayed_starts")}
        on_boundary = nxt.pipeline_state.step[0] % every == 0
        ts, v_term, ep = jax.lax.cond(
            on_boundary,
            lambda ts: _boundary(cfg, ts, nxt, k_b, penalty, replay_on, params["critic"]),
            lambda ts: (ts.replace(env=nxt), jnp.zeros_like(nxt.reward), zeros_ep),
            ts)
        done = jnp.broadcast_to(nxt.done[:, None], nxt.reward.shape)
        out = Transition(obs=obs, action=action, logp=logp, reward=nxt.reward, done=done,
                         v_term=v_term)
        return ts, (out, ep)

    ts, (tr, ep) = jax.lax.scan(body, ts, None, length=cfg.rollout_len)
    values = value(cfg, params["critic"], tr.obs)
    last = value(cfg, params["critic"], ts.env.obs)
    next_values = jnp.concatenate([values[1:], last[None]], 0)
    next_values = jnp.where(tr.done > 0.5, tr.v_term, next_values)
    adv, ret = gae(tr.reward, values, next_values, tr.done, cfg.gamma,
                   cfg.gae_lambda)
    batch = Batch(transition=tr, value=values, adv=adv, ret=ret)
    ep = jax.tree_util.tree_map(jnp.sum, ep)
    ep["mean_reward"] = jnp.mean(tr.reward)
    ep["penalty_scale"] = penalty
    ep["replay_size"] = ts.buffer.size().astype(jnp.float32)
    return ts, batch, ep


# ---- the update ---------------------------------------------------------------------------
def _loss_fn(params, mb, cfg: TrainConfig):
    obs = mb["obs"]
    mean = action_mean(cfg, params["actor"], obs)
    log_std = params["actor"]["log_std"]
    new_logp = gaussian_logp(mb["action"], mean, log_std)
    new_v = value(cfg, params["critic"], obs)
    entropy = jnp.sum(log_std + 0.5 * (LOG_2PI + 1.0))
    return ppo_loss(new_logp, mb["logp"], mb["adv"], new_v, mb["value"], mb["ret"], entropy, cfg)


def permutation(key: jax.Array, n: int) -> jax.Array:
    """`jax.random.permutation(key, n)` bit for bit, five times faster on the CPU.

    JAX's algorithm: rounds of a stable sort of the current order by fresh random 32-bit keys
    (as many rounds as make ties negligible). A stable sort by k is a sort by the pair
    (k, position), which here is one unsigned 64-bit number, k * 2^32 + position: XLA:CPU sorts
    one array of plain numbers by its fast path (measured at n = 131,072: 11 against 55 ms),
    where a key-value sort calls a compiled comparator for every comparison."""
    x = jnp.arange(n, dtype=jnp.int32)
    rounds = int(np.ceil(3 * np.log(max(1, n)) / np.log(np.iinfo(np.uint32).max)))
    for _ in range(rounds):
        key, sub = jax.random.split(key)
        bits = jax.random.bits(sub, (n,), jnp.uint32)
        with jax.enable_x64(True):  # 64-bit integers for these few operations only
            pair = (bits.astype(jnp.uint64) << 32) | jnp.arange(n, dtype=jnp.uint64)
            order = (jax.lax.sort(pair, is_stable=False) & jnp.uint64(0xFFFFFFFF)).astype(
                jnp.int32)
        x = x[order]
    return x


def shuffles(key: jax.Array, epochs: int, n: int) -> jax.Array:
    """(epochs, n) the order in which each epoch of `update(..., key)` visits the n samples of
    its batch."""
    return jnp.stack([permutation(k, n) for k in jax.random.split(key, epochs)])


def update(cfg: TrainConfig, params, opt_state, batch, perms):
    """`epochs` x `minibatches` Adam steps on the flattened batch of n samples, epoch e in the
    order perms[e] (`shuffles(key, epochs, n)`). Returns (params, opt_state, mean of the loss
    diagnostics)."""
    tr = batch.transition
    columns = {"obs": tr.obs, "action": tr.action, "logp": tr.logp, "adv": batch.adv,
               "value": batch.value, "ret": batch.ret}
    flat = {k: v.reshape((-1,) + v.shape[3:]) for k, v in columns.items()}
    n = flat["logp"].shape[0]
    mb_size = n // cfg.minibatches
    opt = make_optimizer(cfg)
    grad_fn = jax.grad(_loss_fn, has_aux=True)
    if perms.shape != (cfg.epochs, n):
        raise ValueError(f"perms: expected shape {(cfg.epochs, n)}, got {perms.shape}")

    def epoch(carry, perm):
        shuffled = {kk: v[perm].reshape((cfg.minibatches, mb_size) + v.shape[1:])
                    for kk, v in flat.items()}

        def step(carry, mb):
            params, opt_state = carry
            grads, aux = grad_fn(params, mb, cfg)
            upd, opt_state = opt.update(grads, opt_state, params)
            aux["grad_norm"] = optax.tree.norm(grads)
            return (optax.apply_updates(params, upd), opt_state), aux

        return jax.lax.scan(step, carry, shuffled)

    (params, opt_state), aux = jax.lax.scan(epoch, (params, opt_state), perms)
    return params, opt_state, jax.tree_util.tree_map(jnp.mean, aux)


def iteration(cfg: TrainConfig, ts: TrainState, _=None):
    """One PPO iteration: rollout, advantages, update. Returns (state, per-iteration stats)."""
    # The update's shuffles (sorts, a quarter of a chunk on the CPU) need only the key the
    # rollout ends with, which depends on nothing but the key it starts with: computed from
    # that, they need not wait for the rollout (XLA may run them beside it), the same bits.
    key, k_upd = jax.random.split(key_after_rollout(cfg, ts.key))
    perms = shuffles(k_upd, cfg.epochs, cfg.steps_per_iter)
    ts, batch, stats = rollout(cfg, ts)
    params, opt_state, aux = update(cfg, ts.params, ts.opt_state, batch, perms)
    stats.update(aux)
    stats["std"] = jnp.mean(jnp.exp(params["actor"]["log_std"]))
    return ts.replace(params=params, opt_state=opt_state, key=key,
                      iteration=ts.iteration + 1), stats


@functools.lru_cache(maxsize=8)
def chunk_fn(cfg: TrainConfig):
    """The jitted chunk for `cfg`: TrainState -> (TrainState, stats stacked over iterations).
    The input state is donated."""

    def chunk(ts: TrainState):
        return jax.lax.scan(functools.partial(iteration, cfg), ts, None,
                            length=cfg.iters_per_chunk)

    return jax.jit(chunk, donate_argnums=0)
