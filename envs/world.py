"""World construction: a configuration is a seed.

`make_world(seed, config)` deterministically builds the obstacle layout, starts, goals and
scenario from the integer seed alone, so "configuration 1234567" is the same world forever and a
batch of seeds is a batch of worlds. It is pure JAX (jit- and vmap-able), so training can reset
worlds inside its jitted loop.

Grid: the central `obstacle_area` square is cut into `cell_size` cells, indexed row-major
`c = ix * side + iy`, cell centres at `-area/2 + cell/2 + i * cell`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from envs.config import SCENARIOS, EnvConfig
from envs.state import O_STATIC_SAME_GOAL, O_SWAP_GOALS, WorldState

# Far away sentinel column for rooms without obstacles: keeps every array non-empty.
_SENTINEL = 1.0e4


def cell_centres(config: EnvConfig) -> np.ndarray:
    """(n_cells, 2) centres of the obstacle grid, row-major over (ix, iy)."""
    side = config.grid_side
    c = -config.obstacle_area / 2 + config.cell_size / 2 + config.cell_size * np.arange(side)
    ix, iy = np.meshgrid(c, c, indexing="ij")
    return np.stack([ix.ravel(), iy.ravel()], axis=-1).astype(np.float32)


def yaw_rotation(yaw: jax.Array) -> jax.Array:
    """(..., 3, 3) rotation about z."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    z, o = jnp.zeros_like(yaw), jnp.ones_like(yaw)
    return jnp.stack(
        [jnp.stack([c, -s, z], -1), jnp.stack([s, c, z], -1), jnp.stack([z, z, o], -1)], -2
    )


