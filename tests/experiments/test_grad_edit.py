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
    with pytest.raises(ValueError, match="kind"):
        ge.init_residual(jax.random.PRNGKey(0), {"classifier": {}, "gain": {}}, kind="offset")


def test_the_untrained_scale_is_the_gain_edit_and_passes_a_gradient_at_gain_one():
    from lae_jax import gain_editor, lcwm

    ge.register()
    d, n = 20, 3
    g = gain_editor.init_gain(jax.random.PRNGKey(1), lcwm.init_lcwm(jax.random.PRNGKey(2), d=d,
                                                                     history_n=n), n, d)
    editor = {"classifier": {}, "gain": g}
    p = ge.init_residual(jax.random.PRNGKey(0), editor, hidden=4, kind="scale")[ge.SCALE]
    history = jax.random.normal(jax.random.PRNGKey(3), (5, n, d))
    z = history[:, -1]
    # the untrained head chooses gain 1 everywhere, where the edit is the LCWM's target itself
    assert np.array_equal(np.asarray(ge.edit_scale(p, history, z)),
                          np.asarray(gain_editor.edit(g, history, z)))
    target = lcwm.predict(g["lcwm"], history)
    grad = jax.grad(lambda b: jnp.sum(ge.edit_scale(
        {**p, "net": {**p["net"], "h1": {**p["net"]["h1"], "bias": b}}}, history, z)))(
        p["net"]["h1"]["bias"])
    # d z'/d s at s = 0, gain 1 (no clip binds: the bounds are infinite): target - z
    assert np.allclose(float(grad[0]), float(jnp.sum(target - z)), rtol=1e-5, atol=1e-5)
    assert float(jnp.abs(grad).max()) > 0.0


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_untrained_is_the_shipped_editor_and_training_moves_it():
    from lae_jax.loading import load
    from loops import evaluate as ev

    run = load(limit=4)
    ge.register()
    a = ev.evaluate_lae(run.actor, run.editor_params, run.editor_cfg, run.env_cfg, run.seeds,
                        progress=False)
    for kind in ("residual", "scale"):
        start = ge.init_residual(jax.random.PRNGKey(0), run.editor_params, kind=kind)
        b = ev.evaluate_lae(run.actor, start, run.editor_cfg, run.env_cfg, run.seeds,
                            progress=False)
        for k, v in a.per_drone.items():
            assert np.array_equal(np.asarray(v), np.asarray(b.per_drone[k])), (kind, k)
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
    # the held-out check: windows of other collection configurations, both editors on them
    ho = ge.held_out_terms(run.editor_params, trained, run.actor, run.editor_cfg, env, cfg,
                           start_seed=cfg.start_seed + cfg.start_configs, start_configs=4)
    assert ho["windows"] >= 2 and ho["windows"] % cfg.batch == 0
    assert set(ho["untrained"]) == set(ho["trained"]) >= {"loss", "clearance"}
    assert ho["untrained"]["residual_size"] == 0.0 < ho["trained"]["residual_size"]
    # the gradient check runs (in a one-step window an edit's action has not yet reached the
    # clearance, so both derivatives are 0 here; their agreement on 50-step windows is the
    # study's figure, docs/lae-diagnosis.md section 9)
    chk = ge.gain_gradient_check(run.editor_params, run.actor, run.editor_cfg, env, cfg,
                                 start_seed=cfg.start_seed, start_configs=4, eps=(1e-2,),
                                 batches=1, progress=False)
    assert chk["windows"] == cfg.batch and set(chk["analytic"]) == {"0.4", "1.0"}
    assert set(chk["finite_difference"]) == {"0.01"} and len(chk["cost_at_shift"]["0.01"]) == 3
    assert all(np.isfinite(v) for v in (*chk["analytic"].values(),
                                        *chk["finite_difference"].values()))


def test_the_training_figure_draws_each_run_and_refuses_none(tmp_path):
    rows = [{"update": i, "clearance": 0.005 - 1e-5 * i, "residual_size": 1e-4 + 1e-6 * i,
             "grad_norm": 0.01 + 1e-4 * i, "edit_rate": 0.2 + 1e-3 * i} for i in range(30)]
    hist = {"config": ge.GradEditConfig(horizon=50).to_dict(), "updates": rows}
    path = ge.training_figure({"a": hist, "b": hist}, tmp_path / "t.png")
    assert path.stat().st_size > 10_000
    with pytest.raises(ValueError, match="no runs"):
        ge.training_figure({}, tmp_path / "u.png")
