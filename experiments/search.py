"""Searches at the edited drone-steps: what any edit, or any intervention, could avoid (issue 35,
item 1). A probe of `lae evaluate`, never shipped:

    lae evaluate --configs VAL.json --probe.search edit   --probe.search_steps 30
    lae evaluate --configs VAL.json --probe.search action --probe.search_steps 30

At every step the search flies each candidate `search_steps` ahead from the true world (the
simulator is deterministic, so the world in the rollout is the future's start), and each drone
takes the candidate under which its smallest clearance over that lookahead (`clearance`: the
distance to the nearest neighbour's arm or column surface, <= 0 in contact) is largest; ties go
to the first candidate, the shipped step. Receding horizon: only the chosen candidate's first
action is flown, and the next step searches again. A candidate changes only the drones the
trigger edits at that step; every other drone flies the shipped LAE step (inside the lookahead
too), so a drone never edited is bitwise the plain evaluation's unless a neighbour moved.

- `edit`: the LCWM's edit at gains `EDIT_GAINS` (1: the shipped edit, 0: no edit, 2, 4), each
  held for the lookahead: what any edit along the LCWM's direction at this site and trigger finds.
- `action`: the shipped step, or the policy told to go elsewhere (`ESCAPES`: brake, climb, sidestep
  left or right; its goal moved, so the frozen policy flies the escape itself), held for the
  lookahead by the drones edited at the search step: what an intervention at that moment finds.

Each step costs len(candidates) x search_steps LAE steps; the search is a greedy per-drone
choice over candidates flown together (the drones of a world all take candidate k in k's
lookahead), so it is what a search finds, not a proof that nothing better exists.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.collisions import pair_distances
from envs.config import EnvConfig
from envs.observation import OBS_LAYOUT
from envs.runner import batched_step, rollout
from envs.sdf import nearest_axis_sq
from lae_jax import act_fns, strategies
from lae_jax import editor as lae_editor

EDIT_GAINS = (1.0, 0.0, 2.0, 4.0)
ESCAPES = ("lae", "brake", "climb", "left", "right")
_GOAL = OBS_LAYOUT["rel_goal"]


def clearance(config: EnvConfig, pos: jax.Array, obstacles: jax.Array) -> jax.Array:
    """pos (N, 3), obstacles (M, 2) -> (N,): the distance from each drone's arm to the nearest
    neighbour's arm or column surface (<= 0 in contact, +inf alone in an empty room)."""
    arm = config.vehicle.arm
    _, dist = pair_distances(pos)
    d2, _ = nearest_axis_sq(pos[:, :2], obstacles, with_axis=False)
    return jnp.minimum(jnp.min(dist, axis=-1) - 2.0 * arm,
                       jnp.sqrt(d2) - config.obstacle_radius - arm)


def _clearances(config: EnvConfig, pos: jax.Array, obstacles: jax.Array) -> jax.Array:
    """pos (T, B, N, 3), obstacles (B, M, 2) -> (T, B, N)."""
    per_world = jax.vmap(lambda p, o: clearance(config, p, o))
    return jax.vmap(lambda p: per_world(p, obstacles))(pos)


def _goals(obs: jax.Array) -> jax.Array:
    """obs (..., 40) -> (len(ESCAPES), ..., 3): the goal each escape tells the drone."""
    vel = obs[..., OBS_LAYOUT["vel"]]
    zero = jnp.zeros_like(vel[..., 0])
    vx, vy = vel[..., 0], vel[..., 1]
    speed = jnp.sqrt(vx * vx + vy * vy)
    moving = speed > 1e-3
    safe = jnp.where(moving, speed, 1.0)
    # the side of the horizontal velocity (the y axis when the drone hovers)
    px, py = jnp.where(moving, -vy / safe, 0.0), jnp.where(moving, vx / safe, 1.0)
    return jnp.stack([obs[..., _GOAL],                                  # lae: unchanged
                      jnp.zeros_like(vel),                              # brake: here
                      jnp.stack([zero, zero, zero + 1.0], axis=-1),     # climb: 1 m up
                      jnp.stack([px, py, zero], axis=-1),               # left: 1 m aside
                      jnp.stack([-px, -py, zero], axis=-1)])            # right


