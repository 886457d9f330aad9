"""Validation success of a run's checkpoints as trained and hover-trimmed, with the offset trimmed.

    .venv/bin/lae select-policy RUN --configs 500 --trim-configs 0 --out RUN/raw
    .venv/bin/lae select-policy RUN --configs 500 --out RUN/trimmed
    .venv/bin/python bench/trim_effect.py RUN/raw RUN/trimmed --out docs/figures/trim_effect.png

Reads the two selections' manifests (nothing is trained or evaluated): the first must have been
made with `--trim-configs 0`, the second with a trim, both over the same checkpoints and
validation configurations. Prints one row per checkpoint (success as trained, trimmed, and the
length of the trimmed offset) and draws them: top, the two success curves; bottom, |offset|.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from lae_jax.artifacts import ArtifactError, read_manifest  # noqa: E402


def read_pair(raw_dir: Path, trimmed_dir: Path) -> list[dict]:
    """Rows {chunk, agent_steps, raw, trimmed, offset} of two selections of one run."""
    sel = {}
    for name, d in (("raw", raw_dir), ("trimmed", trimmed_dir)):
        m = read_manifest(d)
        if "selection" not in m:
            raise ArtifactError(f"{d}: not a `lae select-policy` output (no selection table)")
        sel[name] = m
    if sel["raw"]["selection"].get("trim_configs", 0) or sel["raw"].get("trim"):
        raise ArtifactError(f"{raw_dir}: trimmed; make it with --trim-configs 0")
    if not sel["trimmed"].get("trim"):
        raise ArtifactError(f"{trimmed_dir}: not trimmed (made with --trim-configs 0)")
    for k in ("configs", "seed_start"):
        a, b = sel["raw"]["selection"][k], sel["trimmed"]["selection"][k]
        if a != b:
            raise ArtifactError(f"the two selections differ in their validation {k}: {a} vs {b}")
    raw = {r["chunk"]: r for r in sel["raw"]["selection"]["candidates"]}
    trimmed = {r["chunk"]: r for r in sel["trimmed"]["selection"]["candidates"]}
    if set(raw) != set(trimmed):
        raise ArtifactError(f"the two selections score different checkpoints: {sorted(raw)} vs "
                            f"{sorted(trimmed)}")
    return [{"chunk": c, "agent_steps": raw[c]["agent_steps"],
             "raw": raw[c]["success_rate"], "trimmed": trimmed[c]["success_rate"],
             "offset": float(np.linalg.norm(trimmed[c]["trim_offset"]))}
            for c in sorted(raw)]


def plot(rows: list[dict], out: Path, title: str = "") -> None:
    from matplotlib.figure import Figure

    x = [r["agent_steps"] / 1e6 for r in rows]
    fig = Figure(figsize=(6.4, 5.0), layout="constrained")
    ax, bx = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    ax.plot(x, [r["raw"] for r in rows], "o-", label="as trained")
    ax.plot(x, [r["trimmed"] for r in rows], "s-", label="hover-trimmed")
    ax.set_ylabel("validation success")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title(title or "checkpoint selection with and without the hover trim", fontsize=9)
    bx.plot(x, [r["offset"] for r in rows], "^-", color="C2")
    bx.set_ylabel("|offset| trimmed (m)")
    bx.set_xlabel("agent-steps (M)")
    bx.grid(alpha=0.3)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("raw", type=Path, help="selection made with --trim-configs 0")
    ap.add_argument("trimmed", type=Path, help="selection made with the trim")
    ap.add_argument("--out", type=Path, default=Path("docs/figures/trim_effect.png"))
    ap.add_argument("--title", default="")
    a = ap.parse_args(argv)
    try:
        rows = read_pair(a.raw, a.trimmed)
    except (ArtifactError, OSError, KeyError) as e:
        raise SystemExit(f"trim_effect: {e}") from e
    print(f"{'chunk':>6} {'steps (M)':>9} {'as trained':>10} {'trimmed':>8} {'|offset| m':>10}")
    for r in rows:
        print(f"{r['chunk']:6d} {r['agent_steps'] / 1e6:9.1f} {r['raw']:10.3f} {r['trimmed']:8.3f} "
              f"{r['offset']:10.3f}")
    raw, tr = np.array([r["raw"] for r in rows]), np.array([r["trimmed"] for r in rows])
    print(f"success over the checkpoints: as trained {raw.min():.3f}-{raw.max():.3f}, trimmed "
          f"{tr.min():.3f}-{tr.max():.3f}")
    plot(rows, a.out, a.title)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
