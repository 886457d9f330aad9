"""Fitting the outcome-trained editor's gain head (`lae_jax.gain_editor`) on outcomes flown
ahead (`loops.outcomes.collect_outcomes`), in the jitted Optax loop of `loops.fit.fit_loop`.

    params, report = fit_gain(outcomes, lcwm_params, GainConfig(), FitConfig())

Each sample is a drone the editor edited, with its smallest clearance over the lookahead under
each gain of `GAINS`. Its utility under gain k is u_k = min(c_k, s) / s (s: `safe_clearance`):
clearance counts only while it is short of s, so a drone that every gain keeps clear teaches
nothing but the size penalty. The head's scores give a distribution p over the gains, and the
loss it minimises is

    - sum_k p_k u_k  +  penalty * sum_k p_k |g_k - 1|

(the expected utility, and the edit size, of the choice). Deployed, the head takes the
best-scored gain; the report gives that choice's held-out objective beside the paper's (gain
1 always) and the oracle's (the best gain of each sample), which bound what the head can do.
Held-out = the configurations `split_by_seed` marks (every 10th seed), as for the other fits.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax

from lae_jax import gain_editor, lcwm
from lae_jax.gain_editor import GAINS, GainConfig
from loops.collect import split_by_seed
from loops.fit import FitConfig, fit_loop


def utilities(outcome: np.ndarray, cfg: GainConfig) -> np.ndarray:
    """outcome (P, K) clearances (m) -> utilities (P, K) in (-inf, 1]."""
    return np.minimum(outcome, cfg.safe_clearance) / cfg.safe_clearance


def _size() -> jax.Array:
    return jnp.abs(jnp.asarray(GAINS, jnp.float32) - 1.0)


def soft_loss(p: dict, x: jax.Array, u: jax.Array, penalty: float,
              train: bool = False) -> jax.Array:
    """The mean over samples of -E_p[u] + penalty E_p[|g - 1|]."""
    prob = jax.nn.softmax(gain_editor.scores(p, x, train), axis=-1)
    return jnp.mean(jnp.sum(prob * (penalty * _size() - u), axis=-1))


def choice_objective(p: dict, x: jax.Array, u: jax.Array, penalty: float) -> dict:
    """The deployed (best-scored) choice's objective, -u + penalty |g - 1| averaged, beside
    the paper's (gain 1) and the oracle's (per sample the best of u - penalty |g - 1|)."""
    size = _size()
    pick = jnp.argmax(gain_editor.scores(p, x), axis=-1)
    cost = penalty * size - u  # (P, K)
    chosen = jnp.take_along_axis(cost, pick[:, None], axis=-1)[:, 0]
    counts = jnp.bincount(pick, length=len(GAINS))
    return {"objective": float(jnp.mean(chosen)),
            "paper_objective": float(jnp.mean(cost[:, gain_editor.GAIN_ONE])),
            "oracle_objective": float(jnp.mean(jnp.min(cost, axis=-1))),
            "chosen_gain_fraction": {f"{g:g}": float(c / len(pick))
                                     for g, c in zip(GAINS, counts, strict=True)}}


def fit_gain(outcomes: dict, lcwm_params: dict, cfg: GainConfig | None = None,
             fit: FitConfig | None = None, progress: bool = True) -> tuple[dict, dict]:
    """-> (the "gain" strategy's params, report). `outcomes`: `collect_outcomes`' samples of
    rollouts of the LCWM editor `lcwm_params` (a GRU)."""
    cfg = GainConfig() if cfg is None else cfg
    fit = FitConfig(lr=3e-3, batch_size=512, max_epochs=200, patience=20) if fit is None else fit
    if lcwm.config_of(lcwm_params).kind != "gru":
        raise ValueError("fit_gain: the gain editor scales a GRU LCWM (what the C runtime runs)")
    buffer = np.asarray(outcomes["buffer"], np.float32)
    z = np.asarray(outcomes["z"], np.float32)
    if buffer.ndim != 3 or z.shape != (buffer.shape[0], buffer.shape[2]):
        raise ValueError(f"fit_gain: buffers (P, n, d) and latents (P, d) expected, got "
                         f"{buffer.shape} and {z.shape}")
    n, d = buffer.shape[1:]
    if lcwm.config_of(lcwm_params).d != d:
        raise ValueError(f"fit_gain: the LCWM edits d = {lcwm.config_of(lcwm_params).d} values, "
                         f"the samples hold {d}")
    val = split_by_seed(outcomes["seed"], fit.val_every)
    if val.sum() < 2 or (~val).sum() < 2:
        raise ValueError(f"fit_gain: need samples on both sides of the split, got "
                         f"{int((~val).sum())} training and {int(val.sum())} held-out")
    target = np.asarray(jax.jit(lcwm.predict)(lcwm_params, jnp.asarray(buffer)))
    x = np.asarray(gain_editor.features(jnp.asarray(buffer), jnp.asarray(z),
                                        jnp.asarray(target)))
    u = utilities(np.asarray(outcomes["outcome"], np.float32), cfg).astype(np.float32)
    params = gain_editor.init_gain(jax.random.PRNGKey(fit.seed), lcwm_params, n, d, cfg.hidden)
    xt, ut = x[~val], u[~val]
    params.update(mean=jnp.asarray(xt.mean(0)), std=jnp.asarray(xt.std(0) + 1e-6),
                  lo=jnp.asarray(outcomes["lo"], jnp.float32),
                  hi=jnp.asarray(outcomes["hi"], jnp.float32))
    frozen = {k: v for k, v in params.items() if k != "head"}
    xv, uv = jnp.asarray(x[val]), jnp.asarray(u[val])

    def loss_fn(head, key, idx, xt, ut):
        del key
        return soft_loss({**frozen, "head": head}, xt[idx], ut[idx], cfg.penalty, True), head

    @jax.jit
    def val_loss(head):
        return soft_loss({**frozen, "head": head}, xv, uv, cfg.penalty)

    before = choice_objective(params, xv, uv, cfg.penalty)
    optimizer = optax.adam(fit.lr)
    head, report = fit_loop(loss_fn, params["head"], optimizer.init(params["head"]), optimizer,
                            (jnp.asarray(xt), jnp.asarray(ut)), len(xt), val_loss, fit,
                            "fit gain head", progress)
    params = {**frozen, "head": head}
    after = choice_objective(params, xv, uv, cfg.penalty)
    report.update(train_samples=int((~val).sum()), val_samples=int(val.sum()),
                  val_choice_before=before, val_choice=after,
                  head_params=gain_editor.head_param_count(params))
    return jax.tree_util.tree_map(np.asarray, params), report
