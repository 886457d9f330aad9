"""The base policy: the deployable attention network of Huang et al. (2024), with named latents.

    obs (40) ─┬─ self  obs[0:19]  ── Dense(10) tanh ─────────────────────────┐ e_self
              ├─ neigh obs[19:31] ── Dense(10) tanh ─┐ single-head attention  │
              └─ obst  obs[31:40] ── Dense(10) tanh ─┴ + residual, LayerNorm ─┤ e_neigh, e_obst
                                                                              ▼
      Z1 = [e_self (0:10), e_neigh (10:20), e_obst (20:30)] in R^30  <- z1_all / z1_partial
          Z2 = tanh(Dense(30)(Z1))                          in R^30      <- site z2_all
          action mean = Dense(4)(Z2); a learned state-independent log-std for training.

The split points `encode`, `mix`, `act` compose exactly to `__call__`; an editor replaces Z1
(all of it, or only the neighbour-and-obstacle part 10:30) or Z2 between them. The critic is a
separate network of the same shape with a scalar head.
"""

from __future__ import annotations

import dataclasses
import math

import flax.linen as nn
import jax
import jax.numpy as jnp

from envs.checks import check, field
from lae_jax import invariant

# Index layout of Z1 (and of the policy's observation slices).
Z1_SELF = slice(0, 10)
Z1_NEIGH = slice(10, 20)
Z1_OBST = slice(20, 30)
Z1_PARTIAL = slice(10, 30)  # the part `z1_partial` edits: neighbours and obstacles


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """The base policy's network sizes and initialisation."""

    self_dim: int = field(19, ge=1)
    neigh_dim: int = 12  # K = 2 neighbours x 6
    obst_dim: int = field(9, ge=1)
    width: int = field(10, ge=1)  # per encoder; Z1 = 3 * width
    latent_dim: int = field(30, ge=1)  # Z2
    action_dim: int = field(4, ge=1)
    init_log_std: float = field(0.0, ge=None)  # initial std 1.0, as the reference
    # Action-mean bias at init: the hover command 2 / 1.9 - 1 (a start near hover, not a fall).
    action_bias_init: float = field(2.0 / 1.9 - 1.0, ge=None)
    action_kernel_scale: float = field(0.01, gt=0.0)  # small initial head: starts near hover

    def __post_init__(self) -> None:
        check(self)

    @property
    def obs_dim(self) -> int:
        return self.self_dim + self.neigh_dim + self.obst_dim

    @property
    def z1_dim(self) -> int:
        return 3 * self.width

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _split_point(z: jax.Array) -> jax.Array:
    """A latent behind an optimisation barrier. XLA fuses elementwise chains and, where it may,
    contracts a multiply and an add into one FMA inside a fusion; where the fusion boundaries
    fall depends on what else consumes the latent. The barrier fixes them at the split points
    on a backend that keeps barriers. XLA:CPU removes them before it fuses (the compiled
    programs hold none); there the portable numerics (`envs.numerics`: no FMA) are what make the
    plain policy, the policy with the editor switched off and an edited run whose classifier
    never fires compute bitwise the same actions (`tests/lae_jax/test_editor.py`)."""
    return jax.lax.optimization_barrier(z)


def _dense_cls(batch_invariant: bool):
    """Batch-invariant layers (lae_jax.invariant) for inference: a drone's action never depends
    on how many drones share its batch. Training opts out (`batch_invariant=False`): the
    unrolled contraction's gradient is ~6x slower than a GEMM's on the CPU, and PPO needs no
    cross-batch identity. Both give the same parameters."""
    return invariant.dense_factory(batch_invariant)


