"""The swarm environment: pure `reset` / `step` over `State`, Brax-shaped.

    env = QuadSwarmEnv(EnvConfig())
    state = jax.jit(env.reset)(seed)            # one world; vmap for a batch of seeds
    state = jax.jit(env.step)(state, actions)   # actions (n_drones, 4) in [-1, 1]

Actions are normalised rotor thrusts: cmd = 0.5 (a + 1) in [0, 1], hover at a ~ 0.0526.
A NaN action component becomes 0 and +-inf becomes +-1 before the clip; the step is counted in
`WorldState.nonfinite_actions` and `metrics["nonfinite_actions"]`, so a bad policy output can
never poison a batch silently.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from envs import reward as _reward
from envs.collisions import Contacts, contacts, draws, respond, with_downwash_draws
from envs.config import ConfigError, EnvConfig
from envs.dynamics import orthonormalise, physics_substep
from envs.observation import observe
from envs.ops import all_last, hash_normal, norm3, step_key, sum_last
from envs.params import EnvParams
from envs.sdf import sdf
from envs.state import COLLISION_KINDS, DRONE, FLOOR, OBSTACLE, State, WorldState
from envs.world import make_world

# The world's random streams, each keyed by (world key, step): `envs.ops.step_key`.
_RESPONSES, _THRUST, _SENSORS = 0, 1, 2


def _obs_key(config: EnvConfig, key: jax.Array, step: jax.Array) -> jax.Array | None:
    return step_key(key, step, _SENSORS) if config.stochastic else None


def reset(config: EnvConfig, seed, noise_seed=0, params: EnvParams | None = None) -> State:
    """State of world `seed` at t = 0, flying `params` (one world's; None: the config's)."""
    world = make_world(seed, config, noise_seed, params)
    obs = observe(config, world, _obs_key(config, world.key, world.step))
    n = config.n_drones
    zero = jnp.float32(0.0)
    return State(
        pipeline_state=world,
        obs=obs,
        reward=jnp.zeros((n,), jnp.float32),
        done=zero,
        metrics={**_step_metrics(config, world.events, world.step, jnp.zeros((n,), bool)),
                 **{f"reward/{k}": zero for k in _reward.active_terms(config)}},
        info={},
    )


def sanitise_actions(config: EnvConfig, action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Check the shape (at trace time), replace non-finite values, clip to [-1, 1].
    Returns (action, (N,) bool whether that drone's action had a non-finite component)."""
    expected = (config.n_drones, 4)
    if tuple(action.shape) != expected:
        raise ConfigError(
            f"action: expected shape {expected} (n_drones, 4 rotors), got {tuple(action.shape)}"
        )
    action = jnp.asarray(action, jnp.float32)
    bad = ~all_last(jnp.isfinite(action))
    action = jnp.nan_to_num(action, nan=0.0, posinf=1.0, neginf=-1.0)
    return jnp.clip(action, -1.0, 1.0), bad


def _step_metrics(config: EnvConfig, events, step, bad_now) -> dict[str, jax.Array]:
    """Per-world scalar metrics of the last step (Brax sums these over an episode)."""
    counted = config.counted(step - 1).astype(jnp.int32)  # `step` is already incremented
    out = {
        f"{kind}_collisions": counted * sum_last(events[:, i].astype(jnp.int32))
        for i, kind in enumerate(COLLISION_KINDS)
    }
    out["nonfinite_actions"] = sum_last(bad_now.astype(jnp.int32))
    return out


@struct.dataclass
class Advanced:
    """One world after the physics sub-steps and the detection, before the responses (the
    stages of `step`; a batch of worlds draws its noise between them, `envs.runner`)."""

    action: jax.Array  # (N, 4) sanitised
    bad: jax.Array  # (N,) bool, a non-finite action component
    pos: jax.Array  # (N, 3)
    vel: jax.Array  # (N, 3)
    rot: jax.Array  # (N, 3, 3)
    omega: jax.Array  # (N, 3)
    motor: jax.Array  # (N, 4)
    thrust_noise: jax.Array  # (N, 4)
    contacts: Contacts


def advance(config: EnvConfig, state: State, action: jax.Array) -> Advanced:
    """The first stage of a step: actions, thrust noise, physics sub-steps, detection."""
    w: WorldState = state.pipeline_state
    p = w.params
    action, bad = sanitise_actions(config, action)
    cmd = 0.5 * (action + 1.0)
    thrust_noise = w.thrust_noise
    if config.stochastic:  # multiplicative OU noise on thrust, one draw per policy step
        thrust_noise = (
            thrust_noise
            - p.thrust_noise_theta * thrust_noise
            + p.thrust_noise_sigma * hash_normal(step_key(w.key, w.step, _THRUST),
                                                 thrust_noise.shape)
        )
    pos, vel, rot, omega, motor = w.pos, w.vel, w.rot, w.omega, w.motor
    on_floor = w.contact[:, FLOOR]
    for _ in range(config.sim_substeps):  # static and small: unrolled
        pos, vel, rot, omega, motor, on_floor, _landed = physics_substep(
            config, pos, vel, rot, omega, motor, cmd, thrust_noise, on_floor, p
        )
    rot = orthonormalise(rot)
    c = contacts(config, pos, rot, w.obstacles, w.contact, w.pair_contact)
    return Advanced(action, bad, pos, vel, rot, omega, motor, thrust_noise, c)


