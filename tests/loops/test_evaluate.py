"""Selection and the base-vs-LAE evaluation on a random policy (few worlds, short episodes).

Every test uses the same EnvConfig and chunk size, so the compiled programs are shared."""

import json
import re

import jax
import numpy as np
import pytest

from envs import EnvConfig, numerics
from lae_jax import classifier as clf
from lae_jax import eval_configs, lcwm, stats
from lae_jax.editor import EditorConfig
from lae_jax.editor_artifact import load_checked_editor, save_editor
from lae_jax.errors import ArtifactError
from lae_jax.policy import PolicyConfig, init_policy
from lae_jax.policy_artifact import policy_fingerprint
from lae_jax.run_artifact import save_params, write_manifest
from lae_jax.seeds import LAE_EVAL, LATENT_COLLECT, check_eval_seeds
from loops import colliding_configs as cc
from loops import evaluate as ev
from loops import lae_runs, trace_metrics

ENV = EnvConfig(episode_steps=200)
BATCH = 4
# Chunks of 4, the second one padded. Seven seeds where the random policy collides in 3 worlds
# after the grace period and `mixed` edits 5 (the first seven of the range do not collide
# within 200 steps).
SEEDS = list(range(LAE_EVAL[0] + 8, LAE_EVAL[0] + 15))
ACTOR = init_policy(jax.random.PRNGKey(3))["actor"]
ECFG = EditorConfig()


def editor(bias: float) -> dict:
    """Random classifier + LCWM; `bias` shifts the logit (raw logits here are about -1.3 on
    this policy's latents: -1e3 never fires, +0.2 fires in 5 of the 7 worlds, +1.3 on about
    half the drone-steps)."""
    c = clf.init_classifier(jax.random.PRNGKey(1))
    c["params"]["logit"]["bias"] = c["params"]["logit"]["bias"] + bias
    return {"classifier": c, "lcwm": lcwm.init_lcwm(jax.random.PRNGKey(2), "gru", 20)}


def evaluate(bias, seeds=SEEDS, **kw):
    return ev.evaluate_lae(ACTOR, editor(bias), ECFG, ENV, seeds, batch=BATCH, progress=False,
                           **kw)


@pytest.fixture(scope="module")
def often():
    return evaluate(1.3)


@pytest.fixture(scope="module")
def mixed():
    return evaluate(0.2)


def _same(a, b):
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_classifier_never_firing_gives_the_base_run_bit_for_bit():
    r = evaluate(-1e3)
    assert r.edited["flagged_rate"] == 0.0 and r.edited["edit_rate"] == 0.0
    pd = r.per_drone
    assert _same(pd["base_final_pos"], pd["edited_final_pos"])
    assert _same(pd["base_collisions"], pd["edited_collisions"])
    assert _same(pd["base_success"], pd["edited_success"])
    assert r.stats["never_flagged_configs"] == len(SEEDS)
    assert r.stats["never_edited_identical"] is True
    assert r.stats["mean_reduction"] == 0.0 and r.stats["p_value"] == 1.0


def test_never_edited_configurations_identical_while_others_are_edited(mixed):
    pc, pd = mixed.per_config, mixed.per_drone
    never = pc["edited_steps"] == 0
    assert 0 < never.sum() < len(SEEDS), "retune the bias of `mixed` for a mix of both"
    for b in np.flatnonzero(never):
        assert _same(pd["base_final_pos"][b], pd["edited_final_pos"][b])
    # ... and editing does change the worlds where it happens.
    changed = [not _same(pd["base_final_pos"][b], pd["edited_final_pos"][b])
               for b in np.flatnonzero(~never)]
    assert any(changed)
    assert mixed.stats["never_edited_identical"] is True
    assert mixed.stats["never_edited_configs"] == int(never.sum())


