"""The stall replay (`ReplayConfig.stall_prob`): which worlds it stores, that it runs in the
jitted loop and that it is off, leaving the training state as it was, by default."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import EnvConfig
from lae_jax.artifacts import params_fingerprint
from train import ppo
from train.config import ReplayConfig, TrainConfig, TrainConfigError

CFG = TrainConfig(
    env=EnvConfig(n_drones=2, obstacle_density=0.2, episode_steps=100, grace_steps=20),
    replay=ReplayConfig(capacity=8, snapshot_every=20, lookback=40, min_gap=40,
                        prob=0.0, start_fraction=0.0, stall_prob=1.0, stall_capacity=8,
                        stall_lookback=40),
    n_worlds=5, rollout_len=20, iters_per_chunk=2, total_agent_steps=5 * 2 * 20 * 2 * 4,
    epochs=1, minibatches=2, eval_worlds=4, eval_every=2, checkpoint_every=1,
)


def _at(ts, t):
    """The state with every world at step t and its snapshot slots stamped: slot k's worlds
    get seed 1000 + k, so a stored event names the slot it came from."""
    s = ppo.n_snapshot_slots(CFG)
    env = ts.env.replace(pipeline_state=ts.env.pipeline_state.replace(
        step=jnp.full((CFG.n_worlds,), t, jnp.int32)))
    snaps = ts.snapshots.replace(pipeline_state=ts.snapshots.pipeline_state.replace(
        seed=jnp.broadcast_to(1000 + jnp.arange(s, dtype=jnp.uint32)[:, None],
                              (s, CFG.n_worlds)),
        pos=jnp.broadcast_to(env.pipeline_state.pos[None], (s,) + env.pipeline_state.pos.shape)))
    return ts.replace(env=env, snapshots=snaps, counted=jnp.ones((CFG.n_worlds,), bool))


def test_a_stopped_drone_far_from_its_goal_stores_the_world_from_the_lookback():
    ts = _at(ppo.init_train_state(CFG), t=80)
    w = ts.env.pipeline_state
    pos, goal = np.array(w.pos), np.array(w.goal)
    radius = np.array(w.goal_radius)
    # World 0: drone 1 hovers (the snapshot 20 steps ago is where it is) 2 m beyond its radius.
    pos[0, 1] = goal[0, 1] + np.array([radius[0] + 2.0, 0.0, 0.0])
    # World 1: both drones at rest within the margin of their goals: nobody is stalled.
    pos[1] = goal[1] + np.array([radius[1] + 0.4, 0.0, 0.0])
    # Worlds 2, 3, 4: keep their (far) start positions, still. World 2 moves 0.3 m in the last
    # 20 steps; world 3 is a replayed episode (not counted); world 4 stalls.
    prev = pos.copy()
    prev[2] -= np.array([0.3, 0.0, 0.0])
    prev[0, 0] -= np.array([0.3, 0.0, 0.0])  # world 0's other drone moves: one stall is enough
    s = ppo.n_snapshot_slots(CFG)
    cur = 80 // CFG.replay.snapshot_every
    snap_pos = np.broadcast_to(pos[None], (s,) + pos.shape).copy()
    snap_pos[(cur - 1) % s] = prev
    nxt = ts.env.replace(pipeline_state=w.replace(pos=jnp.asarray(pos)))
    ts = ts.replace(
        env=nxt, counted=jnp.array([True, True, True, False, True]),
        snapshots=ts.snapshots.replace(pipeline_state=ts.snapshots.pipeline_state.replace(
            pos=jnp.asarray(snap_pos))))
    # Drone 0 of world 4 is far from its goal at its start cell (>= 1 m between cells).
    assert np.linalg.norm(pos[4, 0] - goal[4, 0]) > radius[4] + CFG.replay.stall_margin

    out = ppo._insert_stalls(CFG, ts, nxt, jnp.asarray(True))
    buf = out.stall_buffer
    assert int(buf.size()) == 2
    lookback_slot = (cur - CFG.replay.stall_lookback // CFG.replay.snapshot_every) % s
    np.testing.assert_array_equal(np.asarray(buf.states.pipeline_state.seed)[:2],
                                  [1000 + lookback_slot] * 2)
    np.testing.assert_array_equal(np.asarray(out.last_stall),
                                  [80, -(10**6), -(10**6), -(10**6), 80])
    # Within min_gap of a stored stall, the same episode stores nothing more.
    again = ppo._insert_stalls(CFG, out, nxt, jnp.asarray(True))
    assert int(again.stall_buffer.size()) == 2
    # Nothing before the replay starts.
    off = ppo._insert_stalls(CFG, ts, nxt, jnp.asarray(False))
    assert int(off.stall_buffer.size()) == 0


def test_stall_replay_runs_in_the_loop_and_is_deterministic():
    f = ppo.chunk_fn(CFG)
    ts = ppo.init_train_state(CFG)
    starts, sizes = [], []
    for _ in range(6):
        ts, stats = f(ts)
        starts.append(float(np.sum(stats["stall_starts"])))
        sizes.append(float(stats["stall_size"][-1]))
    assert max(sizes) > 0  # untrained drones stall, and their worlds are stored
    assert sum(starts) > 0  # ... and replayed
    again = ppo.init_train_state(CFG)
    for _ in range(6):
        again, _ = f(again)
    assert params_fingerprint(jax.device_get(again)) == params_fingerprint(jax.device_get(ts))


def test_off_by_default_and_checked():
    ts = ppo.init_train_state(dataclasses.replace(
        CFG, replay=dataclasses.replace(CFG.replay, stall_prob=0.0)))
    assert ts.stall_buffer is None and ts.last_stall is None
    assert ReplayConfig().stall_prob == 0.0
    bad = dataclasses.replace(CFG.replay, stall_lookback=30)
    with pytest.raises(TrainConfigError, match="stall_lookback"):
        dataclasses.replace(CFG, replay=bad)
    with pytest.raises(TrainConfigError, match="stall_prob"):
        dataclasses.replace(CFG, replay=dataclasses.replace(CFG.replay, stall_prob=1.5))


def test_a_run_with_stall_replay_resumes_bitwise(tmp_path):
    from lae_jax.artifacts import read_manifest
    from train.loop import train

    cfg = dataclasses.replace(CFG, total_agent_steps=4 * CFG.steps_per_chunk)
    train(cfg, tmp_path / "full", progress=False)
    train(cfg, tmp_path / "killed", progress=False, stop_after=2)
    train(cfg, tmp_path / "killed", resume=True, progress=False)
    assert (read_manifest(tmp_path / "full")["params_fingerprint"]
            == read_manifest(tmp_path / "killed")["params_fingerprint"])
