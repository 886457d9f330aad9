"""The paper's evaluation metrics (Sec. V-A) and statistics (Sec. V-B), as pure functions.

Definitions, per configuration (one world: its seed and EnvConfig) of B evaluated ones:

* collisions of a configuration = sum over its N drones of the per-drone episode metric
  `collisions` (drone-drone plus drone-obstacle events after the 1.5 s grace period; floor
  and wall contacts are not counted). **total collisions** = sum over all configurations.
* a **zero-collision trajectory** = a configuration with 0 such collisions. The evaluation set
  is selected so that the base policy has 0 of them by construction.
* **average success rate** = mean over all drones of all configurations of `success` (reached
  its goal at the end of the episode and never collided).

Statistics: a paired t-test (`scipy.stats`) on the per-configuration differences
base - edited of the collision counts, with the mean reduction, its 95% CI, the two-sided
p-value (and its log10, computed analytically where the float underflows to 0, as the
paper's p < 1e-300 does), and Cohen's d for paired samples = mean(diff) / sd(diff) (ddof 1).
Over K repeated stochastic runs, `mean_ci` gives the mean and the t-distribution 95% CI.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import special
from scipy import stats as sps

# Below this a p-value is reported as "< 1e-300" (the paper's wording) with its log10.
P_FLOOR = 1e-300


def config_collisions(collisions) -> np.ndarray:
    """Per-drone `collisions` (B, N) -> per-configuration collision counts (B,) int64."""
    c = np.asarray(collisions)
    if c.ndim != 2:
        raise ValueError(f"collisions: expected per-drone counts shaped (B, N), got {c.shape}")
    return c.astype(np.int64).sum(axis=1)


def paper_metrics(collisions, success) -> dict:
    """The three metrics of the paper from per-drone arrays (B, N):
    {'total_collisions': int, 'zero_collision_trajectories': int, 'success_rate': float,
    'configs': B, 'drones': B * N}."""
    per_config = config_collisions(collisions)
    s = np.asarray(success)
    if s.shape != np.shape(collisions):
        raise ValueError(f"success: shape {s.shape} differs from collisions "
                         f"{np.shape(collisions)}")
    return {
        "configs": int(per_config.size),
        "drones": int(s.size),
        "total_collisions": int(per_config.sum()),
        "zero_collision_trajectories": int(np.sum(per_config == 0)),
        "success_rate": float(np.mean(s.astype(np.float64))),
    }


def log10_t_pvalue(t: float, df: float) -> float:
    """log10 of the two-sided p-value of Student's t with `df` degrees of freedom, accurate
    where p itself underflows: p = I_x(df/2, 1/2) with x = df / (df + t^2), and
    I_x(a, b) = x^a (1 - x)^b / (a B(a, b)) 2F1(a + b, 1; a + 1; x)."""
    t = abs(float(t))
    if not math.isfinite(t):
        return -math.inf
    a, b = 0.5 * df, 0.5
    x = df / (df + t * t)
    if x > 0.5:  # p is large: the library value is exact enough and the series is slow
        return math.log10(2.0 * sps.t.sf(t, df))
    log_i = (a * math.log(x) + b * math.log1p(-x) - math.log(a) - special.betaln(a, b)
             + math.log(special.hyp2f1(a + b, 1.0, a + 1.0, x)))
    return log_i / math.log(10.0)


def _p_text(p: float, log10_p: float | None) -> str:
    if log10_p is not None and log10_p < math.log10(P_FLOOR):
        return "< 1e-300"
    if log10_p == -math.inf:
        return "0"
    return f"{p:.3g}"


def paired_collision_test(base, edited, confidence: float = 0.95) -> dict:
    """Paired t-test on per-configuration collision counts base (B,) and edited (B,).

    Returns {'n', 'mean_base', 'mean_edited', 'mean_reduction' (mean of base - edited),
    'ci95' [lo, hi] of that mean, 'sd_diff', 't', 'df', 'p_value' (float; 0.0 on
    underflow), 'log10_p' (None when p is exactly 0 with zero spread), 'p_text' (e.g.
    "< 1e-300"), 'cohens_d' (mean / sd of the differences; None when sd is 0)}.
    """
    base = np.asarray(base, np.float64)
    edited = np.asarray(edited, np.float64)
    if base.ndim != 1 or base.shape != edited.shape:
        raise ValueError(f"paired test: expected two 1-D arrays of equal length, got "
                         f"{base.shape} and {edited.shape}")
    n = base.size
    if n < 2:
        raise ValueError(f"paired test: needs at least 2 configurations, got {n}")
    diff = base - edited
    mean = float(diff.mean())
    sd = float(diff.std(ddof=1))
    out = {"n": int(n), "mean_base": float(base.mean()), "mean_edited": float(edited.mean()),
           "mean_reduction": mean, "sd_diff": sd, "df": int(n - 1)}
    if sd == 0.0:  # every difference equal: t is 0/0 (all zero) or infinite (JSON: None)
        out.update(ci95=[mean, mean], t=None, p_value=1.0 if mean == 0 else 0.0,
                   log10_p=0.0 if mean == 0 else None, cohens_d=0.0 if mean == 0 else None,
                   p_text="1" if mean == 0 else "0 (all differences equal)")
        return out
    res = sps.ttest_rel(base, edited)
    t, p = float(res.statistic), float(res.pvalue)
    ci = res.confidence_interval(confidence)
    log10_p = math.log10(p) if p >= P_FLOOR else log10_t_pvalue(t, n - 1)
    out.update(ci95=[float(ci.low), float(ci.high)], t=t, p_value=p, log10_p=log10_p,
               p_text=_p_text(p, log10_p), cohens_d=mean / sd)
    return out


def mean_ci(values, confidence: float = 0.95) -> dict:
    """Mean of K values (K,) with the t-distribution CI over the K runs:
    {'mean', 'ci95' [lo, hi] (None when K < 2), 'sd', 'k', 'values'}."""
    v = np.asarray(values, np.float64)
    if v.ndim != 1 or v.size == 0:
        raise ValueError(f"mean_ci: expected a non-empty 1-D sequence, got shape {v.shape}")
    k = v.size
    mean = float(v.mean())
    if k < 2:
        return {"mean": mean, "ci95": None, "sd": None, "k": 1, "values": v.tolist()}
    sd = float(v.std(ddof=1))
    half = float(sps.t.ppf(0.5 + confidence / 2.0, k - 1)) * sd / math.sqrt(k)
    return {"mean": mean, "ci95": [mean - half, mean + half], "sd": sd, "k": int(k),
            "values": v.tolist()}


def reduction(base, edited) -> float | None:
    """Collisions removed in percent, 100 (base - edited) / base, from two totals or from
    per-configuration counts (B,) (summed); None when the base has no collision. The one
    place the reduction is computed."""
    b, e = np.sum(base), np.sum(edited)
    if b == 0:
        return None
    return float(100.0 * (b - e) / b)


def reduction_ci(base, edited, confidence: float = 0.95, resamples: int = 2000,
                 seed: int = 0) -> dict:
    """Collisions removed (`reduction`) over configurations with
    per-configuration counts base (B,) and edited (B,), with a paired percentile bootstrap CI
    (`scipy.stats.bootstrap`: configurations resampled with replacement, `resamples` times,
    seeded): {'reduction_pct', 'ci95' [lo, hi]}; None values when the base has no collision."""
    b = np.asarray(base, np.float64)
    e = np.asarray(edited, np.float64)
    if b.ndim != 1 or b.shape != e.shape or b.size == 0:
        raise ValueError(f"reduction_ci: expected two 1-D arrays of equal length, got "
                         f"{b.shape} and {e.shape}")
    pct = reduction(b, e)
    if pct is None:
        return {"reduction_pct": None, "ci95": [None, None]}
    if b.size < 2:  # nothing to resample
        return {"reduction_pct": pct, "ci95": [pct, pct]}

    def removed(sb, se, axis=-1):
        total = sb.sum(axis)
        return 100.0 * (total - se.sum(axis)) / np.maximum(total, 1e-12)

    ci = sps.bootstrap((b, e), removed, paired=True, vectorized=True, n_resamples=resamples,
                       confidence_level=confidence, method="percentile",
                       rng=np.random.default_rng(seed)).confidence_interval
    return {"reduction_pct": pct, "ci95": [float(ci.low), float(ci.high)]}
