"""Small-axis array ops written for XLA:CPU speed.

XLA:CPU lowers a reduction over a short minor axis (3 coordinates, 4 rotors, 8 drones, 12
columns) to a poorly vectorised loop: on the 2-core reference machine a batched 3x3 product via
`jnp.sum` ran 14x slower, and the SDF via `jnp.min` 38x slower, than the same arithmetic written
as a static, unrolled chain of elementwise ops over slices, which fuses into one vectorised loop
over the batch. Everything on the simulator's hot path reduces through these helpers.
"""

from __future__ import annotations

import operator
from functools import reduce

import jax
import jax.numpy as jnp


def _slices(x: jax.Array, axis: int = -1) -> list[jax.Array]:
    axis = axis % x.ndim
    return [jax.lax.index_in_dim(x, i, axis, keepdims=False) for i in range(x.shape[axis])]


def sum_last(x: jax.Array) -> jax.Array:
    """Sum over the last axis, unrolled."""
    return sum_axis(x, -1)


def sum_axis(x: jax.Array, axis: int) -> jax.Array:
    """Sum over `axis`, unrolled."""
    if x.shape[axis] == 0:
        return jnp.zeros(tuple(d for i, d in enumerate(x.shape) if i != axis % x.ndim), x.dtype)
    return reduce(operator.add, _slices(x, axis))


def min_last(x: jax.Array) -> jax.Array:
    return reduce(jnp.minimum, _slices(x))


def any_last(x: jax.Array) -> jax.Array:
    if x.shape[-1] == 0:
        return jnp.zeros(x.shape[:-1], bool)
    return reduce(operator.or_, _slices(x))


def all_last(x: jax.Array) -> jax.Array:
    return reduce(operator.and_, _slices(x))


def argmin_last(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(min, first index of the min) over the last axis, unrolled."""
    best = x[..., 0]
    idx = jnp.zeros(best.shape, jnp.int32)
    for i in range(1, x.shape[-1]):
        better = x[..., i] < best
        best = jnp.where(better, x[..., i], best)
        idx = jnp.where(better, i, idx)
    return best, idx


def computed_once(x: jax.Array) -> jax.Array:
    """x, bit for bit, as a value XLA:CPU computes once and every consumer reads.

    XLA:CPU drops optimisation barriers before it fuses, and it copies a producer made of cheap
    elementwise ops (these unrolled chains, the batch-invariant contractions) into every fusion
    that consumes it. A per-drone value read by a wide consumer is then recomputed for each of
    the consumer's elements: the classifier's logit, broadcast over a drone's 3 x 20 history
    buffer, its edit and its latent, was computed about 80 times a drone-step. A reduction is
    never fused into its consumers, so the value goes through one: the maximum of x and -inf,
    which is x exactly (NaN stays NaN, -0 stays -0; a denormal flushes to zero, as in every
    XLA:CPU operation). Booleans go through 0.0 and 1.0.
    """
    if x.dtype == jnp.bool_:
        return computed_once(x.astype(jnp.float32)) > 0.5
    if not jnp.issubdtype(x.dtype, jnp.floating):
        raise TypeError(f"computed_once: a float or bool array, got {x.dtype}")
    return jnp.max(jnp.stack([x, jnp.full_like(x, -jnp.inf)], axis=-1), axis=-1)


def on_rows(mask: jax.Array, capacity: int, dense, rows):
    """Arrays of M rows of which only those in `mask` (M,) are read, computed for those rows.

    `dense()` computes the arrays (a pytree, leading axis M) for every row; `rows(idx)` computes
    rows `idx` (capacity,) of them, each bitwise its row of `dense()` (a function of its own
    row only). While at most `capacity` rows are in the mask, they are gathered with
    `jnp.nonzero`, computed by `rows` and scattered into zeros (rows outside the mask read 0);
    above that count every row is computed (`lax.cond` on the count, so one program serves
    both). A capacity of M or more is `dense()` alone.
    """
    m = mask.shape[0]
    if capacity >= m:
        return dense()

    def sparse(_):
        (idx,) = jnp.nonzero(mask, size=capacity, fill_value=m)  # the fill is dropped below
        out = rows(jnp.minimum(idx, m - 1))
        return jax.tree.map(
            lambda o: jnp.zeros((m,) + o.shape[1:], o.dtype).at[idx].set(o, mode="drop"), out)

    return jax.lax.cond(jnp.sum(mask.astype(jnp.int32)) <= capacity, sparse,
                        lambda _: dense(), None)


def dot3(a: jax.Array, b: jax.Array) -> jax.Array:
    """(..., 3) . (..., 3) -> (...)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


@jax.custom_jvp
def sqrt(x: jax.Array) -> jax.Array:
    """`jnp.sqrt`, bit for bit, whose derivative at 0 is 0 instead of infinity: the norm of a
    zero vector (a drone at rest, no rotation, an idle motor) then passes a zero gradient, not
    NaN (infinity times the zero of the branch not taken), so the world can be differentiated
    through (an edit trained by gradients, `docs/lae-diagnosis.md`)."""
    return jnp.sqrt(x)


@sqrt.defjvp
def _sqrt_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    y = jnp.sqrt(x)
    pos = x > 0
    return y, jnp.where(pos, t / (2.0 * jnp.where(pos, y, 1.0)), 0.0)


def norm3(v: jax.Array, keepdims: bool = False) -> jax.Array:
    n = sqrt(dot3(v, v))
    return n[..., None] if keepdims else n


def norm2(v: jax.Array, keepdims: bool = False) -> jax.Array:
    n = sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1])
    return n[..., None] if keepdims else n


