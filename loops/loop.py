"""The host loop of a PPO run: chunks, progress bar, metrics file, validation, checkpoints.

    summary = train(cfg, run_dir)                # fresh run (run_dir must hold no checkpoint)
    summary = train(cfg, run_dir, resume=True)   # continue from the last checkpoint

Run directory: config.json, metrics.jsonl (one JSON line per chunk), checkpoints/, and at the
end params/ (actor + critic), manifest.json (kind "policy") and learning_curve.png.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np
from tqdm.auto import tqdm

from lae_jax.errors import ArtifactError
from lae_jax.files import read_json_lines, write_atomic
from lae_jax.run_artifact import params_fingerprint, save_params, write_manifest
from loops import checkpoint as checkpoints
from loops import ppo, stopping
from loops.config import TrainConfig
from loops.eval_policy import evaluate_policy

KIND = "policy"


def chunk_row(stats: dict, cfg: TrainConfig) -> dict:
    """Per-chunk scalars from the stacked per-iteration stats (iters_per_chunk,)."""
    s = {k: np.asarray(v) for k, v in stats.items()}
    eps = float(s["episodes"].sum())
    drones = eps * cfg.env.n_drones
    row = {k: float(s[k].mean()) for k in ("policy_loss", "value_loss", "approx_kl",
                                           "clip_fraction", "grad_norm", "std", "mean_reward",
                                           "penalty_scale")}
    row["replay_size"] = float(s["replay_size"][-1])
    row["replayed_starts"] = float(s["replayed_starts"].sum())
    row["episodes"] = eps
    if drones > 0:
        row.update(train_success=float(s["success"].sum()) / drones,
                   train_collision_rate=float(s["collided"].sum()) / drones,
                   train_collisions_per_episode=float(s["collisions"].sum()) / eps,
                   train_final_distance=float(s["final_distance"].sum()) / drones,
                   train_return=float(s["return"].sum()) / drones)
    return row


def validate(cfg: TrainConfig, actor_params) -> dict:
    """Deterministic validation on the reserved top of POLICY_TRAIN (never a training world)."""
    seeds = cfg.validation_seed_start + np.arange(cfg.eval_worlds)
    m = evaluate_policy(actor_params, cfg.env, seeds, cfg.policy, batch=cfg.eval_worlds)
    return {f"val_{k}": m[k] for k in ("success_rate", "collision_rate",
                                       "fraction_configs_with_collision", "mean_final_distance")}


def load_init_params(cfg: TrainConfig) -> dict:
    """{'actor', 'critic'} of the finished policy run `cfg.init_from`, checked against the
    run's network config (a mismatch names the field)."""
    from lae_jax.policy import init_policy
    from lae_jax.run_artifact import check_manifest, load_params, read_manifest

    src = Path(cfg.init_from)
    check_manifest(read_manifest(src), KIND, {"policy": cfg.policy.to_dict()})
    # `like` holds the critic too: a directory without one fails here, naming the parameter.
    return load_params(src, like=init_policy(jax.random.PRNGKey(0), cfg.policy))


def _line(row: dict, prev: str) -> str:
    """A metrics row as its line, chained: `prev_sha256` is the sha256 of the line before
    (of '' for the first), so a row another run wrote in between breaks the chain."""
    return json.dumps({**row, "prev_sha256": hashlib.sha256(prev.encode()).hexdigest()}) + "\n"


def write_rows(path: Path, rows: list[dict]) -> str:
    """Rewrite the metrics file with `rows`, chained; returns its last line."""
    lines, prev = [], ""
    for r in rows:
        prev = _line({k: v for k, v in r.items() if k != "prev_sha256"}, prev)
        lines.append(prev)
    write_atomic(path, "".join(lines))
    return prev


def read_rows(path: Path, upto_chunk: int) -> list[dict]:
    """The rows of a metrics file up to chunk `upto_chunk`, their chain checked (a file of an
    older lae-jax, without the chain, is read as it is)."""
    if not path.is_file():
        return []
    pairs = read_json_lines(path, "a run's metrics log")
    rows, prev = [], ""
    chained = bool(pairs) and "prev_sha256" in pairs[0][1]
    for i, (line, row) in enumerate(pairs):
        line += "\n"
        want = hashlib.sha256(prev.encode()).hexdigest()
        if chained and row.get("prev_sha256") != want:
            raise ArtifactError(f"{path}: line {i + 1} does not follow line {i} (another run "
                                "wrote into this run's metrics); the run's log is not its own")
        rows.append(row)
        prev = line
    if any(not isinstance(r.get("chunk"), int) for r in rows):
        raise ArtifactError(f"{path}: a row without an integer 'chunk'; the run's log is "
                            "damaged")
    return [r for r in rows if r["chunk"] <= upto_chunk]