def test_report_structure_and_definitions(often):
    r = often
    assert r.configs == len(SEEDS) and r.steps == 200 and r.n_drones == 8
    pc, pd = r.per_config, r.per_drone
    assert pc["seeds"].tolist() == SEEDS
    for mode, key in (("base", "base_collisions"), ("edited", "edited_collisions")):
        per_config = pd[key].sum(1)
        assert np.array_equal(pc[key], per_config)
        assert getattr(r, mode)["total_collisions"] == int(per_config.sum())
        assert getattr(r, mode)["zero_collision_trajectories"] == int(np.sum(per_config == 0))
    assert r.edited["success_rate"] == pytest.approx(pd["edited_success"].mean())
    clean_hit = (pd["base_collisions"] == 0) & (pd["edited_collisions"] > 0)
    assert r.stats["clean_drones_colliding_edited"] == int(clean_hit.sum())
    assert r.stats["collisions_of_clean_drones_edited"] == int(
        pd["edited_collisions"][clean_hit].sum())
    # Per scenario: the kinds add up to the totals, the scenarios to the whole.
    by = r.by_scenario
    assert sum(v["configs"] for v in by.values()) == r.configs
    for mode in ("base", "edited"):
        assert sum(v[mode]["total_collisions"] for v in by.values()) == \
            getattr(r, mode)["total_collisions"]
        for v in by.values():
            assert v[mode]["drone_collisions"] + v[mode]["obstacle_collisions"] == \
                v[mode]["total_collisions"]
    for mode in ("base", "edited"):  # both successes; reaching at some time includes the end
        b = getattr(r, mode)
        assert b["success_ever_rate"] >= b["success_rate"] - 0.02
        assert b["reached_ever_rate"] >= b["success_ever_rate"]
    assert r.edited["edit_rate"] == pytest.approx(pd["edit_fraction"].mean())
    assert 0.2 < r.edited["edit_rate"] < r.edited["flagged_rate"] < 0.9
    assert r.stats["mean_reduction"] == pytest.approx(
        (pc["base_collisions"] - pc["edited_collisions"]).mean())
    j = json.loads(json.dumps(r.to_json()))  # JSON-clean without the arrays
    for k in ("configs", "base", "edited", "stats", "by_scenario"):
        assert k in j
    assert "per_drone" not in j
    assert json.loads(json.dumps(r.to_json(arrays=True)))["per_config"]["seeds"] == SEEDS


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_deterministic_and_independent_of_chunking(often):
    again = ev.evaluate_lae(ACTOR, editor(1.3), ECFG, ENV, SEEDS, batch=7, progress=False)
    for k, v in often.per_drone.items():
        assert _same(v, again.per_drone[k]), k
    # A world alone replays the batched run (the figure path).
    from experiments.figures import replay_traces

    b = int(np.argmax(often.per_config["edited_steps"]))
    left, right, mb, ml, edits = replay_traces(ENV, ACTOR, editor(1.3), ECFG, SEEDS[b])
    assert _same(np.asarray(mb["collisions"][0]), often.per_drone["base_collisions"][b])
    assert _same(np.asarray(ml["collisions"][0]), often.per_drone["edited_collisions"][b])
    assert _same(right.pos[-1], often.per_drone["edited_final_pos"][b])
    assert int(edits.sum()) == int(often.per_config["edited_steps"][b])


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_figures(often, tmp_path):
    from experiments import figures

    figures.fig3_bars(often).savefig(tmp_path / "f3.png")
    i = figures.showcase_config(often)
    gain = often.per_config["base_collisions"] - often.per_config["edited_collisions"]
    assert (i is None) == (gain.max() <= 0)
    if i is not None:
        assert gain[i] == gain.max()
        assert figures.fig5_pair(often, ENV, ACTOR, editor(1.3), ECFG, index=i) is not None
    with pytest.raises(ValueError, match="stochastic"):
        figures.fig4_bars(often)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_stochastic_runs_change_only_the_noise():
    det = evaluate(1.3, SEEDS[:4], stochastic_runs=2)
    r = det.stochastic
    assert r["runs"] == 2 and r["noise_seeds"] == [0, 1]
    for mode in ("base", "edited"):
        m = r[mode]["total_collisions"]
        assert len(m["values"]) == 2 and m["ci95"][0] <= m["mean"] <= m["ci95"][1]
    pc = det.per_config
    for run in r["per_run"]:  # each run's collisions per configuration add up to its total
        for mode in ("base", "edited"):
            per = run["per_config"][f"{mode}_collisions"]
            assert len(per) == 4 and sum(per) == run[mode]["total_collisions"]
        w = run["where_base_collides"]  # beside the deterministic run on the same configurations
        assert w == ev.where_base_collides(run["per_config"]["base_collisions"],
                                           run["per_config"]["edited_collisions"],
                                           (pc["base_collisions"], pc["edited_collisions"]))
        assert w["base_collisions"] == run["base"]["total_collisions"]
        assert w["edited_collisions"] + w["edited_elsewhere"] == \
            run["edited"]["total_collisions"]
    # evaluate_stochastic alone: the same runs, without the deterministic figures
    alone = ev.evaluate_stochastic(ACTOR, editor(1.3), ECFG, ENV, SEEDS[:4], runs=2,
                                   batch=BATCH, progress=False)
    for a, b in zip(alone["per_run"], r["per_run"], strict=True):
        assert a["per_config"] == b["per_config"] and "deterministic" not in \
            a["where_base_collides"]
    # evaluation.json keeps them (arrays=True); the printed report (`--json`) leaves them out.
    assert det.to_json(arrays=True)["stochastic"]["per_run"][1]["per_config"] == \
        r["per_run"][1]["per_config"]
    assert all("per_config" not in run for run in det.to_json()["stochastic"]["per_run"])
    assert all("per_config" in run for run in r["per_run"])  # the report's own, untouched
    from experiments.report import format_report

    shown = "where the run's own base collides" in format_report(det.to_json())
    assert shown == ("collision_reduction_pct" in r["where_base_collides"])
    # The noise is on, and differs between noise seeds (mean final distances to the goals).
    dist = [p["base"]["mean_final_distance"] for p in r["per_run"]]
    assert len({*dist, det.base["mean_final_distance"]}) == 3


