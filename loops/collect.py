"""Latent collection: roll the frozen policy out and build the classifier and LCWM datasets.

    info = collect_latents(actor_params, env_cfg, out_dir, seeds, CollectConfig(),
                           policy_fingerprint=fp)
    info = collect_latents(actor, env_cfg, out_dir, seeds, cfg, policy_fingerprint=fp,
                           net=MLPActor(), site=Site.parse("hidden_1:__call__"),
                           behaviour=NearSpeeding())
    data = load_dataset(out_dir)

Every chunk of `worlds_per_chunk` configurations is one jitted rollout recording the policy's
latents, read by name (`lae_jax.sites`: on the shipped network Z1 and Z2, the outputs of
trunk:encode and trunk:mix, stored as z1 and z2; on another network the output of the
editor's site, stored as z), and the behaviour's marks of every drone-step
(`lae_jax.behaviours`: the label is a plug-in; collisions by default); on the host it is
reduced to
- classifier samples: every unsafe drone-step (eq. 1 with horizon H: the behaviour holds
  within H steps) and a seeded Bernoulli subsample (rate `safe_fraction`) of the safe ones;
  each sample keeps its configuration seed, drone and step;
- LCWM segments: for each drone trajectory in which the behaviour starts, its latents from
  n - 1 + H steps before its first onset to its last, and the flat positions of every window
  (t, t*) inside (see `lae_jax.labels`).
Each chunk is written as one `.npz` shard and dropped, so memory stays at one chunk and the
on-disk size is bounded by `max_bytes` (default 2 GB): collection stops early, saying so, if the
next shard would pass it. Splits happen later by configuration seed (`split_by_seed`), never by
step.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from envs import ConfigError, EnvConfig, rollout
from envs.checks import check, field
from envs.state import DRONE, OBSTACLE
from lae_jax import act_fns, behaviours, networks, sites
from lae_jax.errors import ArtifactError
from lae_jax.labels import unsafe_labels, window_index
from lae_jax.policy import Actor
from lae_jax.run_artifact import read_manifest, verify_files, write_manifest
from loops import batch_run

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


def reduce_chunk(latents: dict, state, onset, seeds, cfg: CollectConfig, chunk_seed: int,
                 collided=None) -> dict:
    """One chunk's trace -> the arrays of one shard.

    latents: {name: (T, B, N, d)} (z1 and z2 on the shipped network); state, onset: the
    behaviour's marks (T, B, N) bool (`lae_jax.behaviours`: for collisions both are the
    collision events); seeds: (B,) configuration seeds; collided: (T, B, N) collision events,
    counted in the shard (default `onset`). Shard keys: clf_<name>, seg_<name> per latent.
    """
    first = next(iter(latents.values()))
    t_len, b, n = first.shape[:3]
    d_all = b * n
    flat = {k: np.asarray(v).reshape(t_len, d_all, -1) for k, v in latents.items()}
    state = np.asarray(state, bool).reshape(t_len, d_all)
    onset = np.asarray(onset, bool).reshape(t_len, d_all)
    coll = onset if collided is None else np.asarray(collided, bool).reshape(t_len, d_all)
    unsafe = unsafe_labels(state, cfg.horizon_h)
    rng = np.random.default_rng([cfg.sample_seed, chunk_seed])
    keep = unsafe | (rng.random(unsafe.shape) < cfg.safe_fraction)
    t_idx, d_idx = np.nonzero(keep)
    traj_seed = np.repeat(np.asarray(seeds, np.int64), n)  # (D,) seed of each trajectory
    shard = {f"clf_{k}": z[t_idx, d_idx] for k, z in flat.items()}
    shard.update({
        "clf_unsafe": unsafe[t_idx, d_idx],
        "clf_seed": traj_seed[d_idx],
        "clf_drone": (d_idx % n).astype(np.int16),
        "clf_t": t_idx.astype(np.int16),
    })
    # LCWM: per trajectory with an onset, the segment its windows need.
    win = window_index(onset, cfg.horizon_h, cfg.history_n, cfg.lookahead_m)
    segs: dict[str, list] = {k: [] for k in flat}
    seg_seed, windows = [], []
    offset = 0
    for d in np.unique(win[:, 0]) if len(win) else []:
        rows = win[win[:, 0] == d]
        lo = int(rows[:, 1].min()) - cfg.history_n + 1
        hi = int(rows[:, 2].max())
        for k, z in flat.items():
            segs[k].append(z[lo:hi + 1, d])
        seg_seed.append(np.full(hi + 1 - lo, traj_seed[d]))
        windows.append(np.stack([rows[:, 1] - lo + offset, rows[:, 2] - lo + offset], -1))
        offset += hi + 1 - lo
    for k, z in flat.items():
        shard[f"seg_{k}"] = (np.concatenate(segs[k]) if segs[k] else
                             np.zeros((0, z.shape[-1]), np.float32))
    shard.update(
        seg_seed=np.concatenate(seg_seed) if seg_seed else np.zeros((0,), np.int64),
        win_pos=np.concatenate(windows) if windows else np.zeros((0, 2), np.int64),
        n_collisions=np.asarray(int(coll.sum())),
        n_drone_steps=np.asarray(int(coll.size)),
        n_behaviour_steps=np.asarray(int(state.sum())),
        n_behaviour_onsets=np.asarray(int(onset.sum())),
    )
    return shard


# What the shipped network's collection records: Z1 and Z2, whichever site is edited (a sweep
# over the sites shares one dataset).
ATTENTION_READS = (("z1", sites.PRESETS["z1_all"]), ("z2", sites.PRESETS["z2_all"]))


def latent_reads(net=None, site: sites.Site | None = None) -> tuple[tuple[str, sites.Site], ...]:
    """(name, site) of the latents a collection records: z1 and z2 on the shipped network
    (`ATTENTION_READS`) when the edited site is one of them, else the edited site's whole
    output as z."""
    attention = net is None or isinstance(net, Actor)
    calls = {s.call for _, s in ATTENTION_READS}
    if attention and (site is None or site.call in calls):
        return ATTENTION_READS
    if site is None:
        raise ValueError("collect: a network other than the shipped one needs the site to read")
    return (("z", sites.Site(site.module, site.method)),)


def collect_latents(actor_params, env_cfg: EnvConfig, out_dir, seeds,
                    cfg: CollectConfig = CollectConfig(), policy_fingerprint: str | None = None,
                    progress: bool = True, net=None, site: sites.Site | None = None,
                    behaviour=None) -> dict:
    """Roll the policy out on `seeds` and write the dataset to `out_dir`. Returns its summary.
    `net`: the policy network (a Flax module; default the shipped one), `site`: the site the
    editor will edit (`latent_reads`), `behaviour`: the label's behaviour
    (`lae_jax.behaviours`; default collisions)."""
    behaviour = behaviours.DEFAULT if behaviour is None else behaviour
    net = Actor() if net is None else net
    reads = latent_reads(net, site)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("shard_*.npz"):
        old.unlink()
    seeds = np.asarray(seeds, np.int64)
    if seeds.size == 0:
        raise ValueError("collect: no seeds")
    w = cfg.worlds_per_chunk
    total_bytes, totals = 0, {"unsafe": 0, "safe": 0, "windows": 0, "collisions": 0,
                              "drone_steps": 0, "segment_steps": 0, "behaviour_steps": 0,
                              "behaviour_onsets": 0}
    state = {"stopped_early": False, "configs": 0}
    n_chunks = -(-len(seeds) // w)
    bar = tqdm(total=n_chunks, desc="collect latents", unit="chunk", disable=not progress)

    def write(out, s, i):
        nonlocal total_bytes
        # (B, T, ...) from the program, back to the (T, B, ...) of a recorded rollout
        t_first = {k: np.swapaxes(v, 0, 1) for k, v in out.items()}
        latents = {name: t_first[name] for name, _ in reads}
        shard = reduce_chunk(latents, t_first["state"], t_first["onset"], s, cfg, i,
                             collided=t_first["collided"])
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
        totals["behaviour_steps"] += int(shard["n_behaviour_steps"])
        totals["behaviour_onsets"] += int(shard["n_behaviour_onsets"])
        totals["segment_steps"] += len(shard["seg_seed"])
        state["configs"] += len(s)
        bar.update(1)
        bar.set_postfix(collisions=totals["collisions"], windows=totals["windows"],
                        mb=round(total_bytes / 1e6))
        return None

    with bar:
        batch_run.run_seeds(_Latents(env_cfg, net, reads, behaviour), (actor_params,), env_cfg,
                            seeds, batch=w, exact=True, progress=False, consume=write)
    stopped_early = state["stopped_early"]
    summary = {**totals, "bytes": total_bytes, "configs": state["configs"],
               "stopped_early": stopped_early, "seed_first": int(seeds[0]),
               "seed_last": int(seeds[-1])}
    config = {"collect": cfg.to_dict(), "env": env_cfg.to_dict(),
              "policy_fingerprint": policy_fingerprint,
              "reads": {name: str(s) for name, s in reads},
              "network": _network_record(net), "behaviour": behaviours.describe(behaviour)}
    write_manifest(out_dir, KIND, config, summary)
    return summary


def _network_record(net) -> dict | None:
    try:
        name, config = networks.describe(net)
    except ValueError:
        return None  # a network nobody registered: recorded by its site reads only
    return {"name": name, "config": config}


@dataclasses.dataclass(frozen=True)
class _Latents:
    """(actor, worlds (B,)) -> the latents `reads` (B, T, N, d) of a whole deterministic
    episode, and the behaviour's marks and the collision events, (B, T, N) bool."""

    env_cfg: EnvConfig
    net: Any
    reads: tuple
    behaviour: Any

    def __call__(self, actor, worlds):
        env_cfg = self.env_cfg
        res = rollout(env_cfg, act_fns.reading(self.net, self.reads), actor, worlds,
                      env_cfg.episode_steps, record=True)
        ex = res.trace["extras"]
        state, onset = self.behaviour.marks(env_cfg, res.trace)
        ev = res.trace["events"]
        out = {name: ex[name] for name, _ in self.reads}
        out.update(state=state, onset=onset, collided=ev[..., DRONE] | ev[..., OBSTACLE])
        return {k: jnp.swapaxes(v, 0, 1) for k, v in out.items()}


