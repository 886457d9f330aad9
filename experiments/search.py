"""Searches at the edited drone-steps: what any edit, or any intervention, could avoid. A
probe of `lae evaluate`, never shipped:

    lae evaluate --configs VAL.json --probe.search edit   --probe.search_steps 30
    lae evaluate --configs VAL.json --probe.search action --probe.search_steps 30

At every step the search flies each candidate `search_steps` ahead from the true world (the
simulator is deterministic, so the world in the rollout is the future's start), and each drone
takes the candidate under which its smallest clearance over that lookahead (`clearance`: the
distance to the nearest neighbour's arm or column surface, <= 0 in contact;
`loops.outcomes`, which flies the outcome-trained editor's samples the same way) is largest; ties go
to the first candidate, the shipped step. Receding horizon: only the chosen candidate's first
action is flown, and the next step searches again. A candidate changes only the drones the
trigger edits at that step; every other drone flies the shipped LAE step (inside the lookahead
too), so a drone never edited is bitwise the plain evaluation's unless a neighbour moved.

- `edit`: the LCWM's edit at gains `EDIT_GAINS` (1: the shipped edit, 0: no edit, 2, 4), each
  held for the lookahead: what any edit along the LCWM's direction at this site and trigger finds.
- `rich`: a finer bound of the same kind: the gains `RICH_GAINS` on the whole site, and the
  edit of one token alone (`TOKEN_GAINS`: the neighbour token Z1[10:20] or the obstacle token
  Z1[20:30] at gain 4, the other token left as the policy made it); z1_partial only.
- `gains`: rich's gains on the whole site alone, without the token candidates: what the finer
  gains buy, apart from the tokens.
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

from envs.config import EnvConfig
from envs.observation import OBS_LAYOUT
from lae_jax import act_fns, gain_editor
from lae_jax import editor as lae_editor
from loops.outcomes import clearance, flown_ahead, with_gain

__all__ = ["ESCAPES", "EDIT_GAINS", "RICH_GAINS", "TOKEN_GAINS", "candidates", "clearance",
           "escape_obs", "search_act_fn"]

EDIT_GAINS = gain_editor.GAINS  # the gains the outcome-trained editor chooses among
RICH_GAINS = (1.0, 0.0, 0.5, 2.0, 3.0, 4.0, 6.0)  # `rich`: on the whole edited slice
TOKEN_GAINS = (4.0,)  # `rich`: on one token of z1_partial alone, each token
TOKEN = 10  # z1_partial's tokens: Z1[10:20] the neighbours', Z1[20:30] the obstacles'
ESCAPES = ("lae", "brake", "climb", "left", "right")
_GOAL = OBS_LAYOUT["rel_goal"]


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


def candidates(kind: str) -> tuple[jax.Array, jax.Array]:
    """The candidates of a search: (gains (K, W) float32, escapes (K,) int32), the first the
    shipped step; a candidate's gain multiplies the edit of each latent of the edited slice (W
    = 1: the same for all; `rich`: W = 2 TOKEN, per token)."""
    whole_slice = {"edit": EDIT_GAINS, "gains": RICH_GAINS}.get(kind)
    if whole_slice is not None:
        return (jnp.asarray(whole_slice, jnp.float32)[:, None],
                jnp.zeros(len(whole_slice), jnp.int32))
    if kind == "action":
        return (jnp.ones((len(ESCAPES), 1), jnp.float32),
                jnp.arange(len(ESCAPES), dtype=jnp.int32))
    if kind == "rich":
        whole = [[g] * (2 * TOKEN) for g in RICH_GAINS]
        alone = [[g] * TOKEN + [0.0] * TOKEN for g in TOKEN_GAINS]   # the neighbour token
        alone += [[0.0] * TOKEN + [g] * TOKEN for g in TOKEN_GAINS]  # the obstacle token
        gains = jnp.asarray(whole + alone, jnp.float32)
        return gains, jnp.zeros(len(gains), jnp.int32)
    raise ValueError(f"search: expected 'edit', 'gains', 'rich' or 'action', got {kind!r}")


def search_act_fn(env_cfg: EnvConfig, editor_cfg: lae_editor.EditorConfig, kind: str,
                  steps: int, inner_act, extras=False):
    """The searched act_fn over the carry (`act_fns.EditedCarry`, probe inputs): it reads the
    world (`sees_world`). `inner_act`: the probe's unsearched act_fn (carry, obs) -> (carry,
    actions, extras) with the extras ("edited",)."""
    gains, escapes = candidates(kind)
    if kind == "rich" and editor_cfg.site != "z1_partial":
        raise ValueError(f"search 'rich': edits z1_partial's two tokens, not {editor_cfg.site!r}")

    def step(carry, obs, gain, escape, mask):
        """One LAE step with the drones in `mask` told escape `escape` (per drone, (B, N)) and
        every edit at `gain` (per drone and latent, (B, N, W))."""
        (inner, rest) = carry
        inner = inner.replace(editor=with_gain(inner.editor, gain))
        seen = jnp.where(mask[..., None], escape_obs(obs, escape), obs)
        (inner, rest), actions, x = inner_act((inner, rest), seen)
        return (inner.replace(editor=carry[0].editor), rest), actions, x

    def act(carry, world):
        obs = world.obs
        # the drones the trigger edits now (the same under every candidate: the edit comes
        # after the trigger, and the buffer holds the unedited latent)
        _, _, now = inner_act(carry, obs)
        mask = now["edited"] if kind == "action" else jnp.zeros_like(now["edited"])
        shape = mask.shape

        def score(gain, escape):  # one candidate flown ahead: each drone's smallest clearance
            cand = (jnp.broadcast_to(gain, (*shape, gain.shape[-1])), jnp.full(shape, escape),
                    mask)
            return flown_ahead(env_cfg, step, carry, world, cand, steps)

        best = jnp.argmax(jax.vmap(score)(gains, escapes), axis=0)  # (B, N): ties to the first
        carry, actions, x = step(carry, obs, gains[best], escapes[best], mask)
        return carry, actions, act_fns.select_extras(x, extras)

    act.sees_world = True
    return act
