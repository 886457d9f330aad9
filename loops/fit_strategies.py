"""Fitting the edit strategies of Table I other than the LCWM (`lae_jax.strategies`) on a
collected latent dataset, each in jitted Optax loops (`loops.fit.fit_loop`: early stopping on
the held-out loss, the best held-out parameters kept).

    params, config, report = fit_strategy(data, "z1_partial", "sae", StrategySettings())

Held-out = the configurations `split_by_seed` marks, as for the classifier and the LCWM. All
strategies work on the site's edited part (Z1[10:30] at z1_partial). Training data:

    kdtree   the LCWM's windows (Z_t, Z_t*): Z_t* is the latent m steps later, clamped at the
             collision; `store` of the training windows, drawn with the fit's seed
    sae      the unsafe classifier samples; then every training sample's codes are correlated
             with its unsafe label to pick the steered units
    umap, barlow, ae   the safe classifier samples (the "safe manifold")

(network strategies: at most `StrategySettings.max_samples`, drawn with the fit's seed).
Every report holds `initial_val_loss` (before fitting; for the KD-tree the error of the
identity edit, Z_t for Z_t*) and `best_val_loss`, both of the strategy's own loss.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax

from lae_jax import invariant
from lae_jax import strategies as st
from lae_jax.editor import EditorConfig
from loops.collect import split_by_seed
from loops.fit import FitConfig, fit_loop, site_latents

VAL_CAP = 20_000  # held-out samples a validation loss reads
# UMAP's curve 1 / (1 + a d^(2b)) for min_dist 0.1, spread 1 (UMAP's defaults; the values its
# curve fit returns).
UMAP_A, UMAP_B = 1.577, 0.8951
EPS = 1e-4


def _draw(n: int, cap: int, seed: int, salt: int) -> np.ndarray:
    """Sorted indices of at most `cap` of n items, drawn without replacement (seeded)."""
    if n <= cap:
        return np.arange(n)
    return np.sort(np.random.default_rng([seed, salt]).choice(n, cap, replace=False))


def _part(data: dict, site: str) -> np.ndarray:
    return np.ascontiguousarray(site_latents(data, site, "clf")[:, EditorConfig(site=site)
                                                                   .edit_slice])


def fit_strategy(data: dict, site: str, name: str, settings: st.StrategySettings | None = None,
                 fit: FitConfig | None = None, progress: bool = True):
    """-> (params of strategy `name`, its config as fitted, report). `settings` and `fit`
    default to `StrategySettings()` and `FitConfig()`."""
    st.check_name(name)
    settings = st.StrategySettings() if settings is None else settings
    fit = FitConfig() if fit is None else fit
    if name == "lcwm":
        raise ValueError("fit_strategy: the LCWM is fitted by loops.fit.fit_lcwm")
    fitter = {"kdtree": _fit_kdtree, "sae": _fit_sae}.get(name, _fit_encoder_decoder)
    params, cfg, report = fitter(data, site, name, settings, fit, progress)
    report.update(strategy=name, site=site,
                  params=int(sum(x.size for x in jax.tree_util.tree_leaves(params))))
    return jax.tree_util.tree_map(np.asarray, params), cfg, report


# ---- KD-tree retrieval ----------------------------------------------------------------------
def _fit_kdtree(data, site, name, settings, fit, progress):
    del name, progress
    cfg = settings.kdtree
    seg = site_latents(data, site, "seg")
    pos = np.asarray(data["win_pos"], np.int64)
    if len(pos) == 0:
        raise ValueError("fit kdtree: the dataset has no collision windows")
    val = split_by_seed(data["seg_seed"][pos[:, 0]], fit.val_every)
    train = np.nonzero(~val)[0]
    if len(train) == 0 or not val.any():
        raise ValueError("fit kdtree: need collision windows on both sides of the split")
    pick = train[_draw(len(train), cfg.store, fit.seed, 1)]
    keys, values = jnp.asarray(seg[pos[pick, 0]]), jnp.asarray(seg[pos[pick, 1]])
    params = {"keys_t": keys.T, "key_sq": invariant.sum_last(keys * keys), "values": values}
    vpos = pos[val][_draw(int(val.sum()), VAL_CAP, fit.seed, 2)]
    zv, tv = jnp.asarray(seg[vpos[:, 0]]), jnp.asarray(seg[vpos[:, 1]])
    pred = jnp.take(params["values"], st.kdtree_lookup(params, zv), axis=0)
    report = {"initial_val_loss": float(jnp.mean((zv - tv) ** 2)),
              "best_val_loss": float(jnp.mean((pred - tv) ** 2)),
              "store": len(pick), "train_windows": len(train), "val_windows": len(vpos)}
    return params, st.KDTreeConfig(store=len(pick)), report


# ---- sparse autoencoder ---------------------------------------------------------------------
def _sae_loss(p, z, l1):
    """Reconstruction MSE (per value) + l1 * mean over samples of sum_i a_i |W_dec,i|."""
    a = st.sae_codes(p, z, train=True)
    recon = jnp.mean((st.sae_decode(p, a, train=True) - z) ** 2)
    norms = jnp.sqrt(jnp.sum(p["dec"]["kernel"] ** 2, axis=1))
    return recon + l1 * jnp.mean(jnp.sum(a * norms, axis=1)), recon


def _fit_sae(data, site, name, settings, fit, progress):
    del name
    cfg = settings.sae
    if not 0 < cfg.units <= cfg.dict_size:
        raise ValueError(f"sae: units must lie in [1, dict_size = {cfg.dict_size}], "
                         f"got {cfg.units}")
    z = _part(data, site)
    y = np.asarray(data["clf_unsafe"], bool)
    val = split_by_seed(data["clf_seed"], fit.val_every)
    tr_u, va_u = np.nonzero(~val & y)[0], np.nonzero(val & y)[0]
    if len(tr_u) == 0 or len(va_u) == 0:
        raise ValueError("fit sae: need unsafe samples on both sides of the split")
    zt = jnp.asarray(z[tr_u[_draw(len(tr_u), settings.max_samples, fit.seed, 3)]])
    zv = jnp.asarray(z[va_u[_draw(len(va_u), VAL_CAP, fit.seed, 4)]])
    params = st.init_sae(jax.random.PRNGKey(fit.seed + 3), z.shape[1], cfg.dict_size)
    optimizer = optax.adam(fit.lr)

    def loss_fn(p, key, idx, zt):
        del key
        return _sae_loss(p, zt[idx], cfg.l1)[0], p

    @jax.jit
    def val_loss(p):
        return _sae_loss(p, zv, cfg.l1)[0]

    params, report = fit_loop(loss_fn, params, optimizer.init(params), optimizer, (zt,),
                              len(zt), val_loss, fit, "fit SAE", progress)
    # The units whose codes correlate most with the unsafe label, over the training samples
    # of both classes.
    train = np.nonzero(~val)[0]
    pick = train[_draw(len(train), settings.max_samples, fit.seed, 5)]
    a = np.asarray(jax.jit(st.sae_codes)(params, jnp.asarray(z[pick])), np.float64)
    lab = y[pick].astype(np.float64)
    a_c, l_c = a - a.mean(0), lab - lab.mean()
    denom = np.sqrt((a_c ** 2).sum(0) * (l_c ** 2).sum())
    corr = np.where(denom > 0, (a_c * l_c[:, None]).sum(0) / np.where(denom > 0, denom, 1), -np.inf)
    units = np.argsort(-corr, kind="stable")[: cfg.units]
    steer = np.ones(cfg.dict_size, np.float32)
    steer[units] = cfg.scale
    params = {**params, "steer": jnp.asarray(steer)}
    recon = float(_sae_loss(params, zv, cfg.l1)[1])
    report.update(val_recon_mse=recon, steered_units=units.tolist(),
                  steered_correlation=[float(corr[u]) for u in units],
                  dead_units=int((a.max(0) <= 0).sum()),
                  mean_active_units=float((a > 0).sum(1).mean()),
                  train_samples=len(zt), val_samples=len(zv))
    return params, cfg, report


# ---- encoder-decoders: parametric UMAP, Barlow Twins, autoencoder --------------------------
def _recon(p, z):
    """Reconstruction MSE in standardised units."""
    x = (z - jax.lax.stop_gradient(p["mean"])) / jax.lax.stop_gradient(p["std"])
    return jnp.mean((st.decode(p, st.encode(p, z, True), True, standardised=True) - x) ** 2)


def _barlow(p, key, z, cfg: st.BarlowConfig):
    """Reconstruction + weight * Barlow Twins loss of two noisy views' codes."""
    k1, k2 = jax.random.split(key)
    views = [z + cfg.noise * p["std"] * jax.random.normal(k, z.shape) for k in (k1, k2)]
    c1, c2 = (st.encode(p, v, True) for v in views)
    norm = lambda c: (c - c.mean(0)) / (c.std(0) + 1e-5)
    corr = invariant.matmul(norm(c1).T, norm(c2)) / z.shape[0]  # (code, code)
    diag = jnp.diagonal(corr)
    bt = jnp.sum((1.0 - diag) ** 2) + cfg.lam * (jnp.sum(corr ** 2) - jnp.sum(diag ** 2))
    return _recon(p, z) + cfg.weight * bt


