"""Safety labels (eq. 1) and LCWM training windows (Sec. IV-C), from per-drone collision times.

Time indexing: trace index t is one policy step. Z_t is the latent the policy computed from the
observation at the start of step t, and `events[t]` is True when step t's transition produced a
new collision (drone-drone or drone-obstacle). A collision at t_c is therefore attributed to the
latent Z_{t_c} of the step that ran into it.

- Label (eq. 1): Z_t is *unsafe* iff some collision time t_c satisfies 0 <= t_c - t <= H.
- LCWM window (matching `lae_jax.editor`'s reading of Algorithm 1: the history is the last n
  latents, Z_t included): for every collision time t_c and every t in [t_c - H, t_c] with
  t - n + 1 >= 0, the history [Z_{t-n+1}, ..., Z_t] (n latents, oldest first) and the target
  Z_{t*}, t* = min(t + m, t_next) with t_next the first collision at or after t: never past a
  collision instant (with collisions at 100 and 150, the history ending at 95 targets Z_100,
  not Z_105, in the windows of both).

Windows are not materialised on disk (n + 1 copies of each latent would not fit the budget):
`window_index` lists (trajectory, t, t*) triples and `gather_windows` builds minibatches from
the stored latent trajectories.
"""

from __future__ import annotations

import numpy as np

NO_COLLISION = np.iinfo(np.int64).max // 2


def check_horizons(horizon_h: int, history_n: int, lookahead_m: int) -> None:
    if horizon_h < 1:
        raise ValueError(f"horizon_h: must be >= 1, got {horizon_h}")
    if history_n < 1:
        raise ValueError(f"history_n: must be >= 1, got {history_n}")
    if lookahead_m < 1:
        raise ValueError(f"lookahead_m: must be >= 1, got {lookahead_m}")
    if horizon_h < lookahead_m:
        raise ValueError(
            f"horizon_h ({horizon_h}) < lookahead_m ({lookahead_m}): the LCWM would be asked to "
            "predict beyond the unsafe window the classifier marks"
        )


def steps_to_next_collision(events: np.ndarray) -> np.ndarray:
    """events (T, ...) bool -> (T, ...) int: t_c - t for the first t_c >= t with a collision,
    or `NO_COLLISION` (larger than any horizon) where there is none."""
    events = np.asarray(events, bool)
    t_len = events.shape[0]
    out = np.empty(events.shape, np.int64)
    nxt = np.full(events.shape[1:], NO_COLLISION, np.int64)  # "no collision ahead"
    for t in range(t_len - 1, -1, -1):
        nxt = np.where(events[t], t, nxt)
        out[t] = np.where(nxt == NO_COLLISION, NO_COLLISION, nxt - t)
    return out


def unsafe_labels(events: np.ndarray, horizon_h: int) -> np.ndarray:
    """Eq. 1. events (T, ...) bool -> labels (T, ...) bool, True = unsafe."""
    if horizon_h < 0:
        raise ValueError(f"horizon_h: must be >= 0, got {horizon_h}")
    return steps_to_next_collision(events) <= horizon_h


def window_index(events: np.ndarray, horizon_h: int, history_n: int,
                 lookahead_m: int) -> np.ndarray:
    """LCWM windows of a batch of trajectories.

    events (T, D) bool, one column per drone trajectory -> int64 array (K, 3) of
    (trajectory d, t, t*) for every collision t_c of d and t in [t_c - H, t_c] with
    t >= n - 1, t* = min(t + m, first collision of d at or after t). Rows are ordered by
    (d, t_c, t); a t inside the windows of two collisions appears once per collision, as the
    paper's construction has it.
    """
    check_horizons(horizon_h, history_n, lookahead_m)
    events = np.asarray(events, bool)
    if events.ndim != 2:
        raise ValueError(f"events: expected (T, D), got shape {events.shape}")
    rows = []
    for d in range(events.shape[1]):
        times = np.nonzero(events[:, d])[0]
        for t_c in times:
            t = np.arange(max(t_c - horizon_h, history_n - 1), t_c + 1)
            if t.size:
                t_next = times[np.searchsorted(times, t, side="left")]  # <= t_c: t_c is one
                rows.append(np.stack([np.full_like(t, d), t,
                                      np.minimum(t + lookahead_m, t_next)], -1))
    if not rows:
        return np.zeros((0, 3), np.int64)
    return np.concatenate(rows).astype(np.int64)


def gather_windows(latents: np.ndarray, index: np.ndarray, history_n: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """latents (T, D, d), index (K, 3) from `window_index` -> (history (K, n, d), target (K, d)).
    Works on numpy and on jax arrays alike."""
    d_idx, t, t_star = index[:, 0], index[:, 1], index[:, 2]
    offsets = np.arange(-history_n + 1, 1)
    hist = latents[t[:, None] + offsets[None, :], d_idx[:, None]]
    return hist, latents[t_star, d_idx]