def test_where_base_collides_is_the_selection_made_in_the_run():
    w = ev.where_base_collides(np.array([0, 3, 1, 0, 2]), np.array([1, 1, 0, 2, 2]))
    assert w == {"configs": 3, "base_collisions": 6, "edited_collisions": 3,
                 "collision_reduction_pct": 50.0, "edited_elsewhere": 3}
    assert ev.where_base_collides(np.zeros(2), np.ones(2))["collision_reduction_pct"] is None
    det = ev.where_base_collides(np.array([0, 3, 1, 0, 2]), np.array([1, 1, 0, 2, 2]),
                                 (np.array([1, 4, 4, 1, 2]), np.array([0, 2, 0, 0, 0])))
    assert det["deterministic"] == {"base_collisions": 10, "edited_collisions": 2,
                                    "collision_reduction_pct": 80.0}


def test_selection_keeps_the_first_colliding_configurations():
    sel = cc.select(ACTOR, ENV, SEEDS[0], count=3, batch=BATCH, progress=False)
    assert sel.count == 3 and list(sel.seeds) == sorted(sel.seeds)
    assert sel.scanned == (SEEDS[0], sel.seeds[-1] + 1)
    scanned = list(range(*sel.scanned))
    out, _ = lae_runs.run_worlds(ACTOR, None, None, ENV, scanned, batch=BATCH, progress=False)
    per_config = out["collisions"].sum(1)
    assert [s for s, c in zip(scanned, per_config, strict=True) if c > 0] == list(sel.seeds)
    assert list(sel.base_collisions) == [int(c) for c in per_config if c > 0]
    assert cc.select_configs(ACTOR, ENV, SEEDS[0], 3, batch=BATCH, progress=False) == \
        list(sel.seeds)