def _largest_free_square_centre(free: jax.Array, config: EnvConfig) -> jax.Array:
    """Centre (x, y) of the largest all-free k x k block of cells; first in row-major order on
    ties. `free` is (side, side) bool. There is always a free cell (validated in the config)."""
    side = config.grid_side
    f = free.astype(jnp.int32)
    integral = jnp.pad(jnp.cumsum(jnp.cumsum(f, 0), 1), ((1, 0), (1, 0)))
    best_k = jnp.int32(0)
    best_ix = jnp.int32(0)
    best_iy = jnp.int32(0)
    for k in range(1, side + 1):  # static loop: side is a config constant
        n = side - k + 1
        s = (integral[k:, k:] - integral[:n, k:] - integral[k:, :n] + integral[:n, :n])
        full = (s == k * k).ravel()
        has = jnp.any(full)  # a larger k always wins when it exists
        idx = jnp.argmax(full)
        best_k = jnp.where(has, k, best_k)
        best_ix = jnp.where(has, idx // n, best_ix)
        best_iy = jnp.where(has, idx % n, best_iy)
    origin = -config.obstacle_area / 2 + config.cell_size / 2
    cx = origin + config.cell_size * (best_ix + (best_k - 1) / 2)
    cy = origin + config.cell_size * (best_iy + (best_k - 1) / 2)
    return jnp.stack([cx, cy]).astype(jnp.float32)


@functools.partial(jax.jit, static_argnames=("config",))
def make_world(seed, config: EnvConfig, noise_seed=0) -> WorldState:
    """Build world `seed` of `config`. `noise_seed` only changes the dynamics' random stream
    (collision responses, and motor/sensor noise in stochastic mode), never the layout.
    Jitted (config static); it traces fine inside other jitted code too."""
    seed = jnp.asarray(seed, dtype=jnp.uint32)
    key = jax.random.PRNGKey(seed)
    k_obs, k_start, k_goal, k_z, k_yaw, k_jit, k_scen, k_dyn = jax.random.split(key, 8)
    n, m, n_cells = config.n_drones, config.n_obstacles, config.n_cells
    centres = jnp.asarray(cell_centres(config))

    # Obstacles: m cells without replacement.
    order = jax.random.permutation(k_obs, n_cells)
    occupied = jnp.zeros(n_cells, bool).at[order[:m]].set(True)
    if m > 0:
        obstacles = centres[order[:m]]
    else:
        obstacles = jnp.full((1, 2), _SENTINEL, jnp.float32)

    # Starts: distinct free cells (occupied cells sort last).
    score = jax.random.uniform(k_start, (n_cells,)) + 2.0 * occupied
    start_cells = jnp.argsort(score)[:n]
    is_start = jnp.zeros(n_cells, bool).at[start_cells].set(True)
    kz1, kz2, kz3 = jax.random.split(k_z, 3)
    jitter = jax.random.uniform(k_jit, (n, 2), minval=-1.0, maxval=1.0) * config.start_jitter
    start_xy = centres[start_cells] + jitter
    start_z = jax.random.uniform(kz1, (n,), minval=config.start_z[0], maxval=config.start_z[1])
    start = jnp.concatenate([start_xy, start_z[:, None]], axis=-1)

    # o_random: distinct free goal cells, cells nobody starts in first.
    gscore = jax.random.uniform(k_goal, (n_cells,)) + 4.0 * occupied + 2.0 * is_start
    goal_cells = jnp.argsort(gscore)[:n]
    goal_z = jax.random.uniform(kz2, (n,), minval=config.start_z[0], maxval=config.start_z[1])
    goal_random = jnp.concatenate([centres[goal_cells], goal_z[:, None]], axis=-1)

    # o_static_same_goal: one goal at the centre of the largest obstacle-free square.
    free = ~occupied.reshape(config.grid_side, config.grid_side)
    same_xy = _largest_free_square_centre(free, config)
    same_z = jax.random.uniform(kz3, (), minval=config.same_goal_z[0], maxval=config.same_goal_z[1])
    goal_same = jnp.broadcast_to(jnp.concatenate([same_xy, same_z[None]]), (n, 3))

    # o_swap_goals (tests): drone i flies to the start of drone (i + n // 2) mod n.
    goal_swap = jnp.roll(start, -(n // 2), axis=0)

    ids = jnp.asarray([SCENARIOS.index(s) for s in config.scenarios], jnp.int32)
    scenario = ids[jax.random.randint(k_scen, (), 0, len(config.scenarios))]
    goal = jnp.where(
        scenario == O_STATIC_SAME_GOAL,
        goal_same,
        jnp.where(scenario == O_SWAP_GOALS, goal_swap, goal_random),
    )
    goal_radius = jnp.where(
        scenario == O_STATIC_SAME_GOAL, config.goal_radius_same_goal, config.goal_radius_random
    ).astype(jnp.float32)

    yaw = jax.random.uniform(k_yaw, (n,), minval=-jnp.pi, maxval=jnp.pi)
    hover = jnp.sqrt(jnp.float32(config.vehicle.hover_cmd))
    noise_seed = jnp.asarray(noise_seed, dtype=jnp.uint32)
    return WorldState(
        pos=start.astype(jnp.float32),
        vel=jnp.zeros((n, 3), jnp.float32),
        rot=yaw_rotation(yaw).astype(jnp.float32),
        omega=jnp.zeros((n, 3), jnp.float32),
        # Motors start spun up to hover: drones start mid-air at rest.
        motor=jnp.full((n, 4), hover, jnp.float32),
        thrust_noise=jnp.zeros((n, 4), jnp.float32),
        goal=goal.astype(jnp.float32),
        goal_radius=goal_radius,
        scenario=scenario,
        obstacles=obstacles.astype(jnp.float32),
        key=jax.random.fold_in(k_dyn, noise_seed),
        step=jnp.int32(0),
        contact=jnp.zeros((n, 4), bool),
        events=jnp.zeros((n, 4), bool),
        collisions=jnp.zeros((n, 4), jnp.int32),
        nonfinite_actions=jnp.zeros((n,), jnp.int32),
        penalty_scale=jnp.float32(1.0),
        seed=seed,
    )
