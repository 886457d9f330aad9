"""Labels (eq. 1), LCWM windows and their clamp, the collection shards, and the fits."""

import numpy as np
import pytest

from lae_jax.labels import gather_windows, unsafe_labels, window_index
from loops.collect import CollectConfig, reduce_chunk, split_by_seed
from loops.fit import FitConfig, fit_classifier, fit_lcwm


def test_unsafe_labels_on_hand_made_sequence():
    ev = np.zeros((20, 2), bool)
    ev[10, 0] = ev[15, 0] = True
    ev[0, 1] = True  # a collision at the very first step
    lab = unsafe_labels(ev, 3)
    assert np.nonzero(lab[:, 0])[0].tolist() == [7, 8, 9, 10, 12, 13, 14, 15]
    assert np.nonzero(lab[:, 1])[0].tolist() == [0]
    assert not unsafe_labels(np.zeros((5, 1), bool), 250).any()
    assert unsafe_labels(ev, 0)[10, 0] and not unsafe_labels(ev, 0)[9, 0]


def test_windows_clamp_at_the_collision():
    ev = np.zeros((12, 2), bool)
    ev[6, 1] = True
    idx = window_index(ev, horizon_h=4, history_n=3, lookahead_m=2)
    # t in [t_c - H, t_c] = [2, 6], t >= n - 1 = 2; t* = min(t + m, t_c).
    assert idx.tolist() == [[1, 2, 4], [1, 3, 5], [1, 4, 6], [1, 5, 6], [1, 6, 6]]
    # Too early for a full history: no window before t = n - 1.
    ev2 = np.zeros((12, 1), bool)
    ev2[1, 0] = True
    assert window_index(ev2, 4, 3, 2).shape == (0, 3)
    # Two collisions: each contributes its own windows.
    ev3 = np.zeros((30, 1), bool)
    ev3[10, 0] = ev3[12, 0] = True
    idx3 = window_index(ev3, 5, 2, 3)
    assert len(idx3) == 6 + 6 and idx3[:, 2].max() == 12
    assert np.all(idx3[:6, 2] <= 10)
    # In the second collision's windows a history that ends before the first collision
    # targets at most the first collision, not past it: t = 7, 8, 9 -> t* = 10 (not 10, 11, 12).
    second = {int(t): int(ts) for _, t, ts in idx3[6:]}
    assert second == {7: 10, 8: 10, 9: 10, 10: 10, 11: 12, 12: 12}


def test_gather_windows_values():
    t_len, d, dim = 12, 2, 3
    z = np.arange(t_len * d * dim, dtype=np.float32).reshape(t_len, d, dim)
    idx = np.asarray([[1, 4, 6], [0, 2, 2]])
    hist, target = gather_windows(z, idx, history_n=3)
    np.testing.assert_array_equal(hist[0], z[2:5, 1])
    np.testing.assert_array_equal(target[0], z[6, 1])
    np.testing.assert_array_equal(hist[1], z[0:3, 0])


def test_horizon_shorter_than_lookahead_is_an_error():
    with pytest.raises(ValueError, match="horizon_h"):
        window_index(np.zeros((5, 1), bool), horizon_h=5, history_n=3, lookahead_m=10)
    with pytest.raises(ValueError, match="horizon_h"):
        CollectConfig(horizon_h=5, lookahead_m=10)


def test_reduce_chunk_segments_index_the_right_latents():
    rng = np.random.default_rng(0)
    t_len, b, n = 60, 2, 3
    z1 = rng.normal(size=(t_len, b, n, 30)).astype(np.float32)
    z2 = rng.normal(size=(t_len, b, n, 30)).astype(np.float32)
    ev = np.zeros((t_len, b, n, 4), bool)
    ev[40, 1, 2, 1] = True  # obstacle collision of drone 2 in world 1
    ev[25, 0, 0, 0] = True  # drone collision
    ev[50, 0, 1, 2] = True  # floor: not a collision for labels
    cfg = CollectConfig(horizon_h=10, history_n=3, lookahead_m=4, safe_fraction=0.1)
    coll = ev[..., 0] | ev[..., 1]  # the collision behaviour's marks: state = onset = events
    sh = reduce_chunk({"z1": z1, "z2": z2}, coll, coll, np.asarray([7, 8]), cfg, 0)
    assert int(sh["n_collisions"]) == 2
    want = window_index(((ev[..., 0] | ev[..., 1]).reshape(t_len, b * n)), 10, 3, 4)
    assert len(sh["win_pos"]) == len(want)
    flat1 = z1.reshape(t_len, b * n, 30)
    for (p, p_star), (d, t, ts) in zip(sh["win_pos"], want, strict=True):
        np.testing.assert_array_equal(sh["seg_z1"][p], flat1[t, d])
        np.testing.assert_array_equal(sh["seg_z1"][p_star], flat1[ts, d])
        np.testing.assert_array_equal(sh["seg_z1"][p - 2:p + 1], flat1[t - 2:t + 1, d])
    assert set(sh["seg_seed"].tolist()) == {7, 8}
    # All 2 x 11 unsafe drone-steps are kept; safe ones at about the sampling rate.
    assert int(sh["clf_unsafe"].sum()) == 22
    n_safe = t_len * b * n - 22
    assert 0.03 * n_safe < int((~sh["clf_unsafe"]).sum()) < 0.2 * n_safe


