"""The searches of `experiments.search`: the clearance and the escapes by hand, a search with
nothing to change is the plain evaluation bit for bit, and a search that has edits to choose
from picks, per drone, the candidate its lookahead says is safest."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import ConfigError, EnvConfig, make_worlds, rollout
from envs.observation import OBS_LAYOUT
from experiments import search
from experiments.probes import Probe
from lae_jax import act_fns, lcwm
from lae_jax import classifier as clf
from lae_jax.editor import EditorConfig
from lae_jax.policy import init_policy
from lae_jax.seeds import LAE_EVAL
from loops import evaluate as ev
from loops import outcomes

ENV = EnvConfig(episode_steps=60)
SEEDS = list(range(LAE_EVAL[0], LAE_EVAL[0] + 2))
ACTOR = init_policy(jax.random.PRNGKey(3))["actor"]
ECFG = EditorConfig()


def _editor(bias):
    c = clf.init_classifier(jax.random.PRNGKey(1))
    c["params"]["logit"]["bias"] = c["params"]["logit"]["bias"] + bias
    return {"classifier": c, "lcwm": lcwm.init_lcwm(jax.random.PRNGKey(2), "gru", 20)}


def test_clearance_is_the_gap_to_the_nearest_arm_or_column():
    arm, r = ENV.vehicle.arm, ENV.obstacle_radius
    pos = jnp.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 3.0, 1.0]])
    obstacles = jnp.array([[0.0, 5.0], [40.0, 40.0]])
    got = np.asarray(search.clearance(ENV, pos, obstacles))
    want = [1.0 - 2 * arm, 1.0 - 2 * arm, min(np.hypot(1.0, 3.0) - 2 * arm, 2.0 - r - arm)]
    np.testing.assert_allclose(got, want, rtol=1e-6)


def test_escapes_move_only_the_goal():
    obs = jnp.zeros((2, 40)).at[:, OBS_LAYOUT["rel_goal"]].set(5.0)
    obs = obs.at[0, OBS_LAYOUT["vel"]].set(jnp.array([2.0, 0.0, 0.0]))  # flying along +x
    goal = OBS_LAYOUT["rel_goal"]
    np.testing.assert_array_equal(search.escape_obs(obs, "brake")[:, goal], 0.0)
    np.testing.assert_array_equal(search.escape_obs(obs, "climb")[:, goal], [[0, 0, 1]] * 2)
    np.testing.assert_allclose(search.escape_obs(obs, "left")[0, goal], [0, 1, 0], atol=1e-7)
    np.testing.assert_allclose(search.escape_obs(obs, "right")[0, goal], [0, -1, 0], atol=1e-7)
    rest = np.ones(40, bool)
    rest[goal] = False
    for e in search.ESCAPES:
        np.testing.assert_array_equal(search.escape_obs(obs, e)[:, rest], obs[:, rest])
    with pytest.raises(ValueError, match="edit"):
        search.candidates("teleport")
    with pytest.raises(ConfigError, match="lcwm"):
        Probe(search="edit", edit="true_future")
    with pytest.raises(ConfigError, match="search_steps"):
        Probe(search="action", search_steps=0)


def test_an_act_fn_that_sees_the_world_gets_the_state():
    worlds = make_worlds(ENV, SEEDS)
    base = act_fns.base()

    def act(carry, world):
        return base(carry, world.obs)

    act.sees_world = True
    a = rollout(ENV, act, ACTOR, worlds, 5, record=True)
    b = rollout(ENV, base, ACTOR, worlds, 5, record=True)
    np.testing.assert_array_equal(a.trace["pos"], b.trace["pos"])


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_a_search_with_nothing_to_edit_is_the_plain_run():
    """(The action search: its escapes ride in the observation; the edit search's gains are
    checked by hand below.)"""
    kind = "action"
    never = _editor(-50.0)
    plain = ev.evaluate_lae(ACTOR, never, ECFG, ENV, SEEDS, batch=2, progress=False)
    searched = ev.evaluate_lae(ACTOR, never, ECFG, ENV, SEEDS, batch=2, progress=False,
                               probe=Probe(search=kind, search_steps=3))
    np.testing.assert_array_equal(plain.per_drone["edited_final_pos"],
                                  searched.per_drone["edited_final_pos"])
    assert searched.probe["search"] == kind


def test_the_rich_candidates_scale_each_token_of_the_edit_on_its_own():
    gains, escapes = search.candidates("rich")
    k = len(search.RICH_GAINS)
    assert gains.shape == (k + 2 * len(search.TOKEN_GAINS), 20) and not np.any(escapes)
    np.testing.assert_array_equal(gains[0], 1.0)  # the first: the shipped step
    np.testing.assert_array_equal(gains[:k, 0], search.RICH_GAINS)
    neighbour, obstacle = gains[k], gains[-1]
    np.testing.assert_array_equal(neighbour, [4.0] * 10 + [0.0] * 10)
    np.testing.assert_array_equal(obstacle, [0.0] * 10 + [4.0] * 10)
    np.testing.assert_array_equal(search.candidates("edit")[0][:, 0], search.EDIT_GAINS)
    whole, _ = search.candidates("gains")  # rich without its token candidates
    assert whole.shape == (k, 1)
    np.testing.assert_array_equal(whole[:, 0], search.RICH_GAINS)
    with pytest.raises(ValueError, match="z1_partial's two tokens, not 'z1_all'"):
        Probe(search="rich").act_fn(EditorConfig(site="z1_all"), ("edited",), ENV)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
@pytest.mark.parametrize("kind", ["edit", "rich"])
def test_the_search_keeps_each_drones_safest_candidate(kind):
    """One searched step against the same step by hand: every candidate flown ahead with the
    plain LAE act_fn, the per-drone argmax of the smallest clearance taken, its action kept."""
    always = _editor(50.0)
    worlds = make_worlds(ENV, SEEDS)
    carry = (act_fns.edited_carry(ACTOR, always, ECFG, (len(SEEDS), ENV.n_drones)),
             Probe().initial(None, jnp.uint32(0)))
    plain = Probe().act_fn(ECFG, ("edited",))
    # fill the history buffers (n = 3 flags before the first edit)
    warm = rollout(ENV, plain, carry, worlds, 4)
    carry, world = warm.carry, warm.state
    steps = 6
    act = Probe(search=kind, search_steps=steps).act_fn(ECFG, ("edited",), ENV)
    _, actions, x = jax.jit(act)(carry, world)
    assert bool(jnp.all(x["edited"]))

    @jax.jit
    def by_hand(carry, world, gain):
        inner, rest = carry
        gained = {"classifier": inner.editor["classifier"],
                  "at_gain": {"strategy": {"lcwm": inner.editor["lcwm"]}, "gain": gain}}
        c = (inner.replace(editor=gained), rest)
        ahead = rollout(ENV, plain, c, world, steps, record=True)
        clear = outcomes.clearances(ENV, ahead.trace["pos"], world.pipeline_state.obstacles)
        return jnp.min(clear, axis=0), plain(c, world.obs)[1]

    scores, acts = zip(*[by_hand(carry, world, g) for g in search.candidates(kind)[0]],
                       strict=True)
    best = np.argmax(np.stack(scores), axis=0)
    assert not np.allclose(acts[0], acts[2])  # the candidates do differ on edited drones
    want = np.take_along_axis(np.stack(acts), best[None, ..., None], axis=0)[0]
    np.testing.assert_allclose(actions, want, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(acts[0], plain(carry, world.obs)[1])  # gain 1: the LCWM's
