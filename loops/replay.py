"""The collision replay buffer: a fixed-size store of world snapshots, used inside `jit`.

The reference (Huang et al. 2024) keeps, for a collision after the grace period, the world as it
was about 1.5 s before; a new episode restarts from a stored event with probability 0.75, and
an event is dropped after 10 replays. Here the store is a pytree of `capacity` world states with
per-slot bookkeeping, so insert and sample are pure functions of arrays:

    buf = init(example_state, capacity)                  # example: one world's State
    buf = insert(buf, states, mask)                      # states (B, ...), mask (B,)
    buf, picked, idx, hit = sample(buf, key, want, max_replays)

Insert fills free slots first, then overwrites the oldest events (ring order by insertion
stamp); inserts beyond `capacity` in one call are dropped. Sample picks a stored event uniformly
per asking world, counts the replay, and frees a slot once it reaches `max_replays`.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ReplayBuffer:
    states: Any  # pytree of (C, ...) snapshots (an env State with a leading capacity axis)
    valid: jax.Array  # (C,) bool: slot holds a live event
    replays: jax.Array  # (C,) int32: times the event was replayed
    stamp: jax.Array  # (C,) int32: insertion order (larger is newer)
    counter: jax.Array  # () int32: next stamp
    inserted: jax.Array  # () int32: events ever inserted (a statistic)

    @property
    def capacity(self) -> int:
        return int(self.valid.shape[0])

    def size(self) -> jax.Array:
        return jnp.sum(self.valid.astype(jnp.int32))


def init(example: Any, capacity: int) -> ReplayBuffer:
    """An empty buffer whose slots have the structure, shapes and dtypes of `example`."""
    states = jax.tree_util.tree_map(
        lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype), example)
    return ReplayBuffer(
        states=states,
        valid=jnp.zeros((capacity,), bool),
        replays=jnp.zeros((capacity,), jnp.int32),
        stamp=jnp.zeros((capacity,), jnp.int32),
        counter=jnp.int32(0),
        inserted=jnp.int32(0),
    )


def insert(buf: ReplayBuffer, states: Any, mask: jax.Array) -> ReplayBuffer:
    """Store `states[b]` for every b with `mask[b]` (B,), in batch order."""
    cap = buf.capacity
    mask = jnp.asarray(mask, bool)
    # Slots in order of preference: free ones (index order), then the oldest live events.
    pref = jnp.argsort(jnp.where(buf.valid, buf.stamp, jnp.iinfo(jnp.int32).min), stable=True)
    rank = jnp.cumsum(mask.astype(jnp.int32)) - 1  # (B,) k-th insert of this call
    ok = mask & (rank < cap)
    target = jnp.where(ok, pref[jnp.clip(rank, 0, cap - 1)], cap)  # cap = out of range: dropped
    put = lambda dst, src: dst.at[target].set(src, mode="drop")
    n = jnp.sum(ok.astype(jnp.int32))
    return buf.replace(
        states=jax.tree_util.tree_map(put, buf.states, states),
        valid=put(buf.valid, jnp.ones_like(mask)),
        replays=put(buf.replays, jnp.zeros_like(rank)),
        stamp=put(buf.stamp, buf.counter + rank),
        counter=buf.counter + n,
        inserted=buf.inserted + n,
    )


def sample(buf: ReplayBuffer, key: jax.Array, want: jax.Array, max_replays: int):
    """For each world b with `want[b]` (B,) and a non-empty buffer, pick a live event uniformly.

    Returns (buffer, picked states (B, ...), slot index (B,) int32, hit (B,) bool). Where `hit` is
    False the picked state is slot 0's content and must be ignored by the caller.
    """
    want = jnp.asarray(want, bool)
    b = want.shape[0]
    logits = jnp.where(buf.valid, 0.0, -jnp.inf)
    idx = jax.random.categorical(key, logits, shape=(b,)).astype(jnp.int32)
    hit = want & jnp.any(buf.valid)
    idx = jnp.where(hit, idx, 0)
    replays = buf.replays.at[idx].add(hit.astype(jnp.int32))
    valid = buf.valid & (replays < max_replays)
    picked = jax.tree_util.tree_map(lambda x: x[idx], buf.states)
    return buf.replace(replays=replays, valid=valid), picked, idx, hit
