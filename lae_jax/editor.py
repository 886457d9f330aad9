"""The editing step: Algorithm 1 of the paper, per drone, jittable (gating is `jnp.where`).

Reading of the paper, fixed here and mirrored exactly by `c_runtime/`:

* History length. Sec. IV-C writes the history as [Z_{t-n}, ..., Z_t] (n + 1 items) but calls n
  "the buffer length", and Algorithm 1 edits once "buffer length is n". We follow Algorithm 1:
  the buffer holds the last n flagged latents, Z_t included, [Z_{t-n+1}, ..., Z_t] (oldest
  first), and the LCWM reads exactly those n items. With the default n = 3, the first two
  consecutive unsafe steps pass Z_t through and the third is the first one edited.
* Buffer contents. The buffer stores the latent the policy produced (what the classifier saw),
  never the edited one: Algorithm 1 appends Z_t before the edit.
* Sliding window. While the classifier keeps flagging, each new Z_t is appended and the oldest
  dropped (count stays n), so every further unsafe step is edited from the last n latents.
  The first safe step empties the buffer (count 0, contents zeroed).
* Sites. A site is the output of a method of the policy's Flax modules, by name
  (`lae_jax.sites`: `MODULE_PATH:METHOD[START:STOP]`); the trigger sees the whole output, the
  buffer and the edit only its slice. Three presets name sites of the shipped policy:
  `z1_all` (trunk:encode, all of Z1, d = 30), `z2_all` (trunk:mix, Z2) and `z1_partial`
  (trunk:encode[10:30]: the classifier sees all of Z1, 30 values -- it needs the self part to
  judge the situation, and this keeps the paper's ~2k classifier -- the buffer and the LCWM
  hold only the neighbour-and-obstacle part Z1[10:30], d = 20, and the self part Z1[0:10] is
  never touched). Any other network is edited the same way at any of its sites
  (`lae_forward(..., net=...)`); the shipped policy goes through that same path.
* Decision. Unsafe iff logit > log(t / (1 - t)) (the classifier's `logit_threshold`),
  i.e. sigmoid(logit) > t.
* Gain. The edited part becomes Z + g (LCWM - Z), computed as written (subtract, multiply, add:
  the C runtime does the same); g = 1 (the paper's, the default) writes the prediction itself.

Parameters are {'classifier': classifier variables, 'lcwm': LCWM params}: one trigger
(`lae_jax.triggers`: which drone-steps are flagged) and one edit strategy (`lae_jax.strategies`:
what replaces a flagged latent; Table I's alternatives to the LCWM, or a plug-in), each read off
its key. The step below is Algorithm 1 and nothing else: an experiment that changes the trigger
or the rewrite (`experiments.probes`) plugs its own in, it never threads keywords through here.
The state is an `EditorState` with arrays shaped by the caller's batch (e.g. (B, N) worlds x
drones).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

from envs import ops
from envs.checks import ConfigError, check, field
from lae_jax import policy as lae_policy
from lae_jax import sites, strategies, triggers

SITES = tuple(sites.PRESETS)  # the presets: sites of the shipped policy


@dataclasses.dataclass(frozen=True)
class EditorConfig:
    """The editing step: site, history n, threshold, gain."""

    # a preset of the shipped policy (z1_all, z1_partial, z2_all) or a site by name,
    # MODULE_PATH:METHOD[START:STOP] (lae_jax.sites), e.g. hidden_1:__call__
    site: str = "z1_partial"
    history_n: int = field(3, ge=1)
    # unsafe iff sigmoid(logit) > threshold: 0 flags every step, 1 none
    threshold: float = field(0.5, ge=0.0, le=1.0)
    enabled: bool = True  # False: the base policy alone (nothing classified, nothing edited)
    # The edit is Z + gain (LCWM - Z) on the edited part; 1 is the paper's (Z replaced by the
    # prediction), 0 edits nothing.
    gain: float = field(1.0, ge=0.0)

    def __post_init__(self) -> None:
        check(self)
        try:
            sites.site_of(self.site)
        except sites.SiteError as e:
            raise ConfigError(f"EditorConfig.site: {e}") from None

    @property
    def site_spec(self) -> sites.Site:
        """The site by name (a preset's, or the parse of `site`)."""
        return sites.site_of(self.site)

    @property
    def is_preset(self) -> bool:
        """A site of the shipped policy named by its preset (what the C runtime runs)."""
        return self.site in SITES

    @property
    def edit_slice(self) -> slice:
        """Which part of the site latent the buffer holds and the LCWM rewrites."""
        return self.site_spec.slice

    @property
    def edit_dim(self) -> int:
        s = self.edit_slice
        return s.stop - s.start

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@struct.dataclass
class EditorState:
    buffer: jax.Array  # (..., history_n, edit_dim) float32, oldest first, zeros when empty
    count: jax.Array  # (...,) int32 in [0, history_n]: how many flagged latents it holds


def init_state(batch_shape: tuple[int, ...], cfg: EditorConfig = EditorConfig()) -> EditorState:
    """An empty buffer per drone: batch_shape is e.g. (B, N) or () for one drone."""
    shape = tuple(batch_shape)
    return EditorState(jnp.zeros(shape + (cfg.history_n, cfg.edit_dim), jnp.float32),
                       jnp.zeros(shape, jnp.int32))


def step(params: dict, state: EditorState, z: jax.Array, cfg: EditorConfig = EditorConfig()
         ) -> tuple[EditorState, jax.Array, jax.Array, jax.Array]:
    """One step of Algorithm 1 on the site latent z (..., width) (30 at the presets).

    Returns (state, z_edited (..., width), flagged (...) bool, edited (...) bool). `edited`
    implies `flagged`; z_edited equals z wherever `edited` is False.
    """
    if not cfg.enabled:
        none = jnp.zeros(z.shape[:-1], bool)
        return state, z, none, none
    sl = cfg.edit_slice
    # computed once, not inside each of the ~80 elements that read it (`envs.ops.computed_once`)
    flagged = ops.computed_once(triggers.flag(params, z, cfg))
    part = z[..., sl]
    appended = jnp.concatenate([state.buffer[..., 1:, :], part[..., None, :]], axis=-2)
    buffer = jnp.where(flagged[..., None, None], appended, 0.0)
    count = jnp.where(flagged, jnp.minimum(state.count + 1, cfg.history_n), 0).astype(jnp.int32)
    edited = flagged & (count >= cfg.history_n)
    # kept if edited: the LCWM's prediction, or another strategy's rewrite (lae_jax.strategies)
    pred = rewrite_edited(params, buffer, part, edited)
    if cfg.gain != 1.0:
        change = pred - part
        pred = part + jnp.float32(cfg.gain) * change
    new_part = jnp.where(edited[..., None], pred, part)
    # Barrier: the downstream layers see the same fusion boundary as in the plain policy
    # (see lae_jax.policy._split_point), so an unedited step is bitwise a base step.
    z_edited = jax.lax.optimization_barrier(z.at[..., sl].set(new_part))
    return EditorState(buffer, count), z_edited, flagged, edited


EDIT_SHARE = 8  # the rewrite runs on 1/EDIT_SHARE of a batch's drones while no more are edited
GATHER_FROM = 1024  # rows: a smaller batch (a test, a few worlds) rewrites every row


def edit_capacity(rows: int) -> int:
    """How many of `rows` drone-steps the rewrite is computed for while few are edited. Below
    `GATHER_FROM` rows it is all of them: the gathered program is a second copy of the rewrite
    to compile (~2 s), which pays only at evaluation batches (512 worlds x 8 drones)."""
    return max(1, rows // EDIT_SHARE) if rows >= GATHER_FROM else rows


def rewrite_edited(params: dict, buffer: jax.Array, part: jax.Array, edited: jax.Array
                   ) -> jax.Array:
    """The strategy's rewrite (`strategies.edit`) of the drone-steps `edited` (...): rows that
    are not edited are not read (they hold zeros or a rewrite). The built-in strategies are
    functions of a drone's own row, so they run only on the edited rows while these fit
    `edit_capacity` (`envs.ops.on_rows`), each bitwise its dense result; a plug-in strategy
    (whose parameters may hold per-drone inputs shaped like the batch) runs on every row."""
    if strategies.name_of(params) not in strategies.NAMES or part.ndim < 2:
        return strategies.edit(params, buffer, part)
    m = math.prod(part.shape[:-1])
    hist = buffer.reshape((m,) + buffer.shape[-2:])
    flat = part.reshape(m, part.shape[-1])
    out = ops.on_rows(edited.reshape(m), edit_capacity(m),
                      lambda: strategies.edit(params, hist, flat),
                      lambda idx: strategies.edit(params, hist[idx], flat[idx]))
    return out.reshape(part.shape)


# ---- the policy with the editor in the loop -------------------------------------------------
FALLBACK_ACTION = -1.0  # normalised thrust -1 = motor command 0, the C runtime's


def lae_forward(policy_params, editor_params: dict, state: EditorState, obs: jax.Array,
                cfg: EditorConfig = EditorConfig(), net=None):
    """obs (..., obs_dim) -> (state, actions (..., A), extras), for the policy network `net`
    (a Flax module; default the shipped attention policy, `lae_jax.policy.Actor`) with
    Algorithm 1 at the site `cfg.site`, found by name (`lae_jax.sites.edit`): the network's
    own forward runs, and the output of the site's method is replaced by `step`'s.

    Extras: z (the site's output as produced, never edited), z_edited (what was forwarded),
    flagged, edited, bad_input, bad_output; on the attention policy also z1 (the encoder's Z1,
    never edited) and z2 (the mix layer's output, from the possibly edited Z1; before a z2
    edit).

    As the C runtime's `lae_step`: a drone whose observation holds a NaN or infinity
    (`bad_input`), or whose action comes out non-finite (`bad_output`), gets the fallback
    action (all motors idle) and an emptied history buffer."""
    net = lae_policy.Actor() if net is None else net
    site = cfg.site_spec
    out: dict = {}

    def rewrite(z):
        out["state"], out["z_edited"], out["flagged"], out["edited"] = step(
            editor_params, state, z, cfg)
        return out["z_edited"]

    attention = isinstance(net, lae_policy.Actor)
    z1_site, z2_site = sites.PRESETS["z1_all"], sites.PRESETS["z2_all"]
    actions, z_site, before, after = sites.edit(
        net, policy_params, obs, site, rewrite,
        reads={"z1": z1_site} if attention else None,
        reads_after={"z2": z2_site} if attention and site.call != z2_site.call else None)
    state, flagged, edited = out["state"], out["flagged"], out["edited"]
    bad_input = ~jnp.all(jnp.isfinite(obs), axis=-1)
    bad_output = ~bad_input & ~jnp.all(jnp.isfinite(actions), axis=-1)
    bad = bad_input | bad_output
    actions = jnp.where(bad[..., None], jnp.float32(FALLBACK_ACTION), actions)
    state = EditorState(jnp.where(bad[..., None, None], 0.0, state.buffer),
                        jnp.where(bad, 0, state.count).astype(jnp.int32))
    extras = {"z": z_site, "z_edited": out["z_edited"], "flagged": flagged,
              "edited": edited, "bad_input": bad_input, "bad_output": bad_output}
    if attention:  # z2: the mix layer's output, before an edit at the mix itself
        extras.update(z1=before["z1"], z2=after.get("z2", z_site))
    return state, actions, extras
