"""The policy's encoder in a feature-major layout (the batch on the arrays' minor axis, (40, M)
instead of (M, 40)): the same arithmetic in the same order, timed against the shipped layout at
4,096 drones (old and new alternated), and its bits compared.

    python bench/layout_encoder.py
"""

from __future__ import annotations

import math
import statistics
import time

import jax
import jax.numpy as jnp

from lae_jax import policy as lae_policy
from lae_jax.loading import load

CFG = lae_policy.PolicyConfig()


def dense_fm(p: dict, x: jax.Array, bias: bool = True) -> jax.Array:
    """x (in, M) -> (out, M): the chain over `in` in order, then the bias (as invariant)."""
    w = p["kernel"]
    acc = x[0:1] * w[0][:, None]
    for i in range(1, w.shape[0]):
        acc = acc + x[i:i + 1] * w[i][:, None]
    return acc + p["bias"][:, None] if bias else acc


def sum_first(x: jax.Array) -> jax.Array:
    acc = x[0:1]
    for i in range(1, x.shape[0]):
        acc = acc + x[i:i + 1]
    return acc


def encode_fm(actor: dict, obs: jax.Array) -> jax.Array:
    """obs (40, M) -> Z1 (30, M), `lae_jax.policy._Trunk.encode` term by term."""
    t, c = actor["trunk"], CFG
    s = obs[: c.self_dim]
    n = obs[c.self_dim: c.self_dim + c.neigh_dim]
    o = obs[c.self_dim + c.neigh_dim: c.obs_dim]
    e_self = jnp.tanh(dense_fm(t["self_encoder"], s))
    tok = [jnp.tanh(dense_fm(t["neighbour_encoder"], n)),
           jnp.tanh(dense_fm(t["obstacle_encoder"], o))]
    q = [dense_fm(t["query"], x, False) for x in tok]
    k = [dense_fm(t["key"], x, False) for x in tok]
    v = [dense_fm(t["value"], x, False) for x in tok]
    out = []
    for a in range(2):
        sc = [sum_first(q[a] * k[b]) / math.sqrt(c.width) for b in range(2)]
        m = jnp.maximum(sc[0], sc[1])
        e = [jnp.exp(sc[b] - m) for b in range(2)]
        den = e[0] + e[1]
        mixed = e[0] / den * v[0] + e[1] / den * v[1]
        x = tok[a] + dense_fm(t["out"], mixed, False)
        mean = sum_first(x) / x.shape[0]
        var = sum_first(jnp.square(x - mean)) / x.shape[0]
        ln = t["attention_norm"]
        out.append((x - mean) * jax.lax.rsqrt(var + 1e-6) * ln["scale"][:, None]
                   + ln["bias"][:, None])
    return jnp.concatenate([e_self] + out, axis=0)


def main() -> None:
    actor = load(limit=8).actor
    rows, steps = 4096, 20
    obs = jax.random.normal(jax.random.PRNGKey(0), (steps, rows, 40))
    obs_fm = jnp.swapaxes(obs, 1, 2)
    ref = jax.jit(lambda o: lae_policy.encode(actor, o, CFG))(obs[0])
    new = jax.jit(lambda o: encode_fm(actor, o).T)(obs_fm[0])
    print(f"bits equal: {bool(jnp.all(ref == new))}, largest difference "
          f"{float(jnp.max(jnp.abs(ref - new))):.3g}")

    def scan(fn):
        return jax.jit(lambda xs: jax.lax.scan(lambda _, x: (None, fn(x)), None, xs)[1])

    progs = {"row-major (shipped)": (scan(lambda o: lae_policy.encode(actor, o, CFG)), obs),
             "feature-major, transposed in and out": (scan(lambda o: encode_fm(actor, o.T).T),
                                                      obs),
             "feature-major throughout": (scan(lambda o: encode_fm(actor, o)), obs_fm)}
    comp = {name: f.lower(x).compile() for name, (f, x) in progs.items()}
    times: dict[str, list[float]] = {name: [] for name in progs}
    for name, (_, x) in progs.items():
        jax.block_until_ready(comp[name](x))
    for _ in range(5):
        for name, (_, x) in progs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(comp[name](x))
            times[name].append(time.perf_counter() - t0)
    for name, ts in times.items():
        print(f"{name:40s} {statistics.median(ts) / (steps * rows) * 1e9:8.1f} ns/drone-step")


if __name__ == "__main__":
    from envs import numerics

    numerics.pin()
    main()
