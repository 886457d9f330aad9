"""The latent collision world model (LCWM, paper Sec. IV-C, eq. 4): history of latents -> the
latent it predicts for the near future of an unsafe trajectory.

    history (..., n, d) = [Z_{t-n+1}, ..., Z_t]  (oldest first; see lae_jax/editor.py for n)

GRU variant (the paper's deployed one), hidden 32:
    h_0 = 0;  h_i = GRU(h_{i-1}, Z_i) for the n items;  Z'_t = W h_n + b     (eq. 4)

The cell is `GRUCell` below: `flax.linen.GRUCell`'s parameters and equations, with the
batch-invariant contraction of `lae_jax.invariant` (Flax's cell hard-wires a GEMM). Flax's gate
equations are NOT PyTorch's nn.GRU: Flax puts the
bias of the r and z gates on the input side only and has no recurrent bias there,
    r  = sigmoid(W_ir x + b_ir + W_hr h)
    z  = sigmoid(W_iz x + b_iz + W_hz h)
    n  = tanh(W_in x + b_in + r * (W_hn h + b_hn))
    h' = (1 - z) * n + z * h
(PyTorch has b_ir + b_hr etc. and the same h' form; a PyTorch checkpoint folds b_hr into b_ir,
b_hz into b_iz). Kernels are (in, out) as every Flax Dense. Parameters at d = 30: 3*30*32 +
3*32*32 + 4*32 = 6,080 for the cell plus 32*30 + 30 = 990 for the head, 7,070 in all (the paper:
"~7k"). At d = 20 (site z1_partial): 5,780.

Transformer variant (the paper's ablation): embed Dense(width) + learned positions, one pre-norm
block (multi-head self-attention, MLP with ReLU), final LayerNorm on the last token, Dense(d).

Everything is a pure function of a Flax parameter dict; `predict` reads the variant and its
sizes off the parameter shapes, so a loaded artifact needs no side configuration.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from envs.checks import check, field
from lae_jax import invariant

KINDS = ("gru", "transformer")


class GRUCell(nn.Module):
    """flax.linen.GRUCell's parameters ('ir', 'iz', 'in' with bias; 'hr', 'hz' without;
    'hn' with bias) and gate equations, batch-invariant."""

    features: int
    batch_invariant: bool = True

    @nn.compact
    def __call__(self, h: jax.Array, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        f = self.features
        rec = nn.initializers.orthogonal()  # Flax's defaults
        dense = invariant.dense_factory(self.batch_invariant)
        di = lambda name: dense(f, True, name)
        dh = lambda name, bias: dense(f, bias, name, kernel_init=rec)
        r = jax.nn.sigmoid(di("ir")(x) + dh("hr", False)(h))
        z = jax.nn.sigmoid(di("iz")(x) + dh("hz", False)(h))
        n = jnp.tanh(di("in")(x) + r * dh("hn", True)(h))
        h = (1.0 - z) * n + z * h
        return h, h


@dataclasses.dataclass(frozen=True)
class LCWMConfig:
    kind: Literal["gru", "transformer"] = "gru"
    d: int = field(30, ge=1)  # latent dimension in and out (20 at site z1_partial)
    hidden: int = field(32, ge=1)  # GRU hidden size / Transformer width
    heads: int = field(2, ge=1)  # Transformer only
    mlp: int = field(64, ge=1)  # Transformer only
    max_len: int = field(8, ge=1)  # Transformer only: longest history the positions cover

    def __post_init__(self) -> None:
        check(self)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class GRULCWM(nn.Module):
    cfg: LCWMConfig
    batch_invariant: bool = True  # training uses GEMM layers (lae_jax.invariant.dense_factory)

    @nn.compact
    def __call__(self, history: jax.Array) -> jax.Array:
        """history (..., n, d) -> prediction (..., d)."""
        cell = GRUCell(self.cfg.hidden, self.batch_invariant, name="cell")
        h = jnp.zeros(history.shape[:-2] + (self.cfg.hidden,), history.dtype)
        for i in range(history.shape[-2]):  # n is small and static: unrolled, as the C loop
            h, _ = cell(h, history[..., i, :])
        return invariant.dense_factory(self.batch_invariant)(self.cfg.d, name="head")(h)


class TransformerLCWM(nn.Module):
    cfg: LCWMConfig
    batch_invariant: bool = True  # training: portable GEMMs (lae_jax.invariant.dense_factory)

    @nn.compact
    def __call__(self, history: jax.Array) -> jax.Array:
        """history (..., n, d) -> prediction (..., d), n <= max_len."""
        c = self.cfg
        n = history.shape[-2]
        if n > c.max_len:
            raise ValueError(f"history of {n} latents exceeds max_len {c.max_len}")
        dense = invariant.dense_factory(self.batch_invariant)
        proj = (invariant.general_dot_general if self.batch_invariant
                else invariant.train_dot_general)
        pos = self.param("positions", nn.initializers.normal(0.02), (c.max_len, c.hidden))
        x = dense(c.hidden, name="embed")(history) + pos[:n]
        y = nn.LayerNorm(name="norm_attn")(x)
        x = x + nn.MultiHeadDotProductAttention(num_heads=c.heads, qkv_dot_general=proj,
                                                out_dot_general=proj, name="attention")(y, y)
        y = nn.LayerNorm(name="norm_mlp")(x)
        y = dense(c.hidden, name="mlp_out")(nn.relu(dense(c.mlp, name="mlp_in")(y)))
        x = x + y
        return dense(c.d, name="head")(nn.LayerNorm(name="norm_out")(x[..., -1, :]))


def _module(cfg: LCWMConfig, batch_invariant: bool = True) -> nn.Module:
    return (GRULCWM if cfg.kind == "gru" else TransformerLCWM)(cfg, batch_invariant)


def init_lcwm(key: jax.Array, kind: str = "gru", d: int = 30, history_n: int = 3,
              **sizes) -> dict:
    """Flax params of an LCWM mapping (.., history_n, d) -> (.., d). `sizes` are LCWMConfig
    fields (hidden, heads, mlp, max_len)."""
    cfg = LCWMConfig(kind=kind, d=d, **sizes)
    return _module(cfg).init(key, jnp.zeros((1, history_n, d)))["params"]


def config_of(params: dict) -> LCWMConfig:
    """The LCWMConfig that built `params`, read off the shapes."""
    if "cell" in params:
        k = params["cell"]["ir"]["kernel"]
        return LCWMConfig("gru", d=int(k.shape[0]), hidden=int(k.shape[1]))
    q = params["attention"]["query"]["kernel"]  # (width, heads, head_dim)
    return LCWMConfig("transformer", d=int(params["embed"]["kernel"].shape[0]),
                      hidden=int(q.shape[0]), heads=int(q.shape[1]),
                      mlp=int(params["mlp_in"]["kernel"].shape[1]),
                      max_len=int(params["positions"].shape[0]))


def predict(params: dict, history: jax.Array, batch_invariant: bool = True) -> jax.Array:
    """history (..., n, d), oldest first -> predicted latent (..., d)."""
    return _module(config_of(params), batch_invariant).apply({"params": params}, history)


# ---- GRU pieces the C runtime mirrors one by one ------------------------------------------
def gru_step(params: dict, h: jax.Array, x: jax.Array) -> jax.Array:
    """One GRU cell step of a GRU LCWM: h (..., hidden), x (..., d) -> h' (..., hidden)."""
    cfg = config_of(params)
    h_new, _ = GRUCell(cfg.hidden).apply({"params": params["cell"]}, h, x)
    return h_new


def gru_head(params: dict, h: jax.Array) -> jax.Array:
    """The linear read-out W h + b: (..., hidden) -> (..., d)."""
    return invariant.dot_general(h, params["head"]["kernel"], (((h.ndim - 1,), (0,)), ((), ()))
                                 ) + params["head"]["bias"]
