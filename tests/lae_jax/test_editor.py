"""The editing step (Algorithm 1) against a plain-Python reading of it, and LAE in the loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import EnvConfig, make_worlds, rollout
from lae_jax import act_fns, lcwm
from lae_jax import classifier as clf
from lae_jax import editor as ed
from lae_jax import policy as pol


def _sign_classifier():
    """A classifier whose logit is relu(z[0]) - 0.25: unsafe iff z[0] > 0.25 (threshold 0.5).
    z[0] sits in the self part of Z1, which no site but z1_all/z2_all edits."""
    v = clf.init_classifier(jax.random.PRNGKey(0))
    k = np.zeros((30, 64), np.float32)
    k[0, 0] = 1.0
    v["params"]["hidden"]["kernel"] = jnp.asarray(k)
    v["params"]["logit"]["kernel"] = jnp.zeros((64, 1)).at[0, 0].set(1.0)
    v["params"]["logit"]["bias"] = jnp.asarray([-0.25])
    v["batch_stats"]["norm"]["var"] = jnp.full((64,), 1.0 - 1e-5)  # BN is the identity
    return v


def _params(site, classifier=None, kind="gru", seed=1):
    d = ed.EditorConfig(site=site).edit_dim
    return {"classifier": classifier if classifier is not None
            else clf.init_classifier(jax.random.PRNGKey(seed)),
            "lcwm": lcwm.init_lcwm(jax.random.PRNGKey(seed + 1), kind, d)}


def reference_algorithm_1(params, zs, cfg):
    """Plain Python, one drone: zs (T, 30) -> per step (z', flagged, edited)."""
    sl = cfg.edit_slice
    buf, out = [], []
    for z in np.asarray(zs):
        unsafe = bool(clf.is_unsafe(params["classifier"], jnp.asarray(z), cfg.threshold))
        z_out, edited = z.copy(), False
        if not unsafe:
            buf = []  # forward Z_t, reset the buffer
        else:
            buf = (buf + [z[sl].copy()])[-cfg.history_n:]  # append Z_t (the original)
            if len(buf) == cfg.history_n:  # "buffer length is n"
                z_out[sl] = np.asarray(lcwm.predict(params["lcwm"], jnp.asarray(np.stack(buf))))
                edited = True
        out.append((z_out, unsafe, edited))
    return out


def _run_editor(params, zs, cfg):
    """The jitted editor over a (T, B, 30) sequence with lax.scan."""

    @jax.jit
    def run(zs):
        def body(state, z):
            state, z_e, f, e = ed.step(params, state, z, cfg)
            return state, (z_e, f, e)
        return jax.lax.scan(body, ed.init_state(zs.shape[1:-1], cfg), zs)[1]

    return run(zs)


@pytest.mark.parametrize("site", ed.SITES)
def test_hand_made_flag_sequences(site):
    cfg = ed.EditorConfig(site=site, history_n=3)
    params = _params(site, _sign_classifier())
    patterns = ["0000000000", "1111111111", "1101110111", "0111011110", "1010101011",
                "0011100111"]
    t = len(patterns[0])
    zs = 0.5 * np.asarray(jax.random.normal(jax.random.PRNGKey(2), (t, len(patterns), 30)))
    for b, pat in enumerate(patterns):
        zs[:, b, 0] = [1.0 if c == "1" else -1.0 for c in pat]
    z_e, flagged, edited = (np.asarray(x) for x in _run_editor(params, jnp.asarray(zs), cfg))
    for b, pat in enumerate(patterns):
        np.testing.assert_array_equal(flagged[:, b], [c == "1" for c in pat])
        ref = reference_algorithm_1(params, zs[:, b], cfg)
        np.testing.assert_array_equal(edited[:, b], [r[2] for r in ref])
        np.testing.assert_allclose(z_e[:, b], np.stack([r[0] for r in ref]), atol=1e-6)
    # expected edits written out: the 3rd consecutive unsafe step is the first edited
    assert edited[:, 2].tolist() == [c == "1" for c in "0000010001"]
    assert edited[:, 1].tolist() == [False, False] + [True] * 8
    assert not edited[:, 0].any() and not edited[:, 4].any()
    # unedited steps pass Z_t bitwise; the self part is never touched at z1_partial
    np.testing.assert_array_equal(z_e[~edited], zs[~edited])
    if site == "z1_partial":
        np.testing.assert_array_equal(z_e[..., :10], zs[..., :10])
        assert not np.allclose(z_e[edited][:, 10:], zs[edited][:, 10:])


# The first case in the default run, the other three long: `-m slow`.
@pytest.mark.parametrize("site,n,kind", [
    ("z1_partial", 3, "gru"),
    *(pytest.param(*c, marks=pytest.mark.slow)
      for c in (("z1_all", 1, "gru"), ("z2_all", 5, "transformer"), ("z1_partial", 2, "gru")))])
def test_random_sequences_against_reference(site, n, kind):
    cfg = ed.EditorConfig(site=site, history_n=n, threshold=0.5)
    params = _params(site, kind=kind, seed=3)
    # a slow random walk gives runs of flagged steps of varied length
    steps = 0.4 * jax.random.normal(jax.random.PRNGKey(4), (40, 3, 30))
    zs = np.asarray(jnp.cumsum(steps, 0))
    # centre the logit bias so that about half the steps are flagged
    v = params["classifier"]
    med = float(np.median(np.asarray(clf.apply_eval(v, jnp.asarray(zs)))))
    v["params"]["logit"]["bias"] = v["params"]["logit"]["bias"] - med
    z_e, flagged, edited = (np.asarray(x) for x in _run_editor(params, jnp.asarray(zs), cfg))
    assert 0.1 < flagged.mean() < 0.9 and edited.any()  # the test exercises both branches
    for b in range(3):
        ref = reference_algorithm_1(params, zs[:, b], cfg)
        np.testing.assert_array_equal(flagged[:, b], [r[1] for r in ref])
        np.testing.assert_array_equal(edited[:, b], [r[2] for r in ref])
        np.testing.assert_allclose(z_e[:, b], np.stack([r[0] for r in ref]), atol=2e-6)


def test_state_holds_original_latents_and_resets():
    cfg = ed.EditorConfig(site="z1_all", history_n=2)
    params = _params("z1_all", _sign_classifier())
    z = lambda s, v: jnp.full((30,), v).at[0].set(s)
    st = ed.init_state((), cfg)
    st, _, f, e = ed.step(params, st, z(1.0, 0.1), cfg)
    assert bool(f) and not bool(e) and int(st.count) == 1
    st, z_e, f, e = ed.step(params, st, z(1.0, 0.2), cfg)
    assert bool(e) and int(st.count) == 2
    np.testing.assert_allclose(st.buffer[:, 1:], [[0.1] * 29, [0.2] * 29])  # originals
    assert not np.allclose(z_e, z(1.0, 0.2))
    st, _, f, e = ed.step(params, st, z(1.0, 0.3), cfg)
    assert bool(e) and int(st.count) == 2  # sliding window stays full
    np.testing.assert_allclose(st.buffer[:, 1:], [[0.2] * 29, [0.3] * 29])
    st, z_e, f, e = ed.step(params, st, z(-1.0, 0.4), cfg)
    assert not bool(f) and int(st.count) == 0 and not np.any(st.buffer)
    np.testing.assert_array_equal(z_e, z(-1.0, 0.4))


def test_disabled_editor_passes_through():
    cfg = ed.EditorConfig(enabled=False)
    params = _params("z1_partial", _sign_classifier())
    st = ed.init_state((4,), cfg)
    zs = jnp.ones((4, 30))
    st2, z_e, f, e = ed.step(params, st, zs, cfg)
    np.testing.assert_array_equal(z_e, zs)
    assert not f.any() and not e.any() and int(st2.count.sum()) == 0


def test_config_validation():
    with pytest.raises(ValueError):
        ed.EditorConfig(site="z3")
    with pytest.raises(ValueError):
        ed.EditorConfig(history_n=0)
    assert ed.EditorConfig(site="z1_partial").edit_dim == 20
    assert ed.EditorConfig(site="z2_all").edit_dim == 30


# ---- LAE in the simulator ---------------------------------------------------------------------
_ENV = EnvConfig(n_drones=4, episode_steps=60)


def _policy():
    return pol.init_policy(jax.random.PRNGKey(7))["actor"]


def test_editor_off_equals_plain_policy_bitwise():
    actor = _policy()
    worlds = make_worlds(_ENV, np.arange(2) + 500_000_000)
    plain = rollout(_ENV, act_fns.base(), actor, worlds, 30, record=True)
    cfg = ed.EditorConfig(enabled=False)
    off = rollout(_ENV, act_fns.edited(cfg, extras=True),
                  act_fns.edited_carry(actor, _params("z1_partial"), cfg, (2, 4)), worlds, 30,
                  record=True)
    np.testing.assert_array_equal(off.trace["pos"], plain.trace["pos"])
    assert not off.trace["extras"]["flagged"].any()
    assert not np.asarray(off.carry.flagged_steps).any()


def test_edited_rollout_edits_and_changes_the_flight():
    actor = _policy()
    worlds = make_worlds(_ENV, np.arange(2) + 500_000_000)
    cfg = ed.EditorConfig(site="z1_partial", threshold=0.5)
    params = _params("z1_partial", _sign_classifier())
    # unsafe iff Z1[0] > 0.25: a constant-ish self feature, so whole runs are edited
    res = rollout(_ENV, act_fns.edited(cfg, extras=True),
                  act_fns.edited_carry(actor, params, cfg, (2, 4)), worlds, 30, record=True)
    ex = res.trace["extras"]
    f, e = np.asarray(ex["flagged"]), np.asarray(ex["edited"])
    z0 = np.asarray(ex["z1"])[..., 0]
    far = np.abs(z0 - 0.25) > 1e-5  # the BN rescale by rsqrt(1) may round at the boundary
    np.testing.assert_array_equal(f[far], (z0 > 0.25)[far])
    assert e.any() and not (e & ~f).any()
    np.testing.assert_array_equal(np.asarray(ex["z_edited"])[..., :10],
                                  np.asarray(ex["z1"])[..., :10])
    np.testing.assert_array_equal(np.asarray(res.carry.edited_steps), e.sum(0))
    plain = rollout(_ENV, act_fns.base(), actor, worlds, 30, record=True)
    assert not np.array_equal(res.trace["pos"], plain.trace["pos"])
    # and the same run again is bitwise the same
    again = rollout(_ENV, act_fns.edited(cfg), act_fns.edited_carry(actor, params, cfg, (2, 4)),
                    worlds, 30, record=True)
    np.testing.assert_array_equal(again.trace["pos"], res.trace["pos"])


def test_non_finite_input_or_action_gives_the_fallback_and_empties_the_buffer():
    """As the C runtime: a NaN/inf observation, or a non-finite action, writes the fallback
    action (-1 on every motor), empties the drone's buffer and says which it was; the other
    drones are untouched."""
    actor = _policy()
    cfg = ed.EditorConfig(site="z1_partial")
    params = _params("z1_partial")
    obs = jax.random.normal(jax.random.PRNGKey(3), (3, 40)) * 0.3
    full = ed.EditorState(jnp.ones((3, cfg.history_n, cfg.edit_dim)), jnp.full((3,), 2))
    _, ok, x_ok = ed.lae_forward(actor, params, full, obs, cfg)
    bad = obs.at[1, 7].set(jnp.nan).at[2, 0].set(jnp.inf)
    state, actions, x = ed.lae_forward(actor, params, full, bad, cfg)
    np.testing.assert_array_equal(np.asarray(x["bad_input"]), [False, True, True])
    np.testing.assert_array_equal(np.asarray(actions[1:]), ed.FALLBACK_ACTION)
    np.testing.assert_array_equal(np.asarray(actions[0]), np.asarray(ok[0]))
    assert int(state.count[1]) == int(state.count[2]) == 0 and not np.asarray(
        state.buffer[1:]).any()
    assert not np.asarray(x_ok["bad_input"]).any() and not np.asarray(x_ok["bad_output"]).any()
    # a non-finite action from finite inputs
    broken = jax.tree_util.tree_map(lambda v: v, actor)
    broken["action_head"]["bias"] = broken["action_head"]["bias"].at[0].set(jnp.inf)
    _, actions, x = ed.lae_forward(broken, params, full, obs, cfg)
    assert np.asarray(x["bad_output"]).all() and not np.asarray(x["bad_input"]).any()
    np.testing.assert_array_equal(np.asarray(actions), ed.FALLBACK_ACTION)
    carry = act_fns.edited_carry(broken, params, cfg, (1, 3))
    carry, _, _ = act_fns.edited(cfg)(carry, obs[None])
    np.testing.assert_array_equal(np.asarray(carry.fallback_steps), [[1, 1, 1]])


def test_computed_once_is_the_identity_bit_for_bit():
    """`envs.ops.computed_once` returns its input's bits (NaN, infinities, -0) as any
    XLA:CPU arithmetic does (a denormal flushes to zero, as in x + 0 on a traced zero) and
    booleans as they were; an integer array is refused rather than rounded through a float."""
    from envs import ops
    x = jnp.asarray([0.0, -0.0, 1.5, -jnp.inf, jnp.inf, jnp.nan, 1e-45, -3.4e38], jnp.float32)
    y = ops.computed_once(x)
    plus_zero = jax.jit(lambda a, b: a + b)(x, jnp.zeros_like(x))
    np.testing.assert_array_equal(np.asarray(y).view(np.uint32)[[0, 1, 2, 3, 4, 5, 7]],
                                  np.asarray(x).view(np.uint32)[[0, 1, 2, 3, 4, 5, 7]])
    assert np.asarray(y).view(np.uint32)[6] == np.asarray(plus_zero).view(np.uint32)[6] == 0
    b = jnp.asarray([[True, False], [False, True]])
    assert ops.computed_once(b).dtype == jnp.bool_
    np.testing.assert_array_equal(ops.computed_once(b), b)
    with pytest.raises(TypeError, match="float or bool"):
        ops.computed_once(jnp.arange(3))


def test_the_compiled_step_computes_the_classifier_once():
    """XLA:CPU copies a cheap elementwise producer into every fusion that reads it; unguarded,
    the classifier's logit was recomputed in 8 fusions (its history buffer, the edit's inputs,
    the count, the edited latent), about 80 times a drone-step. The compiled Algorithm 1 reads
    the logit layer's kernel in exactly one instruction."""
    cfg = ed.EditorConfig()
    params = _params(cfg.site)
    state = ed.init_state((16, 8), cfg)
    z = jnp.zeros((16, 8, 30), jnp.float32)
    step = jax.jit(lambda p, s, z: ed.step(p, s, z, cfg))
    text = step.lower(params, state, z).compile().as_text()
    entry = text.split("\nENTRY", 1)[1]
    kernel = [ln.split("=")[0].strip() for ln in entry.splitlines()
              if "parameter(" in ln and "logit" in ln and "kernel" in ln]
    assert len(kernel) == 1, kernel
    readers = [ln for ln in entry.splitlines()
               if "parameter(" not in ln and (f"{kernel[0]}," in ln or f"{kernel[0]})" in ln)]
    assert len(readers) == 1, [r.strip()[:120] for r in readers]


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_the_rewrite_on_the_edited_rows_alone_is_bitwise_the_dense_one(monkeypatch):
    """Algorithm 1 computes the strategy's rewrite only for the edited drone-steps while they
    fit `edit_capacity` (gathered, rewritten, scattered back), and for every drone above it.
    A run where some steps fit and others do not is bitwise the run that rewrites every row,
    and the run that always falls back."""
    actor = _policy()
    worlds = make_worlds(_ENV, np.arange(16) + 500_000_000)
    cfg = ed.EditorConfig(site="z1_partial", threshold=0.5)
    params = _params("z1_partial", seed=3)
    rows = 16 * _ENV.n_drones

    def run():
        jax.clear_caches()  # the capacity is read when the rollout is traced
        return rollout(_ENV, act_fns.edited(cfg, extras=("edited", "z_edited")),
                       act_fns.edited_carry(actor, params, cfg, (16, _ENV.n_drones)), worlds,
                       60, record=True)

    assert ed.edit_capacity(rows) == rows and ed.edit_capacity(4096) == 512  # a test batch: dense
    cap = 15  # this classifier edits 11 to 23 of the 64 drones a step: both paths run
    monkeypatch.setattr(ed, "edit_capacity", lambda n: cap)
    sparse = run()
    per_step = np.asarray(sparse.trace["extras"]["edited"]).reshape(60, -1).sum(-1)
    assert ((per_step > 0) & (per_step <= cap)).any() and (per_step > cap).any(), per_step
    monkeypatch.setattr(ed, "edit_capacity", lambda n: n)
    dense = run()
    monkeypatch.setattr(ed, "edit_capacity", lambda n: 1)
    fallback = run()
    for other in (dense, fallback):
        for a, b in zip(jax.tree.leaves(sparse.trace), jax.tree.leaves(other.trace),
                        strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
