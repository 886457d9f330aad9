"""End-to-end PPO checks on tiny settings: determinism, bitwise resume, checkpoint config
mismatch, and a short run on an easy world (one drone, no obstacles) that improves the return."""

import dataclasses
import json

import jax
import numpy as np
import pytest
from tiny_runs import TINY

from envs import EnvConfig
from lae_jax.errors import ArtifactError
from lae_jax.policy import PolicyConfig
from lae_jax.run_artifact import params_fingerprint, read_manifest
from loops import ppo
from loops.checkpoint import checkpoint_dirs
from loops.config import ReplayConfig, TrainConfig
from loops.loop import train


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_same_seed_same_run_bitwise():
    f = ppo.chunk_fn(TINY)
    a, _ = f(ppo.init_train_state(TINY))
    b, _ = f(ppo.init_train_state(TINY))
    assert params_fingerprint(jax.device_get(a)) == params_fingerprint(jax.device_get(b))
    c, _ = f(ppo.init_train_state(dataclasses.replace(TINY, seed=1)))
    assert params_fingerprint(jax.device_get(c.params)) != params_fingerprint(
        jax.device_get(a.params))


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_resume_is_bitwise_identical(tmp_path, tiny_run):
    full = tiny_run
    killed = tmp_path / "killed"
    train(TINY, killed, progress=False, stop_after=2)  # "killed" after 2 of 4 chunks
    assert not (killed / "manifest.json").exists()
    assert [p.name for p in checkpoint_dirs(killed)][-1] == "chunk_000002"
    with pytest.raises(ArtifactError, match="already holds a run"):
        train(TINY, killed, progress=False)
    train(TINY, killed, resume=True, progress=False)
    ma, mb = read_manifest(full), read_manifest(killed)
    assert ma["params_fingerprint"] == mb["params_fingerprint"]
    rows = lambda d: [{k: v for k, v in json.loads(x).items() if k not in
                       ("chunk_s", "steps_per_s", "wall_s", "prev_sha256")}
                      for x in (d / "metrics.jsonl").read_text().splitlines()]
    assert rows(full) == rows(killed)
    # The final training states agree too, leaf by leaf (worlds, replay buffer, keys ...).
    from loops import checkpoint as ck
    like = ppo.init_train_state(TINY)
    sa, _ = ck.restore(checkpoint_dirs(full)[-1], like, TINY.to_dict())
    sb, _ = ck.restore(checkpoint_dirs(killed)[-1], like, TINY.to_dict())
    assert params_fingerprint(sa) == params_fingerprint(sb)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_resume_with_other_network_config_fails_clearly(tmp_path):
    train(TINY, tmp_path, progress=False, stop_after=1)
    other = dataclasses.replace(TINY, policy=PolicyConfig(width=12))
    with pytest.raises(ArtifactError, match="policy.width"):
        train(other, tmp_path, resume=True, progress=False)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_resume_refuses_a_checkpoint_of_another_config_naming_the_field(tmp_path):
    """A checkpoint made with another config is refused, naming the field, and one whose
    manifest was edited is refused as damaged: no compatibility shims."""
    train(TINY, tmp_path, progress=False, stop_after=1)
    on = dataclasses.replace(TINY, env=dataclasses.replace(TINY.env, goal_precision=0.1))
    with pytest.raises(ArtifactError, match="env.goal_precision"):
        train(on, tmp_path, resume=True, progress=False)
    path = checkpoint_dirs(tmp_path)[-1] / "manifest.json"
    m = json.loads(path.read_text())
    del m["config"]["env"]["goal_precision"]  # as an older lae-jax would have written it
    path.write_text(json.dumps(m))
    with pytest.raises(ArtifactError, match="edited since it was written"):
        train(TINY, tmp_path, resume=True, progress=False, stop_after=2)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_replay_buffer_fills_and_replays_in_the_loop():
    ts = ppo.init_train_state(TINY)
    replayed = 0.0
    for _ in range(10):  # 400 steps of 4 worlds: columns 0.15 m away get hit, episodes end
        ts, stats = ppo.chunk_fn(TINY)(ts)
        replayed += float(np.sum(stats["replayed_starts"]))
    assert int(ts.buffer.inserted) >= 1
    assert replayed >= 1
    assert np.all(np.asarray(ts.buffer.replays) <= TINY.replay.max_replays)
    assert int(ts.buffer.size()) <= TINY.replay.capacity