def test_first_edits_and_first_collisions_agree_with_the_counts(mixed):
    """Each drone's first edit step is set exactly when it was edited, its first base collision
    exactly when it collided (after the grace period); the lead-time block counts every
    colliding drone once."""
    pd = mixed.per_drone
    assert np.array_equal(pd["first_edit_step"] >= 0, pd["edit_fraction"] > 0)
    assert np.array_equal(pd["base_first_collision_step"] >= 0, pd["base_collisions"] > 0)
    hit = pd["base_first_collision_step"][pd["base_collisions"] > 0]
    assert hit.size and np.all((hit >= ENV.grace_steps) & (hit < ENV.episode_steps))
    assert np.all(pd["first_edit_step"] < ENV.episode_steps)
    fe = mixed.first_edits
    assert fe["base_colliding_drones"] == int((pd["base_collisions"] > 0).sum())
    assert (fe["edited_before_first_collision"] + fe["never_edited_before_first_collision"]
            == fe["base_colliding_drones"])
    t_c, t_e = pd["base_first_collision_step"], pd["first_edit_step"]
    before = (t_c >= 0) & (t_e >= 0) & (t_e <= t_c)
    assert fe["edited_before_first_collision"] == int(before.sum())
    if before.any():
        assert fe["lead_steps"]["median"] == float(np.median((t_c - t_e)[before]))


def test_validation_configurations_are_replayable_but_ranges_do_not_mix():
    from lae_jax.seeds import LAE_VALIDATION

    val = list(range(LAE_VALIDATION[0], LAE_VALIDATION[0] + 3))
    assert check_eval_seeds(val).tolist() == val
    sel = cc.select(ACTOR, ENV, LAE_VALIDATION[0], count=1, batch=BATCH, progress=False)
    assert LAE_VALIDATION[0] <= sel.seeds[0] < LAE_VALIDATION[1]
    with pytest.raises(ValueError, match="LAE_VALIDATION"):
        check_eval_seeds([val[0], LAE_EVAL[0]])


def test_selection_and_evaluation_refuse_seeds_outside_the_evaluation_range():
    with pytest.raises(ValueError, match="LAE_EVAL"):
        cc.select(ACTOR, ENV, LATENT_COLLECT[0], count=2, progress=False)
    with pytest.raises(ValueError, match="LAE_EVAL"):
        ev.evaluate_lae(ACTOR, editor(0.0), ECFG, ENV, [LATENT_COLLECT[0], LAE_EVAL[0]],
                        progress=False)
    with pytest.raises(ValueError, match="more than once"):
        check_eval_seeds([LAE_EVAL[0]] * 2)
    with pytest.raises(cc.TooFewConfigs, match="found only"):
        cc.select(ACTOR, ENV, SEEDS[0], count=50, batch=BATCH, max_scan=4, progress=False)


def test_editor_of_the_wrong_site_is_refused():
    with pytest.raises(ValueError, match="edits 30"):
        ev.evaluate_lae(ACTOR, editor(0.0), EditorConfig(site="z1_all"), ENV, SEEDS,
                        progress=False)


# ---- files and the command -----------------------------------------------------------------
@pytest.fixture(scope="module")
def run_dirs(tmp_path_factory):
    d = tmp_path_factory.mktemp("lae_eval")
    params = init_policy(jax.random.PRNGKey(3))
    save_params(d / "policy", params)
    write_manifest(d / "policy", "policy", {"policy": PolicyConfig().to_dict()}, {})
    fp = policy_fingerprint(params["actor"])
    for name, h, fpr in (("editor", 60, fp), ("editor_h_lt_m", 5, fp), ("editor_other", 60,
                                                                        "0" * 64)):
        e = editor(1.3)
        save_editor(d / name, e, ECFG, clf.ClassifierConfig(), lcwm.config_of(e["lcwm"]), fpr,
                    {"horizon_h": h, "history_n": 3, "lookahead_m": 10})
    sel = cc.Selection(tuple(SEEDS), tuple([1] * len(SEEDS)), (SEEDS[0], SEEDS[-1] + 1))
    eval_configs.write_configs(d / "configs.json", sel, fp, ENV)
    eval_configs.write_configs(d / "configs_other.json", sel, "f" * 64, ENV)
    return d, fp


