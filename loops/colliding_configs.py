"""Selection of the evaluation configurations (paper Sec. V-A).

    seeds = select_configs(actor, env_cfg, seed_start=LAE_EVAL[0], count=2600)

A configuration is a seed of `lae_jax.seeds.LAE_EVAL` together with an `EnvConfig`; selection
and evaluation draw from that range only. Selection scans seeds upwards from `seed_start` and
keeps, in seed order, the first `count` in which the deterministic base policy collides at
least once (`loops.lae_runs` flies them). `selection_warning` says when a replay does not give
the collisions recorded at selection.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
from tqdm.auto import tqdm

from envs import ConfigError, EnvConfig, numerics
from lae_jax import behaviours, stats
from lae_jax import editor as lae_editor
from lae_jax.seeds import LAE_EVAL, replay_range
from loops.lae_runs import DEFAULT_BATCH, run_worlds

DEFAULT_COUNT = 2600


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


class TooFewConfigs(ConfigError):
    """`select` ran out of seeds (its `max_scan`, or the seed range: `range_ended`) before it
    found `count` configurations: the policy shows the behaviour more rarely than asked for."""

    def __init__(self, message: str, range_ended: bool):
        super().__init__(message)
        self.range_ended = range_ended


def select(actor_params, env_cfg: EnvConfig, seed_start: int = LAE_EVAL[0],
           count: int = DEFAULT_COUNT, *, batch: int = DEFAULT_BATCH, mesh=None,
           max_scan: int | None = None, progress: bool = True, net=None, behaviour=None,
           base_site: lae_editor.EditorConfig | None = None) -> Selection:
    """Scan seeds seed_start, seed_start + 1, ... of LAE_EVAL (or of LAE_VALIDATION, where
    the editor's choices are made) with the deterministic base policy; keep the first `count`
    whose configuration has >= 1 collision (or, with a `behaviour` other than collisions, >= 1
    counted step of it). Raises if the range (or `max_scan` seeds, default 200 x count) runs
    out first (`TooFewConfigs`). `net`, `base_site`: as `run_worlds`."""
    if count < 1:
        raise ValueError(f"count: must be >= 1, got {count}")
    _lo, hi = replay_range(seed_start)
    env_cfg = dataclasses.replace(env_cfg, stochastic=False)
    max_scan = 200 * count if max_scan is None else int(max_scan)
    stop = min(hi, seed_start + max_scan)
    behaviour = None if behaviours.is_collision(behaviour) else behaviour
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

        run_worlds(actor_params, None, None, env_cfg,
                   np.arange(seed_start, stop, dtype=np.int64), batch=batch, mesh=mesh,
                   progress=False, net=net, behaviour=behaviour, base_site=base_site,
                   consume=keep)
    if len(found) < count:
        raise TooFewConfigs(
            f"scanned {stop - seed_start} seeds from {seed_start} and found only "
            f"{len(found)} of {count} configurations in which the base policy {what}",
            range_ended=stop == hi)
    return Selection(tuple(found), tuple(colls), (seed_start, found[-1] + 1))


def select_configs(actor_params, env_cfg: EnvConfig, seed_start: int = LAE_EVAL[0],
                   count: int = DEFAULT_COUNT, **kw) -> list[int]:
    """The seeds of `select` (list of `count` ints)."""
    return list(select(actor_params, env_cfg, seed_start, count, **kw).seeds)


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
