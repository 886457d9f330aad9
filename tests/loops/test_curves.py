"""Run-comparison figure of `loops.curves` on hand-written metrics files."""

import json

import pytest

from loops.curves import plot_validation_comparison


def _run(path, success):
    path.mkdir()
    rows = [{"chunk": i, "agent_steps": (i + 1) * 1_000_000, "wall_s": float(i)} for i in range(9)]
    for i, s in enumerate(success):  # a validation every third chunk
        rows[3 * i].update(val_success_rate=s, val_collision_rate=1.0 - s)
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def test_comparison_figure_and_its_refusals(tmp_path):
    a = _run(tmp_path / "a", [0.1, 0.5, 0.7])
    b = _run(tmp_path / "b", [0.2, 0.4, 0.6])
    for smooth in (1, 2, 5):  # 5 > the 3 validations: drawn raw, not dropped
        png = plot_validation_comparison({"a": a, "b": b / "metrics.jsonl"},
                                         tmp_path / f"c{smooth}.png", smooth=smooth)
        assert png.is_file() and png.stat().st_size > 1000
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "metrics.jsonl").write_text(json.dumps({"chunk": 0, "agent_steps": 1}) + "\n")
    with pytest.raises(ValueError, match="no validation rows"):
        plot_validation_comparison({"e": empty}, tmp_path / "e.png")
    with pytest.raises(ValueError, match="smooth"):
        plot_validation_comparison({"a": a}, tmp_path / "s.png", smooth=0)
    with pytest.raises(ValueError, match="no runs"):
        plot_validation_comparison({}, tmp_path / "n.png")
