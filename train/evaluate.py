"""Selection of the evaluation configurations and the base-vs-LAE evaluation (paper Sec. V-A/B).

    seeds = select_configs(actor, env_cfg, seed_start=LAE_EVAL[0], count=2600)
    report = evaluate_lae(actor, editor_params, editor_cfg, env_cfg, seeds)
    print(json.dumps(report.to_json()))

A configuration is a seed of `lae_jax.seeds.LAE_EVAL` together with an `EnvConfig`; selection
and evaluation draw from that range only. Selection scans seeds upwards from `seed_start` and
keeps, in seed order, the first `count` in which the deterministic base policy collides at
least once. Evaluation replays exactly those worlds (same seeds, same initial states) with the
base policy and with LAE in the loop (Algorithm 1, `lae_jax.editor.lae_forward`) and reports
the metrics of `lae_jax.stats` (defined there: per-configuration collisions = sum over its
drones of `collisions`, zero-collision trajectories, average success rate over all drones) and
the paired t-test on per-configuration collision counts.

Both run in chunks of `batch` worlds, each chunk one jitted `lax.scan` over the episode,
sharded over every device JAX sees (`train.sharding`). The last chunk is padded with copies
of its last seed so there is exactly one compilation per mode; padded worlds are dropped.
Edit rate = edited drone-steps / all drone-steps (flagged rate likewise); per-drone fractions
are kept in `report.per_drone`.

Determinism: a world's result depends only on its seed, the noise seed and the parameters,
not on the chunk it ran in or on the device count (tests/train/test_sharding.py). A configuration
in which no drone was ever edited is replayed bitwise as the base run; `evaluate_lae` checks
this on every such configuration and reports it (`stats.never_edited_identical`).
"""

from __future__ import annotations

import dataclasses
import functools
import sys
from collections.abc import Callable
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from envs import EnvConfig, numerics
from envs import env as _env
from envs.config import SCENARIOS
from envs.runner import rollout
from envs.state import DRONE, OBSTACLE
from lae_jax import act_fns, behaviours, stats, strategies
from lae_jax import editor as lae_editor
from lae_jax.policy import Actor, PolicyConfig
from lae_jax.seeds import LAE_EVAL, check_eval_seeds, replay_range
from train import batch_run, sharding

DEFAULT_BATCH = 512
DEFAULT_COUNT = 2600
# Per-drone outputs of one chunk (B, N) that the report keeps.
_PER_DRONE = ("collisions", "success", "reached_goal", "success_ever", "reached_ever",
              "final_distance", "nonfinite_actions", "drone_collisions", "obstacle_collisions",
              "flagged_steps", "edited_steps")


class Probe(Protocol):
    """A probe of the editing step (`experiments.probes.Probe`), run in the edited run's place:
    hashable and static under jit. From a recorded base run of the same worlds (when
    `needs_base_run`) it builds its `references`; its act_fn flies LAE with it plugged in, over
    the carry (`act_fns.EditedCarry`, `initial(references, noise seed)`)."""

    needs_base_run: bool
    is_identity: bool

    def references(self, events: jax.Array, z_part: jax.Array) -> Any: ...
    def initial(self, references: Any, noise_seed: jax.Array) -> Any: ...
    def act_fn(self, editor_cfg: lae_editor.EditorConfig, extras: Any = False,
               env_cfg: EnvConfig | None = None) -> Callable: ...
    def to_dict(self) -> dict: ...


def _first_counted_collision(env_cfg: EnvConfig, events: jax.Array) -> jax.Array:
    """events (T, B, N, 4) of a recorded rollout -> (B, N) int32: the policy step of each
    drone's first drone-drone or column collision the metrics count (after the grace period),
    -1 if none."""
    t = jnp.arange(events.shape[0])[:, None, None]
    hit = (events[..., DRONE] | events[..., OBSTACLE]) & env_cfg.counted(t)
    return jnp.where(hit.any(0), jnp.argmax(hit, axis=0), -1).astype(jnp.int32)


