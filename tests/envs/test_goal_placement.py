"""The shared goal of `o_static_same_goal` stands where the reference's search puts it.

The reference (`Scenario_o_base.max_square_area_center`) runs a largest-free-square dynamic
programme on its obstacle map whose first row and column are seeded with the map itself, so its
goal cell may stand beside a column (~8% of layouts at 20% density). The rule is re-implemented
here in plain numpy from that description, on the reference's own map orientation (row r at
y = 3.5 - r, column c at x = c - 3.5), and compared with `make_world` layout by layout and as a
clearance histogram.
"""

import numpy as np

from envs import EnvConfig, make_worlds

CFG = EnvConfig(scenarios=("o_static_same_goal",))
N_WORLDS = 2000


def _reference_goal_xy(obstacles: np.ndarray) -> np.ndarray:
    """The reference's goal (x, y) for columns at `obstacles` (m, 2) on the 8 x 8 1-m grid."""
    m = np.zeros((8, 8), int)
    for x, y in obstacles:
        m[int(round(3.5 - y)), int(round(x + 3.5))] = 1
    dp = np.zeros((8, 8), int)
    dp[0] = m[0]  # the reference seeds the first row and column with the map, not with 1 - map
    dp[:, 0] = m[:, 0]
    best, cx, cy = 0, 0, 0
    for i in range(1, 8):
        for j in range(1, 8):
            if m[i][j] == 0:
                dp[i][j] = min(dp[i - 1][j], dp[i][j - 1], dp[i - 1][j - 1]) + 1
                if dp[i][j] > best:
                    best = dp[i][j]
                    cx, cy = i - (best - 1) // 2, j - (best - 1) // 2
    return np.asarray([cy - 3.5, 3.5 - cx])


def _clearance(goal_xy, obstacles):
    """Goal to the nearest column surface, m."""
    return np.linalg.norm(obstacles - goal_xy, axis=-1).min() - CFG.obstacle_radius


def test_shared_goal_follows_the_reference_rule_layout_by_layout():
    worlds = make_worlds(CFG, np.arange(N_WORLDS)).pipeline_state
    goals, obstacles = np.asarray(worlds.goal), np.asarray(worlds.obstacles)
    ours, ref = [], []
    for b in range(N_WORLDS):
        g = goals[b, 0, :2]
        assert np.all(goals[b, :, :2] == g)  # one goal for all
        r = _reference_goal_xy(obstacles[b])
        np.testing.assert_allclose(g, r, atol=1e-6, err_msg=f"world {b}")
        ours.append(_clearance(g, obstacles[b]))
        ref.append(_clearance(r, obstacles[b]))
    ours, ref = np.asarray(ours), np.asarray(ref)
    # The clearance histogram: the same, and the reference's ~8% of goals beside a column
    # (0.7 m from its surface), which a centre-of-the-largest-free-square rule never makes
    # (its minimum: 1.28 m).
    bins = [0.0, 0.75, 1.25, 1.75, 2.25, 10.0]
    np.testing.assert_array_equal(np.histogram(ours, bins)[0], np.histogram(ref, bins)[0])
    beside = np.mean(ours < 0.75)
    assert 0.05 < beside < 0.11, beside
    assert abs(ours.min() - 0.7) < 1e-5
    z = goals[:, 0, 2]
    assert z.min() >= 1.5 and z.max() <= 3.0