def test_configs_file_round_trip_and_bad_files(run_dirs, tmp_path):
    d, fp = run_dirs
    doc = eval_configs.read_configs(d / "configs.json", policy_fingerprint=fp)
    assert doc["seeds"] == SEEDS and doc["count"] == 7 and doc["seed_range_name"] == "lae_eval"
    assert EnvConfig.from_dict(doc["env"]) == ENV
    with pytest.raises(ArtifactError, match="lae select-configs"):
        eval_configs.read_configs(tmp_path / "none.json")
    with pytest.raises(ArtifactError, match="selected for policy"):
        eval_configs.read_configs(d / "configs_other.json", policy_fingerprint=fp)
    bad = json.loads((d / "configs.json").read_text())
    bad["seeds"][0] = LATENT_COLLECT[0]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(ArtifactError, match="LAE_EVAL"):
        eval_configs.read_configs(tmp_path / "bad.json")
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(ArtifactError, match="not valid JSON"):
        eval_configs.read_configs(tmp_path / "broken.json")


def test_editor_checks(run_dirs, tmp_path):
    d, fp = run_dirs
    params, cfg, _ = load_checked_editor(d / "editor", fp)
    assert cfg == ECFG
    with pytest.raises(ArtifactError, match="missing manifest"):
        load_checked_editor(tmp_path / "nothing", fp)
    with pytest.raises(ArtifactError, match="another policy|fitted on the latents"):
        load_checked_editor(d / "editor_other", fp)
    with pytest.raises(ArtifactError, match="H = 5 < lookahead m = 10"):
        load_checked_editor(d / "editor_h_lt_m", fp)


def _lae(argv):
    from lae_cli import main

    return main(argv)


def test_evaluate_command_json(run_dirs, tmp_path, capsys):
    d, _ = run_dirs
    rc = _lae(["evaluate", "--policy", str(d / "policy"), "--editor", str(d / "editor"),
               "--configs", str(d / "configs.json"), "--batch", str(BATCH), "--json",
               "--no_progress", "--out", str(tmp_path / "out")])
    assert rc == 0
    j = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert j["configs"] == 7
    for block in ("base", "edited"):
        for k in ("total_collisions", "zero_collision_trajectories", "success_rate"):
            assert k in j[block]
    for k in ("mean_reduction", "ci95", "p_value", "cohens_d", "p_text"):
        assert k in j["stats"]
    assert "edit_rate" in j["edited"]
    assert j["stats"]["base_matches_selection"] is False  # the file says 1 collision each
    assert (tmp_path / "out" / "evaluation.json").is_file()
    assert (tmp_path / "out" / "fig3_base_vs_lae.png").is_file()


def test_evaluate_command_flies_a_randomised_vehicle(run_dirs, tmp_path, capsys):
    d, _ = run_dirs
    argv = ["evaluate", "--policy", str(d / "policy"), "--editor", str(d / "editor"),
            "--configs", str(d / "configs.json"), "--batch", str(BATCH), "--json",
            "--no_progress", "--no_figures"]
    assert _lae(argv + ["--out", str(tmp_path / "a"), "--randomise.mass", "0.3",
                        "--randomise.motor_tau", "0.3"]) == 0
    j = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert j["randomised"] == {"spread": {"mass": 0.3, "motor_tau": 0.3}, "seed": 0}
    assert "base_matches_selection" not in j["stats"]  # selected on the nominal vehicle
    assert _lae(argv + ["--out", str(tmp_path / "b")]) == 0
    nominal = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert "randomised" not in nominal
    assert j["base"] != nominal["base"]


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_evaluate_command_with_the_safety_filter(run_dirs, tmp_path, capsys):
    d, _ = run_dirs
    argv = ["evaluate", "--policy", str(d / "policy"), "--editor", str(d / "editor"),
            "--configs", str(d / "configs.json"), "--batch", str(BATCH), "--no_progress",
            "--no_figures", "--limit", "3"]
    assert _lae(argv + ["--json", "--out", str(tmp_path / "a"), "--filter", "cbf",
                        "--cbf.margin", "0.2"]) == 0
    j = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    f = j["safety_filter"]
    assert f["config"]["margin"] == 0.2
    for row in ("filter", "lae_filter"):
        assert 0.0 <= f[row]["intervention_rate"] <= 1.0
        assert f[row]["total_collisions"] >= 0
        assert f["vs_base"][row]["n"] == 3
    assert f["vs_base"]["lae"]["mean_reduction"] == j["stats"]["mean_reduction"]
    # the plain report (what `lae evaluate` prints without --json) has the four rows
    from experiments.report import format_report

    text = format_report(j)
    assert "safety filter (CBF" in text and "    LAE + filter " in text
    # the filter's numbers without the filter: refused, not ignored
    assert _lae(argv + ["--out", str(tmp_path / "c"), "--cbf.alpha", "2"]) == 2
    assert "--filter cbf" in capsys.readouterr().err