EASY = TrainConfig(
    env=EnvConfig(n_drones=1, obstacle_density=0.0, episode_steps=300, grace_steps=50),
    replay=ReplayConfig(enabled=False),
    n_worlds=32, rollout_len=50, iters_per_chunk=5, total_agent_steps=32 * 50 * 5 * 12,
    lr=3e-3, epochs=4, minibatches=4, eval_worlds=16, eval_every=100, checkpoint_every=100,
)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_short_training_improves_return_on_easy_world():
    """One drone, empty room: 96k agent-steps of PPO raise the mean per-step reward (the last
    three chunks against the first three: the drone starts with its motors at rest and drops,
    as the reference's, so the first chunks' reward is noisy)."""
    ts = ppo.init_train_state(EASY)
    f = ppo.chunk_fn(EASY)
    rewards = []
    for _ in range(EASY.n_chunks):
        ts, stats = f(ts)
        rewards.append(float(np.mean(stats["mean_reward"])))
    first, last = np.mean(rewards[:3]), np.mean(rewards[-3:])
    assert last > first + 0.1 * abs(first), rewards


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_eval_policy_cli_json_on_a_trained_run(tmp_path, capsys, tiny_run):
    from lae_cli import main
    from loops.eval_policy import JSON_KEYS

    assert (tiny_run / "learning_curve.png").is_file()
    main(["eval-policy", "--policy", str(tiny_run), "--count", "3",
          "--seed_start", "500000000", "--json", "--figure", str(tmp_path / "traj.png"),
          "--figure_configs", "2", "--env.n_drones", "2", "--env.episode_steps", "200"])
    captured = capsys.readouterr()
    # the world differs from the training world (density, grace): said on stderr
    assert "obstacle_density=0.8" in captured.err
    out = json.loads(captured.out.strip().splitlines()[-1])
    for k in JSON_KEYS:
        assert k in out
    assert out["worlds"] == 3 and (tmp_path / "traj.png").is_file()


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_finalise_a_stopped_run(tmp_path):
    from loops.loop import finalise_from_checkpoint

    train(TINY, tmp_path, progress=False, stop_after=2)
    m = finalise_from_checkpoint(tmp_path)
    man = read_manifest(tmp_path)
    assert man["kind"] == "policy" and man["metrics"]["stopped_early"] is True
    assert man["params_fingerprint"] is not None and "val_success_rate" in m


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_select_policy_ships_the_best_checkpoint_on_validation(tmp_path, tiny_run):
    from lae_jax.policy_artifact import load_policy
    from loops.eval_policy import evaluate_policy
    from loops.select import select_checkpoint

    run = tiny_run
    m = select_checkpoint(run, n_configs=6, progress=False, trim_configs=2)
    table = m["selection"]["candidates"]
    assert [r["chunk"] for r in table] == [1, 2, 3, 4]
    # Every candidate is trimmed on the top of the validation range, the selected one's recorded.
    assert all(len(r["trim_offset"]) == 3 for r in table)
    assert m["trim"]["seed_start"] == TINY.validation_seed_start + TINY.validation_seeds - 2
    assert m["trim"]["offset"] == [r for r in table if r["chunk"] == m["selected_chunk"]][0][
        "trim_offset"]
    best = max(r["success_rate"] for r in table)
    chosen = [r for r in table if r["chunk"] == m["selected_chunk"]][0]
    assert chosen["success_rate"] == best
    assert m["selection"]["seed_start"] == TINY.validation_seed_start  # never a test seed
    # The selected run loads like any policy and evaluates to the figure in its table.
    actor, pcfg, _ = load_policy(run / "selected")
    seeds = TINY.validation_seed_start + np.arange(6)
    again = evaluate_policy(actor, TINY.env, seeds, pcfg)
    assert again["success_rate"] == chosen["success_rate"]
    assert (run / "selected" / "selection.png").is_file()
    with pytest.raises(ArtifactError, match="configs"):
        select_checkpoint(run, n_configs=0, progress=False)
    with pytest.raises(ArtifactError, match="trim-configs"):
        select_checkpoint(run, n_configs=2, progress=False, trim_configs=-1)
    with pytest.raises(ArtifactError, match="run directory"):
        select_checkpoint(run, n_configs=2, out=run, progress=False)
    # A time budget keeps only the checkpoints written within it.
    from loops.select import checkpoint_wall_s

    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    walls = [checkpoint_wall_s(rows, c) for c in (1, 2, 3, 4)]
    assert walls == sorted(walls) and None not in walls
    m2 = select_checkpoint(run, n_configs=2, out=tmp_path / "budget", progress=False,
                           max_wall_s=walls[1], trim_configs=0)
    assert m2["trim"] is None and "trim_offset" not in m2["selection"]["candidates"][0]
    assert [r["chunk"] for r in m2["selection"]["candidates"]] == [1, 2]
    assert m2["selection"]["max_wall_s"] == walls[1]
    # --chunk: that checkpoint only, scored the same way
    m3 = select_checkpoint(run, n_configs=2, out=tmp_path / "chunk2", progress=False,
                           trim_configs=0, chunk=2)
    assert [r["chunk"] for r in m3["selection"]["candidates"]] == [2]
    assert m3["selected_chunk"] == 2 and m3["selection"]["chunk"] == 2
    with pytest.raises(ArtifactError, match=r"no retained checkpoint of chunk 7 \(retained: 1, 2"):
        select_checkpoint(run, n_configs=2, out=tmp_path / "chunk7", progress=False, chunk=7)
    with pytest.raises(ArtifactError, match="no retained checkpoint within"):
        select_checkpoint(run, n_configs=2, out=tmp_path / "budget", progress=False,
                          max_wall_s=walls[0] / 2)
    # the two commands docs/training.md names, as written: pick, then install (elsewhere here)
    from lae_cli import main

    assert main(["pick-checkpoint", "--run", str(run), "--count", "2", "--trim_configs", "0",
                 "--out", str(tmp_path / "picked"), "--no_progress"]) == 0
    picked = read_manifest(tmp_path / "picked")
    assert picked["kind"] == "policy" and picked["selected_chunk"] in (1, 2, 3, 4)
    assert main(["ship-policy", "--run", str(tmp_path / "picked"), "--dest",
                 str(tmp_path / "shipped")]) == 0
    assert (read_manifest(tmp_path / "shipped")["params_fingerprint"]
            == picked["params_fingerprint"])


