"""Edit strategies: what replaces a flagged latent (the paper's Table I, Sec. V-C).

Algorithm 1 stays the same for every strategy (`lae_jax.editor.step`: the classifier flags,
the history buffer fills, the site's part Z[edit_slice] of d values is rewritten); only the
rewrite differs:

    edit(params, history (..., n, d), z (..., d)) -> z' (..., d)

    lcwm    the LCWM's prediction of the latent m steps nearer the collision (`lae_jax.lcwm`)
    kdtree  "KD-tree retrieval": the latent that followed (m steps later, clamped at the
            collision) the nearest stored latent of a trajectory leading to a crash. Exact
            nearest neighbour by brute force over a capped store (`store` windows drawn from
            the collection; `kdtree_lookup`), not a tree: in 20-30 dimensions a KD-tree
            degenerates to a scan with overhead.
    sae     sparse autoencoder trained on unsafe latents; the units whose codes correlate most
            with the unsafe label are scaled by `scale` (0: clamped off) and the change
            decoded: z' = z + W_dec (a * steer - a), a = relu(W_enc (z - b_dec) + b_enc)
            (the reconstruction error is kept, the usual SAE steering).
    gain    the LCWM's edit at a gain a small head chooses per drone-step, trained on what
            each gain avoided (`lae_jax.gain_editor`; fitted by `loops.fit_gain`)
    umap    parametric UMAP (encoder to `code` dimensions trained with the UMAP objective, and
            a decoder): z' = decode(encode(z))
    barlow  encoder-decoder trained with the Barlow Twins loss plus reconstruction: the same
    ae      a plain autoencoder: the same

The encoder-decoders are trained on safe latents, so that a reconstruction maps a latent onto
the safe manifold (the paper's reading: "implicitly mapping unsafe states closer to the manifold
of safe activations"); the SAE on unsafe ones (the paper's words). Fitting is
`loops.fit_strategies`; the configs below are its hyper-parameters.

Which strategy an editor runs is read off its parameters: the editor's params hold a trigger
('classifier', `lae_jax.triggers`) and one more entry, named after the strategy ('lcwm',
'kdtree', ...), so a loaded artifact needs no side configuration (as `lae_jax.lcwm.predict`
reads its variant off shapes). A strategy that is not fitted here (an experiment's rewrite,
`experiments.probes`) is a plug-in: `register(name, edit_fn)`.
Every contraction here is batch-invariant (`lae_jax.invariant`) at inference, so an edited
drone's result does not depend on the chunk it ran in.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from envs.checks import Checked, field
from lae_jax import gain_editor, invariant, lcwm
from lae_jax.gain_editor import GainConfig

NAMES = ("lcwm", "kdtree", "sae", "umap", "barlow", "ae", "gain")
ENCODER_DECODERS = ("umap", "barlow", "ae")


@dataclasses.dataclass(frozen=True)
class KDTreeConfig(Checked):
    """KD-tree retrieval."""

    store: int = field(4096, ge=1)  # stored (latent, latent m steps later) pairs: the query's cost


@dataclasses.dataclass(frozen=True)
class SAEConfig(Checked):
    """The sparse autoencoder's steering."""

    dict_size: int = field(80, ge=1)  # 4x the 20 edited values
    l1: float = field(1e-3, ge=0.0)  # sparsity penalty lambda (on a_i |W_dec,i|)
    units: int = field(4, ge=1)  # units steered: those most correlated with the unsafe label
    # their codes are multiplied by this (0: clamp off; > 1: amplify)
    scale: float = field(0.0, ge=0.0)


@dataclasses.dataclass(frozen=True)
class UMAPConfig(Checked):
    """Parametric UMAP."""

    # chosen on validation: UMAP's usual 2 doubled the collisions (docs/table1.md)
    code: int = field(8, ge=1)
    hidden: int = field(64, ge=1)
    neighbours: int = field(15, ge=1)  # k of the k-NN graph (UMAP's default)
    negatives: int = field(5, ge=1)  # negative samples per positive edge (UMAP's default)
    points: int = field(8192, ge=2)  # latents the graph is built on
    recon: float = field(1.0, ge=0.0)  # weight of the decoder's reconstruction loss


@dataclasses.dataclass(frozen=True)
class BarlowConfig(Checked):
    """Barlow Twins."""

    code: int = field(8, ge=1)
    hidden: int = field(64, ge=1)
    lam: float = field(0.0051, ge=0.0)  # the off-diagonal weight of the Barlow Twins paper
    # the two views: latent + N(0, noise^2) in standardised units
    noise: float = field(0.1, ge=0.0)
    # the Barlow Twins term's weight beside the reconstruction (1 / code)
    weight: float = field(0.125, ge=0.0)


@dataclasses.dataclass(frozen=True)
class AEConfig(Checked):
    """The autoencoder."""

    code: int = field(8, ge=1)
    hidden: int = field(64, ge=1)


CONFIGS = {"kdtree": KDTreeConfig, "sae": SAEConfig, "umap": UMAPConfig,
           "barlow": BarlowConfig, "ae": AEConfig, "gain": GainConfig}