def _synthetic_dataset(rng, n_configs=40, per=200, dim=30):
    seeds = np.repeat(np.arange(n_configs), per)
    z = rng.normal(size=(len(seeds), dim)).astype(np.float32)
    unsafe = z[:, 3] + 0.5 * z[:, 12] > 0.3
    # LCWM: latents drifting at a constant, per-trajectory velocity: Z_{t+5} = Z_t + 5 v, and
    # v is readable from the history (Z_t - Z_{t-1}), so a model beats "no change" by far.
    seg, seg_seed, pos = [], [], []
    off = 0
    for c in range(n_configs):
        x = 0.5 * rng.normal(size=dim).astype(np.float32)
        v = 0.1 * rng.normal(size=dim).astype(np.float32)
        traj = x + np.arange(41)[:, None] * v - 2.0 * v
        traj = traj + 0.002 * rng.normal(size=traj.shape).astype(np.float32)
        seg.append(traj)
        seg_seed.append(np.full(len(traj), c))
        for t in range(2, 30):
            pos.append([off + t, off + t + 5])
        off += len(traj)
    seg = np.concatenate(seg)
    return {
        "clf_z1": z, "clf_z2": z, "clf_unsafe": unsafe, "clf_seed": seeds,
        "seg_z1": seg, "seg_z2": seg, "seg_seed": np.concatenate(seg_seed),
        "win_pos": np.asarray(pos),
        "manifest": {"config": {"collect": {"history_n": 3}}},
    }


def test_fits_on_tiny_synthetic_data():
    data = _synthetic_dataset(np.random.default_rng(1))
    assert split_by_seed(data["clf_seed"]).mean() == pytest.approx(0.1)
    cfg = FitConfig(max_epochs=15, batch_size=256, patience=5)
    variables, rep = fit_classifier(data, "z1_all", cfg, progress=False)
    assert rep["val_accuracy"] > 0.93, rep
    assert rep["val_safe_accuracy"] > 0.9 and rep["val_unsafe_accuracy"] > 0.9
    # No subsampling recorded: the all-steps accuracy is the plain one.
    assert rep["val_accuracy_all_steps"] == pytest.approx(rep["val_accuracy"])
    # With safe steps kept at 2%, each held-out safe one stands for 50.
    data2 = dict(data, manifest={"config": {"collect": {"history_n": 3, "safe_fraction": 0.02}}})
    _, rep2 = fit_classifier(data2, "z1_all", cfg, progress=False)
    s, u = rep2["val_safe_accuracy"], rep2["val_unsafe_accuracy"]
    w = rep2["val_unsafe_fraction_all_steps"]
    assert rep2["val_accuracy_all_steps"] == pytest.approx((1 - w) * s + w * u)
    assert w < data["clf_unsafe"].mean()
    params, rep = fit_lcwm(data, "z1_partial", "gru", FitConfig(max_epochs=40, batch_size=32,
                                                                lr=3e-3, patience=5),
                           progress=False)
    # Training works: the held-out error falls far below that of the initial network.
    assert rep["best_val_loss"] < 0.5 * rep["initial_val_loss"], rep
    # A longer history than the collection stored would read the previous trajectory's end.
    with pytest.raises(ValueError, match="history n = 4 exceeds the 3"):
        fit_lcwm(data, "z1_partial", "gru", FitConfig(max_epochs=1), history_n=4,
                 progress=False)
    assert params["head"]["kernel"].shape == (32, 20)
