"""Contractions whose results do not depend on the batch, the machine or its core count.

Inference (`dot_general`, `dense`, `LayerNorm`, `sum_last`). XLA:CPU computes `x @ W` with a GEMM
whose blocking depends on the number of rows, so the same drone's action differed in the last
bits between a batch of 8 worlds and one of 16 (measured: 2.5e-5 m apart in final position after
1,500 steps, and a collision count that changed in a chaotic configuration). Here every
contraction is a static, unrolled chain of multiply-adds over the (small) input axis, in a fixed
order, so each output row depends on its own input row only, bit for bit. On the 2-core CPU it
costs about 2x a GEMM for these 10- to 64-wide layers (a small part of a simulator step). It is
also the summation order of the C runtime's loops.

Training (`linear`, `linear_fm`, `train_dot_general`). Fitting needs GEMMs for speed, but the
libraries behind XLA's matrix products (YNNPACK, Eigen, oneDNN) split a long sum into pieces
that depend on the thread count: a weight gradient sums over the whole minibatch (1,024 to
8,192 terms), and the same PPO iteration came out differently with 2 threads than with 1, 4 or
16. `matmul` cuts every contraction into pieces of `CHUNK` terms, which every kernel sums in
order (measured with AVX2 and AVX-512 kernels, 1 to 16 threads), and adds their partial
products in a fixed order; `linear` and `linear_fm` route the backward pass through it (a
custom VJP). See `envs.numerics` and `docs/determinism.md`.
"""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp


def dot_general(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None,
                **unused):
    """`lax.dot_general` for Dense: lhs (..., in) x kernel (in, out) -> (..., out)."""
    (lc, rc), (lb, rb) = dimension_numbers
    if tuple(lc) != (lhs.ndim - 1,) or tuple(rc) != (0,) or lb or rb or rhs.ndim != 2:
        raise NotImplementedError(f"invariant.dot_general: only (..., in) x (in, out), got "
                                  f"{lhs.shape} x {rhs.shape} with {dimension_numbers}")
    acc = lhs[..., 0:1] * rhs[0]
    for i in range(1, rhs.shape[0]):
        acc = acc + lhs[..., i:i + 1] * rhs[i]
    return acc


def sum_last(x: jax.Array, keepdims: bool = False) -> jax.Array:
    acc = x[..., 0:1]
    for i in range(1, x.shape[-1]):
        acc = acc + x[..., i:i + 1]
    return acc if keepdims else acc[..., 0]


# ---- training: GEMMs whose long sums are cut into fixed pieces ----------------------------
CHUNK = 16  # terms per partial product (measured: longer ones are split by some thread counts)


def matmul(a: jax.Array, b: jax.Array) -> jax.Array:
    """a (M, K) @ b (K, N) -> (M, N), the sum over K in pieces of at most CHUNK terms (the last
    zero-padded), their partial products added in order along the pieces."""
    m, k = a.shape
    if k <= CHUNK:
        return a @ b
    c = -(-k // CHUNK)
    pad = c * CHUNK - k
    a = jnp.pad(a, ((0, 0), (0, pad))).reshape(m, c, CHUNK)
    b = jnp.pad(b, ((0, pad), (0, 0))).reshape(c, CHUNK, b.shape[1])
    # The barrier keeps XLA from folding the sum over pieces back into one long contraction.
    parts = jax.lax.optimization_barrier(jnp.einsum("mck,ckn->cmn", a, b))
    return jnp.sum(parts, axis=0)


@jax.custom_vjp
def linear(x: jax.Array, w: jax.Array) -> jax.Array:
    """x (B, in) @ w (in, out) -> (B, out), with a portable gradient."""
    return matmul(x, w)


def _linear_fwd(x, w):
    return matmul(x, w), (x, w)


def _linear_bwd(res, g):
    x, w = res
    return matmul(g, w.T), matmul(x.T, g)  # dx sums over `out`, dw over the batch


linear.defvjp(_linear_fwd, _linear_bwd)


@jax.custom_vjp
def linear_fm(w: jax.Array, x: jax.Array) -> jax.Array:
    """Feature-major: w (in, out), x (in, M) -> w.T @ x (out, M), with a portable gradient."""
    return matmul(w.T, x)


def _linear_fm_fwd(w, x):
    return matmul(w.T, x), (w, x)


def _linear_fm_bwd(res, g):
    w, x = res
    return matmul(x, g.T), matmul(w, g)  # dw sums over the batch, dx over `out`


linear_fm.defvjp(_linear_fm_fwd, _linear_fm_bwd)


def _general(contract):
    """A `dot_general` for Flax's Dense and DenseGeneral layers: lhs (..., K1..Kc) contracted
    over its last c axes with kernel (K1..Kc, N1..Nr), by `contract` on the flattened
    (rows, K) x (K, N) matrices."""

    def dot_general(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None,
                    **unused):
        (lc, rc), (lb, rb) = dimension_numbers
        c = len(lc)
        if (tuple(lc) != tuple(range(lhs.ndim - c, lhs.ndim)) or tuple(rc) != tuple(range(c))
                or lb or rb):
            raise NotImplementedError(f"dot_general: only (..., K) x (K, N), got {lhs.shape} x "
                                      f"{rhs.shape} with {dimension_numbers}")
        lead, k, n = lhs.shape[:lhs.ndim - c], rhs.shape[:c], rhs.shape[c:]
        kk, nn_ = math.prod(k), math.prod(n)
        y = contract(lhs.reshape(-1, kk), rhs.reshape(kk, nn_))
        return y.reshape(lead + n)

    return dot_general


def _chain(a: jax.Array, b: jax.Array) -> jax.Array:
    """(R, K) x (K, N) as an unrolled chain of multiply-adds over K (row by row invariant)."""
    acc = a[:, 0:1] * b[0]
    for i in range(1, b.shape[0]):
        acc = acc + a[:, i:i + 1] * b[i]
    return acc


train_dot_general = _general(linear)
general_dot_general = _general(_chain)  # the inference chain for DenseGeneral kernels

_LECUN = nn.initializers.lecun_normal()  # nn.Dense's default


def dense(features: int, use_bias: bool = True, name: str | None = None,
          kernel_init=_LECUN, **kw) -> nn.Dense:
    """nn.Dense with the batch-invariant contraction (same parameters as nn.Dense)."""
    return nn.Dense(features, use_bias=use_bias, name=name, kernel_init=kernel_init,
                    dot_general=dot_general, **kw)


def dense_factory(batch_invariant: bool):
    """`dense` for inference; for training, nn.Dense (same parameters) on `linear`, a GEMM with
    a portable gradient (the gradient through the unrolled chain is ~6x slower on the CPU)."""
    if batch_invariant:
        return dense
    return lambda features, use_bias=True, name=None, kernel_init=_LECUN, **kw: nn.Dense(
        features, use_bias=use_bias, name=name, kernel_init=kernel_init,
        dot_general=train_dot_general, **kw)


class LayerNorm(nn.Module):
    """Drop-in for nn.LayerNorm over the last axis (same 'scale' and 'bias' parameters),
    with the mean and variance summed in a fixed order."""

    epsilon: float = 1e-6

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        d = x.shape[-1]
        scale = self.param("scale", nn.initializers.ones, (d,))
        bias = self.param("bias", nn.initializers.zeros, (d,))
        mean = sum_last(x, keepdims=True) / d
        var = sum_last(jnp.square(x - mean), keepdims=True) / d
        return (x - mean) * jax.lax.rsqrt(var + self.epsilon) * scale + bias
