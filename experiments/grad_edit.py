"""An edit trained through the simulator's gradients (analytic, not outcomes): a residual on
the shipped editor's rewrite of a flagged latent,

    z' = clip(gain_edit(history, z) + r(features), [min(lo, target), max(hi, target)])

where `gain_edit` is the outcome-trained editor (`lae_jax.gain_editor`, frozen), `features`
its own (the n flagged latents and the LCWM's step, standardised as its head sees them), and
r a Dense-tanh-Dense whose output layer starts at zero, so that the untrained residual editor
is the shipped editor (`tests/experiments/test_grad_edit.py` holds it to the bit). It runs as
the plug-in strategy "residual" (`lae_jax.strategies.register`) behind the same Algorithm 1.
`kind="scale"` trains only the edit's size instead (the plug-in "gain_scale"):

    z' = clip(z + g e^s(features) (target - z), ...),   g the head's chosen gain

`held_out_terms` compares the loss of the trained and the untrained editor on windows no update
drew; `gain_gradient_check` compares the backpropagated derivative of the cost with respect to
the log gain with finite differences; `training_figure` draws the histories.

Training (`train_residual`): windows of `horizon` policy steps start from world states of
collection runs (LATENT_COLLECT seeds) flown with the shipped editor in the loop, kept where
the editor flagged a drone in the segment that followed. Each update rolls a batch of windows
out with the frozen policy, the frozen trigger and the residual in the loop, and descends

    mean over drone-steps of  v_app softplus(-k d) + relu(margin - d)^2          (clearance)
        (`clearance_on="edited"`: over the steps of the drones edited in the window only)
    + progress_weight * mean (|p_T - g| - |p_0 - g|)                              (lost progress)
    + size_penalty * mean over edited drone-steps of |r|^2                        (edit size)

with d the clearance of each drone's body to the nearest column surface, the nearest drone,
the floor and the walls, and v_app its approach speed toward that surface (DiffPhysDrone's
smooth collision cost, `../shared/reference/anchors.md`). The backward pass scales the
gradient through the world's state by `decay_per_s` per simulated second (the forward
unchanged), the window's start is a constant (truncation), and the update's norm is clipped.

How the discrete parts are treated by the gradient: the classifier's decision, the history
buffer's count and the gain head's choice are constants (no gradient flows through a
comparison or an argmax); the clip passes the gradient where it does not bind; the contact
responses and the floor pass the gradient through the branch taken (`jnp.where`); the goal rule
and the collision counters are integers, outside the loss. Square roots have a zero derivative
at zero (`envs.ops.sqrt`), so a drone at rest or an idle motor passes zero, not NaN.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from envs import EnvConfig, make_worlds
from envs.checks import Checked, field
from envs.ops import norm2, norm3
from envs.runner import batched_step, rollout
from lae_jax import act_fns, gain_editor, lcwm, strategies
from lae_jax.editor import EditorConfig, EditorState
from lae_jax.seeds import LATENT_COLLECT

RESIDUAL = "residual"  # r (d values) added to the shipped editor's edit
SCALE = "gain_scale"  # s (one value): the chosen gain times e^s


@dataclasses.dataclass(frozen=True)
class GradEditConfig(Checked):
    """The residual and its training through the simulator."""

    hidden: int = field(32, ge=1)  # the residual's hidden units
    start_configs: int = field(128, ge=1)  # collection configurations flown for start states
    start_seed: int = 160_000_000  # the first of them (LATENT_COLLECT)
    segment: int = field(50, ge=1)  # policy steps between kept world states
    horizon: int = field(64, ge=1)  # policy steps of a training window
    batch: int = field(32, ge=1)  # windows per update
    updates: int = field(200, ge=1)
    lr: float = field(1e-3, gt=0.0)
    clip: float = field(1.0, gt=0.0)  # the update's gradient norm
    decay_per_s: float = field(0.4, gt=0.0, le=1.0)  # gradient kept per simulated second
    sharpness: float = field(32.0, gt=0.0)  # k of softplus(-k d), 1/m
    margin: float = field(0.3, ge=0.0)  # m: clearance below which relu(margin - d)^2 costs
    progress_weight: float = field(0.1, ge=0.0)  # per metre of progress lost in a window
    size_penalty: float = field(1e-3, ge=0.0)  # per |r|^2 on an edited drone-step
    # whose clearance costs: "all" drone-steps of a window, or only the drones the editor
    # edited in it ("edited": the cost averaged over their steps, so that the drones far from
    # any surface do not dilute it)
    clearance_on: Literal["all", "edited"] = "all"
    # what the network outputs: "residual" (the d values added to the edit) or "scale" (one
    # value s; the edit at the head's gain times e^s: only its size is trained)
    kind: Literal["residual", "scale"] = "residual"
    seed: int = 0

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# ---- the strategies ------------------------------------------------------------------------
def residual_of(p: dict, history: jax.Array, z: jax.Array, target: jax.Array) -> jax.Array:
    """The network's output on the gain head's standardised features: r (..., d) of a
    residual, s (..., 1) of a scale."""
    g = p["gain"]
    x = (gain_editor.features(history, z, target) - g["mean"]) / g["std"]
    return strategies.dense(p["net"]["h1"], jnp.tanh(strategies.dense(p["net"]["h0"], x)))


def edit(p: dict, history: jax.Array, z: jax.Array) -> jax.Array:
    """The strategy's rewrite: history (..., n, d), z (..., d) -> z' (..., d)."""
    out, target = gain_editor.unclipped(p["gain"], history, z)
    return gain_editor.clip(p["gain"], out + residual_of(p, history, z, target), target)


def edit_scale(p: dict, history: jax.Array, z: jax.Array) -> jax.Array:
    """The scale's rewrite: the edit at gain g e^s, g the head's choice. Where g e^s is 1 the
    forward is the shipped editor's (the target itself) and the gradient the linear edit's,
    (target - z) per unit of gain (otherwise a gain of exactly 1 would pass none)."""
    target = lcwm.predict(p["gain"]["lcwm"], history)
    g = gain_editor.choose(p["gain"], history, z, target) * jnp.exp(
        residual_of(p, history, z, target))
    lin = z + g * (target - z)
    out = jnp.where(g == 1.0, target + (lin - jax.lax.stop_gradient(lin)), lin)
    return gain_editor.clip(p["gain"], out, target)


_KINDS = {"residual": RESIDUAL, "scale": SCALE}


def register() -> None:
    """Make "residual" and "gain_scale" edit strategies (idempotent)."""
    dim = lambda p: gain_editor.dim_of(p["gain"])
    strategies.register(RESIDUAL, edit, dim)
    strategies.register(SCALE, edit_scale, dim)


def init_residual(key: jax.Array, editor_params: dict, hidden: int = 32,
                  kind: str = "residual") -> dict:
    """The shipped editor's params (a trigger and 'gain') with the gain editor wrapped in an
    untrained residual (or scale): the same editor, bit for bit, until trained."""
    if kind not in _KINDS:
        raise ValueError(f"grad_edit: kind must be one of {tuple(_KINDS)}, got {kind!r}")
    if strategies.name_of(editor_params) != "gain":
        raise ValueError("grad_edit: the residual wraps an outcome-trained ('gain') editor, "
                         f"this one is {strategies.name_of(editor_params)!r}")
    g = editor_params["gain"]
    d = gain_editor.dim_of(g) if kind == "residual" else 1
    f = int(g["mean"].shape[0])
    w0 = jax.random.normal(key, (f, hidden), jnp.float32) * jnp.sqrt(1.0 / f)
    net = {"h0": {"kernel": w0, "bias": jnp.zeros((hidden,), jnp.float32)},
           "h1": {"kernel": jnp.zeros((hidden, d), jnp.float32),
                  "bias": jnp.zeros((d,), jnp.float32)}}
    out = {k: v for k, v in editor_params.items() if k != "gain"}
    return {**out, _KINDS[kind]: {"gain": g, "net": net}}


def _take(tree, idx):
    return jax.tree.map(lambda x: x[idx], tree)


# ---- start states --------------------------------------------------------------------------
def start_states(actor, editor_params: dict, editor_cfg: EditorConfig, env_cfg: EnvConfig,
                 cfg: GradEditConfig, progress: bool = True):
    """World states (and the editor's buffers) every `segment` steps of collection runs flown
    with `editor_params` in the loop, kept where the editor flagged a drone in the segment
    after it. Returns (State batch (W, ...), EditorState batch (W, N, ...))."""
    lo, hi = LATENT_COLLECT
    if not (lo <= cfg.start_seed and cfg.start_seed + cfg.start_configs <= hi):
        raise ValueError(f"grad_edit: start seeds must lie in LATENT_COLLECT {LATENT_COLLECT}")
    seeds = np.arange(cfg.start_seed, cfg.start_seed + cfg.start_configs)
    worlds = make_worlds(env_cfg, seeds)
    act = act_fns.edited(editor_cfg)
    carry = act_fns.edited_carry(actor, editor_params, editor_cfg, (len(seeds), env_cfg.n_drones))
    kept_w, kept_s = [], []
    n_seg = (env_cfg.episode_steps - cfg.horizon) // cfg.segment
    for _ in tqdm(range(n_seg), desc="start states", disable=not progress, dynamic_ncols=True):
        before_w, before_s, flagged0 = worlds, carry.state, carry.flagged_steps
        res = rollout(env_cfg, act, carry, worlds, cfg.segment)
        worlds, carry = res.state, res.carry
        risky = np.asarray(jnp.sum(carry.flagged_steps - flagged0, axis=-1) > 0)
        if risky.any():
            kept_w.append(_take(before_w, np.nonzero(risky)[0]))
            kept_s.append(_take(before_s, np.nonzero(risky)[0]))
    if not kept_w:
        raise ValueError("grad_edit: the editor flagged no drone in the start runs")
    cat = lambda xs: jax.tree.map(lambda *a: jnp.concatenate(a, 0), *xs)
    return cat(kept_w), cat(kept_s)


# ---- the loss ------------------------------------------------------------------------------
def clearance(env_cfg: EnvConfig, w) -> tuple[jax.Array, jax.Array]:
    """(B, N) clearance of each drone's body to the nearest surface (column, drone, floor,
    wall) and (B, N) its approach speed toward that surface (>= 0)."""
    arm = env_cfg.vehicle.arm
    pos, vel, obst = w.pos, w.vel, w.obstacles  # (B, N, 3), (B, N, 3), (B, M, 2)
    rel_c = pos[:, :, None, :2] - obst[:, None, :, :]  # (B, N, M, 2)
    dist_c = norm2(rel_c)
    d_col = dist_c - env_cfg.obstacle_radius - arm
    n_col = rel_c / jnp.maximum(dist_c, 1e-6)[..., None]
    v_col = -jnp.sum(vel[:, :, None, :2] * n_col, -1)  # toward the axis
    rel_d = pos[:, :, None, :] - pos[:, None, :, :]  # (B, N, N, 3)
    dist_d = norm3(rel_d)
    n = pos.shape[1]
    d_dr = jnp.where(jnp.eye(n, dtype=bool), jnp.inf, dist_d - 2.0 * arm)
    n_dr = rel_d / jnp.maximum(dist_d, 1e-6)[..., None]
    v_dr = -jnp.sum((vel[:, :, None, :] - vel[:, None, :, :]) * n_dr, -1)
    hx, hy = env_cfg.room_size[0] / 2.0, env_cfg.room_size[1] / 2.0
    d_room = jnp.stack([pos[..., 2] - arm, hx - pos[..., 0], hx + pos[..., 0],
                        hy - pos[..., 1], hy + pos[..., 1], env_cfg.room_size[2] - pos[..., 2]], -1)
    v_room = jnp.stack([-vel[..., 2], vel[..., 0], -vel[..., 0], vel[..., 1], -vel[..., 1],
                        vel[..., 2]], -1)
    d_all = jnp.concatenate([d_col, d_dr, d_room], -1)
    v_all = jnp.concatenate([v_col, v_dr, v_room], -1)
    i = jnp.argmin(d_all, -1)
    d = jnp.take_along_axis(d_all, i[..., None], -1)[..., 0]
    v = jnp.take_along_axis(v_all, i[..., None], -1)[..., 0]
    return d, jax.nn.relu(v)


def _decay(x, a):
    if not jnp.issubdtype(x.dtype, jnp.floating):
        return x
    return a * x + (1.0 - a) * jax.lax.stop_gradient(x)


def window_loss(net: dict, editor_params: dict, actor, editor_cfg: EditorConfig,
                env_cfg: EnvConfig, cfg: GradEditConfig, worlds, estate: EditorState):
    """The loss of one batch of windows, and its terms."""
    name = _KINDS[cfg.kind]
    params = {**editor_params, name: {**editor_params[name], "net": net}}
    b = worlds.obs.shape[0]
    carry = act_fns.edited_carry(actor, params, editor_cfg, (b, env_cfg.n_drones))
    carry = carry.replace(state=estate)
    act = act_fns.edited(editor_cfg, ("edited",))
    a = jnp.float32(cfg.decay_per_s ** (1.0 / 100.0))  # per 10 ms policy step
    w0 = worlds.pipeline_state

    def body(c, _):
        carry, state = c
        carry, actions, x = act(carry, state.obs)
        nxt = batched_step(env_cfg, state, actions)
        nxt = nxt.replace(pipeline_state=jax.tree.map(lambda v: _decay(v, a), nxt.pipeline_state))
        d, v = clearance(env_cfg, nxt.pipeline_state)
        cost = v * jax.nn.softplus(-cfg.sharpness * d) + jax.nn.relu(cfg.margin - d) ** 2
        # the residual where it acted: its value on the buffer the edit read (z last in it)
        buf = carry.state.buffer
        r = residual_of(params[name], buf, buf[..., -1, :],
                        lcwm.predict(params[name]["gain"]["lcwm"], buf))
        size = jnp.where(x["edited"], jnp.sum(r * r, -1), 0.0)
        return (carry, nxt), (cost, size, x["edited"])

    (carry, final), (cost, size, edited) = jax.lax.scan(body, (carry, worlds), None,
                                                        length=cfg.horizon)
    wT = final.pipeline_state
    lost = jnp.mean(norm3(wT.pos - wT.goal) - norm3(w0.pos - w0.goal))
    r_size = jnp.sum(size) / jnp.maximum(jnp.sum(edited), 1)
    if cfg.clearance_on == "edited":  # (T, B, N): the drones edited at any step of the window
        mask = jnp.any(edited, axis=0)[None]
        clear = jnp.sum(jnp.where(mask, cost, 0.0)) / jnp.maximum(
            jnp.sum(mask) * cfg.horizon, 1)
    else:
        clear = jnp.mean(cost)
    loss = clear + cfg.progress_weight * lost + cfg.size_penalty * r_size
    return loss, {"loss": loss, "clearance": clear, "lost_progress": lost,
                  "residual_size": r_size, "edit_rate": jnp.mean(edited)}


def _held_out_batches(editor_params: dict, actor, editor_cfg: EditorConfig, env_cfg: EnvConfig,
                      cfg: GradEditConfig, start_seed: int, start_configs: int,
                      progress: bool, most: int | None = None) -> list:
    """Whole batches of `cfg.batch` windows (at most `most`) started from `start_configs`
    collection configurations from `start_seed`, flown with the shipped `editor_params`:
    [(worlds, editor state), ...]. Too few windows for one batch: ValueError."""
    at = dataclasses.replace(cfg, start_seed=start_seed, start_configs=start_configs)
    worlds, estate = start_states(actor, editor_params, editor_cfg, env_cfg, at, progress)
    n = int(worlds.obs.shape[0]) // cfg.batch
    n = n if most is None else min(n, most)
    if n < 1:
        raise ValueError(f"grad_edit: no whole batch of {cfg.batch} held-out windows "
                         f"({int(worlds.obs.shape[0])} windows, at most {most} batches)")
    idx = [np.arange(k * cfg.batch, (k + 1) * cfg.batch) for k in range(n)]
    return [(_take(worlds, i), _take(estate, i)) for i in idx]  # whole batches: one program


def held_out_terms(editor_params: dict, trained: dict, actor, editor_cfg: EditorConfig,
                   env_cfg: EnvConfig, cfg: GradEditConfig, start_seed: int,
                   start_configs: int, progress: bool = True) -> dict:
    """Did training lower the cost it descends on windows it never drew? The loss terms,
    averaged over every window started from `start_configs` collection configurations from
    `start_seed` (LATENT_COLLECT; flown with the shipped `editor_params`), of the untrained
    editor (the shipped one) and of `trained` (what `train_residual` returned for `cfg`).
    Returns {"windows": W, "untrained": terms, "trained": terms}."""
    register()
    env_cfg = dataclasses.replace(env_cfg, stochastic=False)
    name = _KINDS[cfg.kind]
    batches = _held_out_batches(editor_params, actor, editor_cfg, env_cfg, cfg, start_seed,
                                start_configs, progress)
    untrained = init_residual(jax.random.PRNGKey(cfg.seed), editor_params, cfg.hidden, cfg.kind)
    terms = jax.jit(lambda net, p, w, s: window_loss(net, p, actor, editor_cfg, env_cfg, cfg,
                                                     w, s)[1])
    out: dict = {"windows": len(batches) * cfg.batch}
    for label, p in (("untrained", untrained), ("trained", trained)):
        rows = [terms(p[name]["net"], p, w, st) for w, st in batches]
        out[label] = {k: float(np.mean([float(r[k]) for r in rows])) for k in rows[0]}
    return out


def gain_gradient_check(editor_params: dict, actor, editor_cfg: EditorConfig,
                        env_cfg: EnvConfig, cfg: GradEditConfig, start_seed: int,
                        start_configs: int, eps: tuple[float, ...] = (0.05, 0.2),
                        batches: int = 4, progress: bool = True) -> dict:
    """Does the gradient say what a change does? On held-out windows (as `held_out_terms`),
    the clearance cost's derivative with respect to one shift of log gain on every edited
    drone-step (the scale's output bias, at the shipped editor), by backpropagation with the
    world's gradient kept whole (decay 1) and decayed as `cfg` trains, beside central finite
    differences of the same cost at +-eps (the forward, which the decay does not touch).
    Returns {"windows", "analytic": {decay: d}, "finite_difference": {eps: d},
    "cost_at_shift": {eps: [cost(-eps), cost(0), cost(+eps)]}}, each a mean over batches."""
    register()
    env_cfg = dataclasses.replace(env_cfg, stochastic=False)
    scale_cfg = dataclasses.replace(cfg, kind="scale")
    held = _held_out_batches(editor_params, actor, editor_cfg, env_cfg, scale_cfg, start_seed,
                             start_configs, progress, most=batches)
    p = init_residual(jax.random.PRNGKey(cfg.seed), editor_params, cfg.hidden, "scale")
    net = p[SCALE]["net"]

    def cost(shift, decay, w, s):
        c = dataclasses.replace(scale_cfg, decay_per_s=decay)
        shifted = {**net, "h1": {**net["h1"], "bias": net["h1"]["bias"] + shift}}
        return window_loss(shifted, p, actor, editor_cfg, env_cfg, c, w, s)[1]["clearance"]

    grad = jax.jit(jax.grad(cost), static_argnums=1)
    value = jax.jit(cost, static_argnums=1)
    decays = sorted({1.0, cfg.decay_per_s})
    an = {d: [] for d in decays}
    at = {e: [] for e in eps}
    for w, st in held:
        for d in decays:
            an[d].append(float(grad(jnp.float32(0.0), d, w, st)))
        mid = float(value(jnp.float32(0.0), 1.0, w, st))
        for e in eps:
            at[e].append([float(value(jnp.float32(-e), 1.0, w, st)), mid,
                          float(value(jnp.float32(e), 1.0, w, st))])
    mean_at = {e: np.mean(np.array(v), axis=0).tolist() for e, v in at.items()}
    return {"windows": len(held) * cfg.batch,
            "analytic": {str(d): float(np.mean(v)) for d, v in an.items()},
            "analytic_per_batch": {str(d): v for d, v in an.items()},
            "finite_difference": {str(e): (v[2] - v[0]) / (2 * e) for e, v in mean_at.items()},
            "finite_difference_per_batch": {
                str(e): [(r[2] - r[0]) / (2 * e) for r in v] for e, v in at.items()},
            "cost_at_shift": {str(e): v for e, v in mean_at.items()}}


def train_residual(actor, editor_params: dict, editor_cfg: EditorConfig, env_cfg: EnvConfig,
                   cfg: GradEditConfig = GradEditConfig(), progress: bool = True):
    """The residual (or scale) editor trained through the simulator from the shipped (gain)
    editor `editor_params`. Returns (editor params with the trained residual, history: one row per
    update with the loss terms and the gradient norm before clipping)."""
    register()
    env_cfg = dataclasses.replace(env_cfg, stochastic=False)
    name = _KINDS[cfg.kind]
    params = init_residual(jax.random.PRNGKey(cfg.seed), editor_params, cfg.hidden, cfg.kind)
    worlds, estate = start_states(actor, editor_params, editor_cfg, env_cfg, cfg, progress)
    n_start = int(worlds.obs.shape[0])
    opt = optax.chain(optax.clip_by_global_norm(cfg.clip), optax.adam(cfg.lr))
    net = params[name]["net"]
    opt_state = opt.init(net)
    grad_fn = jax.value_and_grad(
        lambda n, w, s: window_loss(n, params, actor, editor_cfg, env_cfg, cfg, w, s),
        has_aux=True)

    @jax.jit
    def update(net, opt_state, idx):
        pick = lambda x: x[idx]
        (_, terms), grads = grad_fn(net, jax.tree.map(pick, worlds), jax.tree.map(pick, estate))
        gnorm = optax.tree.norm(grads)
        upd, opt_state = opt.update(grads, opt_state, net)
        return optax.apply_updates(net, upd), opt_state, {**terms, "grad_norm": gnorm}

    rng = np.random.default_rng(cfg.seed)
    history = []
    t0 = time.perf_counter()
    for i in tqdm(range(cfg.updates), desc="residual", disable=not progress, dynamic_ncols=True):
        idx = jnp.asarray(rng.choice(n_start, size=min(cfg.batch, n_start), replace=False))
        net, opt_state, terms = update(net, opt_state, idx)
        history.append({"update": i, **{k: float(v) for k, v in terms.items()},
                        "wall_s": round(time.perf_counter() - t0, 2)})
    out = {**params, name: {**params[name], "net": net}}
    return out, {"start_states": n_start, "config": cfg.to_dict(), "updates": history}


# ---- the figure ----------------------------------------------------------------------------
_PANELS = (("clearance", "clearance cost (what is descended)", "linear"),
           ("residual_size", "|r|^2 (or s^2) on edited steps", "log"),
           ("grad_norm", "gradient norm (before the clip)", "log"),
           ("edit_rate", "drone-steps edited in the windows", "linear"))


def training_figure(histories: dict, path, smooth: int = 10):
    """One line per run (`histories`: label -> `train_residual`'s history) on four panels:
    the clearance cost, the size of what is trained, the gradient norm before clipping, and the
    edit rate, each update faint and its `smooth`-update mean drawn over it. The title says
    what the backward pass truncates (each window's start, and the decay per second)."""
    from matplotlib.figure import Figure

    from lae_jax.figures_io import save_figure

    if not histories:
        raise ValueError("grad_edit.training_figure: no runs to draw")
    fig = Figure(figsize=(13, 3.6), layout="constrained")
    axes = fig.subplots(1, len(_PANELS))
    for j, (label, hist) in enumerate(histories.items()):
        colour = f"C{j}"
        rows = hist["updates"]
        x = np.array([r["update"] for r in rows])
        for ax, (key, title, scale) in zip(axes, _PANELS, strict=True):
            y = np.array([r[key] for r in rows], np.float64)
            ax.plot(x, y, color=colour, alpha=0.25, lw=0.8)
            if len(y) >= smooth:
                m = np.convolve(y, np.ones(smooth) / smooth, mode="valid")
                ax.plot(x[smooth - 1:], m, color=colour, lw=1.6, label=label)
            ax.set_title(title, fontsize=9)
            ax.set_yscale(scale)
            ax.set_xlabel("update", fontsize=8)
    axes[0].legend(fontsize=7)
    cfgs = [h["config"] for h in histories.values()]
    horizons = sorted({c["horizon"] for c in cfgs})
    decays = sorted({c["decay_per_s"] for c in cfgs})
    fig.suptitle(f"Trained through the simulator: {'/'.join(map(str, horizons))}-step windows, "
                 "the gradient stopped at each window's start and scaled by "
                 f"{'/'.join(map(str, decays))} per simulated second; {smooth}-update means",
                 fontsize=9)
    return save_figure(fig, path, dpi=110)
