"""Goal reaching against collisions for several evaluated policies, in one figure.

    .venv/bin/lae eval-policy --policy RUN --configs 500 --seed-start 1999000000 --json > A.json
    .venv/bin/python bench/probe_frontier.py "shipped=S.json" "probe A=A.json" ... \
        --out docs/figures/probe_frontier.png

Each argument is LABEL=FILE, FILE holding the JSON object of `lae eval-policy --json` (its last
line that parses as one is read; nothing is trained or evaluated). Prints the figures it plots.
Success needs both: a drone succeeds when it reaches its goal without a collision, so a change
that moves a point up and to the right (more reaching, more collisions) may not raise success.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from train.curves import labelled_paths  # noqa: E402

KEYS = ("success_rate", "reached_goal_rate", "collision_rate")


def read_eval(path: Path) -> dict:
    """The last line of `path` that is a JSON object with the eval-policy keys."""
    for line in reversed(path.read_text().splitlines()):
        line = line.strip()
        if not line.startswith("{"):
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if all(k in row for k in KEYS):
            return {k: float(row[k]) for k in KEYS}
    raise ValueError(f"{path}: no JSON line with {', '.join(KEYS)} (lae eval-policy --json)")


def plot(points: dict[str, dict], out: Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 5.0))
    xs = [p["collision_rate"] for p in points.values()]
    ys = [p["reached_goal_rate"] for p in points.values()]
    cs = [p["success_rate"] for p in points.values()]
    sc = ax.scatter(xs, ys, c=cs, cmap="viridis", s=60, edgecolors="k", zorder=3)
    # Labels: to the left of points in the right third, and moved down past a label already
    # placed near the same spot (axes fractions), so that close points stay readable.
    x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
    placed: list[tuple[float, float]] = []
    for (label, p), x, y in zip(points.items(), xs, ys, strict=True):
        fx = (x - x0) / max(x1 - x0, 1e-9)
        fy = (y - y0) / max(y1 - y0, 1e-9)
        dy = 4
        while any(abs(fx - px) < 0.3 and abs(fy + dy / 300 - py) < 0.04 for px, py in placed):
            dy -= 11
        placed.append((fx, fy + dy / 300))
        right = fx > 0.67
        ax.annotate(f"{label} ({p['success_rate']:.3f})", (x, y), textcoords="offset points",
                    xytext=(-6 if right else 6, dy), ha="right" if right else "left",
                    fontsize=8)
    fig.colorbar(sc, ax=ax, label="success rate")
    ax.set_xlabel("collision rate per drone")
    ax.set_ylabel("goal reached (fraction of drones)")
    ax.grid(alpha=0.3)
    ax.set_title(title or "reaching against collisions (label: success)")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("evals", nargs="+", help="LABEL=EVAL_JSON")
    p.add_argument("--out", type=Path, required=True, help="figure file to write")
    p.add_argument("--title", default="")
    a = p.parse_args(argv)
    try:
        points = {label: read_eval(path)
                  for label, path in labelled_paths(a.evals, "probe_frontier").items()}
    except ValueError as e:
        raise SystemExit(f"probe_frontier: {e}") from None
    width = max(len(k) for k in points)
    print(f"{'':{width}}  success  reached  collision rate")
    for label, q in points.items():
        print(f"{label:{width}}  {q['success_rate']:7.3f}  {q['reached_goal_rate']:7.3f}  "
              f"{q['collision_rate']:14.3f}")
    plot(points, a.out, a.title)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