def load_dataset(out_dir) -> dict:
    """Concatenate the shards of a dataset directory. Returns numpy arrays:
    clf_<name> (S, d) per latent read (clf_z1/clf_z2 (S, 30) on the shipped network), clf_unsafe
    (S,), clf_seed (S,), seg_<name> (L, d), seg_seed (L,), win_pos (K, 2) flat positions
    (t, t*) into seg_*, plus 'manifest'."""
    out_dir = Path(out_dir)
    manifest = read_manifest(out_dir)
    if manifest["kind"] != KIND:
        raise ArtifactError(f"{out_dir}: kind {manifest['kind']!r}, expected {KIND!r}")
    verify_files(out_dir, manifest)
    shards = sorted(out_dir.glob("shard_*.npz"))
    if not shards:
        raise ArtifactError(f"{out_dir}: no shards")
    stray = {p.name for p in shards} - set(manifest["files"])
    if stray:
        raise ArtifactError(f"{out_dir}: shard files the manifest does not record "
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
            offset += len(z["seg_seed"])
    data = {k: np.concatenate(v) if v[0].ndim else np.asarray(v) for k, v in parts.items()}
    data["manifest"] = manifest
    return data


def split_by_seed(seeds: np.ndarray, val_every: int = 10) -> np.ndarray:
    """True for the held-out configurations: every `val_every`-th seed (by value), so a
    configuration's samples are all on one side."""
    return (np.asarray(seeds) % val_every) == 0
