"""The outcome-trained editor: the LCWM's edit at a gain a small head chooses per
drone-step, trained on what each gain avoided.

    z' = Z + g (LCWM(history) - Z),   g = GAINS[argmax head(features)]

Edit strategy "gain" (`lae_jax.strategies`), behind the same Algorithm 1: the classifier
flags, the buffer fills, and only a flagged drone's edited slice changes. Its params:

    lcwm        the paper's LCWM, frozen (the editor it starts from)
    head        Dense(features -> hidden)-ReLU-Dense(hidden -> len(GAINS)): a score per gain
    mean, std   the features' standardisation (the training samples'; never trained)
    lo, hi      per value of the slice, the range of latents the policy itself produced in the
                rollouts the head was trained on: an edit is clipped into
                [min(lo, target), max(hi, target)], so it steers the policy within what it
                knows, never past the LCWM's own prediction

Features (`FEATURES` values): the n flagged latents of the history buffer, flattened, and the
LCWM's step (target - Z). The head starts with a zero output layer and a bias on gain 1, so an
untrained "gain" editor is the paper's editor bit for bit (g = 1 writes the prediction itself;
clipping into a range that holds it changes nothing): only training can move it. The fit is
`loops.fit_gain`, on outcomes flown by `loops.outcomes`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from envs.checks import Checked, field
from lae_jax import invariant, lcwm

# The gains a head chooses among (the edit search's, `experiments.search`): 1 the paper's edit,
# 0 none, 2 and 4 stronger. GAIN_ONE: the index of 1, where the untrained head points.
GAINS = (1.0, 0.0, 2.0, 4.0)
GAIN_ONE = 0
INIT_BIAS = 2.0  # the untrained head's score of gain 1 over the others' 0


@dataclasses.dataclass(frozen=True)
class GainConfig(Checked):
    """The gain head and its training on outcomes (`loops.fit_gain`, `loops.outcomes`)."""

    hidden: int = field(16, ge=1)  # the head's hidden units (classifier + editor < 10k params)
    # An outcome's utility is min(clearance, safe_clearance) / safe_clearance: a gain is
    # worth choosing only while it keeps the drone closer to contact than this (m)
    safe_clearance: float = field(0.3, gt=0.0)
    # The edit size penalty: weight of E_p |g - 1| beside the utility. Chosen on validation
    # (docs/lae-diagnosis.md, section 7): 0.05 keeps every edit at gain 1, 0.001 changes little.
    penalty: float = field(0.0, ge=0.0)
    # policy steps each gain is flown ahead: 1 s (validation: 0.3 s removes far less, 2 s the same)
    lookahead: int = field(100, ge=1)
    every: int = field(30, ge=1)  # policy steps between the rollouts' sampled steps
    # the frozen GRU LCWM's hidden size (its shapes): `lae fit-gain` records its LCWM's
    lcwm_hidden: int = field(lcwm.LCWMConfig().hidden, ge=1)


def features_dim(history_n: int, d: int) -> int:
    return history_n * d + d


def features(history: jax.Array, z: jax.Array, target: jax.Array) -> jax.Array:
    """history (..., n, d), z (..., d), target (..., d) -> (..., n d + d)."""
    flat = history.reshape(history.shape[:-2] + (-1,))
    return jnp.concatenate([flat, target - z], axis=-1)


def init_gain(key: jax.Array, lcwm_params: dict, history_n: int, d: int,
              hidden: int = 16) -> dict:
    """The untrained editor: `lcwm_params` and a head that always chooses gain 1."""
    f = features_dim(history_n, d)
    w0 = jax.random.normal(key, (f, hidden), jnp.float32) * jnp.sqrt(1.0 / f)
    bias = jnp.zeros((len(GAINS),), jnp.float32).at[GAIN_ONE].set(INIT_BIAS)
    return {"lcwm": lcwm_params,
            "head": {"h0": {"kernel": w0, "bias": jnp.zeros((hidden,), jnp.float32)},
                     "h1": {"kernel": jnp.zeros((hidden, len(GAINS)), jnp.float32),
                            "bias": bias}},
            "mean": jnp.zeros((f,), jnp.float32), "std": jnp.ones((f,), jnp.float32),
            "lo": jnp.full((d,), -jnp.inf, jnp.float32),
            "hi": jnp.full((d,), jnp.inf, jnp.float32)}


def _dense(p: dict, x: jax.Array, train: bool) -> jax.Array:
    if train:
        return invariant.linear(x, p["kernel"]) + p["bias"]
    return invariant.dot_general(x, p["kernel"], (((x.ndim - 1,), (0,)), ((), ()))) + p["bias"]


def scores(p: dict, x: jax.Array, train: bool = False) -> jax.Array:
    """features (..., F) -> one score per gain (..., len(GAINS))."""
    h = jax.nn.relu(_dense(p["head"]["h0"], (x - p["mean"]) / p["std"], train))
    return _dense(p["head"]["h1"], h, train)


def choose(p: dict, history: jax.Array, z: jax.Array, target: jax.Array) -> jax.Array:
    """The chosen gain (..., 1): the best-scored of `GAINS` (the first on ties)."""
    best = jnp.argmax(scores(p, features(history, z, target)), axis=-1)
    return jnp.take(jnp.asarray(GAINS, jnp.float32), best)[..., None]


def unclipped(p: dict, history: jax.Array, z: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The edit at the chosen gain before its clip, and the LCWM's target it steps toward."""
    target = lcwm.predict(p["lcwm"], history)
    g = choose(p, history, z, target)
    return jnp.where(g == 1.0, target, z + g * (target - z)), target


def clip(p: dict, out: jax.Array, target: jax.Array) -> jax.Array:
    """An edit clipped into [min(lo, target), max(hi, target)]."""
    return jnp.clip(out, jnp.minimum(p["lo"], target), jnp.maximum(p["hi"], target))


def edit(p: dict, history: jax.Array, z: jax.Array) -> jax.Array:
    """The strategy's rewrite: history (..., n, d), z (..., d) -> z' (..., d)."""
    out, target = unclipped(p, history, z)
    return clip(p, out, target)


def dim_of(p: dict) -> int:
    return int(p["lo"].shape[0])


def head_param_count(p: dict) -> int:
    """What the head adds to the LCWM on the microcontroller: its layers, the
    standardisation and the bounds."""
    return int(sum(x.size for k, v in p.items() if k != "lcwm"
                   for x in jax.tree_util.tree_leaves(v)))
