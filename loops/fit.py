"""Supervised fitting of the behaviour classifier and the LCWM, with Optax in jitted loops.

    clf_vars, clf_report = fit_classifier(data, "z1_partial", FitConfig())
    lcwm_params, lcwm_report = fit_lcwm(data, "z1_partial", "gru", FitConfig())

`data` is `loops.collect.load_dataset(dir)`. Held-out = the configurations `split_by_seed`
marks (every 10th seed): no configuration is on both sides. One epoch is one jitted `lax.scan`
over shuffled minibatches; training stops early when the held-out loss has not improved for
`patience` epochs, and the best held-out parameters are returned.

Classifier: binary cross-entropy with the two classes weighted to equal total weight (the safe
class is subsampled at collection, so its raw share means nothing); held-out accuracy is
reported overall (on the held-out samples as collected), on the safe class and on the unsafe
class, at the editor's threshold. LCWM: eq. 3, the squared error of the predicted latent
against Z_{t*}, averaged over windows and latent dimensions.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from envs.checks import Checked, field
from lae_jax import classifier as clf
from lae_jax import lcwm, sites
from loops import stopping
from loops.collect import ATTENTION_READS, split_by_seed


@dataclasses.dataclass(frozen=True)
class FitConfig(Checked):
    """An early-stopped Adam fit: learning rate, minibatch, epochs, patience, split."""

    lr: float = field(1e-3, gt=0.0)
    batch_size: int = field(512, ge=1)
    max_epochs: int = field(40, ge=1)
    patience: int = field(4, ge=1)  # epochs without a better held-out loss before stopping
    seed: int = 0
    val_every: int = field(10, ge=2)  # every val_every-th configuration seed is held out

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def site_latents(data: dict, site: str, which: str) -> np.ndarray:
    """The latent a site's classifier ('clf': the site's whole output) or LCWM ('seg': its
    slice) works on: the dataset's latent read at the site's call (its manifest's 'reads';
    z1 and z2 of the shipped network in a dataset that does not say)."""
    s = sites.site_of(site)
    recorded = data["manifest"]["config"].get("reads") or {
        name: str(r) for name, r in ATTENTION_READS}
    names = [k for k, r in recorded.items() if sites.site_of(r).call == s.call]
    if not names:
        raise ValueError(f"site {s}: the dataset records the latents of "
                         f"{sorted(recorded.values())}, not of {s.call}; collect at this site")
    z = data[f"{which}_{names[0]}"]
    if which == "seg":
        z = z[:, s.with_width(z.shape[1]).slice]
    return np.ascontiguousarray(z, np.float32)


def fit_loop(loss_fn: Callable, params, opt_state, optimizer, train_args: tuple,
              n_train: int, val_loss: Callable, cfg: FitConfig, desc: str, progress: bool,
              should_stop: Callable[[], bool] | None = None):
    """Generic early-stopped minibatch loop. `loss_fn(params, key, batch_idx, *train_args)`
    -> (loss, aux_params) where aux_params replaces non-trained state (batch stats).
    `should_stop`: checked after every epoch (`loops.stopping.check`)."""
    bs = min(cfg.batch_size, n_train)
    n_batches = max(n_train // bs, 1)

    @jax.jit
    def epoch(params, opt_state, key, *args):
        k_perm, k_steps = jax.random.split(key)
        perm = jax.random.permutation(k_perm, n_train)[: n_batches * bs].reshape(n_batches, bs)

        def body(carry, xs):
            params, opt_state = carry
            idx, k = xs
            (loss, new_params), grads = jax.value_and_grad(loss_fn, has_aux=True)(
                params, k, idx, *args)
            updates, opt_state = optimizer.update(grads, opt_state, params)
            params = optax.apply_updates(new_params, updates)
            return (params, opt_state), loss

        keys = jax.random.split(k_steps, n_batches)
        (params, opt_state), losses = jax.lax.scan(body, (params, opt_state), (perm, keys))
        return params, opt_state, jnp.mean(losses)

    key = jax.random.PRNGKey(cfg.seed)
    initial = float(val_loss(params))
    best = (initial, params, 0)
    history = []
    bad_epochs = 0
    bar = tqdm(range(cfg.max_epochs), desc=desc, unit="epoch", disable=not progress)
    for ep in bar:
        key, sub = jax.random.split(key)
        params, opt_state, train_loss = epoch(params, opt_state, sub, *train_args)
        v = float(val_loss(params))
        stopping.check(should_stop)
        history.append({"epoch": ep + 1, "train_loss": float(train_loss), "val_loss": v})
        bar.set_postfix(train=f"{float(train_loss):.4f}", val=f"{v:.4f}")
        if v < best[0] - 1e-6:
            best, bad_epochs = (v, params, ep + 1), 0
        else:
            bad_epochs += 1
            if bad_epochs >= cfg.patience:
                break
    return best[1], {"best_val_loss": best[0], "best_epoch": best[2], "epochs": len(history),
                     "initial_val_loss": initial, "history": history}


def fit_classifier(data: dict, site: str, cfg: FitConfig = FitConfig(),
                   clf_cfg: clf.ClassifierConfig | None = None, threshold: float = 0.5,
                   progress: bool = True) -> tuple[dict, dict]:
    """-> (classifier variables {'params', 'batch_stats'}, report)."""
    z = site_latents(data, site, "clf")
    y = np.asarray(data["clf_unsafe"], bool)
    val = split_by_seed(data["clf_seed"], cfg.val_every)
    if val.all() or not val.any():
        raise ValueError("fit_classifier: need configurations on both sides of the split; "
                         f"got {len(np.unique(data['clf_seed']))} configurations")
    zt, yt, zv, yv = z[~val], y[~val], z[val], y[val]
    if yt.all() or not yt.any():
        raise ValueError("fit_classifier: the training split holds a single class "
                         f"({int(yt.sum())} unsafe of {len(yt)}); collect more configurations")
    clf_cfg = clf_cfg or clf.ClassifierConfig(in_dim=z.shape[1])
    w_pos, w_neg = 0.5 / yt.mean(), 0.5 / (1.0 - yt.mean())
    weights = np.where(yt, w_pos, w_neg).astype(np.float32)
    variables = clf.init_classifier(jax.random.PRNGKey(cfg.seed + 1), clf_cfg)
    optimizer = optax.adam(cfg.lr)
    opt_state = optimizer.init(variables["params"])

    def bce(logits, labels, w):
        return jnp.sum(w * optax.sigmoid_binary_cross_entropy(logits, labels)) / jnp.sum(w)

    def loss_fn(params_and_stats, key, idx, zt, yt, wt):
        p, stats = params_and_stats["params"], params_and_stats["batch_stats"]
        logits, new_stats = clf.apply_train({"params": p, "batch_stats": stats}, zt[idx], key,
                                            clf_cfg)
        loss = bce(logits, yt[idx].astype(jnp.float32), wt[idx])
        return loss, {"params": p, "batch_stats": jax.lax.stop_gradient(new_stats)}

    # Optimise only 'params'; batch stats ride along as aux state (zero gradient).
    optimizer = optax.multi_transform(
        {"p": optax.adam(cfg.lr), "s": optax.set_to_zero()},
        {"params": jax.tree_util.tree_map(lambda _: "p", variables["params"]),
         "batch_stats": jax.tree_util.tree_map(lambda _: "s", variables["batch_stats"])},
    )
    opt_state = optimizer.init(variables)
    wv = np.where(yv, w_pos, w_neg).astype(np.float32)
    zv_j, yv_j, wv_j = jnp.asarray(zv), jnp.asarray(yv, jnp.float32), jnp.asarray(wv)

    @jax.jit
    def val_loss(v):
        return bce(clf.apply_eval(v, zv_j, clf_cfg), yv_j, wv_j)

    variables, report = fit_loop(
        loss_fn, variables, opt_state, optimizer,
        (jnp.asarray(zt), jnp.asarray(yt), jnp.asarray(weights)), len(zt), val_loss, cfg,
        "fit classifier", progress)
    pred = np.asarray(clf.is_unsafe(variables, jnp.asarray(zv), threshold))
    safe_acc = float(np.mean(~pred[~yv])) if (~yv).any() else float("nan")
    unsafe_acc = float(np.mean(pred[yv])) if yv.any() else float("nan")
    # The collection keeps every unsafe drone-step but only `safe_fraction` of the safe ones:
    # the held-out set's plain accuracy is that of the subsample. Re-weighting each safe sample
    # by 1 / safe_fraction gives the per-drone-step accuracy over every step of the held-out
    # configurations (the paper's accuracy is per sample of its own, unbalanced, set).
    keep = float(data["manifest"]["config"]["collect"].get("safe_fraction", 1.0))
    n_safe, n_unsafe = (~yv).sum() / keep, yv.sum()
    report.update(
        site=site,
        train_samples=int(len(zt)),
        val_samples=int(len(zv)),
        train_unsafe_fraction=float(yt.mean()),
        val_accuracy=float(np.mean(pred == yv)),
        val_accuracy_all_steps=float((safe_acc * n_safe + unsafe_acc * n_unsafe)
                                     / (n_safe + n_unsafe)),
        val_unsafe_fraction_all_steps=float(n_unsafe / (n_safe + n_unsafe)),
        val_safe_accuracy=safe_acc,
        val_unsafe_accuracy=unsafe_acc,
        threshold=threshold,
        params=int(sum(x.size for x in jax.tree_util.tree_leaves(variables))),
    )
    return jax.tree_util.tree_map(np.asarray, variables), report


def fit_lcwm(data: dict, site: str, kind: str = "gru", cfg: FitConfig = FitConfig(),
             history_n: int | None = None, progress: bool = True, **sizes) -> tuple[dict, dict]:
    """-> (LCWM params, report). Eq. 3 on the windows of the dataset."""
    collected_n = int(data["manifest"]["config"]["collect"]["history_n"])
    n = history_n or collected_n
    if n > collected_n:
        # Each trajectory's stored segment begins n_collect - 1 steps before its first window: a
        # longer history would read the end of the previous trajectory's segment.
        raise ValueError(f"fit_lcwm: history n = {n} exceeds the {collected_n} latents of "
                         "history the dataset's windows hold; collect with history_n >= "
                         f"{n} (lae pipeline --history {n})")
    seg = site_latents(data, site, "seg")
    pos = np.asarray(data["win_pos"], np.int64)
    if len(pos) == 0:
        raise ValueError("fit_lcwm: the dataset has no collision windows (no collisions "
                         "in the collected configurations)")
    val = split_by_seed(data["seg_seed"][pos[:, 0]], cfg.val_every)
    if val.all() or not val.any():
        raise ValueError("fit_lcwm: need collision windows on both sides of the split")
    params = lcwm.init_lcwm(jax.random.PRNGKey(cfg.seed + 2), kind, seg.shape[1], n, **sizes)
    offsets = jnp.arange(-n + 1, 1)
    seg_j = jnp.asarray(seg)

    def windows(p_idx, seg):
        return seg[p_idx[:, 0:1] + offsets[None, :]], seg[p_idx[:, 1]]

    invariant_layers = False  # GEMM layers while fitting (same parameters): lae_jax.invariant

    def mse(params, p_idx, seg):
        hist, target = windows(p_idx, seg)
        pred = lcwm.predict(params, hist, batch_invariant=invariant_layers)
        return jnp.mean((pred - target) ** 2)

    def loss_fn(params, key, idx, pos_t, seg):
        del key
        return mse(params, pos_t[idx], seg), params

    optimizer = optax.adam(cfg.lr)
    pos_v = jnp.asarray(pos[val])

    @jax.jit
    def val_loss(params):
        return mse(params, pos_v, seg_j)

    params, report = fit_loop(loss_fn, params, optimizer.init(params), optimizer,
                               (jnp.asarray(pos[~val]), seg_j), int((~val).sum()), val_loss,
                               cfg, f"fit LCWM ({kind})", progress)
    # Reference points for the held-out error: predicting "no change" (Z_t itself).
    hist_v, target_v = windows(pos_v, seg_j)
    report.update(
        site=site,
        kind=kind,
        history_n=n,
        train_windows=int((~val).sum()),
        val_windows=int(val.sum()),
        val_mse_persistence=float(jnp.mean((hist_v[:, -1] - target_v) ** 2)),
        params=int(sum(x.size for x in jax.tree_util.tree_leaves(params))),
    )
    return jax.tree_util.tree_map(np.asarray, params), report