def test_schedule_agent_steps_ends_the_schedules_and_holds_them():
    cfg = dataclasses.replace(TrainConfig(), total_agent_steps=640_679_936,  # 611 chunks
                              schedule_agent_steps=440_000_000)
    iters = 440_000_000 // cfg.steps_per_iter
    per_iter = cfg.epochs * cfg.minibatches
    lr = ppo.lr_schedule(cfg)
    np.testing.assert_allclose(float(lr(0)), cfg.lr)
    np.testing.assert_allclose(float(lr(iters * per_iter // 2)), cfg.lr * 0.55, rtol=1e-3)
    for it in (iters, iters + 1, cfg.n_iters):
        np.testing.assert_allclose(float(lr(it * per_iter)), cfg.lr * cfg.lr_final_fraction,
                                   rtol=1e-6)
    # The penalty ramp and the replay start are fractions of the schedule, not of the run.
    np.testing.assert_allclose(float(ppo._progress(cfg, jax.numpy.int32(iters))), 1.0, rtol=1e-3)
    # 0 (the default): the schedule spans the whole run.
    whole = dataclasses.replace(cfg, schedule_agent_steps=0)
    assert float(ppo.lr_schedule(whole)(iters * per_iter)) > 2 * cfg.lr * cfg.lr_final_fraction
    np.testing.assert_allclose(float(ppo.lr_schedule(whole)(whole.n_iters * per_iter)),
                               cfg.lr * cfg.lr_final_fraction, rtol=1e-6)
    with pytest.raises(Exception, match="schedule_agent_steps"):
        dataclasses.replace(cfg, schedule_agent_steps=cfg.total_agent_steps + 1)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_resuming_a_run_with_a_removed_field_is_one_clear_line(tmp_path, capsys):
    """A run made by an older lae-jax, whose config holds a field since removed, is refused
    naming the field (no compatibility shims are kept)."""
    from lae_cli import main

    train(TINY, tmp_path, progress=False, stop_after=1)
    cfg_path = tmp_path / "config.json"
    d = json.loads(cfg_path.read_text())
    d["obs_norm"] = False
    cfg_path.write_text(json.dumps(d))
    assert main(["train-policy", "--out", str(tmp_path), "--resume", "--no_progress"]) == 2
    err = capsys.readouterr().err
    assert "obs_norm" in err and "Traceback" not in err


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_init_from_starts_from_a_finished_policy(tmp_path, tiny_run):
    """`init_from` starts a run from a finished policy's actor and critic (log-std included):
    its first chunk is the chunk a run holding those parameters makes, the manifest records
    where it started, and a policy of another network shape fails naming the field."""
    from loops.loop import load_init_params

    src = tiny_run
    warm = dataclasses.replace(TINY, init_from=str(src), seed=3,
                               total_agent_steps=TINY.steps_per_chunk)
    init = load_init_params(warm)
    assert params_fingerprint(init) == read_manifest(src)["params_fingerprint"]
    from lae_cli import main

    (tmp_path / "tiny.json").write_text(TINY.to_json())
    main(["train-policy", "--out", str(tmp_path / "warm"), "--config", str(tmp_path / "tiny.json"),
          "--init_from", str(src), "--seed", "3", "--total_agent_steps",
          str(TINY.steps_per_chunk), "--no_progress"])
    assert TrainConfig.from_file(tmp_path / "warm" / "config.json") == warm
    expected, _ = ppo.chunk_fn(warm)(ppo.init_train_state(warm, params=init))
    got = read_manifest(tmp_path / "warm")
    assert got["params_fingerprint"] == params_fingerprint(
        jax.device_get(expected.params))
    assert got["init_params_fingerprint"] == params_fingerprint(init)
    cold, _ = ppo.chunk_fn(warm)(ppo.init_train_state(dataclasses.replace(warm, init_from="")))
    assert params_fingerprint(jax.device_get(cold.params)) != params_fingerprint(
        jax.device_get(expected.params))
    other = dataclasses.replace(warm, policy=PolicyConfig(width=12))
    with pytest.raises(ArtifactError, match="policy.width"):
        train(other, tmp_path / "other", progress=False)
