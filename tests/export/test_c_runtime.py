"""The C runtime (host build, ctypes) against JAX: pieces, Algorithm 1, bad input, exactness of
the headers. Needs only a C compiler (cc/gcc/clang); skips without one."""

import ctypes
import subprocess

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import EnvConfig, controller_act_fn, make_worlds, rollout
from export.bundle import random_bundle, random_observations, random_walk_observations
from export.c_binding import C_RUNTIME, compiler, runtime_for
from lae_jax import classifier as clf
from lae_jax import editor as ed
from lae_jax import lcwm
from lae_jax import policy as pol

pytestmark = pytest.mark.skipif(compiler() is None, reason="no C compiler (cc/gcc/clang)")
ATOL, RTOL = 1e-5, 1e-4


def assert_close(c, j, what):
    c, j = np.asarray(c, np.float64), np.asarray(j, np.float64)
    err = np.abs(c - j)
    worst = float(np.max(err / (ATOL + RTOL * np.abs(j))))
    assert worst <= 1.0, f"{what}: max abs err {err.max():.3g}, {worst:.2f} x tolerance"
    return float(err.max())


@pytest.fixture(scope="module")
def sim_obs():
    """1,000 observations recorded in the simulator (geometric controller, 4 worlds x 8 drones
    x 150 steps, every 4.8th kept)."""
    env = EnvConfig()
    res = rollout(env, controller_act_fn(env), (), make_worlds(env, np.arange(4) + 123),
                  150, record=True, record_obs=True)
    obs = np.asarray(res.trace["obs"]).reshape(-1, 40)
    return obs[np.linspace(0, len(obs) - 1, 1000).astype(int)]


@pytest.fixture(scope="module")
def runtime(tmp_path_factory, sim_obs):
    bundle = random_bundle(1, ed.EditorConfig(site="z1_partial", history_n=3),
                           calibration_obs=sim_obs)
    return bundle, runtime_for(bundle, tmp_path_factory.mktemp("lae_c"))


@pytest.mark.parametrize("source", ["random", "sim"])
def test_policy_and_classifier_match_jax(runtime, sim_obs, source):
    bundle, lib = runtime
    obs = random_observations(jax.random.PRNGKey(2), 1000) if source == "random" else sim_obs
    z1, z2, act = lib.forward(obs)
    a_j, z1_j, z2_j = pol.forward(bundle.actor, jnp.asarray(obs))
    assert_close(z1, z1_j, "z1")
    assert_close(z2, z2_j, "z2")
    assert_close(act, a_j, "actions")
    assert np.std(act) > 0.05  # the actions depend on the input (a test that can fail)
    logits, hidden = lib.classifier(z1)
    assert_close(logits, clf.apply_eval(bundle.classifier, jnp.asarray(z1)), "logits")
    assert_close(hidden, clf.folded_hidden(clf.fold_batch_norm(bundle.classifier),
                                           jnp.asarray(z1)), "classifier hidden")


def test_gru_and_lcwm_match_jax(runtime):
    bundle, lib = runtime
    k1, k2 = jax.random.split(jax.random.PRNGKey(3))
    hist = np.asarray(jax.random.normal(k1, (1000, 3, 20)))
    h = np.asarray(jax.random.normal(k2, (1000, 32))) * 0.5
    assert_close(lib.gru_step(h, hist[:, 0]), lcwm.gru_step(bundle.lcwm, h, hist[:, 0]), "gru")
    assert_close(lib.lcwm_predict(hist), lcwm.predict(bundle.lcwm, jnp.asarray(hist)), "lcwm")


def test_gru_2000_step_rollout_does_not_drift(runtime):
    bundle, lib = runtime
    xs = np.asarray(jax.random.normal(jax.random.PRNGKey(4), (2000, 20)))

    def body(h, x):
        h = lcwm.gru_step(bundle.lcwm, h, x)
        return h, h

    _, hs_j = jax.jit(lambda xs: jax.lax.scan(body, jnp.zeros(32), xs))(jnp.asarray(xs))
    h, errs = np.zeros((1, 32), np.float32), []
    for t in range(2000):
        h = lib.gru_step(h, xs[t])
        errs.append(np.abs(h[0] - np.asarray(hs_j[t])).max())
    errs = np.asarray(errs)
    assert errs.max() < ATOL, f"max |h_C - h_JAX| over 2000 steps {errs.max():.2g}"
    assert errs[-500:].max() <= 4 * max(errs[:500].max(), 1e-7)  # no growth over the run