def response_key(world: WorldState) -> jax.Array:
    """The (2,) key of the collision-response draws (`envs.collisions.draws`) of the step that
    starts from `world`."""
    return step_key(world.key, world.step, _RESPONSES)


def finish(config: EnvConfig, state: State, a: Advanced, u: jax.Array, g: jax.Array) -> State:
    """The second stage of a step: the responses with the step's draws (u, g: rows of the drones
    in `a.contacts.needs_draws` read, the others may hold anything; the downwash's slots are
    drawn here for every drone), bookkeeping, reward and observation."""
    w: WorldState = state.pipeline_state
    c = a.contacts
    if config.downwash:
        u = with_downwash_draws(response_key(w), u)
    pos, vel, omega = respond(config, a.pos, a.vel, a.rot, a.omega, c, u, g)
    rot, action, contact, events = a.rot, a.action, c.contact, c.events
    counted = config.counted(w.step)
    # The reference's "reached": the mean distance to the goal over the last 5 steps within the
    # scenario's radius, at any time of the episode.
    recent = jnp.concatenate([w.recent_dist[:, 1:], norm3(pos - w.goal)[:, None]], -1)
    reached_now = sum_last(recent) / 5.0 <= w.goal_radius
    world = w.replace(
        pos=pos,
        vel=vel,
        rot=rot,
        omega=omega,
        motor=a.motor,
        thrust_noise=a.thrust_noise,
        step=w.step + 1,
        contact=contact,
        pair_contact=c.pair,
        events=events,
        collisions=w.collisions + (events & counted).astype(jnp.int32),
        nonfinite_actions=w.nonfinite_actions + a.bad.astype(jnp.int32),
        recent_dist=recent,
        reached_ever=w.reached_ever | reached_now,
    )
    gap = None
    if _reward.needs_obstacle_gap(config):  # body-to-column-surface gap, < 0 in contact
        gap = sdf(pos[:, :2], w.obstacles, config) - config.vehicle.arm
    x = _reward.RewardInputs(pos=pos, prev_pos=w.pos, goal=w.goal, goal_radius=w.goal_radius,
                             rot=rot, omega=omega, action=action, contact=contact, events=events,
                             dist=c.dist, obstacle_gap=gap, penalty_scale=w.penalty_scale,
                             params=w.params)
    r = _reward.reward(config, x)
    terms = _reward.reward_terms(config, x)
    obs = observe(config, world, _obs_key(config, w.key, world.step))
    done = (world.step >= config.episode_steps).astype(jnp.float32)
    return state.replace(
        pipeline_state=world,
        obs=obs,
        reward=r,
        done=done,
        metrics={**_step_metrics(config, events, world.step, a.bad),
                 **{f"reward/{k}": sum_last(v) for k, v in terms.items()}},
    )


def step(config: EnvConfig, state: State, action: jax.Array) -> State:
    """Advance every drone of one world by one 100 Hz policy step (every drone's draws made;
    `envs.runner.batched_step` makes only the rows a batch reads, with the same result)."""
    a = advance(config, state, action)
    u, g = draws(response_key(state.pipeline_state), config.n_drones)
    return finish(config, state, a, u, g)


def episode_metrics(config: EnvConfig, world: WorldState) -> dict[str, jax.Array]:
    """Per-drone episode metrics (shape (..., N)) from a world at the end of its episode.

    `collisions` counts drone-drone plus drone-obstacle events after the grace period: the
    collisions the paper and Huang et al. count and the reward penalises. Floor and wall events
    are reported beside it. Two successes:
    - `reached_goal`: within the scenario's goal radius at the end; `success`: that and no
      `collisions` (ours: the drone holds its goal when the episode ends);
    - `reached_ever`: the 5-step mean distance to the goal was within the radius at some step;
      `success_ever`: that and no `collisions` (the reference's and Huang et al.'s).
    """
    dist = norm3(world.pos - world.goal)
    out = {f"{k}_collisions": world.collisions[..., i] for i, k in enumerate(COLLISION_KINDS)}
    collisions = world.collisions[..., DRONE] + world.collisions[..., OBSTACLE]
    reached = dist <= world.goal_radius[..., None]
    out.update(
        collisions=collisions,
        reached_goal=reached,
        success=reached & (collisions == 0),
        reached_ever=world.reached_ever,
        success_ever=world.reached_ever & (collisions == 0),
        final_distance=dist,
        nonfinite_actions=world.nonfinite_actions,
    )
    return out


class QuadSwarmEnv:
    """Object face of the pure functions, with Brax's method names. Holds only the config."""

    def __init__(self, config: EnvConfig | None = None):
        self.config = config or EnvConfig()

    def reset(self, seed, noise_seed=0, params: EnvParams | None = None) -> State:
        return reset(self.config, seed, noise_seed, params)

    def step(self, state: State, action: jax.Array) -> State:
        return step(self.config, state, action)

    def episode_metrics(self, state: State) -> dict[str, jax.Array]:
        return episode_metrics(self.config, state.pipeline_state)

    @property
    def observation_size(self) -> int:
        return self.config.obs_size

    @property
    def action_size(self) -> int:
        return 4

    @property
    def n_drones(self) -> int:
        return self.config.n_drones
