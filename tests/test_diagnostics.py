"""`bench/policy_diagnostics.py`'s geometry: columns on the straight line to the goal."""

import importlib.util
from pathlib import Path

import numpy as np

_PATH = Path(__file__).resolve().parent.parent / "bench" / "policy_diagnostics.py"
_spec = importlib.util.spec_from_file_location("policy_diagnostics", _PATH)
diag = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(diag)


def test_columns_on_segment_counts_the_discs_the_segment_crosses():
    columns = np.array([[[0.0, 0.0], [2.0, 0.3], [1.0, 2.0]]])  # (B=1, M=3, 2)
    p = np.array([[[-1.0, 0.0], [-1.0, 0.0], [-1.0, 0.0], [0.0, -1.0]]])  # (B=1, N=4, 2)
    g = np.array([[[3.0, 0.0], [-1.0, 2.0], [-0.5, 0.0], [0.0, 3.0]]])
    got = diag.columns_on_segment(p, g, columns, radius=0.346)
    # through (0, 0) and within 0.3 of (2, 0.3); clear; stops before the first disc; through
    # (0, 0) only, since (1, 2) is 1 m off the line x = 0.
    np.testing.assert_array_equal(got, [[2, 0, 0, 1]])
    # a segment that ends inside a disc counts it; one that passes 0.35 m off does not
    np.testing.assert_array_equal(
        diag.columns_on_segment(np.array([[[-1.0, 0.2]]]), np.array([[[0.0, 0.2]]]),
                                columns[:, :1], 0.346), [[1]])
    np.testing.assert_array_equal(
        diag.columns_on_segment(np.array([[[-1.0, 0.35]]]), np.array([[[1.0, 0.35]]]),
                                columns[:, :1], 0.346), [[0]])


_FPATH = Path(__file__).resolve().parent.parent / "bench" / "probe_frontier.py"
_fspec = importlib.util.spec_from_file_location("probe_frontier", _FPATH)
frontier = importlib.util.module_from_spec(_fspec)
_fspec.loader.exec_module(frontier)


def test_probe_frontier_reads_the_eval_json_and_refuses_other_files(tmp_path, capsys):
    import json

    import pytest

    a = tmp_path / "a.json"
    a.write_text("progress ...\n" + json.dumps({"success_rate": 0.8, "reached_goal_rate": 0.9,
                                                "collision_rate": 0.05, "worlds": 5}) + "\n")
    b = tmp_path / "b.json"
    b.write_text(json.dumps({"success_rate": 0.7, "reached_goal_rate": 0.95,
                             "collision_rate": 0.2}))
    out = tmp_path / "f.png"
    assert frontier.main([f"probe a={a}", f"b={b}", "--out", str(out)]) == 0
    assert out.stat().st_size > 0
    printed = capsys.readouterr().out
    assert "probe a    0.800    0.900" in printed and "0.200" in printed
    bad = tmp_path / "bad.json"
    bad.write_text('{"success_rate": 0.8}\n')
    with pytest.raises(SystemExit, match="no JSON line"):
        frontier.main([f"x={bad}", "--out", str(out)])
    with pytest.raises(SystemExit, match="given twice"):
        frontier.main([f"a={a}", f"a={b}", "--out", str(out)])
    with pytest.raises(SystemExit, match="existing file"):
        frontier.main([f"a={tmp_path / 'none.json'}", "--out", str(out)])


_TPATH = Path(__file__).resolve().parent.parent / "bench" / "trim_effect.py"
_tspec = importlib.util.spec_from_file_location("trim_effect", _TPATH)
trim_effect = importlib.util.module_from_spec(_tspec)
_tspec.loader.exec_module(trim_effect)


def test_trim_effect_pairs_two_selections_and_refuses_mismatches(tmp_path, capsys):
    import pytest

    from lae_jax.artifacts import write_manifest

    def selection(d, trimmed, chunks=(5, 10), configs=500):
        rows = [{"chunk": c, "agent_steps": c * 1_000_000, "success_rate": 0.5 + 0.01 * c
                 + (0.2 if trimmed else 0.0),
                 **({"trim_offset": [0.3, -0.4, 0.0]} if trimmed else {})} for c in chunks]
        write_manifest(d, "policy", {}, {}, {
            "trim": {"offset": [0.3, -0.4, 0.0]} if trimmed else None,
            "selection": {"configs": configs, "seed_start": 1999000000,
                          "trim_configs": 200 if trimmed else 0, "candidates": rows}})
        return d

    raw, tr = selection(tmp_path / "raw", False), selection(tmp_path / "tr", True)
    rows = trim_effect.read_pair(raw, tr)
    assert [r["chunk"] for r in rows] == [5, 10]
    assert rows[1]["raw"] == pytest.approx(0.6) and rows[1]["trimmed"] == pytest.approx(0.8)
    assert rows[0]["offset"] == pytest.approx(0.5)
    out = tmp_path / "f.png"
    assert trim_effect.main([str(raw), str(tr), "--out", str(out)]) == 0
    assert out.stat().st_size > 0 and "0.600    0.800" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="trimmed; make it"):
        trim_effect.main([str(tr), str(tr), "--out", str(out)])
    with pytest.raises(SystemExit, match="not trimmed"):
        trim_effect.main([str(raw), str(raw), "--out", str(out)])
    other = selection(tmp_path / "o", True, chunks=(5, 15))
    with pytest.raises(SystemExit, match="different checkpoints"):
        trim_effect.main([str(raw), str(other), "--out", str(out)])
    fewer = selection(tmp_path / "f", True, configs=100)
    with pytest.raises(SystemExit, match="configs"):
        trim_effect.main([str(raw), str(fewer), "--out", str(out)])
