"""The behaviour classifier B_w (paper Sec. IV-B): is a latent Z_t safe or unsafe?

    Z (30) ── Dense(64) ── BatchNorm ── ReLU ── Dropout ── Dense(1) ──> logit (scalar)

One logit, not two: p_unsafe = sigmoid(logit). It is the smaller head (65 parameters rather than
130) and a threshold on the probability is a threshold on the logit,
`logit > log(t / (1 - t))`, which is how `is_unsafe` decides (and what the C runtime compares,
so both sides test the same float32 constant instead of each rounding a sigmoid).

Parameters at d = 30: 30*64 + 64 (hidden) + 2*64 (BN scale, bias) + 64 + 1 (head) = 2,177
trainable (the paper: "two-layer MLP, hidden 64, ~2k parameters"), plus 128 running statistics.
After `fold_batch_norm` the deployed classifier has 2,049 numbers.

Variables are a Flax dict {'params': ..., 'batch_stats': ...}. `apply_train` normalises with
the batch's statistics, applies dropout from an explicit key, and returns the updated running
statistics; `apply_eval` uses the running statistics and no dropout.
"""

from __future__ import annotations

import dataclasses
import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from envs.checks import check, field
from lae_jax import invariant


@dataclasses.dataclass(frozen=True)
class ClassifierConfig:
    in_dim: int = field(30, ge=1)  # the latent Z (Z1 or Z2); the classifier sees all of it
    hidden: int = field(64, ge=1)
    dropout: float = field(0.1, ge=0.0, lt=1.0)
    bn_momentum: float = field(0.99, ge=0.0, le=1.0)  # running = m * running + (1 - m) * batch
    bn_epsilon: float = field(1e-5, gt=0.0)

    def __post_init__(self) -> None:
        check(self)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class BehaviourClassifier(nn.Module):
    cfg: ClassifierConfig = ClassifierConfig()
    batch_invariant: bool = True  # training uses GEMM layers (lae_jax.invariant.dense_factory)

    @nn.compact
    def __call__(self, z: jax.Array, train: bool) -> jax.Array:
        """z (..., in_dim) -> logit (...). Batch norm reduces over every leading axis."""
        c = self.cfg
        dense = invariant.dense_factory(self.batch_invariant)
        h = dense(c.hidden, name="hidden")(z)
        h = nn.BatchNorm(use_running_average=not train, momentum=c.bn_momentum,
                         epsilon=c.bn_epsilon, name="norm")(h)
        h = nn.relu(h)
        h = nn.Dropout(c.dropout, deterministic=not train)(h)
        return dense(1, name="logit")(h)[..., 0]


def init_classifier(key: jax.Array, cfg: ClassifierConfig = ClassifierConfig()) -> dict:
    """{'params', 'batch_stats'} with running mean 0, variance 1."""
    variables = BehaviourClassifier(cfg).init(key, jnp.zeros((2, cfg.in_dim)), train=False)
    return {"params": variables["params"], "batch_stats": variables["batch_stats"]}


def config_of(variables: dict) -> ClassifierConfig:
    """The shape part of the config, read off the parameter shapes (dropout is irrelevant
    at inference; BN epsilon is the default)."""
    k = variables["params"]["hidden"]["kernel"]
    return ClassifierConfig(in_dim=int(k.shape[0]), hidden=int(k.shape[1]))


def apply_train(variables: dict, z: jax.Array, dropout_key: jax.Array,
                cfg: ClassifierConfig | None = None) -> tuple[jax.Array, dict]:
    """Train mode: z (B, in_dim) -> (logits (B,), new batch_stats)."""
    cfg = cfg or config_of(variables)
    logits, updates = BehaviourClassifier(cfg, batch_invariant=False).apply(
        variables, z, train=True, rngs={"dropout": dropout_key}, mutable=["batch_stats"])
    return logits, updates["batch_stats"]


def apply_eval(variables: dict, z: jax.Array, cfg: ClassifierConfig | None = None) -> jax.Array:
    """Eval mode (running statistics, no dropout): z (..., in_dim) -> logits (...)."""
    cfg = cfg or config_of(variables)
    return BehaviourClassifier(cfg).apply(variables, z, train=False)


def logit_threshold(threshold: float) -> np.float32:
    """The logit equivalent of a probability threshold t in (0, 1): log(t / (1 - t)), in
    float32 (t = 0.5 gives exactly 0). t >= 1 gives +inf (never unsafe), t <= 0 -inf."""
    t = float(threshold)
    if t >= 1.0:
        return np.float32(np.inf)
    if t <= 0.0:
        return np.float32(-np.inf)
    return np.float32(math.log(t) - math.log1p(-t))


def unsafe_prob(variables: dict, z: jax.Array) -> jax.Array:
    """z (..., in_dim) -> P(unsafe) (...), eval mode."""
    return jax.nn.sigmoid(apply_eval(variables, z))


def is_unsafe(variables: dict, z: jax.Array, threshold: float = 0.5) -> jax.Array:
    """z (..., in_dim) -> bool (...): sigmoid(logit) > threshold, decided on the logit."""
    return apply_eval(variables, z) > logit_threshold(threshold)


# ---- deployment form ----------------------------------------------------------------------
def fold_batch_norm(variables: dict, epsilon: float | None = None) -> dict:
    """Fold the eval-mode batch norm into the hidden Dense: {'w1' (in, hidden), 'b1' (hidden,),
    'w2' (hidden,), 'b2' ()} float32, with logit = relu(z @ w1 + b1) @ w2 + b2.

    BN(x) = (x - mean) * s + beta with s = scale / sqrt(var + eps), and x = z @ W + b, so
    w1 = W * s and b1 = (b - mean) * s + beta. Computed in float64, rounded once to float32.
    """
    eps = ClassifierConfig().bn_epsilon if epsilon is None else epsilon
    p, st = variables["params"], variables["batch_stats"]
    f64 = lambda x: np.asarray(x, np.float64)
    s = f64(p["norm"]["scale"]) / np.sqrt(f64(st["norm"]["var"]) + eps)
    w1 = f64(p["hidden"]["kernel"]) * s[None, :]
    b1 = (f64(p["hidden"]["bias"]) - f64(st["norm"]["mean"])) * s + f64(p["norm"]["bias"])
    return {
        "w1": w1.astype(np.float32),
        "b1": b1.astype(np.float32),
        "w2": np.asarray(p["logit"]["kernel"], np.float32)[:, 0],
        "b2": np.asarray(p["logit"]["bias"], np.float32)[0],
    }


def folded_logit(folded: dict, z: jax.Array) -> jax.Array:
    """The folded classifier: z (..., in_dim) -> logit (...)."""
    h = jax.nn.relu(z @ folded["w1"] + folded["b1"])
    return h @ folded["w2"] + folded["b2"]


def folded_hidden(folded: dict, z: jax.Array) -> jax.Array:
    """Pre-ReLU hidden layer of the folded classifier (a golden-vector intermediate)."""
    return z @ folded["w1"] + folded["b1"]
