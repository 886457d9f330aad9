"""Batch-invariant building blocks for the small networks of this project.

XLA:CPU computes `x @ W` with a GEMM whose blocking depends on the number of rows, so the same
drone's action differed in the last bits between a batch of 8 worlds and one of 16 (measured:
2.5e-5 m apart in final position after 1,500 steps, and a collision count that changed in a
chaotic configuration). That breaks what the evaluation needs: a configuration's result must
not depend on the batch it ran in, on the chunk size, or on how many devices share the batch.

Here every contraction is a static, unrolled chain of multiply-adds over the (small) input
axis, in a fixed order, so each output row depends on its own input row only, bit for bit. On
the 2-core CPU it costs about 2x a GEMM for these 10- to 64-wide layers (a small part of a
simulator step). It is also the summation order of the C runtime's loops.
"""

from __future__ import annotations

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


_LECUN = nn.initializers.lecun_normal()  # nn.Dense's default


def dense(features: int, use_bias: bool = True, name: str | None = None,
          kernel_init=_LECUN, **kw) -> nn.Dense:
    """nn.Dense with the batch-invariant contraction (same parameters as nn.Dense)."""
    return nn.Dense(features, use_bias=use_bias, name=name, kernel_init=kernel_init,
                    dot_general=dot_general, **kw)


def dense_factory(batch_invariant: bool):
    """`dense` for inference, a plain GEMM nn.Dense (same parameters) for training, whose
    gradient through the unrolled chain is ~6x slower on the CPU."""
    if batch_invariant:
        return dense
    return lambda features, use_bias=True, name=None, kernel_init=_LECUN, **kw: nn.Dense(
        features, use_bias=use_bias, name=name, kernel_init=kernel_init, **kw)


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
