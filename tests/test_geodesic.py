"""The geodesic progress potential: path length to the goal around the columns."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from envs import EnvConfig
from envs.config import ConfigError
from envs.geodesic import clearance_radius, horizontal_path_length, path_length
from envs.reward import reward

R = 0.45
FAR = [1e6, 1e6]  # the empty room's sentinel column


def _h(p, g, obstacles, radius=R):
    return float(horizontal_path_length(jnp.asarray(p, jnp.float32), jnp.asarray(g, jnp.float32),
                                        jnp.asarray(obstacles, jnp.float32), radius))


def _brute_one_disc(p, g, c, radius, n=1441):
    """Shortest path around one disc, independently: straight if the segment misses the disc,
    else min over rim points q1 visible from p and q2 visible from g of
    |p - q1| + rim arc(q1, q2) + |q2 - g|."""
    p, g, c = (np.asarray(v, np.float64) for v in (p, g, c))
    u = p - g
    t = np.clip(np.dot(c - g, u) / np.dot(u, u), 0.0, 1.0)
    if np.linalg.norm(g + t * u - c) >= radius:
        return float(np.linalg.norm(p - g))
    ang = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    q = c + radius * np.stack([np.cos(ang), np.sin(ang)], -1)
    vis_p = np.einsum("ij,ij->i", p - q, q - c) >= -1e-9
    vis_g = np.einsum("ij,ij->i", g - q, q - c) >= -1e-9
    dp = np.linalg.norm(q - p, axis=1)[vis_p]
    dg = np.linalg.norm(q - g, axis=1)[vis_g]
    dang = np.abs(ang[vis_p][:, None] - ang[vis_g][None, :])
    arc = radius * np.minimum(dang, 2 * np.pi - dang)
    return float(np.min(dp[:, None] + arc + dg[None, :]))


def test_unblocked_path_is_the_straight_line():
    assert _h([-2.0, 1.0], [2.0, 1.0], [[0.0, 0.0], FAR]) == pytest.approx(4.0, rel=1e-6)
    assert _h([-2.0, 0.0], [2.0, 0.0], [FAR]) == pytest.approx(4.0, rel=1e-6)


def test_head_on_matches_the_closed_form():
    d = 2.0
    want = 2 * np.sqrt(d * d - R * R) + R * (np.pi - 2 * np.arccos(R / d))
    assert _h([-d, 0.0], [d, 0.0], [[0.0, 0.0]]) == pytest.approx(want, rel=1e-5)


@pytest.mark.parametrize("p,g", [
    ([-2.0, 0.3], [2.0, -0.1]), ([-1.0, 1.0], [1.0, -1.0]), ([-0.5, 0.05], [2.5, 0.2]),
    ([0.3, -1.7], [-0.2, 2.2]), ([-0.6, 0.1], [0.6, 0.0])])
def test_one_disc_matches_a_brute_force_rim_search(p, g):
    got = _h(p, g, [[0.0, 0.0]])
    assert got == pytest.approx(_brute_one_disc(p, g, [0.0, 0.0], R), rel=2e-3)
    assert got >= np.hypot(p[0] - g[0], p[1] - g[1]) - 1e-5


def test_several_columns_give_the_largest_one_disc_detour():
    cols = [[0.0, 0.0], [3.0, 0.0], FAR]
    one = [_h([-2.0, 0.0], [5.0, 0.0], [c]) for c in cols]
    assert _h([-2.0, 0.0], [5.0, 0.0], cols) == pytest.approx(max(one), rel=1e-6)
    assert max(one) > 7.0  # each of the two columns blocks on its own


def test_continuous_along_a_line_and_finite_inside_a_disc():
    xs = jnp.linspace(-2.0, 2.0, 4001)
    pts = jnp.stack([xs, jnp.full_like(xs, -0.9)], -1)
    lengths = np.asarray(horizontal_path_length(pts, jnp.asarray([0.0, 1.5]),
                                                jnp.asarray([[0.0, 0.0]]), R))
    assert np.all(np.isfinite(lengths))
    assert np.max(np.abs(np.diff(lengths))) <= 1.0001 * float(xs[1] - xs[0])  # 1-Lipschitz here
    # Closer to the axis than R, on the far side: as from the rim point at the same bearing.
    inside = _h([-0.1, 0.0], [2.0, 0.0], [[0.0, 0.0]])
    want = np.sqrt(4.0 - R * R) + R * (np.pi - np.arccos(R / 2.0))
    assert inside == pytest.approx(want, rel=1e-5)


def test_height_is_unrolled_along_the_horizontal_path():
    cfg = EnvConfig()
    pos = jnp.asarray([[-2.0, 0.0, 1.0]])
    goal = jnp.asarray([[2.0, 0.0, 4.0]])
    obs = jnp.asarray([[0.0, 0.0]])
    lxy = _h([-2.0, 0.0], [2.0, 0.0], [[0.0, 0.0]], clearance_radius(cfg))
    got = float(path_length(cfg, pos, goal, obs)[0])
    assert got == pytest.approx(np.hypot(lxy, 3.0), rel=1e-6)
    assert clearance_radius(cfg) == pytest.approx(0.3 + 0.046 + 0.1)


def _progress_reward(cfg, prev, pos, obstacles):
    n = pos.shape[0]
    rot = jnp.broadcast_to(jnp.eye(3), (n, 3, 3))
    z = jnp.zeros((n, 3))
    return np.asarray(reward(cfg, pos, z, rot, z, jnp.zeros((n, 4)), jnp.zeros((n, 4), bool),
                             jnp.zeros((n, 4), bool), jnp.full((n, n), jnp.inf), jnp.float32(1.0),
                             prev, obstacles=obstacles))


def test_reward_pays_for_going_around_not_at_the_column():
    base = EnvConfig(n_drones=2, progress_reward=1.0)
    geo = dataclasses.replace(base, progress_geodesic=True)
    col = jnp.asarray([[-1.0, 0.0]])  # between the drones' start and their goal at the origin
    prev = jnp.asarray([[-2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]])
    tangent = np.arcsin(clearance_radius(geo) / 1.0)  # bearing of the tangent to the disc
    step = 0.05 * np.asarray([[1.0, 0.0, 0.0], [np.cos(tangent), np.sin(tangent), 0.0]])
    pos = prev + jnp.asarray(step, jnp.float32)  # straight at the column / along the tangent
    r_euc = _progress_reward(base, prev, pos, col)
    r_geo = _progress_reward(geo, prev, pos, col)
    assert r_euc[0] > r_euc[1]  # Euclidean progress pays most for flying at the column
    assert r_geo[1] > r_geo[0]  # the path length around it pays most along the tangent
    no_progress = _progress_reward(dataclasses.replace(base, progress_reward=0.0), prev, pos, col)
    # Along the tangent the whole step is progress.
    assert r_geo[1] - no_progress[1] == pytest.approx(0.05, rel=1e-3)
    # Without a blocking column the two agree.
    far = jnp.asarray([FAR])
    np.testing.assert_allclose(_progress_reward(geo, prev, pos, far),
                               _progress_reward(base, prev, pos, far), rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="obstacles"):
        _progress_reward(geo, prev, pos, None)


def test_negative_clearance_is_refused():
    with pytest.raises(ConfigError, match="progress_clearance"):
        EnvConfig(progress_clearance=-0.1)
