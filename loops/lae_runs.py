"""The base and the LAE runs of a batch of evaluation configurations, one jitted program per
mode (`run_worlds`), and the protocol of a probe of the editing step run in the edited run's
place (`Probe`).

Both run in chunks of `batch` worlds, each chunk one jitted `lax.scan` over the episode,
sharded over every device JAX sees (`loops.sharding`). The last chunk is padded with copies
of its last seed so there is exactly one compilation per mode; padded worlds are dropped.

Determinism: a world's result depends only on its seed, the noise seed and the parameters,
not on the chunk it ran in or on the device count (tests/loops/test_sharding.py).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from envs import EnvConfig, Randomised, safety
from envs.runner import rollout
from envs.safety import CBFConfig
from lae_jax import act_fns, behaviours
from lae_jax import editor as lae_editor
from lae_jax.policy import Actor, PolicyConfig
from loops import batch_run, sharding, trace_metrics

DEFAULT_BATCH = 512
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


@dataclasses.dataclass(frozen=True)
class _Run:
    """One mode's flight of a chunk of worlds (`loops.batch_run.run_seeds`' `fly`):
    (actor, editor params, noise seed (), worlds (B,)) -> dict of per-world outputs:
    the per-drone metrics (B, N), flagged_steps / edited_steps / fallback_steps (B, N) int32
    (the last: steps with a non-finite observation or action), the final pos / vel (B, N, 3)
    and the scenario id (B,); the base run adds first_collision_step (B, N) (the first
    counted collision, -1 if none), an edited run first_edit_step (B, N) (-1 if none) and
    first_edit_obs (B, N, 4) (`lae_jax.act_fns.FIRST_EDIT_OBS`) and collisions_under_edit
    (B, N) (`loops.trace_metrics.collisions_under_edit`); both reference_collisions (B,)
    (`loops.trace_metrics.reference_collisions`). `editor_cfg` None: the base
    policy. `probe` (with an editor): LAE with that probe of the editing step (`Probe`),
    after a recorded base run of the same worlds when the probe needs one. `net`: the
    policy network (default the shipped one); `base_site`: for another network's base run,
    the editor config whose site it reads (`_base_act_fn`). `behaviour` (not collisions):
    also its counted steps and onsets per drone (`lae_jax.behaviours.counted`)."""

    env_cfg: EnvConfig
    editor_cfg: lae_editor.EditorConfig | None
    steps: int
    probe: Probe | None = None
    net: Any = None
    behaviour: Any = None
    base_site: lae_editor.EditorConfig | None = None
    safety_filter: CBFConfig | None = None

    def __post_init__(self) -> None:
        if self.probe is not None and not (self.net is None or isinstance(self.net, Actor)):
            raise ValueError("probes of the editing step run on the shipped network only")
        if self.probe is not None and self.safety_filter is not None:
            raise ValueError("a probe of the editing step runs without the safety filter")

    def _fly(self, act, carry, worlds, steps):
        """`rollout` with the safety filter behind `act` when there is one; returns the
        result with the act_fn's own carry and the filter's counts (none without it)."""
        if self.safety_filter is None:
            return rollout(self.env_cfg, act, carry, worlds, steps, record=True), {}
        fn = safety.filtered(self.env_cfg, self.safety_filter, act)
        fc = safety.filter_carry(carry, (worlds.obs.shape[0], self.env_cfg.n_drones))
        res = rollout(self.env_cfg, fn, fc, worlds, steps, record=True)
        return (res.replace(carry=res.carry.inner),
                {"filter_steps": res.carry.steps, "filter_shift": res.carry.shift})

    def __call__(self, actor, eparams, noise, worlds):
        env_cfg, editor_cfg, steps, probe, net = (self.env_cfg, self.editor_cfg, self.steps,
                                                  self.probe, self.net)
        zeros = jnp.zeros((worlds.obs.shape[0], env_cfg.n_drones), jnp.int32)
        extra = {}
        if editor_cfg is None:
            res, filt = self._fly(_base_act_fn(net, self.base_site), actor, worlds, steps)
            flagged = edited = fallback = zeros
            extra["first_collision_step"] = trace_metrics.first_counted_collision(env_cfg,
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
                res, filt = self._fly(act, carry, worlds, steps)
                ec = res.carry[0]
            else:
                carry = act_fns.edited_carry(actor, eparams, editor_cfg, zeros.shape)
                res, filt = self._fly(act_fns.edited(editor_cfg, ("edited",), net), carry,
                                      worlds, steps)
                ec = res.carry
            flagged, edited, fallback = ec.flagged_steps, ec.edited_steps, ec.fallback_steps
            extra.update(first_edit_step=ec.first_edit_step, first_edit_obs=ec.first_edit_obs,
                         collisions_under_edit=trace_metrics.collisions_under_edit(
                             env_cfg, res.trace["events"], res.trace["extras"]["edited"]))
        w = res.state.pipeline_state
        extra["reference_collisions"] = trace_metrics.reference_collisions(env_cfg,
                                                                           res.trace["events"])
        out = {k: res.metrics[k] for k in _PER_DRONE[:-2]}
        out.update(flagged_steps=flagged, edited_steps=edited, fallback_steps=fallback,
                   final_pos=w.pos, final_vel=w.vel, scenario=w.scenario, **extra, **filt,
                   **_behaviour_counts(self.behaviour, env_cfg, res.trace))
        return out


def run_worlds(actor_params, editor_params, editor_cfg: lae_editor.EditorConfig | None,
               env_cfg: EnvConfig, seeds, *, noise_seed: int = 0, steps: int | None = None,
               batch: int = DEFAULT_BATCH, mesh=None, progress: bool = True,
               desc: str = "worlds", probe: Probe | None = None, net=None, behaviour=None,
               base_site: lae_editor.EditorConfig | None = None, consume=None,
               randomised: Randomised | None = None,
               safety_filter: CBFConfig | None = None) -> tuple[Any, dict[str, float]]:
    """Run every world of `seeds` (B,) for `steps` (default: the episode) with the base policy
    (`editor_cfg` None) or with LAE. Returns (outputs, timing): outputs as `_Run` with leading
    axis B on the host (or, with `consume`, what it returned per chunk), timing as
    `loops.batch_run.run_seeds`. `net`: the policy network (a Flax module; default the
    shipped one); `base_site`: for another network's base run, the editor config whose site it
    reads; `behaviour`: a behaviour other than collisions to count (`lae_jax.behaviours`);
    `randomised`: each world flies its own randomised vehicle (`envs.Randomised`);
    `safety_filter`: the control-barrier filter (`envs.safety`) behind the policy or LAE, its
    interventions counted per drone (filter_steps, filter_shift: the sum of its changes of the
    commanded acceleration, m/s^2)."""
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
    fly = _Run(env_cfg, editor_cfg, steps, probe, net,
               None if behaviours.is_collision(behaviour) else behaviour, base_site,
               safety_filter)
    eparams = {} if editor_cfg is None else editor_params
    noise = np.asarray(noise_seed, np.uint32)
    return batch_run.run_seeds(fly, (actor_params, eparams, noise), env_cfg, seeds,
                               noise_seed=noise, batch=batch, mesh=mesh, progress=progress,
                               desc=desc, consume=consume, randomised=randomised)
