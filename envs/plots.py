"""Trajectory figures in the paper's style: top-down and 3-D views of one world's rollout,
columns drawn to scale, trajectories coloured by speed, collisions marked, drones numbered.

Uses `matplotlib.figure.Figure` directly (no pyplot state), so it works headless.

    fig = plot_rollout(config, world_trace(result, b=0), title="seed 42")
    fig.savefig("rollout.png", dpi=150)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from envs.config import EnvConfig
from envs.state import COLLISION_KINDS

_KIND_MARKERS = {"drone": ("X", "tab:red"), "obstacle": ("X", "black"),
                 "floor": ("v", "tab:brown"), "wall": ("s", "tab:purple")}


@dataclass
class WorldTrace:
    """One world's rollout as numpy arrays: pos/vel (T, N, 3), events (T, N, 4) bool,
    start/goal (N, 3), obstacles (M, 2)."""

    pos: np.ndarray
    vel: np.ndarray
    events: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    obstacles: np.ndarray
    seed: int = -1


def world_trace(result, b: int = 0, initial=None) -> WorldTrace:
    """Pick world `b` out of a batched `envs.runner.rollout(..., record=True)` result.
    `initial` is the batched start State (for the start positions); without it the first
    recorded position is used."""
    tr = result.trace
    w = result.state.pipeline_state
    pos = np.asarray(tr["pos"][:, b])
    start = np.asarray(initial.pipeline_state.pos[b]) if initial is not None else pos[0]
    return WorldTrace(
        pos=pos,
        vel=np.asarray(tr["vel"][:, b]),
        events=np.asarray(tr["events"][:, b]),
        start=start,
        goal=np.asarray(w.goal[b]),
        obstacles=np.asarray(w.obstacles[b]),
        seed=int(w.seed[b]),
    )


def _speed(vel: np.ndarray) -> np.ndarray:
    return np.linalg.norm(vel, axis=-1)


def draw_top_down(ax, config: EnvConfig, tr: WorldTrace, norm: Normalize | None = None,
                  cmap: str = "viridis", numbers: bool = True):
    """Top-down view on `ax`. Returns the LineCollection of the last drone (for a colour bar)."""
    half_x, half_y = config.room_size[0] / 2, config.room_size[1] / 2
    for c in tr.obstacles:
        if np.all(np.abs(c) < 1e3):  # skip the empty-room sentinel
            ax.add_patch(Circle(c, config.obstacle_radius, color="0.55", alpha=0.8, lw=0))
    speed = _speed(tr.vel)
    norm = norm or Normalize(0.0, max(float(speed.max()), 1e-3))
    lc = None
    for i in range(tr.pos.shape[1]):
        xy = tr.pos[:, i, :2]
        seg = np.stack([xy[:-1], xy[1:]], axis=1)
        lc = LineCollection(seg, cmap=cmap, norm=norm, linewidths=1.6)
        lc.set_array(speed[1:, i])
        ax.add_collection(lc)
        ax.plot(*tr.start[i, :2], "o", ms=5, mfc="white", mec="black", zorder=3)
        ax.plot(*tr.goal[i, :2], "*", ms=11, color="gold", mec="black", zorder=3)
        if numbers:
            ax.annotate(str(i), tr.start[i, :2], textcoords="offset points", xytext=(4, 4),
                        fontsize=8)
    for k, kind in enumerate(COLLISION_KINDS):
        t, i = np.nonzero(tr.events[:, :, k])
        m, col = _KIND_MARKERS[kind]
        late = config.counted(t)  # what the metrics count
        if late.any():
            ax.scatter(tr.pos[t[late], i[late], 0], tr.pos[t[late], i[late], 1], marker=m, s=60,
                       c=col, zorder=4, label=f"{kind} collision")
        if (~late).any():  # contacts of the grace period: drawn hollow, not counted
            ax.scatter(tr.pos[t[~late], i[~late], 0], tr.pos[t[~late], i[~late], 1], marker=m,
                       s=60, facecolors="none", edgecolors=col, zorder=4,
                       label=f"{kind} contact, first {config.grace_steps * config.policy_dt:g} s")
    ax.set_xlim(-half_x, half_x)
    ax.set_ylim(-half_y, half_y)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return lc


def draw_3d(ax, config: EnvConfig, tr: WorldTrace, norm: Normalize | None = None,
            cmap: str = "viridis") -> None:
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    speed = _speed(tr.vel)
    norm = norm or Normalize(0.0, max(float(speed.max()), 1e-3))
    theta = np.linspace(0, 2 * np.pi, 24)
    top = config.room_size[2] * 0.6  # columns are floor-to-ceiling; draw the flown band
    for c in tr.obstacles:
        if np.all(np.abs(c) < 1e3):
            x = c[0] + config.obstacle_radius * np.cos(theta)
            y = c[1] + config.obstacle_radius * np.sin(theta)
            xs, zs = np.meshgrid(x, [0.0, top])
            ys, _ = np.meshgrid(y, [0.0, top])
            ax.plot_surface(xs, ys, zs, color="0.6", alpha=0.25, linewidth=0)
    for i in range(tr.pos.shape[1]):
        p = tr.pos[:, i]
        seg = np.stack([p[:-1], p[1:]], axis=1)
        lc = Line3DCollection(seg, cmap=cmap, norm=norm, linewidths=1.4)
        lc.set_array(speed[1:, i])
        ax.add_collection3d(lc)
        ax.scatter(*tr.goal[i], marker="*", s=60, color="gold", edgecolors="black")
    for k, kind in enumerate(COLLISION_KINDS):
        t, i = np.nonzero(tr.events[:, :, k])
        if len(t):
            m, col = _KIND_MARKERS[kind]
            ax.scatter(tr.pos[t, i, 0], tr.pos[t, i, 1], tr.pos[t, i, 2], marker=m, s=50, c=col)
    hx, hy = config.room_size[0] / 2, config.room_size[1] / 2
    ax.set_xlim(-hx, hx)
    ax.set_ylim(-hy, hy)
    ax.set_zlim(0, top)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")


def plot_rollout(config: EnvConfig, tr: WorldTrace, title: str | None = None) -> Figure:
    """Top-down and 3-D views of one world, side by side, one speed colour scale."""
    fig = Figure(figsize=(12, 5.5), layout="constrained")
    norm = Normalize(0.0, max(float(_speed(tr.vel).max()), 1e-3))
    ax = fig.add_subplot(1, 2, 1)
    lc = draw_top_down(ax, config, tr, norm)
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, loc="upper right", fontsize=7)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    draw_3d(ax3, config, tr, norm)
    if lc is not None:
        fig.colorbar(lc, ax=[ax, ax3], label="speed [m/s]", shrink=0.8)
    fig.suptitle(title or f"configuration {tr.seed}")
    return fig


def plot_pair(config: EnvConfig, left: WorldTrace, right: WorldTrace,
              titles: tuple[str, str] = ("base policy", "with LAE"),
              suptitle: str | None = None) -> Figure:
    """The same world twice, top-down, one colour scale (the paper's Fig. 5 layout)."""
    fig = Figure(figsize=(12, 5.8), layout="constrained")
    vmax = max(float(_speed(left.vel).max()), float(_speed(right.vel).max()), 1e-3)
    norm = Normalize(0.0, vmax)
    axes = [fig.add_subplot(1, 2, k + 1) for k in range(2)]
    lc = None
    for ax, tr, t in zip(axes, (left, right), titles, strict=True):
        lc = draw_top_down(ax, config, tr, norm)
        n = int(tr.events[config.counted(np.arange(len(tr.events))), :, :2].sum())  # counted
        ax.set_title(f"{t}: {n} collision{'s' if n != 1 else ''}")
    if lc is not None:
        fig.colorbar(lc, ax=axes, label="speed [m/s]", shrink=0.8)
    if suptitle:
        fig.suptitle(suptitle)
    return fig
