"""The one evaluator loop: make a batch of worlds per chunk of seeds and fly a function of it,
in padded chunks split over every device (`loops.sharding`), with a progress bar.

    outputs, timing = run_seeds(fly, (actor,), env_cfg, seeds, batch=512, noise_seed=0)

Each chunk's worlds are made by `envs.make_worlds(env_cfg, chunk seeds, noise_seed)`, the one
maker of a batch of worlds; `fly(*replicated, worlds)` flies its C worlds and returns a pytree
of per-world arrays (leading axis C; a recorded trace is swapped to (C, T, ...) first). `fly`
is static: hashable and compared by value (a frozen dataclass with `__call__`, say), so an
equal one reuses its compiled program, cached here. Every chunk has the same size (the last
one is padded with copies of its last seed, whose results are dropped), so the program
compiles once, ahead of time, and the compile time is reported apart. A world's result does
not depend on its chunk (batch invariance), so the chunk size is free. Used by `lae
eval-policy`, latent collection, the hover trim, distillation, the gain editor's outcomes,
selection and the LAE evaluation.
"""

from __future__ import annotations

import functools
import sys
import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P
from tqdm.auto import tqdm

from envs import ConfigError, EnvConfig, Randomised, make_worlds
from loops import sharding, stopping


@functools.lru_cache(maxsize=32)
def _program(fly: Callable, mesh, n_replicated: int) -> Callable:
    """`fly` split over the devices of `mesh` along the worlds (`sharding.per_world`)."""
    return sharding.per_world(fly, mesh, n_replicated=n_replicated)


def chunk_size(n: int, batch: int, mesh) -> int:
    """Worlds per chunk for n worlds in chunks of at most ~`batch`: as many chunks as `batch`
    needs, evened out so the padded last chunk wastes little (2,600 at 512: 6 x 434, not
    6 x 512), rounded up to a multiple of the device count."""
    chunks = -(-n // max(1, min(batch, n)))
    return sharding.padded_size(-(-n // chunks), mesh)


def _signature(tree) -> tuple:
    """Hashable structure, shapes and dtypes of a pytree of arrays."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return treedef, tuple((tuple(x.shape), str(x.dtype)) for x in leaves)


@functools.lru_cache(maxsize=32)
def _compiled(program, mesh, replicated: tuple, worlds: tuple):
    """`program` compiled for replicated arguments and a batch of worlds of these signatures
    (`_signature`)."""

    def abstract(sig, where):
        treedef, leaves = sig
        return jax.tree_util.tree_unflatten(
            treedef, [jax.ShapeDtypeStruct(s, d, sharding=where) for s, d in leaves])

    rep = NamedSharding(mesh, P())
    args = [abstract(sig, rep) for sig in replicated]
    return program.lower(*args, abstract(worlds, sharding.batch_sharding(mesh))).compile()


def run_seeds(fly: Callable, replicated: tuple, env_cfg: EnvConfig, seeds, *, batch: int,
              noise_seed=0, mesh=None, exact: bool = False, progress: bool = True,
              desc: str = "worlds", consume: Callable[[dict, np.ndarray, int], Any] | None = None,
              should_stop: Callable[[], bool] | None = None, randomised: Randomised | None = None
              ) -> tuple[Any, dict[str, float]]:
    """Make the worlds of every seed with `envs.make_worlds(env_cfg, seeds, noise_seed)` and
    run `fly(*replicated, worlds)` on them (on `mesh`), in chunks of about `batch` seeds
    (`chunk_size`), or of exactly `batch` with `exact` (for a caller whose outputs depend on
    the chunking, such as latent collection's per-chunk subsampling; the program then runs
    padded to a multiple of the device count).

    Returns (outputs, timing). Outputs: the per-world arrays of every chunk concatenated on the
    host, in seed order; or, with `consume(chunk outputs, chunk seeds, chunk index)`, what each
    call returned, in a list: each chunk goes to `consume` instead of being kept, and a call
    that returns `StopIteration` ends the run there. Timing: {'compile_s', 'run_s', 'chunks',
    'chunk_size', 'devices'} (run_s excludes compilation and the first chunk's worlds).
    `should_stop`: checked after the compile and after every chunk; when it holds,
    `loops.stopping.Stopped` is raised (left out: the caller's `stopping.stop_when`, else
    never). `randomised` (`envs.Randomised`): every world flies its own randomised params,
    drawn from its configuration seed (a padded copy flies its seed's)."""
    seeds = np.asarray(seeds, np.int64)
    if seeds.ndim != 1 or seeds.size == 0:
        raise ConfigError(f"seeds: expected a non-empty 1-D sequence, got shape {seeds.shape}")
    if np.any(seeds < 0) or np.any(seeds >= 2**32):
        raise ConfigError("seeds: configuration seeds must lie in [0, 2**32)")
    if batch < 1:
        raise ConfigError(f"batch: must be >= 1, got {batch}")
    mesh = sharding.world_mesh() if mesh is None else mesh
    n = seeds.size
    chunk = batch if exact else chunk_size(n, batch, mesh)
    size = sharding.padded_size(chunk, mesh)
    replicated = tuple(sharding.put_replicated(jax.device_get(x), mesh) for x in replicated)

    def worlds_of(own: np.ndarray):
        padded = sharding.pad_to(own.astype(np.uint32), size)
        params = None if randomised is None else randomised.params(env_cfg, padded)
        return sharding.put_batch(make_worlds(env_cfg, padded, noise_seed, params), mesh)

    t0 = time.perf_counter()
    first = worlds_of(seeds[:chunk])
    compiled = _compiled(_program(fly, mesh, len(replicated)), mesh,
                         tuple(map(_signature, replicated)), _signature(first))
    compile_s = time.perf_counter() - t0  # ~0 when this program was compiled before
    stopping.check(should_stop)
    parts = []
    t0 = time.perf_counter()
    with tqdm(total=n, desc=desc, unit="world", disable=not progress, leave=False,
              file=sys.stderr) as bar:
        for index, start in enumerate(range(0, n, chunk)):
            own = seeds[start:start + chunk]
            worlds = first if index == 0 else worlds_of(own)
            first = None  # let the first chunk's worlds go once flown
            out = sharding.to_host(compiled(*replicated, worlds))
            del worlds
            stopping.check(should_stop)
            k = len(own)
            out = jax.tree_util.tree_map(lambda v: v[:k], out)  # noqa: B023 (used at once)
            bar.update(len(own))
            if consume is None:
                parts.append(out)
                continue
            kept = consume(out, own, index)
            if kept is StopIteration:
                break
            parts.append(kept)
    run_s = time.perf_counter() - t0
    if consume is None:
        parts = jax.tree_util.tree_map(lambda *v: np.concatenate(v), *parts)
    timing = {"compile_s": compile_s, "run_s": run_s, "chunks": len(parts) if consume else
              -(-n // chunk), "chunk_size": chunk, "devices": sharding.n_shards(mesh)}
    return parts, timing
