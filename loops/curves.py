"""Learning-curve figure of a run from its metrics.jsonl."""

from __future__ import annotations

from pathlib import Path

from lae_jax.figures_io import save_figure
from lae_jax.files import read_json_lines


def plot_learning_curve(jsonl, png, title: str | None = None,
                        mark_steps: float | None = None) -> Path:
    """Validation/training success, collision rate and return against agent-steps. `mark_steps`:
    draw a vertical line there (e.g. the checkpoint that was shipped)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [row for _, row in read_json_lines(jsonl, "a run's metrics log")]
    steps = [r["agent_steps"] / 1e6 for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    val = [(r["agent_steps"] / 1e6, r) for r in rows if "val_success_rate" in r]
    tr = [(r["agent_steps"] / 1e6, r) for r in rows if "train_success" in r]
    ax = axes[0]
    ax.plot([s for s, _ in val], [r["val_success_rate"] for _, r in val], "o-", ms=3,
            label="validation (deterministic)")
    ax.plot([s for s, _ in tr], [r["train_success"] for _, r in tr], alpha=0.6,
            label="training episodes (stochastic)")
    ax.axhline(0.88, ls="--", c="gray", lw=0.8)
    ax.set(xlabel="agent-steps (M)", ylabel="success rate", ylim=(0, 1))
    ax.legend(fontsize=8)
    ax = axes[1]
    ax.plot([s for s, _ in val], [r["val_collision_rate"] for _, r in val], "o-", ms=3,
            label="validation, per drone")
    ax.plot([s for s, _ in tr], [r["train_collision_rate"] for _, r in tr], alpha=0.6,
            label="training, per drone")
    ax.set(xlabel="agent-steps (M)", ylabel="collision rate")
    ax.legend(fontsize=8)
    ax = axes[2]
    ax.plot([s for s, _ in tr], [r["train_return"] for _, r in tr])
    ax.set(xlabel="agent-steps (M)", ylabel="episode return per drone")
    if mark_steps is not None:
        for ax in axes:
            ax.axvline(mark_steps / 1e6, c="tab:green", lw=1, ls=":")
        axes[0].text(mark_steps / 1e6, 0.95, " shipped", color="tab:green", fontsize=8, va="top")
    minutes = rows[-1]["wall_s"] / 60 if rows else 0.0
    sps = rows[-1]["agent_steps"] / max(rows[-1]["wall_s"], 1e-9) if rows else 0.0
    fig.suptitle(title or f"PPO: {steps[-1] if steps else 0:.0f}M agent-steps in "
                 f"{minutes:.1f} min ({sps / 1e3:.0f}k agent-steps/s overall)", fontsize=10)
    fig.tight_layout()
    png = Path(png)
    save_figure(fig, png, dpi=110)
    return png


def labelled_paths(items, tool: str, what: str = "file") -> dict[str, Path]:
    """Command-line `LABEL=PATH` items -> {label: path}, in order. Exits with a message naming
    `tool` for an item without a label, a path that is not an existing `what` ("file" or
    "run", a directory) or a label given twice."""
    out: dict[str, Path] = {}
    for item in items:
        label, sep, path = item.rpartition("=")
        p = Path(path)
        ok = p.is_file() if what == "file" else p.is_dir()
        if not sep or not label or not ok:
            raise SystemExit(f"{tool}: expected LABEL=PATH with an existing {what}, "
                             f"got {item!r}")
        if label in out:
            raise SystemExit(f"{tool}: label {label!r} given twice")
        out[label] = p
    return out


def validation_rows(path) -> list[dict]:
    """The validation rows of a run directory's (or a file's) metrics.jsonl; at least one."""
    path = Path(path)
    jsonl = path / "metrics.jsonl" if path.is_dir() else path
    rows = [row for _, row in read_json_lines(jsonl, "a run's metrics log")]
    val = [r for r in rows if "val_success_rate" in r]
    if not val:
        raise ValueError(f"{jsonl}: no validation rows")
    return val


def plot_validation_comparison(runs: dict, png, title: str = "",
                               smooth: int = 1) -> Path:
    """Validation success and collision rate against agent-steps for several runs, one line
    each: `runs` maps a label to a run directory, its metrics.jsonl, or the run's
    `validation_rows` already read. `smooth`: a
    centred running mean over this many validation points (1: raw), to see through the +-0.05
    point-to-point noise of a 128-configuration validation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    if not runs:
        raise ValueError("plot_validation_comparison: no runs")
    if smooth < 1:
        raise ValueError(f"smooth must be >= 1, got {smooth}")
    curves = {label: val if isinstance(val, list) else validation_rows(val)
              for label, val in runs.items()}
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for label, val in curves.items():
        x = np.array([r["agent_steps"] / 1e6 for r in val])
        for ax, key in zip(axes, ("val_success_rate", "val_collision_rate"), strict=True):
            y = np.array([r[key] for r in val])
            x_s = x
            if smooth > 1 and len(y) >= smooth:
                y = np.convolve(y, np.ones(smooth) / smooth, mode="valid")
                x_s = x[smooth // 2: smooth // 2 + len(y)]
            ax.plot(x_s, y, "-", lw=1.3, label=label)
    axes[0].set(xlabel="agent-steps (M)", ylabel="validation success rate", ylim=(0, 1))
    axes[0].axhline(0.88, ls="--", c="gray", lw=0.8)
    axes[1].set(xlabel="agent-steps (M)", ylabel="validation collision rate / drone")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    sub = f" (running mean of {smooth} validations)" if smooth > 1 else ""
    fig.suptitle((title or "validation during training") + sub, fontsize=10)
    fig.tight_layout()
    png = Path(png)
    save_figure(fig, png, dpi=110)
    return png
