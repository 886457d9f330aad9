"""Validation curves of several training runs in one figure (e.g. an ablation).

    .venv/bin/python bench/compare_runs.py "replay, seed 0=runs/v6r" \
        "no replay, seed 0=runs/abl_v6r" --out docs/figures/replay_ablation.png [--smooth 5]

Each argument is LABEL=RUN_DIR (the run's metrics.jsonl is read; nothing is trained or
evaluated). Prints, per run, the mean validation success and collision rate over the last
`--tail` validations, the figures the plot shows at its right end.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from train.curves import (  # noqa: E402
    labelled_paths,
    plot_validation_comparison,
    validation_rows,
)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="LABEL=RUN_DIR")
    p.add_argument("--out", type=Path, required=True, help="figure file to write")
    p.add_argument("--smooth", type=int, default=5, help="running mean over validations")
    p.add_argument("--tail", type=int, default=10, help="validations averaged in the summary")
    p.add_argument("--title", default="")
    a = p.parse_args(argv)
    runs = labelled_paths(a.runs, "compare_runs", what="run")
    try:
        curves = {label: validation_rows(path) for label, path in runs.items()}
    except ValueError as e:
        raise SystemExit(f"compare_runs: {e}") from None
    for label, val in curves.items():
        tail = val[-a.tail:]
        print(f"{label}: {val[-1]['agent_steps'] / 1e6:.0f}M steps; last {len(tail)} validations: "
              f"success {sum(r['val_success_rate'] for r in tail) / len(tail):.3f}, collision "
              f"rate {sum(r['val_collision_rate'] for r in tail) / len(tail):.3f}")
    print(f"wrote {plot_validation_comparison(curves, a.out, a.title, a.smooth)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