@dataclasses.dataclass(frozen=True)
class StrategySettings(Checked):
    """The hyper-parameters of every strategy but the LCWM (whose are `lae_jax.lcwm` and the
    pipeline's), one config each; `--set strategies.sae.scale=2` sets one."""

    kdtree: KDTreeConfig = KDTreeConfig()
    sae: SAEConfig = SAEConfig()
    umap: UMAPConfig = UMAPConfig()
    barlow: BarlowConfig = BarlowConfig()
    ae: AEConfig = AEConfig()
    gain: GainConfig = GainConfig()
    # latents a network strategy trains on (seeded subsample)
    max_samples: int = field(100_000, ge=1)

    def of(self, name: str):
        check_name(name)
        return getattr(self, name)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def check_name(name: str) -> None:
    if name not in NAMES:
        raise ValueError(f"strategy: must be one of {NAMES}, got {name!r}")


# Plug-in strategies: name -> edit_fn(params[name], history (..., n, d), z (..., d)) -> z'.
_PLUGINS: dict = {}


_PLUGIN_DIMS: dict = {}


def register(name: str, edit_fn, dim_fn=None) -> None:
    """Make `name` an edit strategy: an editor whose params hold `name` rewrites a flagged
    latent with `edit_fn(params[name], history, z)`. `dim_fn(params[name])`: the latent size
    d it reads and writes (default: the length of its 'mean'). The built-in names are taken."""
    if name in NAMES or _PLUGINS.get(name, edit_fn) is not edit_fn:
        raise ValueError(f"strategy {name!r} is registered already")
    _PLUGINS[name] = edit_fn
    if dim_fn is not None:
        _PLUGIN_DIMS[name] = dim_fn


def name_of(params: dict) -> str:
    """The strategy of an editor's params {<trigger>, <strategy>: ...}: the one key that is a
    built-in or registered strategy."""
    names = [k for k in params if k in NAMES or k in _PLUGINS]
    if len(names) != 1:
        raise ValueError(f"editor params: expected a trigger and one of the strategies "
                         f"{NAMES + tuple(_PLUGINS)}, got {sorted(params)}")
    return names[0]


def paper_editor(params: dict) -> dict:
    """The paper's LCWM editor inside an editor: an LCWM editor itself, or an outcome-trained
    ('gain') editor's own LCWM with its trigger (the edit its head scales), the head dropped.
    Another strategy holds no LCWM: ValueError."""
    name = name_of(params)
    if name == "lcwm":
        return params
    if name != "gain":
        raise ValueError(f"the paper's editor: an editor of strategy {name!r} holds no LCWM "
                         "(only 'lcwm' and the outcome-trained 'gain' do)")
    return {**{k: v for k, v in params.items() if k != "gain"}, "lcwm": params["gain"]["lcwm"]}


def dim_of(params: dict) -> int:
    """The latent size d an editor's strategy reads and writes, off its params' shapes."""
    name = name_of(params)
    p = params[name]
    if name == "lcwm":
        return lcwm.config_of(p).d
    if name == "kdtree":
        return int(p["values"].shape[1])
    if name == "sae":
        return int(p["enc"]["kernel"].shape[0])
    if name == "gain":
        return gain_editor.dim_of(p)
    if name in _PLUGIN_DIMS:
        return int(_PLUGIN_DIMS[name](p))
    return int(p["mean"].shape[0])


# ---- small layers on parameter dicts ---------------------------------------------------------
def init_dense(key: jax.Array, fan_in: int, fan_out: int) -> dict:
    """LeCun-normal kernel (in, out), zero bias (Flax's Dense defaults)."""
    w = jax.random.normal(key, (fan_in, fan_out), jnp.float32) * jnp.sqrt(1.0 / fan_in)
    return {"kernel": w, "bias": jnp.zeros((fan_out,), jnp.float32)}


def dense(p: dict, x: jax.Array, train: bool = False) -> jax.Array:
    """x (..., in) -> (..., out): the batch-invariant chain at inference; in training
    (x (B, in)) a GEMM with a portable gradient."""
    if train:
        return invariant.linear(x, p["kernel"]) + p["bias"]
    return invariant.dot_general(x, p["kernel"], (((x.ndim - 1,), (0,)), ((), ()))) + p["bias"]


def init_encoder_decoder(key: jax.Array, d: int, hidden: int, code: int) -> dict:
    """Standardise, Dense(hidden)-ReLU-Dense(hidden)-ReLU-Dense(code), and the mirror back.
    'mean' / 'std' are the training latents' (set by the fit, never trained)."""
    k = jax.random.split(key, 6)
    sizes = [(d, hidden), (hidden, hidden), (hidden, code), (code, hidden), (hidden, hidden),
             (hidden, d)]
    names = ["enc0", "enc1", "enc2", "dec0", "dec1", "dec2"]
    p = {n: init_dense(kk, a, b) for n, kk, (a, b) in zip(names, k, sizes, strict=True)}
    p.update(mean=jnp.zeros((d,), jnp.float32), std=jnp.ones((d,), jnp.float32))
    return p


