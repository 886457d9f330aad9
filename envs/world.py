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
from envs.params import EnvParams, check_params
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


def reference_same_goal_cell(occupied: jax.Array, config: EnvConfig) -> jax.Array:
    """Cell index of the shared goal of `o_static_same_goal`, by the reference's rule (its
    `max_square_area_center`), quirks included.

    The reference keeps the layout as a map M with row r at y = area/2 - cell/2 - r cell and
    column c at x = -area/2 + cell/2 + c cell (1 = column). It runs the largest-square dynamic
    programme dp[i, j] = min(dp[i-1, j], dp[i, j-1], dp[i-1, j-1]) + 1 over the free cells with
    i, j >= 1, but seeds the first row and column with M itself: there a column counts as a free
    square of size 1 and a free cell as blocked. The first strict new maximum s in row-major
    order wins and its cell (i - (s-1)//2, j - (s-1)//2) is the goal: for s = 2 the far corner of
    the square, which may stand beside a column of the first row or column (clearance 0.7 m from
    its surface in ~8% of layouts at 20% density). `occupied` is (n_cells,) bool."""
    side = config.grid_side
    occ = occupied.reshape(side, side)  # [ix, iy]
    m = occ.T[::-1, :].astype(jnp.int32)  # M[r, c] = occ[ix = c, iy = side - 1 - r]
    dp = [[m[r, c] if (r == 0 or c == 0) else None for c in range(side)] for r in range(side)]
    best = jnp.int32(0)
    row = jnp.int32(0)
    col = jnp.int32(0)
    for i in range(1, side):  # static: the map is small and the order matters
        for j in range(1, side):
            free = m[i, j] == 0
            d = jnp.where(free, jnp.minimum(jnp.minimum(dp[i - 1][j], dp[i][j - 1]),
                                            dp[i - 1][j - 1]) + 1, 0)
            dp[i][j] = d
            better = free & (d > best)
            best = jnp.where(better, d, best)
            row = jnp.where(better, i - (d - 1) // 2, row)
            col = jnp.where(better, j - (d - 1) // 2, col)
    return col * side + (side - 1 - row)  # ix = c, iy = side - 1 - r


@functools.partial(jax.jit, static_argnames=("config",))
def make_world(seed, config: EnvConfig, noise_seed=0, params: EnvParams | None = None
               ) -> WorldState:
    """Build world `seed` of `config`. `noise_seed` only changes the dynamics' random stream
    (collision responses, and motor/sensor noise in stochastic mode), never the layout.
    `params`: the world's numbers (one world's `EnvParams`; None: the config's), never the
    layout either. Jitted (config static); it traces fine inside other jitted code too."""
    if params is None:
        params = EnvParams.from_config(config)
    check_params(params)
    if params.batch_shape:
        raise ValueError(f"params: one world's, got a batch {params.batch_shape}; "
                         "envs.make_worlds takes a batch")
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

    # Starts: distinct free cells (occupied cells sort last), z ~ U(start_z), then the
    # reference's spawn jitter U(+-start_jitter) on all three axes, z at least 0.75 m.
    score = jax.random.uniform(k_start, (n_cells,)) + 2.0 * occupied
    start_cells = jnp.argsort(score)[:n]
    kz1, kz2, kz3 = jax.random.split(k_z, 3)
    jitter = jax.random.uniform(k_jit, (n, 3), minval=-1.0, maxval=1.0) * config.start_jitter
    start_z = jax.random.uniform(kz1, (n,), minval=config.start_z[0], maxval=config.start_z[1])
    start = jnp.concatenate([centres[start_cells], start_z[:, None]], axis=-1) + jitter
    start = start.at[:, 2].set(jnp.maximum(start[:, 2], 0.75))

    # o_random: distinct free goal cells, drawn apart from the starts as the reference does (a
    # goal may be another drone's start cell).
    gscore = jax.random.uniform(k_goal, (n_cells,)) + 2.0 * occupied
    goal_cells = jnp.argsort(gscore)[:n]
    goal_z = jax.random.uniform(kz2, (n,), minval=config.start_z[0], maxval=config.start_z[1])
    goal_random = jnp.concatenate([centres[goal_cells], goal_z[:, None]], axis=-1)

    # o_static_same_goal: one goal cell by the reference's largest-free-square rule.
    same_xy = centres[reference_same_goal_cell(occupied, config)]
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

    # Heading within 60 degrees of the room's centre (the reference redraws a random yaw until
    # cos(heading error) >= 0.5, which is this uniform arc).
    facing = jnp.arctan2(-start[:, 1], -start[:, 0])
    yaw = facing + jax.random.uniform(k_yaw, (n,), minval=-jnp.pi / 3, maxval=jnp.pi / 3)
    noise_seed = jnp.asarray(noise_seed, dtype=jnp.uint32)
    return WorldState(
        pos=start.astype(jnp.float32),
        vel=jnp.zeros((n, 3), jnp.float32),
        rot=yaw_rotation(yaw).astype(jnp.float32),
        omega=jnp.zeros((n, 3), jnp.float32),
        # Motors start at rest, as the reference's: drones drop briefly while they spin up.
        motor=jnp.zeros((n, 4), jnp.float32),
        thrust_noise=jnp.zeros((n, 4), jnp.float32),
        goal=goal.astype(jnp.float32),
        goal_radius=goal_radius,
        scenario=scenario,
        obstacles=obstacles.astype(jnp.float32),
        key=jax.random.fold_in(k_dyn, noise_seed),
        step=jnp.int32(0),
        contact=jnp.zeros((n, 4), bool),
        pair_contact=jnp.zeros((n, n), bool),
        events=jnp.zeros((n, 4), bool),
        collisions=jnp.zeros((n, 4), jnp.int32),
        nonfinite_actions=jnp.zeros((n,), jnp.int32),
        recent_dist=jnp.full((n, 5), jnp.inf, jnp.float32),
        reached_ever=jnp.zeros((n,), bool),
        penalty_scale=jnp.float32(1.0),
        seed=seed,
        params=params,
    )