def matmul3(a: jax.Array, b: jax.Array) -> jax.Array:
    """(..., 3, 3) x (..., 3, 3), as three broadcast products (no dot, no reduce)."""
    return (
        a[..., :, 0:1] * b[..., 0:1, :]
        + a[..., :, 1:2] * b[..., 1:2, :]
        + a[..., :, 2:3] * b[..., 2:3, :]
    )


def matvec3(a: jax.Array, v: jax.Array) -> jax.Array:
    """(..., 3, 3) x (..., 3) -> (..., 3)."""
    return a[..., :, 0] * v[..., 0:1] + a[..., :, 1] * v[..., 1:2] + a[..., :, 2] * v[..., 2:3]


def cross(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def _fmix32(x: jax.Array) -> jax.Array:
    """MurmurHash3's 32-bit finaliser: a bijective avalanche mix of uint32 words."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x85EBCA6B)
    x = x ^ (x >> 13)
    x = x * jnp.uint32(0xC2B2AE35)
    return x ^ (x >> 16)


def step_key(key: jax.Array, step: jax.Array, stream: int) -> jax.Array:
    """The (2,) uint32 key of one random stream of a world at one step: the world's fixed key
    hashed with the step and the stream's number. It replaces a `jax.random.split` (threefry)
    of every world's key at every step; a world's draws depend only on (key, step, stream)."""
    s = _fmix32(jnp.asarray(step).astype(jnp.uint32) * jnp.uint32(0x9E3779B9)
                + jnp.uint32((0x632BE5AB * (stream + 1)) & 0xFFFFFFFF))
    return jnp.stack([_fmix32(key[0] ^ s), _fmix32(key[1] + s)])


def hash_uniform(key: jax.Array, shape: tuple[int, ...], offset=0) -> jax.Array:
    """Uniforms in [0, 1) from a (2,) uint32 key by a counter hash: deterministic, and about
    10x cheaper on XLA:CPU than `jax.random.uniform` (threefry) for the few hundred thousand
    numbers the collision responses of a large batch draw each step. Statistical quality is
    ample for bounce, motor and sensor noise. The counters start at `offset` (a traced int
    allowed): a row of a larger block is drawn alone, bit for bit."""
    n = 1
    for d in shape:
        n *= d
    start = jnp.asarray(offset).astype(jnp.uint32)
    return hash_counters(key, (jnp.arange(n, dtype=jnp.uint32) + start).reshape(shape))


def hash_counters(key: jax.Array, counter: jax.Array) -> jax.Array:
    """The uniforms of `hash_uniform` at the given uint32 counters (any shape)."""
    x = _fmix32(counter * jnp.uint32(0x9E3779B9) ^ key[0])
    x = _fmix32(x ^ key[1])
    return (x >> 8).astype(jnp.float32) * jnp.float32(2.0**-24)


def box_muller(u: jax.Array) -> jax.Array:
    """(..., 2k) uniforms in [0, 1) -> (..., 2k) standard normals: pair i is (u[i], u[k + i]),
    giving r cos and r sin at i and k + i, r = sqrt(-2 ln(1 - u[i]))."""
    k = u.shape[-1] // 2
    r = jnp.sqrt(-2.0 * jnp.log(1.0 - u[..., :k]))  # 1 - u in (0, 1]: finite
    t = (2.0 * jnp.pi) * u[..., k:2 * k]
    return jnp.concatenate([r * jnp.cos(t), r * jnp.sin(t)], -1)


def hash_normal(key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Standard normals by `box_muller` over `hash_uniform`. An odd last axis draws one more
    pair and cuts the last value."""
    *lead, m = shape
    k = -(-m // 2)
    return box_muller(hash_uniform(key, (*lead, 2 * k)))[..., :m]