def test_a_randomised_world_flies_its_own_vehicle_whatever_its_chunk():
    from envs import Randomisation, Randomised

    r = Randomised(Randomisation(mass=0.3, thrust_to_weight=0.1), seed=4)
    kw = dict(batch=BATCH, progress=False, randomised=r, steps=120)
    fwd, _ = lae_runs.run_worlds(ACTOR, None, None, ENV, SEEDS, **kw)
    rev, _ = lae_runs.run_worlds(ACTOR, None, None, ENV, SEEDS[::-1], **kw)
    nominal, _ = lae_runs.run_worlds(ACTOR, None, None, ENV, SEEDS, **{**kw, "randomised": None})
    for k in ("final_pos", "collisions"):
        np.testing.assert_array_equal(fwd[k], rev[k][::-1])
    assert not np.array_equal(fwd["final_pos"], nominal["final_pos"])


@pytest.mark.parametrize("extra,match", [
    (["--configs", "missing.json"], "no evaluation configurations"),
    (["--configs", "configs_other.json"], "selected for policy"),
    (["--editor", "editor_other"], "fitted on the latents"),
    (["--editor", "editor_h_lt_m"], "H = 5 < lookahead m = 10"),
    (["--editor", "no_editor"], "no editor artifact"),
    (["--policy", "no_policy"], "no manifest"),
])
def test_evaluate_command_bad_input_one_line_error(run_dirs, extra, match, capsys):
    d, _ = run_dirs
    args = {"--policy": "policy", "--editor": "editor", "--configs": "configs.json"}
    args.update(dict(zip(extra[::2], extra[1::2], strict=True)))
    argv = ["evaluate", "--no_progress", "--out", str(d / "eval_out")]
    for k, v in args.items():
        argv += [k, str(d / v)]
    assert _lae(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("lae evaluate: ") and re.search(match, err) and "\n" not in err, err


def test_select_command_writes_a_readable_file(run_dirs, tmp_path, capsys):
    d, fp = run_dirs
    out = tmp_path / "sel.json"
    rc = _lae(["select-configs", "--policy", str(d / "policy"), "--count", "2",
               "--env.episode_steps", "200", "--batch", str(BATCH), "--out", str(out), "--json",
               "--no_progress"])
    assert rc == 0
    doc = eval_configs.read_configs(out, policy_fingerprint=fp)
    assert doc["count"] == 2 and all(c > 0 for c in doc["base_collisions"])
    capsys.readouterr()
    assert _lae(["select-configs", "--policy", str(d / "policy"), "--seed_start",
                 str(LATENT_COLLECT[0]), "--out", str(out)]) == 2
    assert "outside the evaluation range" in capsys.readouterr().err


def test_selection_mismatch_warning_names_the_count_and_cause(monkeypatch):
    assert cc.selection_warning({"base_matches_selection": True}) is None
    assert cc.selection_warning({}) is None  # nothing was recorded
    block = {"base_matches_selection": False, "base_configs_differing_from_selection": 3, "n": 9}
    old = cc.selection_warning(block, None)
    assert "3 of 9" in old and "without the portable numerics" in old
    assert "another EnvConfig" in cc.selection_warning(block, {"portable": True})
    monkeypatch.setattr(numerics, "info", lambda: {"portable": False})
    assert "does not run the portable numerics" in cc.selection_warning(block, {"portable": True})


def test_collisions_under_edit_counts_collisions_after_a_recent_edit():
    """Hand-built trace: a drone edited at steps 3-4 collides at 6 (under edit) and at 20
    (not: its last edit was 16 steps before), counted after the grace period only."""
    env = EnvConfig(episode_steps=200, grace_steps=5)
    events = np.zeros((30, 1, 2, 4), bool)
    edited = np.zeros((30, 1, 2), bool)
    edited[3:5, 0, 0] = True
    events[[2, 6, 20], 0, 0, 1] = True  # column contacts; the one at 2 is in the grace period
    events[6, 0, 1, 0] = True  # the other drone, never edited, hits a drone
    out = np.asarray(trace_metrics.collisions_under_edit(env, events, edited))
    assert out.tolist() == [[1, 0]]
    assert np.asarray(trace_metrics.first_counted_collision(env, events)).tolist() == [[6, 6]]


def test_reference_count_is_once_per_pair_rounded_down_per_step():
    """Hand-built trace of one world of 3 drones: a pair meets at step 6 (1), a drone joins a
    drone already in contact at step 9 (one new id: 9 // 2... rounded down to 0, as the
    reference's `len(new ids) // 2`), a column contact at 12 (1), a pair in the grace period
    (not counted)."""
    env = EnvConfig(episode_steps=200, grace_steps=5)
    events = np.zeros((20, 1, 3, 4), bool)
    events[6, 0, [0, 1], 0] = True
    events[9, 0, 2, 0] = True
    events[12, 0, 1, 1] = True
    events[3, 0, [0, 2], 0] = True
    assert np.asarray(trace_metrics.reference_collisions(env, events)).tolist() == [2]


def test_reference_count_beside_ours(often):
    """On a real run: the reference's count is ours less about half the drone-drone part (a
    pair is one collision there, two drone collisions here), per configuration too."""
    pc = often.per_config
    for mode in ("base", "edited"):
        b = getattr(often, mode)
        ref = pc[f"{mode}_reference_collisions"]
        assert b["reference_total_collisions"] == int(ref.sum())
        assert b["obstacle_collisions"] <= b["reference_total_collisions"] <= \
            b["total_collisions"]
        assert b["reference_total_collisions"] <= \
            b["obstacle_collisions"] + b["drone_collisions"] // 2
        assert np.all(ref <= pc[f"{mode}_collisions"])
    assert often.stats["reference_collision_reduction_pct"] is not None


def test_the_collision_reduction_carries_its_bootstrap_ci(often):
    s = often.stats
    lo, hi = s["collision_reduction_ci95"]
    assert lo <= s["collision_reduction_pct"] <= hi and lo < hi
    b, e = often.per_config["base_collisions"], often.per_config["edited_collisions"]
    assert [lo, hi] == stats.reduction_ci(b, e)["ci95"]


def test_trigger_rates_on_drones_safe_and_colliding_in_the_base_run(mixed):
    pd, tr = mixed.per_drone, mixed.stats["trigger"]
    safe = pd["base_collisions"] == 0
    assert tr["safe_drones"] + tr["colliding_drones"] == safe.size
    assert tr["safe_drones"] == int(safe.sum()) > 0 and tr["colliding_drones"] > 0
    assert tr["safe_flagged_rate"] == pytest.approx(pd["flagged_fraction"][safe].mean())
    assert tr["colliding_edit_rate"] == pytest.approx(pd["edit_fraction"][~safe].mean())
    assert tr["safe_ever_flagged_fraction"] == pytest.approx(
        np.mean(pd["flagged_fraction"][safe] > 0))
    assert 0.0 <= tr["safe_edit_rate"] <= tr["safe_flagged_rate"] <= 1.0