class _Trunk(nn.Module):
    """Encoders + attention + Z2 layer, shared in shape by actor and critic."""

    cfg: PolicyConfig
    batch_invariant: bool = True

    def setup(self) -> None:
        c = self.cfg
        make = _dense_cls(self.batch_invariant)
        dense = lambda n, name: make(n, kernel_init=nn.initializers.xavier_uniform(), name=name)
        self.self_enc = dense(c.width, "self_encoder")
        self.neigh_enc = dense(c.width, "neighbour_encoder")
        self.obst_enc = dense(c.width, "obstacle_encoder")
        nobias = lambda name: make(c.width, use_bias=False,
                                   kernel_init=nn.initializers.xavier_uniform(), name=name)
        self.wq, self.wk, self.wv, self.wo = (nobias(n) for n in ("query", "key", "value", "out"))
        self.norm = invariant.LayerNorm(epsilon=1e-6, name="attention_norm")
        self.mix_layer = dense(c.latent_dim, "mix")

    def encode(self, obs: jax.Array) -> jax.Array:
        """(..., 40) -> Z1 (..., 30)."""
        c = self.cfg
        s = obs[..., : c.self_dim]
        n = obs[..., c.self_dim : c.self_dim + c.neigh_dim]
        o = obs[..., c.self_dim + c.neigh_dim : c.obs_dim]
        e_self = jnp.tanh(self.self_enc(s))
        tokens = jnp.stack([jnp.tanh(self.neigh_enc(n)), jnp.tanh(self.obst_enc(o))], axis=-2)
        q, k, v = self.wq(tokens), self.wk(tokens), self.wv(tokens)
        # Single-head attention over the 2 tokens, written out (fixed summation order).
        scores = invariant.sum_last(q[..., :, None, :] * k[..., None, :, :]) / math.sqrt(c.width)
        m = jnp.maximum(scores[..., 0], scores[..., 1])[..., None]
        e = jnp.exp(scores - m)
        probs = e / (e[..., 0:1] + e[..., 1:2])  # softmax over the key axis
        mixed = probs[..., :, 0:1] * v[..., None, 0, :] + probs[..., :, 1:2] * v[..., None, 1, :]
        tokens = self.norm(tokens + self.wo(mixed))
        z1 = jnp.concatenate([e_self, tokens[..., 0, :], tokens[..., 1, :]], axis=-1)
        return _split_point(z1)

    def mix(self, z1: jax.Array) -> jax.Array:
        """Z1 (..., 30) -> Z2 (..., 30)."""
        return _split_point(jnp.tanh(self.mix_layer(z1)))