def _umap_q(a, b):
    d2 = jnp.sum((a - b) ** 2, axis=-1)
    return 1.0 / (1.0 + UMAP_A * (d2 + EPS) ** UMAP_B)


def _umap(p, key, edges, z, cfg: st.UMAPConfig):
    """UMAP's cross-entropy of the sampled edges (attraction) and `negatives` random points
    per edge (repulsion), + recon * reconstruction of the edges' heads."""
    zi, zj = z[edges[:, 0]], z[edges[:, 1]]
    neg = jax.random.randint(key, (edges.shape[0], cfg.negatives), 0, z.shape[0])
    yi, yj = st.encode(p, zi, True), st.encode(p, zj, True)
    yn = st.encode(p, z[neg].reshape(-1, z.shape[1]), True).reshape(neg.shape + (-1,))
    attract = -jnp.log(jnp.clip(_umap_q(yi, yj), EPS, 1.0))
    repel = -jnp.log(jnp.clip(1.0 - _umap_q(yi[:, None], yn), EPS, 1.0)).sum(1)
    return jnp.mean(attract + repel) + cfg.recon * _recon(p, zi)


def fuzzy_graph(x: np.ndarray, k: int, seed: int, salt: int) -> np.ndarray:
    """UMAP's fuzzy simplicial set of the k-NN graph of x (P, d), as directed edges sampled
    in proportion to their symmetrised membership: (P * k, 2) int32 [i, j].

    w_ij = exp(-(d_ij - rho_i) / sigma_i) over i's k nearest neighbours j, rho_i the distance
    to the nearest, sigma_i such that sum_j w_ij = log2 k; symmetrised p = w + w^T - w o w^T."""
    xj = jnp.asarray(x)
    sq = np.asarray(jnp.sum(xj * xj, axis=1))
    knn, dist = [], []
    for lo in range(0, len(x), 2048):
        d2 = sq[lo:lo + 2048, None] + sq[None, :] - 2.0 * np.asarray(xj[lo:lo + 2048] @ xj.T)
        d2[np.arange(d2.shape[0]), np.arange(lo, lo + d2.shape[0])] = np.inf  # not itself
        idx = np.argsort(d2, axis=1, kind="stable")[:, :k]
        knn.append(idx)
        dist.append(np.sqrt(np.maximum(np.take_along_axis(d2, idx, 1), 0.0)))
    knn, dist = np.concatenate(knn), np.concatenate(dist).astype(np.float64)
    rho = dist[:, :1]
    lo_s, hi_s = np.full((len(x), 1), 1e-6), np.full((len(x), 1), 1e3)
    for _ in range(64):  # bisection on sigma
        mid = 0.5 * (lo_s + hi_s)
        total = np.exp(-np.maximum(dist - rho, 0.0) / mid).sum(1, keepdims=True)
        lo_s, hi_s = np.where(total < np.log2(k), mid, lo_s), np.where(total < np.log2(k),
                                                                     hi_s, mid)
    w = np.exp(-np.maximum(dist - rho, 0.0) / (0.5 * (lo_s + hi_s)))
    rows = np.arange(len(x))[:, None, None]
    back = (knn[knn] == rows)  # (P, k, k): is i among j's neighbours, at which rank
    w_back = (w[knn] * back).sum(2)
    member = (w + w_back - w * w_back).ravel()
    rng = np.random.default_rng([seed, salt])
    pick = rng.choice(member.size, member.size, p=member / member.sum())
    return np.stack([pick // k, knn.ravel()[pick]], 1).astype(np.int32)


def _fit_encoder_decoder(data, site, name, settings, fit, progress):
    cfg = settings.of(name)
    z = _part(data, site)
    safe = ~np.asarray(data["clf_unsafe"], bool)
    val = split_by_seed(data["clf_seed"], fit.val_every)
    tr, va = np.nonzero(~val & safe)[0], np.nonzero(val & safe)[0]
    if len(tr) < 2 or len(va) < 2:
        raise ValueError(f"fit {name}: need safe samples on both sides of the split")
    cap = cfg.points if name == "umap" else settings.max_samples
    vcap = max(cfg.points // 4, 2 * cfg.neighbours) if name == "umap" else VAL_CAP
    zt = z[tr[_draw(len(tr), cap, fit.seed, 6)]]
    zv = z[va[_draw(len(va), vcap, fit.seed, 7)]]
    params = st.init_encoder_decoder(jax.random.PRNGKey(fit.seed + 4), z.shape[1], cfg.hidden,
                                     cfg.code)
    params.update(mean=jnp.asarray(zt.mean(0)), std=jnp.asarray(zt.std(0) + 1e-6))
    zt_j, zv_j = jnp.asarray(zt), jnp.asarray(zv)
    val_key = jax.random.PRNGKey(fit.seed + 5)
    report = {}
    if name == "umap":
        if len(zt) <= cfg.neighbours or len(zv) <= cfg.neighbours:
            raise ValueError(f"fit umap: need more than neighbours = {cfg.neighbours} points")
        x_t, x_v = ((s - zt.mean(0)) / (zt.std(0) + 1e-6) for s in (zt, zv))
        e_t = jnp.asarray(fuzzy_graph(x_t, cfg.neighbours, fit.seed, 8))
        e_v = jnp.asarray(fuzzy_graph(x_v, cfg.neighbours, fit.seed, 9))
        loss = functools.partial(_umap, cfg=cfg)

        def loss_fn(p, key, idx, e_t, zt):
            return loss(p, key, e_t[idx], zt), p

        train_args, n_train = (e_t, zt_j), len(e_t)
        val_loss = jax.jit(lambda p: loss(p, val_key, e_v, zv_j))
        report.update(graph_edges_train=len(e_t), graph_edges_val=len(e_v))
    else:
        loss = (functools.partial(_barlow, cfg=cfg) if name == "barlow"
                else lambda p, key, z: _recon(p, z))

        def loss_fn(p, key, idx, zt):
            return loss(p, key, zt[idx]), p

        train_args, n_train = (zt_j,), len(zt)
        val_loss = jax.jit(lambda p: loss(p, val_key, zv_j))
    optimizer = optax.adam(fit.lr)
    params, rep = fit_loop(loss_fn, params, optimizer.init(params), optimizer, train_args,
                           n_train, val_loss, fit, f"fit {name}", progress)
    report.update(rep, val_recon_mse=float(_recon(params, zv_j)), train_samples=len(zt),
                  val_samples=len(zv))
    return params, cfg, report