@pytest.mark.parametrize("site,n,gain", [("z1_partial", 3, 1.0), ("z1_all", 4, 1.0),
                                         ("z2_all", 2, 1.0), ("z1_partial", 3, 2.0)])
def test_algorithm_1_sequences_match_jax(tmp_path, site, n, gain):
    walk = random_walk_observations(jax.random.PRNGKey(5), 120)
    bundle = random_bundle(6, ed.EditorConfig(site=site, history_n=n, gain=gain),
                           calibration_obs=walk)
    lib = runtime_for(bundle, tmp_path)
    cfg = bundle.editor
    fwd = jax.jit(lambda s, o: ed.lae_forward(bundle.actor, bundle.editor_params, s, o, cfg))
    st_j, st_c = ed.init_state((), cfg), lib.new_states(1)
    flags_c, flags_j = [], []
    for o in walk:
        st_j, a_j, ex = fwd(st_j, jnp.asarray(o))
        a_c, f, tr = lib.step_ex(st_c[0], o)
        flags_c.append(f)
        flags_j.append(int(ex["flagged"]) | int(ex["edited"]) << 1)
        assert_close(tr["z_site"], ex["z_edited"], "site latent")
        assert_close(tr["z2"], ex["z2"], "z2")
        assert_close(a_c, a_j, "action")
        assert st_c[0].count == int(st_j.count)
    assert flags_c == flags_j
    assert 10 < sum(f >> 1 for f in flags_c) < 110  # edits happened, and not on every step


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_the_outcome_trained_editor_matches_jax_step_by_step(tmp_path):
    """The gain head (lae_jax.gain_editor) in C: its scores, choices and clipped edits on
    random histories, then Algorithm 1 with it over a random walk, against JAX."""
    from lae_jax import gain_editor

    walk = random_walk_observations(jax.random.PRNGKey(5), 200)
    bundle = random_bundle(6, ed.EditorConfig(), calibration_obs=walk, gain_head=True)
    lib = runtime_for(bundle, tmp_path)
    p = bundle.editor_params["gain"]
    hist = np.asarray(jax.random.normal(jax.random.PRNGKey(8), (500, 3, 20)), np.float32)
    pred = np.asarray(lcwm.predict(bundle.lcwm, jnp.asarray(hist)))
    g_c, s_c, out_c = lib.gain_edit(hist, pred)
    h, z, t = jnp.asarray(hist), jnp.asarray(hist[:, -1]), jnp.asarray(pred)
    assert_close(s_c, gain_editor.scores(p, gain_editor.features(h, z, t)), "gain scores")
    g_j = np.asarray(gain_editor.choose(p, h, z, t))[:, 0]
    assert np.array_equal(g_c, g_j) and len(set(g_j.tolist())) == len(gain_editor.GAINS)
    assert_close(out_c, gain_editor.edit(p, h, z), "gain edit")
    free = hist[:, -1] + g_j[:, None] * (pred - hist[:, -1])
    assert np.mean(np.abs(out_c - np.where(g_j[:, None] == 1.0, pred, free)) > 0) > 0.01  # clips
    # Algorithm 1 with the head, step by step
    cfg = bundle.editor
    @jax.jit
    def fwd(s, o):  # one step, and the gain the head chose on the buffer it edited from
        s, a, ex = ed.lae_forward(bundle.actor, bundle.editor_params, s, o, cfg)
        target = lcwm.predict(bundle.lcwm, s.buffer)
        return s, a, ex, gain_editor.choose(p, s.buffer, s.buffer[-1], target)[0]

    st_j, st_c = ed.init_state((), cfg), lib.new_states(1)
    chosen, edits = set(), 0
    for o in walk:
        st_j, a_j, ex, g = fwd(st_j, jnp.asarray(o))
        a_c, f, tr = lib.step_ex(st_c[0], o)
        assert f == int(ex["flagged"]) | int(ex["edited"]) << 1
        assert_close(tr["z_site"], ex["z_edited"], "site latent")
        assert_close(a_c, a_j, "action")
        if ex["edited"]:
            edits += 1
            chosen.add(float(g))
    assert edits > 10 and len(chosen) >= 2, (edits, chosen)
    # and the golden-vector C test (ASan + UBSan) with the head's vectors
    if subprocess.run(["make", "--version"], capture_output=True).returncode != 0:
        return
    from export.golden import golden_vectors
    from export.headers import write_headers

    vec = golden_vectors(bundle, random_observations(jax.random.PRNGKey(9), 8), walk[:48])
    assert "gain_scores" in vec and len(set(vec["gain_chosen"].tolist())) >= 2
    write_headers(bundle, tmp_path / "gen", vec)
    out = subprocess.run(["make", "-C", str(C_RUNTIME), "test", f"GEN={tmp_path / 'gen'}",
                          f"BUILD={tmp_path / 'build'}"], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "PASS" in out.stdout and "failed 0" in out.stdout


def test_editor_off_is_the_base_policy(runtime, sim_obs):
    bundle, lib = runtime
    thrust, flags = lib.step_many(lib.new_states(len(sim_obs), editor=False), sim_obs)
    assert not flags.any()
    assert_close(thrust, pol.forward(bundle.actor, jnp.asarray(sim_obs))[0], "editor off")
    on, flags_on = lib.step_many(lib.new_states(len(sim_obs), editor=True), sim_obs)
    assert (flags_on & 1).any()


def test_bad_input_gives_fallback_and_flag(runtime):
    _, lib = runtime
    obs = random_observations(jax.random.PRNGKey(7), 6)
    obs[0, 3], obs[1, 39], obs[2, 0], obs[3, 20] = np.nan, np.inf, -np.inf, np.nan
    states = lib.new_states(6)
    states[0].count = 3
    thrust, flags = lib.step_many(states, obs)
    np.testing.assert_array_equal(flags[:4], 4)  # LAE_FLAG_BAD_INPUT
    np.testing.assert_array_equal(thrust[:4], -1.0)  # LAE_FALLBACK_ACTION
    assert states[0].count == 0 and np.isfinite(thrust[4:]).all() and not (flags[4:] & 4).any()


def test_hex_and_decimal_headers_give_bitwise_equal_results(tmp_path, runtime):
    bundle, lib_hex = runtime
    lib_dec = runtime_for(bundle, tmp_path, fmt="dec")
    obs = random_observations(jax.random.PRNGKey(8), 100)
    for a, b in zip(lib_hex.forward(obs), lib_dec.forward(obs), strict=True):
        np.testing.assert_array_equal(a, b)
    text = (tmp_path / "gen" / "lae_params.h").read_text()
    w = np.asarray(bundle.actor["trunk"]["mix"]["kernel"]).T  # C layout [out][in]
    assert f"{float(w[0, 0]):.9g}f" in text.split("LAE_W_MIX")[1][:200]


def test_c_state_struct_matches_binding(runtime):
    _, lib = runtime
    assert ctypes.sizeof(lib.State) == 4 * (3 * 20) + 8


def test_make_test_host_build_with_sanitizers(tmp_path, runtime):
    """`make -C c_runtime test`: the golden-vector C test (ASan + UBSan) and the Crazyflie
    adapter test, against freshly exported headers."""
    if subprocess.run(["make", "--version"], capture_output=True).returncode != 0:
        pytest.skip("make not installed")
    bundle, _ = runtime
    from export.golden import golden_vectors
    from export.headers import write_headers

    gen = tmp_path / "gen"
    vec = golden_vectors(bundle, random_observations(jax.random.PRNGKey(9), 4),
                         random_walk_observations(jax.random.PRNGKey(10), 48))
    write_headers(bundle, gen, vec)
    out = subprocess.run(["make", "-C", str(C_RUNTIME), "test", f"GEN={gen}",
                          f"BUILD={tmp_path / 'build'}"], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "PASS" in out.stdout and "failed 0" in out.stdout