def _reference_collisions(env_cfg: EnvConfig, events: jax.Array) -> jax.Array:
    """events (T, B, N, 4) of a recorded rollout -> (B,) int32: the collisions of each world
    as the reference counts them: at each counted step the drones newly in contact with
    another drone, halved and rounded down (one per pair; `len(new ids) // 2` in QuadSwarm's
    `quadrotor_multi.py`), plus the drones newly touching a column. Ours
    (`episode_metrics`' `collisions`) counts a drone-drone contact once per drone."""
    counted = env_cfg.counted(jnp.arange(events.shape[0])[:, None])
    new_drones = jnp.sum(events[..., DRONE].astype(jnp.int32), axis=-1)  # (T, B)
    obstacle = jnp.sum(events[..., OBSTACLE].astype(jnp.int32), axis=-1)
    return jnp.sum(jnp.where(counted, new_drones // 2 + obstacle, 0), axis=0).astype(jnp.int32)


UNDER_EDIT_STEPS = 10  # a collision "under edit": the drone was edited in the 10 steps before


def _collisions_under_edit(env_cfg: EnvConfig, events: jax.Array, edited: jax.Array
                           ) -> jax.Array:
    """events (T, B, N, 4) and edited (T, B, N) of a recorded LAE rollout -> (B, N) int32:
    the counted collisions of each drone that came while it was being edited (an edit in one
    of the `UNDER_EDIT_STEPS` steps up to and including the colliding one): collisions the
    edit was there for and did not prevent, as against ones it never saw coming."""
    t = jnp.arange(events.shape[0])[:, None, None]
    hit = (events[..., DRONE] | events[..., OBSTACLE]) & env_cfg.counted(t)
    cs = jnp.cumsum(edited.astype(jnp.int32), axis=0)
    lagged = jnp.concatenate([jnp.zeros((UNDER_EDIT_STEPS,) + cs.shape[1:], cs.dtype),
                              cs[:-UNDER_EDIT_STEPS]], axis=0)[: cs.shape[0]]
    recent = (cs - lagged) > 0
    return jnp.sum(hit & recent, axis=0).astype(jnp.int32)


# ---- one chunk of worlds: one program per mode --------------------------------------------
def _base_act_fn(net, editor_cfg: lae_editor.EditorConfig | None):
    """The base run's act_fn: the shipped network's explicit split, or another network with
    an optimisation barrier at the editor's site (`act_fns.reading`), as its edited run has
    (so a configuration LAE never edits replays bitwise as the base run)."""
    if net is None or isinstance(net, Actor):
        return act_fns.base() if net is None else act_fns.base(net.cfg)
    if editor_cfg is None:
        raise ValueError("a network other than the shipped one runs its base policy with the "
                         "editor's site named (editor_cfg)")
    return act_fns.reading(net, (("z", editor_cfg.site_spec),), latents=False)


def _behaviour_counts(behaviour, env_cfg: EnvConfig, trace: dict) -> dict:
    if behaviours.is_collision(behaviour):
        return {}
    steps, onsets = behaviours.counted(behaviour, env_cfg, trace)
    return {"behaviour_steps": steps, "behaviour_onsets": onsets}


@functools.lru_cache(maxsize=16)
def _chunk_program(env_cfg: EnvConfig, editor_cfg: lae_editor.EditorConfig | None, steps: int,
                   mesh, probe: Probe | None = None, net=None, behaviour=None,
                   base_site: lae_editor.EditorConfig | None = None):
    """(actor, editor params, noise seed (), seeds (B,) uint32) -> dict of per-world outputs:
    the per-drone metrics (B, N), flagged_steps / edited_steps / fallback_steps (B, N) int32
    (the last: steps with a non-finite observation or action), the final pos / vel (B, N, 3)
    and the scenario id (B,); the base run adds first_collision_step (B, N) (the first
    counted collision, -1 if none), an edited run first_edit_step (B, N) (-1 if none) and
    first_edit_obs (B, N, 4) (`lae_jax.act_fns.FIRST_EDIT_OBS`) and collisions_under_edit
    (B, N) (`_collisions_under_edit`); both reference_collisions (B,)
    (`_reference_collisions`). `editor_cfg` None: the base
    policy. `probe` (with an editor): LAE with that probe of the editing step (`Probe`),
    after a recorded base run of the same worlds when the probe needs one. `net`: the
    policy network (default the shipped one); `base_site`: for another network's base run,
    the editor config whose site it reads (`_base_act_fn`). `behaviour` (not collisions):
    also its counted steps and onsets per drone (`lae_jax.behaviours.counted`)."""
    if probe is not None and not (net is None or isinstance(net, Actor)):
        raise ValueError("probes of the editing step run on the shipped network only")

    def local(actor, eparams, noise, seeds):
        worlds = jax.vmap(lambda s: _env.reset(env_cfg, s, noise))(seeds)
        zeros = jnp.zeros((seeds.shape[0], env_cfg.n_drones), jnp.int32)
        extra = {}
        if editor_cfg is None:
            res = rollout(env_cfg, _base_act_fn(net, base_site), actor, worlds, steps,
                          record=True)
            flagged = edited = fallback = zeros
            extra["first_collision_step"] = _first_counted_collision(env_cfg,
                                                                     res.trace["events"])
        else:
            if probe is not None:
                refs = None
                if probe.needs_base_run:
                    ref = rollout(env_cfg, act_fns.base(latents=True), actor, worlds, steps,
                                  record=True)
                    z = ref.trace["extras"]["z2" if editor_cfg.site == "z2_all" else "z1"]
                    refs = probe.references(ref.trace["events"], z[..., editor_cfg.edit_slice])
                carry = (act_fns.edited_carry(actor, eparams, editor_cfg, zeros.shape),
                         probe.initial(refs, noise))
                act = probe.act_fn(editor_cfg, ("edited",), env_cfg)
                res = rollout(env_cfg, act, carry, worlds, steps, record=True)
                ec = res.carry[0]
            else:
                carry = act_fns.edited_carry(actor, eparams, editor_cfg, zeros.shape)
                res = rollout(env_cfg, act_fns.edited(editor_cfg, ("edited",), net), carry,
                              worlds, steps, record=True)
                ec = res.carry
            flagged, edited, fallback = ec.flagged_steps, ec.edited_steps, ec.fallback_steps
            extra.update(first_edit_step=ec.first_edit_step, first_edit_obs=ec.first_edit_obs,
                         collisions_under_edit=_collisions_under_edit(
                             env_cfg, res.trace["events"], res.trace["extras"]["edited"]))
        w = res.state.pipeline_state
        extra["reference_collisions"] = _reference_collisions(env_cfg, res.trace["events"])
        out = {k: res.metrics[k] for k in _PER_DRONE[:-2]}
        out.update(flagged_steps=flagged, edited_steps=edited, fallback_steps=fallback,
                   final_pos=w.pos, final_vel=w.vel, scenario=w.scenario, **extra,
                   **_behaviour_counts(behaviour, env_cfg, res.trace))
        return out

    return batch_run.worlds_program(local, mesh, n_replicated=3)


def run_worlds(actor_params, editor_params, editor_cfg: lae_editor.EditorConfig | None,
               env_cfg: EnvConfig, seeds, *, noise_seed: int = 0, steps: int | None = None,
               batch: int = DEFAULT_BATCH, mesh=None, progress: bool = True,
               desc: str = "worlds", probe: Probe | None = None, net=None, behaviour=None,
               base_site: lae_editor.EditorConfig | None = None
               ) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Run every world of `seeds` (B,) for `steps` (default: the episode) with the base policy
    (`editor_cfg` None) or with LAE. Returns (outputs, timing): outputs as `_chunk_program`
    with leading axis B on the host, timing as `train.batch_run.run_seeds`. `net`: the policy
    network (a Flax module; default the shipped one); `base_site`: for another network's base
    run, the editor config whose site it reads; `behaviour`: a behaviour other than collisions
    to count (`lae_jax.behaviours`)."""
    steps = env_cfg.episode_steps if steps is None else int(steps)
    if steps < 1:
        raise ValueError(f"steps: must be >= 1, got {steps}")
    mesh = sharding.world_mesh() if mesh is None else mesh
    if probe is not None and probe.is_identity:
        probe = None  # the plain LAE step
    if net is not None and isinstance(net, Actor) and net.cfg == PolicyConfig():
        net = None  # the shipped network: one compiled program, whichever way it is named
    if net is None or editor_cfg is not None:
        base_site = None
    program = _chunk_program(env_cfg, editor_cfg, steps, mesh, probe, net,
                             None if behaviours.is_collision(behaviour) else behaviour,
                             base_site)
    eparams = {} if editor_cfg is None else editor_params
    return batch_run.run_seeds(program, (actor_params, eparams, np.asarray(noise_seed, np.uint32)),
                               seeds, batch=batch, mesh=mesh, progress=progress, desc=desc)


# ---- selection -----------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Selection:
    """The first `count` colliding configurations from `seed_start`, in seed order.
    `scanned` = [seed_start, last selected + 1): every other seed in it had 0 collisions."""

    seeds: tuple[int, ...]
    base_collisions: tuple[int, ...]  # per configuration, as found while selecting
    scanned: tuple[int, int]

    @property
    def count(self) -> int:
        return len(self.seeds)


def select(actor_params, env_cfg: EnvConfig, seed_start: int = LAE_EVAL[0],
           count: int = DEFAULT_COUNT, *, batch: int = DEFAULT_BATCH, mesh=None,
           max_scan: int | None = None, progress: bool = True, net=None, behaviour=None,
           base_site: lae_editor.EditorConfig | None = None) -> Selection:
    """Scan seeds seed_start, seed_start + 1, ... of LAE_EVAL (or of LAE_VALIDATION, where
    the editor's choices are made) with the deterministic base policy; keep the first `count`
    whose configuration has >= 1 collision (or, with a `behaviour` other than collisions, >= 1
    counted step of it). Raises if the range (or `max_scan` seeds, default 200 x count) runs
    out first. `net`, `base_site`: as `run_worlds`."""
    if count < 1:
        raise ValueError(f"count: must be >= 1, got {count}")
    _lo, hi = replay_range(seed_start)
    env_cfg = dataclasses.replace(env_cfg, stochastic=False)
    max_scan = 200 * count if max_scan is None else int(max_scan)
    stop = min(hi, seed_start + max_scan)
    mesh = sharding.world_mesh() if mesh is None else mesh
    if net is not None and isinstance(net, Actor) and net.cfg == PolicyConfig():
        net = None
    behaviour = None if behaviours.is_collision(behaviour) else behaviour
    program = _chunk_program(env_cfg, None, env_cfg.episode_steps, mesh, None, net, behaviour,
                             None if net is None else base_site)
    what = "collides" if behaviour is None else f"shows {behaviour.name}"
    found, colls = [], []
    with tqdm(total=count, desc="select", unit="config", disable=not progress,
              file=sys.stderr) as bar:

        def keep(out, chunk_seeds, _index):
            per_config = stats.config_collisions(out["collisions"])
            shows = (per_config if behaviour is None else
                     stats.config_collisions(out["behaviour_steps"]))
            for seed, c, k in zip(chunk_seeds, per_config, shows, strict=True):
                if k > 0 and len(found) < count:
                    found.append(int(seed))
                    colls.append(int(c))
            bar.update(len(found) - bar.n)
            bar.set_postfix(scanned=int(chunk_seeds[-1]) + 1 - seed_start)
            return StopIteration if len(found) >= count else None

        batch_run.run_seeds(program, (actor_params, {}, np.asarray(0, np.uint32)),
                            np.arange(seed_start, stop, dtype=np.int64), batch=batch,
                            mesh=mesh, progress=False, consume=keep)
    if len(found) < count:
        raise RuntimeError(
            f"select: scanned {stop - seed_start} seeds from {seed_start} and found only "
            f"{len(found)} of {count} configurations in which the base policy {what}"
            + ("" if stop == hi else "; raise max_scan (--max-scan)"))
    return Selection(tuple(found), tuple(colls), (seed_start, found[-1] + 1))


def select_configs(actor_params, env_cfg: EnvConfig, seed_start: int = LAE_EVAL[0],
                   count: int = DEFAULT_COUNT, **kw) -> list[int]:
    """The seeds of `select` (list of `count` ints)."""
    return list(select(actor_params, env_cfg, seed_start, count, **kw).seeds)


# ---- evaluation ----------------------------------------------------------------------------
def check_editor(editor_params: dict, editor_cfg: lae_editor.EditorConfig,
                 width: int | None = None) -> None:
    """Raise a clear error when the editor parameters cannot run at `editor_cfg.site`, whose
    output has `width` values (default: 30 at a preset of the shipped network, unchecked at a
    site by name, which `lae_jax.edit_spec.check` checks against its network)."""
    if not isinstance(editor_params, dict) or "classifier" not in editor_params:
        raise ValueError("editor_params: expected {'classifier': ..., 'lcwm': ...} (or another "
                         "strategy of lae_jax.strategies for 'lcwm')")
    name = strategies.name_of(editor_params)
    d = strategies.dim_of(editor_params)
    if d != editor_cfg.edit_dim:
        raise ValueError(f"editor: the {name} rewrites {d} values but site {editor_cfg.site!r} "
                         f"edits {editor_cfg.edit_dim}")
    width = 30 if width is None and editor_cfg.is_preset else width
    k = editor_params["classifier"]["params"]["hidden"]["kernel"]
    if width is not None and k.shape[0] != width:
        raise ValueError(f"editor: the classifier reads {k.shape[0]} values, the site latent "
                         f"has {width}")


def _bitwise_equal_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(B, ...) x (B, ...) -> (B,) bool: row b identical bit for bit (NaN == NaN)."""
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    va = a.view(np.uint8).reshape(a.shape[0], -1)
    vb = b.view(np.uint8).reshape(b.shape[0], -1)
    return np.all(va == vb, axis=1)


def _block(out: dict[str, np.ndarray]) -> dict:
    m = stats.paper_metrics(out["collisions"], out["success"])
    del m["configs"]
    m["reached_goal_rate"] = float(np.mean(out["reached_goal"]))
    m["drone_collisions"] = int(np.sum(out["drone_collisions"]))
    m["obstacle_collisions"] = int(np.sum(out["obstacle_collisions"]))
    # The reference's count: a drone-drone contact once per pair (`_reference_collisions`).
    m["reference_total_collisions"] = int(np.sum(out["reference_collisions"]))
    # The reference's success: the goal reached at some time (5-step mean), no collision.
    m["success_ever_rate"] = float(np.mean(out["success_ever"]))
    m["reached_ever_rate"] = float(np.mean(out["reached_ever"]))
    m["mean_final_distance"] = float(np.mean(out["final_distance"]))
    m["nonfinite_actions"] = int(np.sum(out["nonfinite_actions"]))
    return m


def _by_scenario(base: dict[str, np.ndarray], edited: dict[str, np.ndarray]) -> dict:
    """The paper's metrics and the collision kinds (drone-drone, drone-column) per scenario,
    base and edited: where LAE works and where it does not."""
    out = {}
    for sid, name in enumerate(SCENARIOS):
        rows = base["scenario"] == sid
        if not rows.any():
            continue
        entry = {"configs": int(rows.sum())}
        for mode, o in (("base", base), ("edited", edited)):
            m = stats.paper_metrics(o["collisions"][rows], o["success"][rows])
            entry[mode] = {"total_collisions": m["total_collisions"],
                           "drone_collisions": int(o["drone_collisions"][rows].sum()),
                           "obstacle_collisions": int(o["obstacle_collisions"][rows].sum()),
                           "zero_collision_trajectories": m["zero_collision_trajectories"],
                           "success_rate": m["success_rate"]}
        b = entry["base"]["total_collisions"]
        entry["collision_reduction_pct"] = (
            None if b == 0 else 100.0 * (b - entry["edited"]["total_collisions"]) / b)
        out[name] = entry
    return out


def _edit_block(out: dict[str, np.ndarray], steps: int) -> dict:
    per_drone = out["edited_steps"] / steps
    return {"edit_rate": float(np.mean(out["edited_steps"]) / steps),
            "flagged_rate": float(np.mean(out["flagged_steps"]) / steps),
            "drones_edited_fraction": float(np.mean(out["edited_steps"] > 0)),
            "configs_edited_fraction": float(np.mean(out["edited_steps"].sum(1) > 0)),
            "per_drone_edit_fraction_max": float(per_drone.max()),
            # drone-steps with a non-finite observation or action: fallback action written
            "fallback_steps": int(np.sum(out["fallback_steps"]))}


def _trigger_by_base_outcome(base: dict, edited: dict, steps: int) -> dict:
    """How often the trigger fires, in the edited run, on the drones that are safe in the base
    run (no counted collision: every step of theirs is a safe step by the collection's label)
    and on those that collide: the paper's "rarely activates on safe trajectories", and 1 -
    the flagged rate on safe drones as the paper's accuracy on safe trajectories."""
    safe = base["collisions"] == 0
    out = {}
    for name, rows in (("safe", safe), ("colliding", ~safe)):
        f, e = edited["flagged_steps"][rows], edited["edited_steps"][rows]
        out[f"{name}_drones"] = int(rows.sum())
        out[f"{name}_flagged_rate"] = float(f.mean() / steps) if f.size else None
        out[f"{name}_edit_rate"] = float(e.mean() / steps) if e.size else None
        out[f"{name}_ever_flagged_fraction"] = float(np.mean(f > 0)) if f.size else None
    return out


def _first_edits(base: dict, edited: dict) -> dict:
    """When LAE first edits each drone that collides in the base run, against that collision:
    lead = first base collision step - first edit step (> 0: edited before it), and what the
    drone saw at its first edit (`act_fns.FIRST_EDIT_OBS`), split by whether it still collides
    with LAE (was the collision left one the policy had no time or room to avoid?); and how
    many of the collisions left with LAE came while the drone was being edited
    (`_collisions_under_edit`: the edit was there and did not prevent it)."""
    t_c, t_e = base["first_collision_step"], edited["first_edit_step"]
    hit = t_c >= 0
    before = hit & (t_e >= 0) & (t_e <= t_c)
    still = edited["collisions"] > 0
    lead = (t_c - t_e)[before]
    q = lambda a: ({"p10": float(np.percentile(a, 10)), "p25": float(np.percentile(a, 25)),
                    "median": float(np.median(a)), "p75": float(np.percentile(a, 75))}
                   if a.size else None)
    out = {"edited_collisions": int(edited["collisions"].sum()),
           "edited_collisions_under_edit": int(edited["collisions_under_edit"].sum()),
           "base_colliding_drones": int(hit.sum()),
           "edited_before_first_collision": int(before.sum()),
           "never_edited_before_first_collision": int((hit & ~before).sum()),
           "lead_steps": q(lead),
           "lead_steps_still_colliding": q((t_c - t_e)[before & still]),
           "lead_steps_avoided": q((t_c - t_e)[before & ~still])}
    obs = edited["first_edit_obs"]
    for i, name in enumerate(act_fns.FIRST_EDIT_OBS):
        out[f"{name}_at_first_edit"] = {"still_colliding": q(obs[before & still][:, i]),
                                        "avoided": q(obs[before & ~still][:, i])}
    return out


def _compare(base: dict, edited: dict, expected_base_collisions=None) -> dict:
    """Paired test plus the consistency checks of one base/edited pair of runs."""
    b = stats.config_collisions(base["collisions"])
    e = stats.config_collisions(edited["collisions"])
    out = stats.paired_collision_test(b, e)
    total = int(b.sum())
    out["collision_reduction_pct"] = (100.0 * (total - int(e.sum())) / total) if total else None
    # The same reduction with a paired bootstrap CI over configurations (None without a base
    # collision).
    out["collision_reduction_ci95"] = stats.reduction_ci(b, e)["ci95"]
    rb, re_ = int(base["reference_collisions"].sum()), int(edited["reference_collisions"].sum())
    out["reference_collision_reduction_pct"] = 100.0 * (rb - re_) / rb if rb else None
    # Drones the edit hurt: clean in the base run, colliding with LAE.
    clean_hit = (base["collisions"] == 0) & (edited["collisions"] > 0)
    out["clean_drones_colliding_edited"] = int(clean_hit.sum())
    out["collisions_of_clean_drones_edited"] = int(edited["collisions"][clean_hit].sum())
    never_flagged = edited["flagged_steps"].sum(1) == 0
    never_edited = edited["edited_steps"].sum(1) == 0
    same = (_bitwise_equal_rows(base["final_pos"], edited["final_pos"])
            & _bitwise_equal_rows(base["final_vel"], edited["final_vel"])
            & np.all(base["collisions"] == edited["collisions"], axis=1))
    out["never_flagged_configs"] = int(never_flagged.sum())
    out["never_edited_configs"] = int(never_edited.sum())
    out["never_edited_identical"] = bool(np.all(same[never_edited]))
    if not out["never_edited_identical"]:
        print(f"lae evaluate: WARNING: {int(np.sum(never_edited & ~same))} configurations that "
              "LAE never edited differ from the base run (a nondeterminism bug)", file=sys.stderr)
    if expected_base_collisions is not None:
        exp = np.asarray(expected_base_collisions, np.int64)
        differ = int(np.sum(exp != b)) if exp.shape == b.shape else int(b.size)
        out["base_matches_selection"] = differ == 0
        out["base_configs_differing_from_selection"] = differ
    return out


def selection_warning(stats_block: dict, selection_numerics: dict | None = None) -> str | None:
    """The warning to print when the base replay does not give the per-configuration
    collisions recorded at selection, naming how many differ and the likely cause; None if
    they all match (or nothing was recorded)."""
    if stats_block.get("base_matches_selection", True):
        return None
    n = stats_block.get("base_configs_differing_from_selection", "some")
    now = numerics.info()
    if not now["portable"]:
        why = ("this process does not run the portable numerics (LAE_NUMERICS=native, or an "
               "XLA_FLAGS entry overrides them), so results depend on this CPU")
    elif not (selection_numerics or {}).get("portable", False):
        why = ("the configurations were selected without the portable numerics (envs.numerics), "
               "on a CPU of their own; reselect them (`lae select-configs`) for figures that every "
               "x86-64 CPU reproduces")
    else:
        why = ("the selection was made with another EnvConfig, policy or package versions, or "
               "on a CPU without AVX2 and FMA")
    return (f"WARNING: {n} of {stats_block.get('n', '?')} configurations give another base "
            f"collision count than was recorded when they were selected: {why}. The results "
            "shown are this machine's, not the recorded ones.")


def evaluate_lae(actor_params, editor_params: dict, editor_cfg: lae_editor.EditorConfig,
                 env_cfg: EnvConfig, seeds, *, steps: int | None = None,
                 batch: int = DEFAULT_BATCH, mesh=None, stochastic_runs: int = 0,
                 noise_seed_start: int = 0, expected_base_collisions=None,
                 progress: bool = True, probe: Probe | None = None,
                 base_run: tuple[dict, dict] | None = None, net=None,
                 behaviour=None) -> EvaluationReport:
    """Replay configurations `seeds` (B,) of LAE_EVAL (or LAE_VALIDATION) with and without
    LAE, deterministic. `probe`: LAE with that probe of its editing step (`Probe`) in the
    edited run. `base_run`: the (outputs, timing) of `run_worlds` for the base policy on
    these seeds and steps, when the caller already has them (a sweep compares many editors
    with one base run); otherwise it is run here. `net`: the policy network (a Flax module;
    default the shipped one). `behaviour` (`lae_jax.behaviours`, other than collisions): the
    report's `behaviour` block counts it, base and edited, with paired CIs.

    Returns an `EvaluationReport` (its fields say what each block holds).
    """
    seeds = check_eval_seeds(seeds)
    check_editor(editor_params, editor_cfg)
    if probe is not None and stochastic_runs:
        raise ValueError("evaluate_lae: a probe runs in the deterministic setting only "
                         "(stochastic_runs must be 0)")
    det = dataclasses.replace(env_cfg, stochastic=False)
    steps = det.episode_steps if steps is None else int(steps)
    mesh = sharding.world_mesh() if mesh is None else mesh
    kw = {"steps": steps, "batch": batch, "mesh": mesh, "progress": progress, "net": net,
          "behaviour": behaviour}
    if base_run is None:
        base_run = run_worlds(actor_params, None, None, det, seeds, desc="base",
                              base_site=editor_cfg, **kw)
    base, tb = base_run
    if base["collisions"].shape != (seeds.size, det.n_drones):
        raise ValueError(f"base_run: outputs for {base['collisions'].shape[0]} worlds, "
                         f"expected {seeds.size}")
    edited, te = run_worlds(actor_params, editor_params, editor_cfg, det, seeds,
                            desc="LAE" if probe is None else "LAE (probe)", probe=probe, **kw)
    per_config = {
        "seeds": seeds, "base_collisions": stats.config_collisions(base["collisions"]),
        "edited_collisions": stats.config_collisions(edited["collisions"]),
        "flagged_steps": edited["flagged_steps"].sum(1),
        "edited_steps": edited["edited_steps"].sum(1),
        "base_reference_collisions": base["reference_collisions"],
        "edited_reference_collisions": edited["reference_collisions"]}
    per_drone = {
        "base_collisions": base["collisions"], "edited_collisions": edited["collisions"],
        "base_success": base["success"], "edited_success": edited["success"],
        "edit_fraction": edited["edited_steps"] / steps,
        "flagged_fraction": edited["flagged_steps"] / steps,
        "base_final_pos": base["final_pos"], "edited_final_pos": edited["final_pos"],
        "base_first_collision_step": base["first_collision_step"],
        "first_edit_step": edited["first_edit_step"]}
    timing = {"seconds_base": tb["run_s"], "seconds_edited": te["run_s"],
              "compile_s": tb["compile_s"] + te["compile_s"],
              "edit_overhead_ratio": te["run_s"] / tb["run_s"], "chunk_size": tb["chunk_size"]}
    stochastic = None
    if stochastic_runs:
        stochastic = evaluate_stochastic(
            actor_params, editor_params, editor_cfg, env_cfg, seeds, runs=stochastic_runs,
            noise_seed_start=noise_seed_start, **kw)
    return EvaluationReport(
        configs=int(seeds.size), steps=steps, n_drones=det.n_drones, devices=tb["devices"],
        base=_block(base), edited={**_block(edited), **_edit_block(edited, steps)},
        stats={**_compare(base, edited, expected_base_collisions),
               "trigger": _trigger_by_base_outcome(base, edited, steps)},
        numerics=numerics.info(),
        by_scenario=_by_scenario(base, edited), first_edits=_first_edits(base, edited),
        timing=timing, per_config=per_config,
        per_drone=per_drone, stochastic=stochastic,
        probe=None if probe is None else probe.to_dict(),
        behaviour=None if behaviours.is_collision(behaviour) else
        behaviour_block(behaviour, base, edited, steps, det))


METRICS = ("total_collisions", "zero_collision_trajectories", "success_rate")


@dataclasses.dataclass
class EvaluationReport:
    """What `evaluate_lae` returns. `to_json()` is what `lae evaluate --json` prints (every
    field but the arrays; `arrays=True` adds `per_config` as lists)."""

    configs: int  # B
    steps: int
    n_drones: int  # N
    devices: int
    base: dict  # `lae_jax.stats.paper_metrics` of the base run (success: at the end), plus
    #             reached_goal_rate, success_ever_rate and reached_ever_rate (the reference's:
    #             reached at some time), mean_final_distance, nonfinite_actions,
    #             drone_collisions, obstacle_collisions and reference_total_collisions (the
    #             reference's count: drone-drone once per pair, `_reference_collisions`)
    edited: dict  # the same with LAE, plus edit_rate, flagged_rate, drones_edited_fraction,
    #               configs_edited_fraction, per_drone_edit_fraction_max,
    #               fallback_steps (non-finite observation or action)
    stats: dict  # `stats.paired_collision_test` of per-config collisions base - edited, plus
    #              collision_reduction_pct (reference_collision_reduction_pct: the same by
    #              the reference's count), collision_reduction_ci95 (its paired bootstrap
    #              CI over configurations, `stats.reduction_ci`), clean_drones_colliding_edited and
    #              collisions_of_clean_drones_edited (drones without a base collision that
    #              collide with LAE), never_flagged_configs, never_edited_configs,
    #              never_edited_identical and, given expected collisions, base_matches_selection
    #              and base_configs_differing_from_selection; trigger: the flagged and
    #              edit rates on drones safe and colliding in the base run
    #              (`_trigger_by_base_outcome`)
    numerics: dict  # `envs.numerics.info()`
    by_scenario: dict  # per scenario name: configs, base/edited {total, drone and obstacle
    #                    collisions, zero_collision_trajectories, success_rate},
    #                    collision_reduction_pct
    timing: dict  # seconds_base, seconds_edited, compile_s, edit_overhead_ratio, chunk_size
    first_edits: dict  # `_first_edits`: lead of each base-colliding drone's first edit before
    #                    its first base collision (steps; quantiles), and its speed, neighbour
    #                    and column distance at that edit, avoided vs still colliding
    per_config: dict[str, np.ndarray]  # (B,): seeds, base_collisions, edited_collisions,
    #                                    flagged_steps, edited_steps,
    #                                    base/edited_reference_collisions
    per_drone: dict[str, np.ndarray]  # (B, N): base/edited_collisions, base/edited_success,
    #                                   edit_fraction, flagged_fraction,
    #                                   base_first_collision_step, first_edit_step (-1: none);
    #                                   (B, N, 3): base_final_pos, edited_final_pos
    stochastic: dict | None = None  # `evaluate_stochastic`, with stochastic_runs >= 1
    probe: dict | None = None  # `Probe.to_dict()` of a probed edited run
    behaviour: dict | None = None  # `behaviour_block`, for a behaviour other than collisions

    def to_json(self, arrays: bool = False) -> dict:
        out = {k: getattr(self, k) for k in ("configs", "steps", "n_drones", "devices", "base",
                                              "edited", "stats", "by_scenario", "first_edits",
                                              "numerics", "timing")}
        if self.stochastic is not None:
            out["stochastic"] = self.stochastic
        if self.probe is not None:
            out["probe"] = self.probe
        if self.behaviour is not None:
            out["behaviour"] = self.behaviour
        if arrays:
            out["per_config"] = {k: np.asarray(v).tolist() for k, v in self.per_config.items()}
        return out




def evaluate_stochastic(actor_params, editor_params: dict, editor_cfg: lae_editor.EditorConfig,
                        env_cfg: EnvConfig, seeds, *, runs: int, noise_seed_start: int = 0,
                        steps: int | None = None, batch: int = DEFAULT_BATCH, mesh=None,
                        progress: bool = True, net=None, behaviour=None) -> dict:
    """The paper's Fig. 4: the same configurations with motor and sensor noise on, for noise
    seeds noise_seed_start .. + runs - 1 (only the noise changes, not the worlds). Returns
    {'runs': K, 'noise_seeds', 'base': {metric: `stats.mean_ci`}, 'edited': {...},
    'mean_reduction': mean_ci, 'edit_rate': mean_ci, 'per_run': [K blocks]}."""
    if runs < 1:
        raise ValueError(f"stochastic runs: must be >= 1, got {runs}")
    seeds = check_eval_seeds(seeds)
    check_editor(editor_params, editor_cfg)
    noisy = dataclasses.replace(env_cfg, stochastic=True)
    steps = noisy.episode_steps if steps is None else int(steps)
    kw = {"steps": steps, "batch": batch, "mesh": mesh, "progress": progress, "net": net}
    del behaviour  # counted in the deterministic setting only
    per_run = []
    for k in range(runs):
        ns = noise_seed_start + k
        base, _ = run_worlds(actor_params, None, None, noisy, seeds, noise_seed=ns,
                             desc=f"base, noise {ns}", base_site=editor_cfg, **kw)
        edited, _ = run_worlds(actor_params, editor_params, editor_cfg, noisy, seeds,
                               noise_seed=ns, desc=f"LAE, noise {ns}", **kw)
        test = stats.paired_collision_test(stats.config_collisions(base["collisions"]),
                                           stats.config_collisions(edited["collisions"]))
        per_run.append({"noise_seed": ns, "base": _block(base),
                        "edited": {**_block(edited), **_edit_block(edited, steps)},
                        "mean_reduction": test["mean_reduction"], "p_text": test["p_text"]})
    pick = lambda mode, m: [r[mode][m] for r in per_run]
    return {"runs": runs, "noise_seeds": [r["noise_seed"] for r in per_run],
            "base": {m: stats.mean_ci(pick("base", m)) for m in METRICS},
            "edited": {m: stats.mean_ci(pick("edited", m)) for m in METRICS},
            "mean_reduction": stats.mean_ci([r["mean_reduction"] for r in per_run]),
            "edit_rate": stats.mean_ci(pick("edited", "edit_rate")),
            "per_run": per_run}


def behaviour_block(behaviour, base: dict, edited: dict, steps: int, env_cfg: EnvConfig
                    ) -> dict:
    """The behaviour's counts base vs edited, per configuration summed over its drones: the
    drone-steps in it after the grace period ('steps'; its rate: per counted drone-step) and
    its onsets ('onsets'), with the paired t-test (`stats.paired_collision_test`: mean
    reduction per configuration and its 95% CI) and the reduction with a paired bootstrap CI
    (`stats.reduction_ci`); configurations with none of it, base and edited."""
    counted = max(int(np.sum(env_cfg.counted(np.arange(steps)))), 1) * base["collisions"].shape[1]
    out = {**behaviours.describe(behaviour), "counted_drone_steps_per_config": counted}
    for key in ("steps", "onsets"):
        b = stats.config_collisions(base[f"behaviour_{key}"])
        e = stats.config_collisions(edited[f"behaviour_{key}"])
        out[key] = {"base": int(b.sum()), "edited": int(e.sum()),
                    "base_rate": float(b.sum() / (counted * b.size)),
                    "edited_rate": float(e.sum() / (counted * e.size)),
                    "configs_without_base": int(np.sum(b == 0)),
                    "configs_without_edited": int(np.sum(e == 0)),
                    "reduction": stats.reduction_ci(b, e),
                    "paired": stats.paired_collision_test(b, e) if b.size >= 2 else None}
    # beside it, on the same configurations: collisions and success (they must not get worse)
    bc, ec = (stats.config_collisions(o["collisions"]) for o in (base, edited))
    out["collisions"] = {"base": int(bc.sum()), "edited": int(ec.sum()),
                         "reduction": stats.reduction_ci(bc, ec),
                         "paired": stats.paired_collision_test(bc, ec) if bc.size >= 2
                         else None}
    bs, es = (stats.config_collisions(o["success"]) for o in (base, edited))
    out["success"] = {"base_rate": float(np.mean(base["success"])),
                      "edited_rate": float(np.mean(edited["success"])),
                      # mean_reduction < 0: more drones succeed with LAE
                      "paired": stats.paired_collision_test(bs, es) if bs.size >= 2 else None}
    return out
