"""Data parallelism over worlds: a one-axis mesh over every device JAX sees.

    mesh = world_mesh()                       # all of jax.devices(), axis "worlds"
    size = padded_size(n_worlds, mesh)        # a multiple of the device count
    seeds = put_batch(pad_to(seeds, size), mesh)     # (B,) split over the devices
    fn = per_world(local_fn, mesh, n_replicated=2)   # local_fn(p1, p2, *batched) on B / D each

Worlds never talk to each other, so the batch axis splits with no communication: `per_world`
wraps a function of a local batch in `jax.shard_map`, every device runs it on its B / D worlds
(parameters replicated), and the outputs are the concatenation in device order, i.e. in batch
order. A batch of worlds (an `envs.State` with leading axis B) or an editor carry
(`EditorState` shaped (B, N, ...)) can be placed with `put_batch`; the evaluation builds both
inside the mapped function from the sharded seeds, which is cheaper to move.

The same command therefore uses one CPU, one GPU, or several GPUs. On CPU, tests emulate D
devices with `XLA_FLAGS=--xla_force_host_platform_device_count=D` (set before importing JAX).

Several hosts: start the same command on every host, with, before any other JAX call,

    import jax
    jax.distributed.initialize(coordinator_address="host0:1234", num_processes=P,
                               process_id=i)        # or no arguments under SLURM / TPU pods

(`lae` does this when the environment variable `LAE_DISTRIBUTED=1` is set, reading
JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID; see `maybe_initialize_distributed`).
`jax.devices()` then lists the devices of every host and the mesh spans them all. Every process
computes the same full host-side batch (seeds are cheap); `put_batch` hands each process's
devices their slice via `jax.make_array_from_callback`, and `to_host` gathers the results back
to every process (`multihost_utils.process_allgather`) so each one can print the report (write
files from process 0 only).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from envs.checks import ConfigError

AXIS = "worlds"


def maybe_initialize_distributed() -> bool:
    """Call `jax.distributed.initialize` when LAE_DISTRIBUTED=1 (several processes or hosts).
    Returns whether it did. Must run before anything else touches JAX devices.

    The process group comes from JAX_COORDINATOR_ADDRESS (host:port of process 0),
    JAX_NUM_PROCESSES and JAX_PROCESS_ID when all three are set (this JAX reads only the
    first itself), otherwise from the cluster's environment as JAX detects it (SLURM, Open
    MPI, TPU pods). On CPUs the processes exchange results over gloo (TCP), which JAX ships."""
    if os.environ.get("LAE_DISTRIBUTED", "") not in ("1", "true", "yes"):
        return False
    if jax.distributed.is_initialized():
        return True
    env = {k: os.environ.get(k) for k in ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES",
                                          "JAX_PROCESS_ID")}
    given = [k for k, v in env.items() if v]
    if given and len(given) != 3:
        raise ConfigError(f"LAE_DISTRIBUTED=1: set all of JAX_COORDINATOR_ADDRESS, "
                         f"JAX_NUM_PROCESSES and JAX_PROCESS_ID, or none (the cluster's "
                         f"environment); got only {given}")
    try:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except (AttributeError, ValueError):  # a JAX without the option: its default
        pass
    if given:
        try:
            n, i = int(env["JAX_NUM_PROCESSES"]), int(env["JAX_PROCESS_ID"])
        except ValueError:
            raise ConfigError(f"JAX_NUM_PROCESSES and JAX_PROCESS_ID: expected integers, got "
                             f"{env['JAX_NUM_PROCESSES']!r} and {env['JAX_PROCESS_ID']!r}"
                             ) from None
        if not (n >= 1 and 0 <= i < n):
            raise ConfigError(f"JAX_PROCESS_ID {i}: must lie in [0, JAX_NUM_PROCESSES = {n})")
        jax.distributed.initialize(coordinator_address=env["JAX_COORDINATOR_ADDRESS"],
                                   num_processes=n, process_id=i)
    else:
        jax.distributed.initialize()
    return True


def world_mesh(devices=None) -> Mesh:
    """A one-axis mesh named "worlds" over `devices` (default: every device JAX sees)."""
    devs = list(jax.devices() if devices is None else devices)
    if not devs:
        raise ValueError("world_mesh: no devices")
    return Mesh(np.asarray(devs, dtype=object), (AXIS,))


def n_shards(mesh: Mesh) -> int:
    return int(mesh.devices.size)


def padded_size(n: int, mesh: Mesh) -> int:
    """Smallest multiple of the device count that holds n worlds (n >= 1)."""
    if n < 1:
        raise ValueError(f"padded_size: need at least one world, got {n}")
    d = n_shards(mesh)
    return -(-n // d) * d


def pad_to(x: np.ndarray, size: int) -> np.ndarray:
    """Pad a host array (B, ...) to (size, ...) by repeating its last row (a real world, so
    padding never feeds the simulator anything it would not see; callers drop the extras)."""
    x = np.asarray(x)
    if x.shape[0] == 0:
        raise ValueError("pad_to: empty batch")
    if x.shape[0] > size:
        raise ValueError(f"pad_to: batch of {x.shape[0]} exceeds size {size}")
    if x.shape[0] == size:
        return x
    reps = np.repeat(x[-1:], size - x.shape[0], axis=0)
    return np.concatenate([x, reps], axis=0)


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Leading axis split over the mesh, the rest whole."""
    return NamedSharding(mesh, P(AXIS))


def put_batch(tree: Any, mesh: Mesh) -> Any:
    """Place every leaf (B, ...) of a host pytree (worlds, an editor carry, seeds) on the mesh,
    split along axis 0. B must be a multiple of the device count (see `padded_size`)."""
    sharding = batch_sharding(mesh)
    d = n_shards(mesh)

    def put(x):
        x = np.asarray(x)
        if x.ndim == 0 or x.shape[0] % d:
            raise ValueError(f"put_batch: leading axis {x.shape[:1]} is not a multiple of the "
                             f"{d} devices; pad it first (pad_to / padded_size)")
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

    return jax.tree_util.tree_map(put, tree)


def put_replicated(tree: Any, mesh: Mesh) -> Any:
    """A full copy of every leaf on every device of the mesh (parameters)."""
    sharding = NamedSharding(mesh, P())

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

    return jax.tree_util.tree_map(put, tree)


def per_world(fn: Callable, mesh: Mesh, n_replicated: int) -> Callable:
    """jit(shard_map(fn)): fn(*replicated, *batched) -> pytree of (b, ...) arrays, where the
    first `n_replicated` arguments are whole on every device and the others (and every
    output) are split along axis 0, b = B / D per device."""

    def wrapped(*args):
        if len(args) < n_replicated:
            raise TypeError(f"per_world: expected at least {n_replicated} arguments")
        specs = tuple([P()] * n_replicated + [P(AXIS)] * (len(args) - n_replicated))
        mapped = jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=P(AXIS),
                               check_vma=False)
        return mapped(*args)

    return jax.jit(wrapped)


def to_host(tree: Any) -> Any:
    """Global arrays -> numpy on this process, gathering from other hosts when needed."""

    def get(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            from jax.experimental import multihost_utils

            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(x)

    return jax.tree_util.tree_map(get, tree)