def train(cfg: TrainConfig, run_dir, resume: bool = False, progress: bool = True,
          stop_after: int | None = None, should_stop: Callable[[], bool] | None = None) -> dict:
    """Train (or resume) a run in `run_dir`. `stop_after`: return after that many chunks in
    total without finalising, as a killed run would (used by tests). `should_stop`: checked
    after every chunk (`loops.stopping.check`). Returns the last row."""
    run_dir = Path(run_dir)
    cfg_path, log_path = run_dir / "config.json", run_dir / "metrics.jsonl"
    cfg_dict = cfg.to_dict()
    start, host, rows = 0, {"elapsed_s": 0.0, "time_to_val_success_0.8_s": None}, []
    if cfg.init_from and not resume:
        init = load_init_params(cfg)
        host["init_params_fingerprint"] = params_fingerprint(init)
        ts = ppo.init_train_state(cfg, params=init)
    else:
        ts = ppo.init_train_state(cfg)
    if resume:
        ckpts = checkpoints.checkpoint_dirs(run_dir)
        if not ckpts:
            raise ArtifactError(f"{run_dir}: nothing to resume (no complete checkpoint)")
        ts, host = checkpoints.restore(ckpts[-1], ts, cfg_dict)
        start = host["chunk"]
        rows = read_rows(log_path, start - 1)
    elif checkpoints.checkpoint_dirs(run_dir) or (run_dir / "manifest.json").exists():
        raise ArtifactError(f"{run_dir} already holds a run: pass --resume or use a new dir")
    run_dir.mkdir(parents=True, exist_ok=True)
    write_atomic(cfg_path, cfg.to_json() + "\n")
    last_line = write_rows(log_path, rows)

    fn = ppo.chunk_fn(cfg)
    n_chunks = cfg.n_chunks if stop_after is None else min(cfg.n_chunks, stop_after)
    bar = tqdm(total=cfg.n_chunks * cfg.steps_per_chunk, initial=start * cfg.steps_per_chunk,
               unit="step", unit_scale=True, disable=not progress, dynamic_ncols=True)
    row: dict = rows[-1] if rows else {}
    elapsed = float(host["elapsed_s"])
    for chunk in range(start, n_chunks):
        t0 = time.perf_counter()
        ts, stats = fn(ts)
        stats = jax.device_get(stats)
        stopping.check(should_stop)
        dt = time.perf_counter() - t0
        row = {"chunk": chunk, "agent_steps": (chunk + 1) * cfg.steps_per_chunk,
               "chunk_s": dt, "steps_per_s": cfg.steps_per_chunk / dt}
        row.update(chunk_row(stats, cfg))
        last = chunk == cfg.n_chunks - 1
        if (chunk + 1) % cfg.eval_every == 0 or last:
            row.update(validate(cfg, ts.params["actor"]))
        elapsed += time.perf_counter() - t0
        row["wall_s"] = elapsed
        if (host["time_to_val_success_0.8_s"] is None
                and row.get("val_success_rate", 0.0) >= 0.8):
            host["time_to_val_success_0.8_s"] = elapsed
            host["agent_steps_to_val_success_0.8"] = row["agent_steps"]
        last_line = _line(row, last_line)
        with log_path.open("a") as f:
            f.write(last_line)
        bar.update(cfg.steps_per_chunk)
        bar.set_postfix({k: f"{row[k]:.3g}" for k in ("train_success", "val_success_rate",
                         "train_collision_rate", "train_return", "steps_per_s") if k in row})
        if (chunk + 1) % cfg.checkpoint_every == 0 or last:
            host["elapsed_s"] = elapsed
            checkpoints.save(run_dir, chunk + 1, ts, host, cfg_dict, row, keep=cfg.keep_checkpoints)
    bar.close()
    if stop_after is not None and n_chunks < cfg.n_chunks:
        return row
    return finalise(cfg, run_dir, ts.params, row, host)


def finalise(cfg: TrainConfig, run_dir: Path, params, row: dict, host: dict) -> dict:
    save_params(run_dir, jax.device_get(params))
    metrics = dict(row)
    metrics["time_to_val_success_0.8_s"] = host.get("time_to_val_success_0.8_s")
    metrics["agent_steps_to_val_success_0.8"] = host.get("agent_steps_to_val_success_0.8")
    rows = read_rows(run_dir / "metrics.jsonl", row.get("chunk", 0))
    if rows:
        sps = [r["steps_per_s"] for r in rows[1:]] or [rows[0]["steps_per_s"]]
        metrics["median_steps_per_s"] = float(np.median(sps))  # the first chunk compiles
    write_manifest(run_dir, KIND, cfg.to_dict(), metrics,
                   {"agent_steps": row.get("agent_steps"), "training_wall_s": row.get("wall_s"),
                    "init_params_fingerprint": host.get("init_params_fingerprint")})
    try:
        from loops.curves import plot_learning_curve

        plot_learning_curve(run_dir / "metrics.jsonl", run_dir / "learning_curve.png")
    except Exception as e:  # a figure must never lose a finished run
        print(f"learning curve not drawn: {e}")
    return metrics


def finalise_from_checkpoint(run_dir, note: str | None = None) -> dict:
    """Finish a stopped run from its last checkpoint: params/, manifest.json (with
    `stopped_early`), learning_curve.png. The metrics file is cut at that checkpoint."""
    run_dir = Path(run_dir)
    cfg = TrainConfig.from_file(run_dir / "config.json")
    ckpts = checkpoints.checkpoint_dirs(run_dir)
    if not ckpts:
        raise ArtifactError(f"{run_dir}: no complete checkpoint to finalise from")
    ts, host = checkpoints.restore(ckpts[-1], ppo.init_train_state(cfg), cfg.to_dict())
    rows = read_rows(run_dir / "metrics.jsonl", host["chunk"] - 1)
    write_rows(run_dir / "metrics.jsonl", rows)
    row = dict(rows[-1])
    if "val_success_rate" not in row:  # validate the parameters actually shipped
        row.update(validate(cfg, ts.params["actor"]))
    row["stopped_early"] = True
    row["stopped_note"] = note or f"stopped after chunk {host['chunk']} of {cfg.n_chunks}"
    return finalise(cfg, run_dir, ts.params, row, host)