def escape_obs(obs: jax.Array, escape) -> jax.Array:
    """obs (..., 40) with the goal moved for `escape` (a name of `ESCAPES`, or per drone an
    index into it, (...) int): brake (the goal where the drone is), climb (1 m above it), left /
    right (1 m to the side of its horizontal velocity); "lae" (0) leaves it."""
    if isinstance(escape, str):
        escape = ESCAPES.index(escape)
    goals = _goals(obs)
    idx = jnp.broadcast_to(jnp.asarray(escape, jnp.int32), obs.shape[:-1])
    goal = jnp.take_along_axis(goals, idx[None, ..., None], axis=0)[0]
    return obs.at[..., _GOAL].set(goal)


def _searched(p, history, z):
    """The editor's own strategy's rewrite at gain p["gain"] (per drone, (..., 1)): Z + g
    (target - Z), exactly the target at g = 1."""
    target = strategies.edit(p["strategy"], history, z)
    g = p["gain"]
    return jnp.where(g == 1.0, target, z + g * (target - z))


strategies.register("searched", _searched)


def candidates(kind: str) -> tuple[jax.Array, jax.Array]:
    """The candidates of a search: (gains (K,) float32, escapes (K,) int32), the first the
    shipped step."""
    if kind == "edit":
        return (jnp.asarray(EDIT_GAINS, jnp.float32),
                jnp.zeros(len(EDIT_GAINS), jnp.int32))
    if kind == "action":
        return (jnp.ones(len(ESCAPES), jnp.float32),
                jnp.arange(len(ESCAPES), dtype=jnp.int32))
    raise ValueError(f"search: expected 'edit' or 'action', got {kind!r}")


def _with_gain(editor: dict, gain: jax.Array) -> dict:
    """An editor's params {trigger, strategy} with the strategy at `gain` (the plug-in above)."""
    name = strategies.name_of(editor)
    out = {k: v for k, v in editor.items() if k != name}
    out["searched"] = {"strategy": {name: editor[name]}, "gain": gain}
    return out


def search_act_fn(env_cfg: EnvConfig, editor_cfg: lae_editor.EditorConfig, kind: str,
                  steps: int, inner_act, extras=False):
    """The searched act_fn over the carry (`act_fns.EditedCarry`, probe inputs): it reads the
    world (`sees_world`). `inner_act`: the probe's unsearched act_fn (carry, obs) -> (carry,
    actions, extras) with the extras ("edited",)."""
    gains, escapes = candidates(kind)

    def step(carry, obs, gain, escape, mask):
        """One LAE step with the drones in `mask` told escape `escape` and every edit at `gain`
        (both per drone, (B, N))."""
        (inner, rest) = carry
        inner = inner._replace(editor=_with_gain(inner.editor, gain[..., None]))
        seen = jnp.where(mask[..., None], escape_obs(obs, escape), obs)
        (inner, rest), actions, x = inner_act((inner, rest), seen)
        return (inner._replace(editor=carry[0].editor), rest), actions, x

    def held(c, obs):
        carry, cand = c
        carry, actions, x = step(carry, obs, *cand)
        return (carry, cand), actions, x

    def act(carry, world):
        obs = world.obs
        obstacles = world.pipeline_state.obstacles
        # the drones the trigger edits now (the same under every candidate: the edit comes
        # after the trigger, and the buffer holds the unedited latent)
        _, _, now = inner_act(carry, obs)
        mask = now["edited"] if kind == "action" else jnp.zeros_like(now["edited"])
        shape = mask.shape

        def score(gain, escape):  # one candidate flown ahead: each drone's smallest clearance
            cand = (jnp.full(shape, gain), jnp.full(shape, escape), mask)
            c1, actions, _ = step(carry, obs, *cand)
            first = batched_step(env_cfg, world, actions)
            pos = first.pipeline_state.pos[None]
            if steps > 1:
                ahead = rollout(env_cfg, held, (c1, cand), first, steps - 1, record=True)
                pos = jnp.concatenate([pos, ahead.trace["pos"]], axis=0)
            return jnp.min(_clearances(env_cfg, pos, obstacles), axis=0)

        best = jnp.argmax(jax.vmap(score)(gains, escapes), axis=0)  # (B, N): ties to the first
        carry, actions, x = step(carry, obs, gains[best], escapes[best], mask)
        return carry, actions, act_fns.select_extras(x, extras)

    act.sees_world = True
    return act
