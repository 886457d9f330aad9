"""Fig. 4 with a second editor beside the first: the bars come from both reports' noisy runs,
which must be of the same noise seeds and base runs; `--against` carries them."""

import json
from types import SimpleNamespace

import pytest

from experiments import figures
from experiments.report import editor_label, read_against


def _block(collisions, zero, success):
    ci = lambda m: {"mean": m, "ci95": [m * 0.9, m * 1.1]}
    return {"total_collisions": ci(collisions), "zero_collision_trajectories": ci(zero),
            "success_rate": ci(success)}


def _stochastic(edited):
    return {"runs": 2, "noise_seeds": [0, 1], "base": _block(100.0, 10.0, 0.7),
            "edited": _block(*edited)}


def _bar_heights(fig):
    return [[round(p.get_height(), 6) for p in ax.patches] for ax in fig.axes]


def test_fig4_draws_the_other_editor_between_base_and_this_one():
    rep = SimpleNamespace(configs=20, stochastic=_stochastic((30.0, 15.0, 0.8)))
    other = {"label": editor_label("lcwm"), "stochastic": _stochastic((50.0, 12.0, 0.75))}
    fig = figures.fig4_bars(rep, other, editor_label("gain"))
    assert _bar_heights(fig) == [[100.0, 50.0, 30.0], [10.0, 12.0, 15.0], [0.7, 0.75, 0.8]]
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == [
        "base policy", "paper's editor (LCWM)", "LCWM + gain head"]
    assert _bar_heights(figures.fig4_bars(rep)) == [[100.0, 30.0], [10.0, 15.0], [0.7, 0.8]]
    # runs of other noise seeds, or another base run, are not drawn side by side
    for change in ({"noise_seeds": [0, 2]}, {"base": _block(99.0, 10.0, 0.7)}):
        bad = {**other, "stochastic": {**other["stochastic"], **change}}
        with pytest.raises(ValueError, match="noise seeds and base runs"):
            figures.fig4_bars(rep, bad)


def test_read_against_carries_the_noisy_runs_and_names_the_editor(tmp_path):
    per = {"seeds": [1, 2], "base_collisions": [3, 1], "edited_collisions": [1, 0]}
    path = tmp_path / "A" / "evaluation.json"
    path.parent.mkdir()
    path.write_text(json.dumps({"per_config": per, "stochastic": _stochastic((5.0, 1.0, 0.9)),
                                "editor": {"strategy": "gain", "paper_editor": True}}))
    got = read_against(path, [1, 2], [3, 1])
    assert got["label"] == "paper's editor (LCWM)" and got["stochastic"]["runs"] == 2
    path.write_text(json.dumps({"per_config": per}))  # a file of an older version: no editor
    got = read_against(path, [1, 2])
    assert got["label"] == "A" and "stochastic" not in got
    assert editor_label("kdtree") == "kdtree editor"


def test_filter_bars_draw_base_lae_filter_and_both():
    row = lambda c, z, s, rate=None: {"total_collisions": c, "zero_collision_trajectories": z,
                                      "success_rate": s,
                                      **({} if rate is None else {"intervention_rate": rate})}
    rep = SimpleNamespace(configs=20, base=row(100, 0, 0.7), edited=row(30, 12, 0.8),
                          safety_filter={"filter": row(10, 15, 0.82, 0.03),
                                         "lae_filter": row(5, 17, 0.84, 0.02)})
    fig = figures.filter_bars(rep)
    assert _bar_heights(fig) == [[100, 30, 10, 5], [0, 12, 15, 17], [0.7, 0.8, 0.82, 0.84]]
    assert "filter 3.0%" in fig._suptitle.get_text()
    with pytest.raises(ValueError, match="no safety-filter runs"):
        figures.filter_bars(SimpleNamespace(safety_filter=None))
