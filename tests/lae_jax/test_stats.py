"""The paper's metrics and the paired t-test, against hand computations."""

import math

import numpy as np
import pytest
from scipy import stats as sps

from lae_jax import stats


def test_paper_metrics_by_hand():
    coll = np.array([[0, 2, 0], [0, 0, 0], [1, 0, 1], [0, 0, 5]])  # (B=4, N=3)
    succ = np.array([[1, 0, 1], [1, 1, 0], [0, 1, 0], [1, 1, 0]], bool)
    m = stats.paper_metrics(coll, succ)
    assert stats.config_collisions(coll).tolist() == [2, 0, 2, 5]
    assert m["total_collisions"] == 9
    assert m["zero_collision_trajectories"] == 1
    assert m["success_rate"] == pytest.approx(7 / 12)
    assert m["configs"] == 4 and m["drones"] == 12


def test_paper_metrics_reject_bad_shapes():
    with pytest.raises(ValueError, match=r"\(B, N\)"):
        stats.config_collisions(np.zeros(5))
    with pytest.raises(ValueError, match="success"):
        stats.paper_metrics(np.zeros((2, 3)), np.zeros((2, 4), bool))


def test_paired_test_matches_textbook_formulas():
    rng = np.random.default_rng(0)
    base = rng.poisson(3.0, 40)
    edited = np.maximum(base - rng.poisson(1.5, 40), 0)
    r = stats.paired_collision_test(base, edited)
    d = (base - edited).astype(float)
    n, mean, sd = d.size, d.mean(), d.std(ddof=1)
    half = sps.t.ppf(0.975, n - 1) * sd / math.sqrt(n)
    t = mean / (sd / math.sqrt(n))
    assert r["n"] == n and r["df"] == n - 1
    assert r["mean_reduction"] == pytest.approx(mean)
    assert r["ci95"] == pytest.approx([mean - half, mean + half])
    assert r["t"] == pytest.approx(t)
    assert r["p_value"] == pytest.approx(2 * sps.t.sf(abs(t), n - 1))
    assert r["log10_p"] == pytest.approx(math.log10(r["p_value"]))
    assert r["cohens_d"] == pytest.approx(mean / sd)
    assert r["mean_base"] == pytest.approx(base.mean())


@pytest.mark.parametrize("t,df", [(2.0, 5), (8.0, 40), (20.0, 300), (35.0, 2599)])
def test_log10_p_series_agrees_where_p_is_representable(t, df):
    exact = math.log10(2 * sps.t.sf(t, df))
    assert stats.log10_t_pvalue(t, df) == pytest.approx(exact, rel=1e-9)


def test_underflowing_p_reported_as_below_1e_300_with_its_log():
    # The paper's case: 2,600 configurations, mean reduction 1.94, Cohen's d = 1.0.
    rng = np.random.default_rng(1)
    z = rng.standard_normal(2600)
    diff = 1.94 + 1.94 * (z - z.mean()) / z.std(ddof=1)  # exactly mean 1.94, sd 1.94
    base = diff + 10.0
    r = stats.paired_collision_test(base, np.full(2600, 10.0))
    assert r["cohens_d"] == pytest.approx(1.0)
    assert r["p_value"] == 0.0  # float64 underflow
    assert r["p_text"] == "< 1e-300"
    # t = d * sqrt(n) = 51: log10 p about -393, finite and monotone in t.
    assert -400 < r["log10_p"] < -385
    assert stats.log10_t_pvalue(60, 2599) < r["log10_p"]
    half = sps.t.ppf(0.975, 2599) * 1.94 / math.sqrt(2600)
    assert r["ci95"] == pytest.approx([1.94 - half, 1.94 + half])


def test_degenerate_differences():
    same = stats.paired_collision_test([1, 2, 3], [1, 2, 3])
    assert same["p_value"] == 1.0 and same["cohens_d"] == 0.0 and same["t"] is None
    assert same["ci95"] == [0.0, 0.0]
    shift = stats.paired_collision_test([3, 4, 5], [1, 2, 3])
    assert shift["p_value"] == 0.0 and shift["cohens_d"] is None and shift["mean_reduction"] == 2
    with pytest.raises(ValueError, match="at least 2"):
        stats.paired_collision_test([1], [0])
    with pytest.raises(ValueError, match="equal length"):
        stats.paired_collision_test([1, 2], [0, 1, 2])


def test_mean_ci_t_distribution():
    v = [583.0, 600.0, 570.0, 610.0, 590.0]
    r = stats.mean_ci(v)
    half = sps.t.ppf(0.975, 4) * np.std(v, ddof=1) / math.sqrt(5)
    assert r["mean"] == pytest.approx(590.6)
    assert r["ci95"] == pytest.approx([590.6 - half, 590.6 + half])
    assert r["k"] == 5 and r["values"] == v
    one = stats.mean_ci([3.0])
    assert one["ci95"] is None and one["mean"] == 3.0
    with pytest.raises(ValueError):
        stats.mean_ci([])


def test_reduction_is_the_percentage_removed_exactly():
    base, edited = np.array([3, 0, 5, 2], np.int64), np.array([1, 1, 0, 2], np.int64)
    want = 100.0 * (10 - 4) / 10  # the float the reports have always held, bit for bit
    assert stats.reduction(base, edited) == want
    assert stats.reduction(10, 4) == want and stats.reduction(4378, 1098) == 100.0 * 3280 / 4378
    assert stats.reduction(base.astype(np.float64), edited.astype(np.float64)) == want
    assert stats.reduction_ci(base, edited)["reduction_pct"] == want
    assert stats.reduction(0, 3) is None and stats.reduction(np.zeros(4, int), edited) is None
    assert stats.reduction(2, 5) == -150.0  # more collisions after: a negative reduction