def encode(p: dict, z: jax.Array, train: bool = False) -> jax.Array:
    x = (z - jax.lax.stop_gradient(p["mean"])) / jax.lax.stop_gradient(p["std"])
    x = jax.nn.relu(dense(p["enc0"], x, train))
    x = jax.nn.relu(dense(p["enc1"], x, train))
    return dense(p["enc2"], x, train)


def decode(p: dict, c: jax.Array, train: bool = False, standardised: bool = False) -> jax.Array:
    x = jax.nn.relu(dense(p["dec0"], c, train))
    x = jax.nn.relu(dense(p["dec1"], x, train))
    x = dense(p["dec2"], x, train)
    if standardised:
        return x
    return x * jax.lax.stop_gradient(p["std"]) + jax.lax.stop_gradient(p["mean"])


def init_sae(key: jax.Array, d: int, dict_size: int) -> dict:
    k1, k2 = jax.random.split(key)
    return {"enc": init_dense(k1, d, dict_size), "dec": init_dense(k2, dict_size, d),
            "steer": jnp.ones((dict_size,), jnp.float32)}


def sae_codes(p: dict, z: jax.Array, train: bool = False) -> jax.Array:
    """z (..., d) -> the non-negative codes a (..., dict_size)."""
    return jax.nn.relu(dense(p["enc"], z - p["dec"]["bias"], train))


def sae_decode(p: dict, a: jax.Array, train: bool = False) -> jax.Array:
    return dense(p["dec"], a, train)


def init_kdtree(d: int, store: int) -> dict:
    """The store's shapes (contents come from the fit): keys transposed (d, S) for the query's
    product, their squared norms (S,), the latents that followed (S, d)."""
    return {"keys_t": jnp.zeros((d, store), jnp.float32),
            "key_sq": jnp.zeros((store,), jnp.float32),
            "values": jnp.zeros((store, d), jnp.float32)}


RERANK = 4  # candidates the fast product proposes, re-ranked exactly


def kdtree_lookup(p: dict, z: jax.Array) -> jax.Array:
    """z (..., d) -> index (...) of the nearest stored key (squared Euclidean).

    Two stages, so that the answer is exact and batch-invariant yet cheap: a GEMM
    |k|^2 - 2 z.k proposes the `RERANK` nearest (a GEMM's rounding depends on the batch, in
    the last bits), then their distances are recomputed with the fixed-order sum of
    `lae_jax.invariant` and the nearest of those is taken (first on ties). The answer can
    only depend on the batch if `RERANK` stored keys tie with the nearest to a GEMM's
    rounding. Measured for 4,096 queries over 4,096 keys of 20 values: 54 ms against 162 ms
    for the fixed-order product over the whole store."""
    approx = p["key_sq"] - 2.0 * (z @ p["keys_t"])
    _, cand = jax.lax.top_k(-approx, min(RERANK, approx.shape[-1]))  # (..., RERANK)
    diff = jnp.take(p["keys_t"].T, cand, axis=0) - z[..., None, :]  # (..., RERANK, d)
    best = jnp.argmin(invariant.sum_last(diff * diff), axis=-1)
    return jnp.take_along_axis(cand, best[..., None], axis=-1)[..., 0]


def init_params(name: str, key: jax.Array, d: int, history_n: int, config) -> dict:
    """Parameters of strategy `name` (shapes only meaningful until fitted) for latents of d
    values. `config`: the strategy's config (`StrategySettings.of(name)`; for 'lcwm' an
    `lae_jax.lcwm.LCWMConfig`)."""
    check_name(name)
    if name == "lcwm":
        sizes = {k: v for k, v in config.to_dict().items() if k not in ("kind", "d")}
        return lcwm.init_lcwm(key, config.kind, d, history_n, **sizes)
    if name == "kdtree":
        return init_kdtree(d, config.store)
    if name == "sae":
        return init_sae(key, d, config.dict_size)
    if name == "gain":
        base = lcwm.init_lcwm(key, "gru", d, history_n, hidden=config.lcwm_hidden)
        return gain_editor.init_gain(key, base, history_n, d, config.hidden)
    return init_encoder_decoder(key, d, config.hidden, config.code)


def edit(params: dict, history: jax.Array, z: jax.Array) -> jax.Array:
    """An editor's params {'classifier', <strategy>}: history (..., n, d) of flagged latents
    (oldest first, z last) and z (..., d) -> the latent that replaces z (..., d)."""
    name = name_of(params)
    p = params[name]
    if name in _PLUGINS:
        return _PLUGINS[name](p, history, z)
    if name == "lcwm":
        return lcwm.predict(p, history)
    if name == "kdtree":
        return jnp.take(p["values"], kdtree_lookup(p, z), axis=0)
    if name == "gain":
        return gain_editor.edit(p, history, z)
    if name == "sae":
        a = sae_codes(p, z)
        return z + (sae_decode(p, a * p["steer"]) - sae_decode(p, a))
    return decode(p, encode(p, z))
