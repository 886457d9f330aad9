"""Latent collection: roll the frozen policy out and build the classifier and LCWM datasets.

    info = collect_latents(actor_params, env_cfg, out_dir, seeds, CollectConfig(),
                           policy_fingerprint=fp)
    data = load_dataset(out_dir)

Every chunk of `worlds_per_chunk` configurations is one jitted rollout recording Z1, Z2 and the
collision events of every drone-step; on the host it is reduced to
- classifier samples: every unsafe drone-step (eq. 1 with horizon H) and a seeded Bernoulli
  subsample (rate `safe_fraction`) of the safe ones; each sample keeps its configuration seed,
  drone and step;
- LCWM segments: for each collision-bearing drone trajectory, its latents from
  n - 1 + H steps before its first collision to its last collision, and the flat positions of
  every window (t, t*) inside (see `lae_jax.labels`).
Each chunk is written as one `.npz` shard and dropped, so memory stays at one chunk and the
on-disk size is bounded by `max_bytes` (default 2 GB): collection stops early, saying so, if the
next shard would pass it. Splits happen later by configuration seed (`split_by_seed`), never by
step.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from envs import ConfigError, EnvConfig, reset, rollout
from envs.checks import check, field
from envs.state import DRONE, OBSTACLE
from lae_jax import act_fns, artifacts
from lae_jax.labels import unsafe_labels, window_index
from train import batch_run, sharding

KIND = "latent_dataset"


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    """The latent collection: labels (H), LCWM windows (n, m), the safe subsample, chunks."""

    horizon_h: int = field(250, ge=1)  # H: unsafe iff a collision follows within H steps
    history_n: int = field(3, ge=1)  # latents of history each LCWM window holds
    lookahead_m: int = field(10, ge=1)  # m: the LCWM's target is m steps later
    safe_fraction: float = field(0.02, ge=0.0, le=1.0)  # of the safe drone-steps kept
    worlds_per_chunk: int = field(128, ge=1)
    max_bytes: int = field(2_000_000_000, ge=1)  # the dataset stops growing here
    sample_seed: int = 0

    def __post_init__(self) -> None:
        check(self)
        if self.horizon_h < self.lookahead_m:
            raise ConfigError(f"CollectConfig.horizon_h: H = {self.horizon_h} < lookahead_m = "
                              f"{self.lookahead_m}: the LCWM would be asked to predict beyond "
                              "the unsafe window the classifier marks")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def reduce_chunk(z1, z2, events, seeds, cfg: CollectConfig, chunk_seed: int) -> dict:
    """One chunk's trace -> the arrays of one shard.

    z1, z2: (T, B, N, 30); events: (T, B, N, 4) bool; seeds: (B,) configuration seeds.
    """
    t_len, b, n, _ = z1.shape
    d_all = b * n
    z1 = z1.reshape(t_len, d_all, -1)
    z2 = z2.reshape(t_len, d_all, -1)
    coll = (events[..., DRONE] | events[..., OBSTACLE]).reshape(t_len, d_all)
    unsafe = unsafe_labels(coll, cfg.horizon_h)
    rng = np.random.default_rng([cfg.sample_seed, chunk_seed])
    keep = unsafe | (rng.random(unsafe.shape) < cfg.safe_fraction)
    t_idx, d_idx = np.nonzero(keep)
    traj_seed = np.repeat(np.asarray(seeds, np.int64), n)  # (D,) seed of each trajectory
    shard = {
        "clf_z1": z1[t_idx, d_idx],
        "clf_z2": z2[t_idx, d_idx],
        "clf_unsafe": unsafe[t_idx, d_idx],
        "clf_seed": traj_seed[d_idx],
        "clf_drone": (d_idx % n).astype(np.int16),
        "clf_t": t_idx.astype(np.int16),
    }
    # LCWM: per collision-bearing trajectory, the segment its windows need.
    win = window_index(coll, cfg.horizon_h, cfg.history_n, cfg.lookahead_m)
    seg_z1, seg_z2, seg_seed, windows = [], [], [], []
    offset = 0
    for d in np.unique(win[:, 0]) if len(win) else []:
        rows = win[win[:, 0] == d]
        lo = int(rows[:, 1].min()) - cfg.history_n + 1
        hi = int(rows[:, 2].max())
        seg_z1.append(z1[lo:hi + 1, d])
        seg_z2.append(z2[lo:hi + 1, d])
        seg_seed.append(np.full(hi + 1 - lo, traj_seed[d]))
        windows.append(np.stack([rows[:, 1] - lo + offset, rows[:, 2] - lo + offset], -1))
        offset += hi + 1 - lo
    dim = z1.shape[-1]
    shard.update(
        seg_z1=np.concatenate(seg_z1) if seg_z1 else np.zeros((0, dim), np.float32),
        seg_z2=np.concatenate(seg_z2) if seg_z2 else np.zeros((0, dim), np.float32),
        seg_seed=np.concatenate(seg_seed) if seg_seed else np.zeros((0,), np.int64),
        win_pos=np.concatenate(windows) if windows else np.zeros((0, 2), np.int64),
        n_collisions=np.asarray(int(coll.sum())),
        n_drone_steps=np.asarray(int(coll.size)),
    )
    return shard


def collect_latents(actor_params, env_cfg: EnvConfig, out_dir, seeds,
                    cfg: CollectConfig = CollectConfig(), policy_fingerprint: str | None = None,
                    progress: bool = True) -> dict:
    """Roll the policy out on `seeds` and write the dataset to `out_dir`. Returns its summary."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("shard_*.npz"):
        old.unlink()
    seeds = np.asarray(seeds, np.int64)
    if seeds.size == 0:
        raise ValueError("collect: no seeds")
    w = cfg.worlds_per_chunk
    total_bytes, totals = 0, {"unsafe": 0, "safe": 0, "windows": 0, "collisions": 0,
                              "drone_steps": 0, "segment_steps": 0}
    state = {"stopped_early": False, "configs": 0}
    n_chunks = -(-len(seeds) // w)
    bar = tqdm(total=n_chunks, desc="collect latents", unit="chunk", disable=not progress)

    def write(out, s, i):
        nonlocal total_bytes
        # (B, T, ...) from the program, back to the (T, B, ...) of a recorded rollout
        z1, z2, events = (np.swapaxes(out[k], 0, 1) for k in ("z1", "z2", "events"))
        shard = reduce_chunk(z1, z2, events, s, cfg, i)
        nbytes = sum(v.nbytes for v in shard.values())
        if total_bytes + nbytes > cfg.max_bytes:
            state["stopped_early"] = True
            bar.write(f"collect: stopping before chunk {i}: the dataset would pass "
                      f"{cfg.max_bytes / 1e9:.1f} GB")
            return StopIteration
        np.savez(out_dir / f"shard_{i:05d}.npz", **shard)
        total_bytes += nbytes
        totals["unsafe"] += int(shard["clf_unsafe"].sum())
        totals["safe"] += int((~shard["clf_unsafe"]).sum())
        totals["windows"] += len(shard["win_pos"])
        totals["collisions"] += int(shard["n_collisions"])
        totals["drone_steps"] += int(shard["n_drone_steps"])
        totals["segment_steps"] += len(shard["seg_z1"])
        state["configs"] += len(s)
        bar.update(1)
        bar.set_postfix(collisions=totals["collisions"], windows=totals["windows"],
                        mb=round(total_bytes / 1e6))
        return None

    program = _latents_program(env_cfg, sharding.world_mesh())
    with bar:
        batch_run.run_seeds(program, (actor_params,), seeds, batch=w, exact=True,
                            progress=False, consume=write)
    stopped_early = state["stopped_early"]
    summary = {**totals, "bytes": total_bytes, "configs": state["configs"],
               "stopped_early": stopped_early, "seed_first": int(seeds[0]),
               "seed_last": int(seeds[-1])}
    config = {"collect": cfg.to_dict(), "env": env_cfg.to_dict(),
              "policy_fingerprint": policy_fingerprint}
    artifacts.write_manifest(out_dir, KIND, config, summary)
    return summary


@functools.lru_cache(maxsize=8)
def _latents_program(env_cfg: EnvConfig, mesh):
    """(actor, seeds (B,)) -> the policy's Z1, Z2 (B, T, N, 30) and collision events
    (B, T, N, 4) of a whole deterministic episode."""

    def local(actor, seeds):
        worlds = jax.vmap(lambda s: reset(env_cfg, s, jnp.uint32(0)))(seeds)
        res = rollout(env_cfg, act_fns.base(latents=True), actor, worlds,
                      env_cfg.episode_steps, record=True)
        ex = res.trace["extras"]
        return {"z1": jnp.swapaxes(ex["z1"], 0, 1), "z2": jnp.swapaxes(ex["z2"], 0, 1),
                "events": jnp.swapaxes(res.trace["events"], 0, 1)}

    return batch_run.worlds_program(local, mesh, n_replicated=1)


def load_dataset(out_dir) -> dict:
    """Concatenate the shards of a dataset directory. Returns numpy arrays:
    clf_z1/clf_z2 (S, 30), clf_unsafe (S,), clf_seed (S,), seg_z1/seg_z2 (L, 30),
    seg_seed (L,), win_pos (K, 2) flat positions (t, t*) into seg_*, plus 'manifest'."""
    out_dir = Path(out_dir)
    manifest = artifacts.read_manifest(out_dir)
    if manifest["kind"] != KIND:
        raise artifacts.ArtifactError(f"{out_dir}: kind {manifest['kind']!r}, expected {KIND!r}")
    artifacts.verify_files(out_dir, manifest)
    shards = sorted(out_dir.glob("shard_*.npz"))
    if not shards:
        raise artifacts.ArtifactError(f"{out_dir}: no shards")
    stray = {p.name for p in shards} - set(manifest["files"])
    if stray:
        raise artifacts.ArtifactError(f"{out_dir}: shard files the manifest does not record "
                                      f"({sorted(stray)[0]}, ...); re-run the collection")
    parts: dict[str, list] = {}
    offset = 0
    for path in shards:
        with np.load(path) as z:
            for k in z.files:
                v = z[k]
                if k == "win_pos":
                    v = v + offset
                parts.setdefault(k, []).append(v)
            offset += len(z["seg_z1"])
    data = {k: np.concatenate(v) if v[0].ndim else np.asarray(v) for k, v in parts.items()}
    data["manifest"] = manifest
    return data


def split_by_seed(seeds: np.ndarray, val_every: int = 10) -> np.ndarray:
    """True for the held-out configurations: every `val_every`-th seed (by value), so a
    configuration's samples are all on one side."""
    return (np.asarray(seeds) % val_every) == 0
