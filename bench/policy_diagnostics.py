"""Where a policy fails: goal near-misses per scenario, and the geometry of its column contacts.

    python bench/policy_diagnostics.py [--policy RUN_DIR] [--configs 200] [--seed-start S]

Deterministic episodes on validation configurations by default (the reserved top of
POLICY_TRAIN, as `lae select-policy`), never the `eval-policy` range. Prints, per scenario, the
goal-reached rate, the fraction of drones that end 0.5-0.9 m from their goal (just outside
o_random's 0.5 m radius) and the median final distance; then, for the first column contact of
every drone that has one (after the 1.5 s grace period): the fraction that were head-on
(velocity within 45 degrees of the direction to the column's axis), the speed at contact, the
body-to-column gap 0.5 s before, and how often the column stood between the drone and its goal;
then the goal-reached rate by the initial distance to the goal, and how often the drones that
miss their goal, and those that reach it, touched the floor or a wall (after the grace period),
and the fraction of the self encoder's tanh units that saturate (|pre-activation| > 2) in the
first observation, by the same distance bins; and, for the drones that miss, percentiles of
their final distance, their mean speed over the last 3 s, their gap to the nearest column at
the end and the progress they made.
The README's reward-shaping notes quote this script.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from envs import EnvConfig, make_worlds, rollout  # noqa: E402
from envs.state import FLOOR, OBSTACLE, WALL  # noqa: E402
from lae_jax.seeds import POLICY_TRAIN  # noqa: E402
from train.cli import load_policy  # noqa: E402
from train.eval_policy import deterministic_act_fn  # noqa: E402

SCENARIOS = ("o_random", "o_static_same_goal")


def diagnose(policy=None, configs: int = 200, seed_start: int | None = None) -> dict:
    actor, pcfg, _ = load_policy(policy)
    cfg = EnvConfig()
    start = POLICY_TRAIN[1] - 1_000_000 if seed_start is None else seed_start
    worlds = make_worlds(cfg, np.arange(start, start + configs, dtype=np.int64).astype(np.uint32))
    res = rollout(cfg, deterministic_act_fn(pcfg), actor, worlds, cfg.episode_steps,
                  record=True)
    ws = res.state.pipeline_state
    pos, vel = np.asarray(res.trace["pos"]), np.asarray(res.trace["vel"])
    events = np.asarray(res.trace["events"])
    goal, scen = np.asarray(ws.goal), np.asarray(ws.scenario)
    columns = np.asarray(worlds.pipeline_state.obstacles)
    m = {k: np.asarray(v) for k, v in res.metrics.items()}
    final = np.linalg.norm(pos[-1] - goal, axis=-1)
    out: dict = {"configs": configs, "seed_start": start, "scenarios": {}}
    for s, name in enumerate(SCENARIOS):
        sel = scen == s
        if not sel.any():
            continue
        out["scenarios"][name] = {
            "drones": int(sel.sum() * cfg.n_drones),
            "reached": float(m["reached_goal"][sel].mean()),
            "success": float(m["success"][sel].mean()),
            "near_miss_0.5_0.9m": float(((final[sel] > 0.5) & (final[sel] < 0.9)).mean()),
            "median_final_distance": float(np.median(final[sel])),
        }
    g = cfg.grace_steps
    t, b, n = np.nonzero(events[g:, :, :, OBSTACLE])
    first: dict = {}
    for ti, bi, ni in zip(t + g, b, n, strict=True):
        first.setdefault((int(bi), int(ni)), int(ti))
    rows = []
    lookback = int(round(0.5 / cfg.policy_dt))
    for (bi, ni), ti in first.items():
        p, v = pos[ti - 1, bi, ni, :2], vel[ti - 1, bi, ni, :2]
        d = np.linalg.norm(columns[bi] - p, axis=-1)
        c = columns[bi][np.argmin(d)]
        u = (c - p) / max(np.linalg.norm(c - p), 1e-9)
        speed = float(np.linalg.norm(v))
        p0 = pos[max(ti - lookback, 0), bi, ni, :2]
        gap0 = (np.linalg.norm(columns[bi] - p0, axis=-1).min() - cfg.obstacle_radius
                - cfg.vehicle.arm)
        to_goal = goal[bi, ni, :2] - p
        to_goal = to_goal / max(np.linalg.norm(to_goal), 1e-9)
        rows.append((float(v @ u) / max(speed, 1e-9), speed, gap0, float(to_goal @ u)))
    r = np.asarray(rows).reshape(-1, 4)
    out["first_column_contacts"] = {
        "count": len(r),
        "head_on_fraction": float((r[:, 0] > np.cos(np.pi / 4)).mean()) if len(r) else None,
        "median_speed": float(np.median(r[:, 1])) if len(r) else None,
        "median_gap_0.5s_before": float(np.median(r[:, 2])) if len(r) else None,
        "column_toward_goal_fraction": float((r[:, 3] > 0.5).mean()) if len(r) else None,
    }
    g0 = np.linalg.norm(pos[0] - goal, axis=-1)
    reached = m["reached_goal"].astype(bool)
    out["reached_by_initial_distance"] = [
        {"from_m": lo, "to_m": hi, "drones": int(sel.sum()),
         "reached": float(reached[sel].mean())}
        for lo, hi in DISTANCE_BINS if (sel := (g0 >= lo) & (g0 < hi)).any()]
    first = np.asarray(worlds.obs)[..., : pcfg.self_dim]  # (B, N, 19)
    enc = actor["trunk"]["self_encoder"]
    pre = first @ np.asarray(enc["kernel"]) + np.asarray(enc["bias"])
    saturated = (np.abs(pre) > 2.0).mean(-1)
    for row in out["reached_by_initial_distance"]:
        sel = (g0 >= row["from_m"]) & (g0 < row["to_m"])
        row["saturated_self_units"] = float(saturated[sel].mean())
    touched = {k: events[g:, :, :, i].any(0) for k, i in (("floor", FLOOR), ("wall", WALL))}
    out["room_contacts"] = {
        who: {"drones": int(sel.sum()),
              **{k: float(v[sel].mean()) if sel.any() else None for k, v in touched.items()}}
        for who, sel in (("missed_goal", ~reached), ("reached_goal", reached))}
    # Where the drones that miss end: moving or stopped, and how close to a column.
    speed = np.linalg.norm(vel, axis=-1)  # (T, B, N)
    last_3s = speed[-int(round(3.0 / cfg.policy_dt)):].mean(0)
    col_gap = (np.linalg.norm(pos[-1][:, :, None, :2] - columns[:, None, :, :], axis=-1).min(-1)
               - cfg.obstacle_radius - cfg.vehicle.arm)  # body-to-column-surface gap at the end
    # Columns in the way: how many collision discs (column radius + arm) the straight horizontal
    # segment from the start to the goal crosses, and the reaching rate by that count; and, for
    # the drones that miss, whether a column stands on the line from where they end to the goal.
    contact = cfg.obstacle_radius + cfg.vehicle.arm
    blocked0 = columns_on_segment(pos[0, ..., :2], goal[..., :2], columns, contact)
    out["reached_by_columns_in_the_way"] = [
        {"columns": k, "drones": int(sel.sum()), "reached": float(reached[sel].mean())}
        for k in (0, 1, 2) if (sel := (blocked0 == k if k < 2 else blocked0 >= 2)).any()]
    blocked_end = columns_on_segment(pos[-1, ..., :2], goal[..., :2], columns, contact)
    out["missed_goal_column_in_the_way_at_end"] = (
        float((blocked_end[~reached] >= 1).mean()) if (~reached).any() else None)
    out["missed_goal_end"] = {
        k: [float(x) for x in np.percentile(v[~reached], (10, 50, 90))] if (~reached).any()
        else None
        for k, v in (("final_distance", final), ("mean_speed_last_3s", last_3s),
                     ("column_gap", col_gap), ("progress", g0 - final))}
    return out


def columns_on_segment(p: np.ndarray, g: np.ndarray, columns: np.ndarray,
                       radius: float) -> np.ndarray:
    """p, g (B, N, 2), columns (B, M, 2) -> (B, N) how many discs of `radius` around the column
    axes the straight segment p -> g passes through."""
    d = g - p
    length = np.linalg.norm(d, axis=-1, keepdims=True)
    u = d / np.maximum(length, 1e-9)
    w = columns[:, None, :, :] - p[:, :, None, :]  # (B, N, M, 2)
    s = np.clip(np.einsum("bnmk,bnk->bnm", w, u), 0.0, length)
    closest = p[:, :, None, :] + s[..., None] * u[:, :, None, :]
    return (np.linalg.norm(columns[:, None] - closest, axis=-1) < radius).sum(-1)


DISTANCE_BINS = ((0, 2), (2, 4), (4, 5), (5, 6), (6, 7), (7, 8), (8, 15))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", type=Path, default=None, help="policy run (default: shipped)")
    p.add_argument("--configs", type=int, default=200)
    p.add_argument("--seed-start", type=int, default=None,
                   help="first seed (default: the validation range)")
    a = p.parse_args(argv)
    if a.configs < 1:
        raise SystemExit("--configs must be >= 1")
    out = diagnose(a.policy, a.configs, a.seed_start)
    print(f"policy {a.policy or 'shipped'}: {out['configs']} configurations from seed "
          f"{out['seed_start']}, deterministic")
    for name, s in out["scenarios"].items():
        print(f"  {name:20s} {s['drones']:5d} drones: reached {s['reached']:.3f}, success "
              f"{s['success']:.3f}, ending 0.5-0.9 m from the goal {s['near_miss_0.5_0.9m']:.3f},"
              f" median final distance {s['median_final_distance']:.2f} m")
    f = out["first_column_contacts"]
    if f["count"]:
        print(f"  first column contacts: {f['count']}; head-on {f['head_on_fraction']:.2f}, "
              f"median speed {f['median_speed']:.2f} m/s, median gap 0.5 s before "
              f"{f['median_gap_0.5s_before']:.2f} m, column toward the goal "
              f"{f['column_toward_goal_fraction']:.2f}")
    else:
        print("  no column contacts")
    print("  reached by initial distance to the goal: " + ", ".join(
        f"{b['from_m']}-{b['to_m']} m {b['reached']:.3f} ({b['drones']})"
        for b in out["reached_by_initial_distance"]))
    print("  saturated self-encoder units in the first observation, same bins: " + ", ".join(
        f"{b['saturated_self_units']:.2f}" for b in out["reached_by_initial_distance"]))
    for who, c in out["room_contacts"].items():
        if c["drones"]:
            print(f"  {who.replace('_', ' ')} ({c['drones']} drones): touched the floor "
                  f"{c['floor']:.2f}, a wall {c['wall']:.2f}")
    print("  reached by the columns on the straight line from the start to the goal: " + ", ".join(
        f"{b['columns']}{'+' if b['columns'] == 2 else ''}: {b['reached']:.3f} ({b['drones']})"
        for b in out["reached_by_columns_in_the_way"]))
    if out["missed_goal_column_in_the_way_at_end"] is not None:
        print("  drones that miss their goal with a column on the line from where they end to "
              f"the goal: {out['missed_goal_column_in_the_way_at_end']:.2f}")
    e = out["missed_goal_end"]
    if e is not None and e["final_distance"] is not None:
        names = {"final_distance": "final distance to the goal (m)",
                 "mean_speed_last_3s": "mean speed over the last 3 s (m/s)",
                 "column_gap": "gap to the nearest column at the end (m)",
                 "progress": "initial minus final distance (m)"}
        print("  drones that miss their goal, 10th/50th/90th percentiles: " + "; ".join(
            f"{names[k]} {' / '.join(f'{x:.2f}' for x in v)}" for k, v in e.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
