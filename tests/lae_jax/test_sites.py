"""Sites by name (lae_jax/sites.py): the shipped policy through the by-name path is bitwise
its explicit split (encode -> Z1 -> mix -> Z2 -> act), at every preset, on rollouts with edits;
a network written with no split points is read and edited the same way; a site that is not
there is one line naming what is."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import EnvConfig, make_worlds, rollout
from lae_jax import act_fns, lcwm, sites
from lae_jax import classifier as clf
from lae_jax import editor as ed
from lae_jax import policy as P
from lae_jax.mlp_policy import MLPActor, MLPConfig, init_mlp
from lae_jax.policy_artifact import load_policy

ENV = EnvConfig(episode_steps=200)
SEEDS = np.arange(3) + 900_000_000


# ---- the explicit split (encode, edit, mix, act), written out by hand --------------------
def split_lae_forward(policy_params, editor_params, state, obs, cfg):
    z1 = P.encode(policy_params, obs)
    if cfg.site == "z2_all":
        z2 = P.mix(policy_params, z1)
        state, z_site, flagged, edited = ed.step(editor_params, state, z2, cfg)
        actions = P.act(policy_params, z_site)
    else:
        state, z_site, flagged, edited = ed.step(editor_params, state, z1, cfg)
        z2 = P.mix(policy_params, z_site)
        actions = P.act(policy_params, z2)
    bad_input = ~jnp.all(jnp.isfinite(obs), axis=-1)
    bad_output = ~bad_input & ~jnp.all(jnp.isfinite(actions), axis=-1)
    bad = bad_input | bad_output
    actions = jnp.where(bad[..., None], jnp.float32(ed.FALLBACK_ACTION), actions)
    state = ed.EditorState(jnp.where(bad[..., None, None], 0.0, state.buffer),
                           jnp.where(bad, 0, state.count).astype(jnp.int32))
    return state, actions, {"z1": z1, "z2": z2, "z_edited": z_site, "flagged": flagged,
                            "edited": edited, "bad_input": bad_input, "bad_output": bad_output}


def split_act_fn(cfg):
    def act(carry, obs):
        state, actions, x = split_lae_forward(carry.actor, carry.editor, carry.state, obs, cfg)
        return act_fns.counted(carry, state, obs, x), actions, {**x, "actions": actions}

    return act


def by_name_act_fn(cfg):
    inner = act_fns.edited(cfg, extras=True)

    def act(carry, obs):
        carry, actions, x = inner(carry, obs)
        return carry, actions, {**x, "actions": actions}

    return act


def _median_classifier(z_sample: np.ndarray, k: int) -> dict:
    """A classifier whose logit is z[k] - median(z[k]): about half the drone-steps flagged, in
    runs (z[k] moves smoothly along a flight)."""
    v = clf.init_classifier(jax.random.PRNGKey(0), clf.ClassifierConfig(in_dim=30))
    kern = np.zeros((30, 64), np.float32)
    kern[k, 0] = 1.0
    v["params"]["hidden"]["kernel"] = jnp.asarray(kern)
    v["params"]["hidden"]["bias"] = jnp.zeros((64,)).at[0].set(10.0)  # relu stays linear
    v["params"]["logit"]["kernel"] = jnp.zeros((64, 1)).at[0, 0].set(1.0)
    v["params"]["logit"]["bias"] = jnp.asarray([-10.0 - float(np.median(z_sample[..., k]))])
    v["batch_stats"]["norm"]["var"] = jnp.full((64,), 1.0 - 1e-5)
    return v


@pytest.fixture(scope="module")
def shipped():
    actor, _, _ = load_policy(None)
    worlds = make_worlds(ENV, SEEDS)
    ref = rollout(ENV, act_fns.base(latents=True), actor, worlds, ENV.episode_steps,
                  record=True)
    return actor, worlds, ref


# The first site in the default run, the others long: `-m slow`.
@pytest.mark.parametrize("site", [ed.SITES[0], *(pytest.param(s, marks=pytest.mark.slow)
                                               for s in ed.SITES[1:])])
def test_shipped_policy_by_name_is_bitwise_its_explicit_split(site, shipped):
    """Actions, latents, flags and the flight itself, bit for bit, on a rollout with edits."""
    actor, worlds, ref = shipped
    cfg = ed.EditorConfig(site=site)
    z = np.asarray(ref.trace["extras"]["z2" if site == "z2_all" else "z1"])
    params = {"classifier": _median_classifier(z, 12),
              "lcwm": lcwm.init_lcwm(jax.random.PRNGKey(5), "gru", cfg.edit_dim)}
    carry = act_fns.edited_carry(actor, params, cfg, (len(SEEDS), ENV.n_drones))
    a = rollout(ENV, split_act_fn(cfg), carry, worlds, ENV.episode_steps, record=True)
    b = rollout(ENV, by_name_act_fn(cfg), carry, worlds, ENV.episode_steps, record=True)
    edits = int(np.asarray(b.trace["extras"]["edited"]).sum())
    assert edits > 100, edits  # the comparison covers edited steps
    for k in ("pos", "vel", "events"):
        np.testing.assert_array_equal(np.asarray(a.trace[k]), np.asarray(b.trace[k]), k)
    for k in ("actions", "z1", "z2", "z_edited", "flagged", "edited", "bad_input"):
        np.testing.assert_array_equal(np.asarray(a.trace["extras"][k]),
                                      np.asarray(b.trace["extras"][k]), k)
    raw = "z2" if site == "z2_all" else "z1"  # the site's output as produced
    np.testing.assert_array_equal(np.asarray(b.trace["extras"]["z"]),
                                  np.asarray(a.trace["extras"][raw]))
    for k in ("edited_steps", "flagged_steps", "first_edit_step"):
        np.testing.assert_array_equal(np.asarray(getattr(a.carry, k)),
                                      np.asarray(getattr(b.carry, k)))


def test_collection_reads_by_name_are_bitwise_the_explicit_latents(shipped):
    """What the collection records on the shipped policy (Z1, Z2 read by name) is what the
    explicit split gives, and the flight is the same."""
    actor, worlds, ref = shipped
    from loops.collect import ATTENTION_READS

    got = rollout(ENV, act_fns.reading(P.Actor(), ATTENTION_READS), actor, worlds,
                  ENV.episode_steps, record=True)
    np.testing.assert_array_equal(np.asarray(got.trace["pos"]), np.asarray(ref.trace["pos"]))
    for k in ("z1", "z2"):
        np.testing.assert_array_equal(np.asarray(got.trace["extras"][k]),
                                      np.asarray(ref.trace["extras"][k]))


def test_site_names_parse_print_and_resolve():
    s = sites.Site.parse("trunk:encode[10:30]")
    assert (s.module, s.method, s.start, s.stop) == ("trunk", "encode", 10, 30)
    assert str(s) == "trunk:encode[10:30]" and s.dim == 20 and s.call == "trunk:encode"
    assert sites.site_of("z1_partial") == s
    open_ = sites.Site.parse("hidden_1:__call__")
    assert open_.stop is None and not open_.resolved and str(open_) == "hidden_1:__call__"
    assert sites.Site.parse(":encode").path == () and sites.Site.parse("a/b:f").path == ("a", "b")
    with pytest.raises(sites.SiteError, match="MODULE_PATH:METHOD"):
        sites.Site.parse("hidden_1")
    with pytest.raises(sites.SiteError, match="empty"):
        sites.Site.parse("x:f[5:5]")
    with pytest.raises(ValueError, match="EditorConfig.site"):
        ed.EditorConfig(site="z3")
    with pytest.raises(sites.SiteError, match="resolved"):
        _ = ed.EditorConfig(site="hidden_1:__call__").edit_dim
    net, actor = MLPActor(), init_mlp(jax.random.PRNGKey(0))
    resolved, width = sites.check(net, actor, 40, "hidden_1:__call__")
    assert str(resolved) == "hidden_1:__call__[0:64]" and width == 64
    listing = dict(sites.available(net, actor, 40))
    assert listing["hidden_0:__call__"] == (1, 64) and listing[":__call__"] == (1, 4)


def test_a_site_the_network_lacks_or_of_another_width_is_one_line():
    net, actor = MLPActor(), init_mlp(jax.random.PRNGKey(0))
    with pytest.raises(sites.SiteError) as e:
        sites.check(net, actor, 40, "trunk:encode[10:30]")
    msg = str(e.value)
    assert "trunk:encode" in msg and "MLPActor makes no such call" in msg
    assert "hidden_1:__call__[64]" in msg and "\n" not in msg
    with pytest.raises(sites.SiteError, match="editor was fitted on 32"):
        sites.check(net, actor, 40, "hidden_1:__call__", width=32)
    with pytest.raises(sites.SiteError, match="ends at 80 but the output has 64"):
        sites.check(net, actor, 40, "hidden_0:__call__[0:80]")
    shipped_actor = P.init_policy(jax.random.PRNGKey(1))["actor"]
    with pytest.raises(sites.SiteError, match="not one latent per"):  # (B, 2 tokens, 10)
        sites.check(P.Actor(), shipped_actor, 40, "trunk/query:__call__")


def test_a_network_without_split_points_is_read_and_edited_by_name():
    """The MLP (no split points): the identity rewrite is the plain network bitwise; a rewrite
    changes the action through the layers after the site only; reads see the site's output."""
    net, cfg = MLPActor(), MLPConfig()
    actor = jax.tree_util.tree_map(lambda x: x + 0.1, init_mlp(jax.random.PRNGKey(2), cfg))
    obs = jax.random.normal(jax.random.PRNGKey(3), (5, 8, 40))
    site = sites.Site.parse("hidden_1:__call__")
    plain = jax.jit(lambda p, o: net.apply({"params": p}, o))(actor, obs)
    same, z, _, _ = jax.jit(lambda p, o: sites.edit(net, p, o, site, lambda v: v))(actor, obs)
    np.testing.assert_array_equal(np.asarray(same), np.asarray(plain))
    x = (obs - actor["obs_mean"]) / actor["obs_std"]
    h0 = jnp.tanh(x @ actor["hidden_0"]["kernel"] + actor["hidden_0"]["bias"])
    np.testing.assert_allclose(np.asarray(z), np.asarray(h0 @ actor["hidden_1"]["kernel"]
                                                         + actor["hidden_1"]["bias"]),
                               rtol=1e-5, atol=1e-5)
    zeroed, _, _, _ = sites.edit(net, actor, obs, site, jnp.zeros_like)
    want = jnp.tanh(jnp.zeros((5, 8, 64))) @ actor["action"]["kernel"] + actor["action"]["bias"]
    np.testing.assert_allclose(np.asarray(zeroed), np.asarray(want), rtol=1e-6, atol=1e-6)
    # the same editing step as the shipped policy's, with its classifier and LCWM
    ecfg = ed.EditorConfig(site="hidden_1:__call__[0:64]", history_n=2)
    params = {"classifier": clf.init_classifier(jax.random.PRNGKey(4),
                                                clf.ClassifierConfig(in_dim=64)),
              "lcwm": lcwm.init_lcwm(jax.random.PRNGKey(5), "gru", 64, 2)}
    state = ed.init_state((5, 8), ecfg)
    for _ in range(3):
        state, actions, x = ed.lae_forward(actor, params, state, obs, ecfg, net)
    assert actions.shape == (5, 8, 4) and x["z"].shape == (5, 8, 64) and "z1" not in x
    e = np.asarray(x["edited"])
    np.testing.assert_array_equal(np.asarray(actions)[~e], np.asarray(plain)[~e])


def test_a_site_called_twice_is_refused():
    import flax.linen as nn

    class Twice(nn.Module):
        @nn.compact
        def __call__(self, x):
            layer = nn.Dense(4, name="shared")
            return layer(layer(x))

    net = Twice()
    params = net.init(jax.random.PRNGKey(0), jnp.zeros((1, 4)))["params"]
    with pytest.raises(sites.SiteError, match="more than once"):
        sites.run(net, params, jnp.zeros((2, 4)), reads={"z": sites.Site.parse("shared:__call__")})