class Actor(nn.Module):
    """Gaussian actor. `__call__` returns the action mean; `log_std` is a separate parameter."""

    cfg: PolicyConfig = PolicyConfig()
    batch_invariant: bool = True  # False for training (see _dense_cls)

    def setup(self) -> None:
        c = self.cfg
        self.trunk = _Trunk(c, self.batch_invariant)
        self.head = _dense_cls(self.batch_invariant)(
            c.action_dim,
            kernel_init=nn.initializers.variance_scaling(c.action_kernel_scale**2, "fan_avg",
                                                         "uniform"),
            bias_init=nn.initializers.constant(c.action_bias_init),
            name="action_head",
        )
        self.log_std = self.param(
            "log_std", nn.initializers.constant(c.init_log_std), (c.action_dim,)
        )

    def encode(self, obs: jax.Array) -> jax.Array:
        return self.trunk.encode(obs)

    def mix(self, z1: jax.Array) -> jax.Array:
        return self.trunk.mix(z1)

    def act(self, z2: jax.Array) -> jax.Array:
        """Z2 (..., 30) -> action mean (..., 4). The deployed action (clipped by the env)."""
        return self.head(z2)

    def forward(self, obs: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """obs -> (action mean, Z1, Z2)."""
        z1 = self.encode(obs)
        z2 = self.mix(z1)
        return self.act(z2), z1, z2

    def __call__(self, obs: jax.Array) -> jax.Array:
        return self.act(self.mix(self.encode(obs)))

    def std(self) -> jax.Array:
        return jnp.exp(self.log_std)


class Critic(nn.Module):
    cfg: PolicyConfig = PolicyConfig()
    batch_invariant: bool = True

    def setup(self) -> None:
        self.trunk = _Trunk(self.cfg, self.batch_invariant)
        self.head = _dense_cls(self.batch_invariant)(
            1, kernel_init=nn.initializers.xavier_uniform(), name="value_head")

    def __call__(self, obs: jax.Array) -> jax.Array:
        """(..., 40) -> value (...)."""
        return self.head(self.trunk.mix(self.trunk.encode(obs)))[..., 0]


def init_policy(key: jax.Array, cfg: PolicyConfig = PolicyConfig()) -> dict:
    """{'actor': ..., 'critic': ...} Flax parameter trees."""
    ka, kc = jax.random.split(key)
    dummy = jnp.zeros((1, cfg.obs_dim), jnp.float32)
    return {
        "actor": Actor(cfg).init(ka, dummy)["params"],
        "critic": Critic(cfg).init(kc, dummy)["params"],
    }


def param_count(tree) -> int:
    return int(sum(x.size for x in jax.tree_util.tree_leaves(tree)))


# Functional split points over an actor parameter tree (what editors and exporters call).
def encode(actor_params, obs, cfg: PolicyConfig = PolicyConfig()) -> jax.Array:
    return Actor(cfg).apply({"params": actor_params}, obs, method=Actor.encode)


def mix(actor_params, z1, cfg: PolicyConfig = PolicyConfig()) -> jax.Array:
    return Actor(cfg).apply({"params": actor_params}, z1, method=Actor.mix)


def act(actor_params, z2, cfg: PolicyConfig = PolicyConfig()) -> jax.Array:
    return Actor(cfg).apply({"params": actor_params}, z2, method=Actor.act)


def forward(actor_params, obs, cfg: PolicyConfig = PolicyConfig()):
    """obs -> (action mean, Z1, Z2)."""
    return Actor(cfg).apply({"params": actor_params}, obs, method=Actor.forward)


def value(critic_params, obs, cfg: PolicyConfig = PolicyConfig()) -> jax.Array:
    return Critic(cfg).apply({"params": critic_params}, obs)


# ---- The training forward: the same function, laid out for the CPU's vector lanes ----------
# PPO evaluates actor and critic on minibatches of thousands of observations and differentiates
# them. Row-major, every layer is a GEMM with 9 to 30 inputs and 10 to 30 outputs, and the
# attention's dot products and the LayerNorm's moments reduce over a 10-wide minor axis: XLA:CPU
# vectorises neither well. Feature-major -- activations (features, batch), weights on the left --
# the batch lies on the vector lanes and those reductions become adds of whole rows. With two
# tokens the softmax is a sigmoid of the score difference, and by linearity of the bias-free
# projections the attention needs one key and one value difference instead of two of each:
#     p_q = softmax(q.k_n, q.k_o)[n] = sigmoid(q.(k_n - k_o) / sqrt(w)),
#     k_n - k_o = (e_n - e_o) W_k,
#     attended(q) = p_q v_n + (1 - p_q) v_o = v_o + p_q (e_n - e_o) W_v.
# Same parameters, same function as `Actor` / `Critic` up to rounding (tests/lae_jax/test_policy.py
# bounds the difference); the gradient of the PPO loss on 8,192 samples is ~2.4x faster on the
# 2-core CPU (bench/ppo_throughput.py). Not batch-invariant: inference keeps the modules.
def _dense_fm(p: dict, x: jax.Array) -> jax.Array:
    """Feature-major Dense: x (in, M) -> (out, M), its gradient portable (lae_jax.invariant)."""
    y = invariant.linear_fm(p["kernel"], x)
    return y + p["bias"][:, None] if "bias" in p else y


def _trunk_fm(t: dict, x: jax.Array, cfg: PolicyConfig) -> jax.Array:
    """Trunk parameters, observations (obs_dim, M) -> Z2 (latent_dim, M)."""
    a, b = cfg.self_dim, cfg.self_dim + cfg.neigh_dim
    e_self = jnp.tanh(_dense_fm(t["self_encoder"], x[:a]))
    e_n = jnp.tanh(_dense_fm(t["neighbour_encoder"], x[a:b]))
    e_o = jnp.tanh(_dense_fm(t["obstacle_encoder"], x[b:cfg.obs_dim]))
    diff = e_n - e_o
    dk, dv = _dense_fm(t["key"], diff), _dense_fm(t["value"], diff)
    v_o = _dense_fm(t["value"], e_o)
    scale = 1.0 / math.sqrt(cfg.width)
    ln = t["attention_norm"]

    def token(e: jax.Array) -> jax.Array:
        p = jax.nn.sigmoid(jnp.sum(_dense_fm(t["query"], e) * dk, axis=0, keepdims=True) * scale)
        y = e + _dense_fm(t["out"], v_o + p * dv)
        mu = jnp.mean(y, axis=0, keepdims=True)
        yc = y - mu
        var = jnp.mean(yc * yc, axis=0, keepdims=True)
        return yc * jax.lax.rsqrt(var + 1e-6) * ln["scale"][:, None] + ln["bias"][:, None]

    z1 = jnp.concatenate([e_self, token(e_n), token(e_o)], axis=0)
    return jnp.tanh(_dense_fm(t["mix"], z1))


def _feature_major(fn, obs: jax.Array, cfg: PolicyConfig) -> jax.Array:
    lead = obs.shape[:-1]
    if obs.shape[-1] != cfg.obs_dim:
        raise ValueError(f"observations of {obs.shape[-1]} values, the policy takes {cfg.obs_dim}")
    y = fn(obs.reshape(-1, cfg.obs_dim).T)  # (out, M)
    return y.T.reshape(lead + (y.shape[0],))


def train_action_mean(actor_params, obs, cfg: PolicyConfig = PolicyConfig()) -> jax.Array:
    """`Actor.__call__` for training: (..., obs_dim) -> action mean (..., action_dim)."""
    return _feature_major(
        lambda x: _dense_fm(actor_params["action_head"], _trunk_fm(actor_params["trunk"], x, cfg)),
        obs, cfg)


def train_value(critic_params, obs, cfg: PolicyConfig = PolicyConfig()) -> jax.Array:
    """`Critic.__call__` for training: (..., obs_dim) -> value (...)."""
    return _feature_major(
        lambda x: _dense_fm(critic_params["value_head"], _trunk_fm(critic_params["trunk"], x, cfg)),
        obs, cfg)[..., 0]
