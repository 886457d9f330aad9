"""The edit trained through the simulator (experiments/grad_edit.py): its clearance, its
untrained start (the shipped editor to the bit), and a few updates whose gradients arrive."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import EnvConfig, make_worlds
from experiments import grad_edit as ge


def test_clearance_is_the_nearest_surface_and_its_approach_speed():
    env = EnvConfig(n_drones=2)
    w = make_worlds(env, [900_000_001]).pipeline_state
    axis = np.asarray(w.obstacles[0, 0])
    arm, r = env.vehicle.arm, env.obstacle_radius
    # drone 0: 0.2 m from the first column's surface, flying at it at 1 m/s; drone 1: high up
    # in the middle of the room, still, far from everything but the ceiling
    pos = np.asarray(w.pos).copy()
    pos[0, 0] = [axis[0] + r + arm + 0.2, axis[1], 2.0]
    pos[0, 1] = [0.0, 0.0, env.room_size[2] - arm - 0.5]
    vel = np.zeros_like(pos)
    vel[0, 0] = [-1.0, 0.0, 0.0]
    w = w.replace(pos=jnp.asarray(pos), vel=jnp.asarray(vel))
    d, v = ge.clearance(env, w)
    assert np.allclose(np.asarray(d[0, 0]), 0.2, atol=1e-5)
    assert np.allclose(np.asarray(v[0, 0]), 1.0, atol=1e-5)
    assert float(d[0, 1]) <= 0.5 + arm + 1e-5 and float(v[0, 1]) == 0.0


def test_the_residual_wraps_only_an_outcome_trained_editor():
    with pytest.raises(ValueError, match="outcome-trained"):
        ge.init_residual(jax.random.PRNGKey(0), {"classifier": {}, "lcwm": {}})


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_untrained_is_the_shipped_editor_and_training_moves_it():
    from lae_jax.loading import load
    from loops import evaluate as ev

    run = load(limit=4)
    ge.register()
    start = ge.init_residual(jax.random.PRNGKey(0), run.editor_params)
    a = ev.evaluate_lae(run.actor, run.editor_params, run.editor_cfg, run.env_cfg, run.seeds,
                        progress=False)
    b = ev.evaluate_lae(run.actor, start, run.editor_cfg, run.env_cfg, run.seeds,
                        progress=False)
    for k, v in a.per_drone.items():
        assert np.array_equal(np.asarray(v), np.asarray(b.per_drone[k])), k
    # a smaller world for the training part: three drones, 2 s episodes, one physics sub-step
    # per policy step and one-step windows (XLA:CPU's compilation of the backward program grows
    # with the window: this test ran 95 s so, 342 s with 3-step windows, and the 6-step windows
    # of 2 sub-steps took 4-6 minutes to compile alone)
    cfg = ge.GradEditConfig(start_configs=4, segment=20, batch=2, horizon=1, updates=2, hidden=4)
    env = dataclasses.replace(run.env_cfg, n_drones=3, episode_steps=200, sim_substeps=1)
    trained, hist = ge.train_residual(run.actor, run.editor_params, run.editor_cfg, env, cfg,
                                      progress=False)
    rows = hist["updates"]
    assert len(rows) == 2 and hist["start_states"] >= 2
    assert all(np.isfinite(r[k]) for r in rows for k in ("loss", "grad_norm", "clearance"))
    moved = trained[ge.RESIDUAL]["net"]["h1"]["kernel"]
    assert float(jnp.abs(moved).max()) > 0.0  # the zero output layer took a gradient step
