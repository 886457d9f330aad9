"""Where a drone-step's time goes: each stage of the simulator, the policy, LAE and the
evaluator timed as its own jitted program at the evaluation's batch size, beside XLA's cost
analysis (FLOPs, bytes) and this CPU's roofline.

    python bench/profile_step.py [--worlds 512] [--iters 40] [--repeats 3] [--json FILE]

Inputs are a real mid-episode batch: the shipped evaluation configurations (or consecutive
LAE_EVAL seeds without shipped artifacts) flown `--warmup` steps by the shipped policy, so
contacts, flags and edits occur as in an evaluation. Each stage runs `--iters` times inside one
`lax.fori_loop` whose body starts with an optimisation barrier on its inputs (so XLA can neither
hoist the stage out of the loop nor fuse it with its neighbours); the figure is the median over
`--repeats` of wall time / (iters x worlds x drones), in ns per drone-step. The roofline: peak
FP32 throughput of the cores at the portable ISA (AVX without FMA, `envs.numerics`) measured by
a register-resident multiply-add loop, and memory bandwidth measured by a large copy; a stage's
bound is max(FLOPs / peak, bytes / bandwidth) from XLA's cost analysis of one application.

The last line printed is one JSON object (`stages`: name -> ns per drone-step and the rest).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp

from envs import EnvConfig, safety
from envs import env as _env
from envs import reward as _reward
from envs.collisions import N_UNIFORMS, contacts, detect, downwash, draws, resolve
from envs.dynamics import orthonormalise, physics_substep
from envs.observation import observe
from envs.runner import batched_step, make_worlds, rollout, sparse_draws
from envs.sdf import sdf
from envs.state import FLOOR
from lae_jax import act_fns, strategies, triggers
from lae_jax import editor as lae_editor
from lae_jax import policy as lae_policy
from lae_jax.errors import ArtifactError
from lae_jax.loading import load
from lae_jax.seeds import LAE_EVAL


def _scan_over(fn, n_const: int):
    """A jitted program applying fn(*consts, *xs[t]) for every t of the stacked inputs xs (a
    leading axis of K recorded steps), its outputs stacked: every application sees different
    data, so XLA can neither hoist it out of the loop nor merge the applications."""

    def run(*args):
        consts, xs = args[:n_const], args[n_const:]

        def body(_, x):
            return None, fn(*consts, *x)

        return jax.lax.scan(body, None, xs)[1]

    return jax.jit(run)


def _cost(fn, args) -> dict:
    try:
        ca = jax.jit(fn).lower(*args).compile().cost_analysis()
    except Exception:  # noqa: BLE001 - cost analysis is optional on some backends
        return {}
    if isinstance(ca, list):
        ca = ca[0] if ca else {}
    return {"flops": float(ca.get("flops", 0.0)),
            "transcendentals": float(ca.get("transcendentals", 0.0)),
            "bytes": float(ca.get("bytes accessed", 0.0))}


def _io_bytes(fn, args) -> float:
    """Bytes of one application's inputs and outputs: the memory traffic of a program that
    reads each input and writes each output once (what a perfectly fused stage must move)."""
    out = jax.eval_shape(fn, *args)
    leaves = jax.tree_util.tree_leaves(args) + jax.tree_util.tree_leaves(out)
    return float(sum(x.size * x.dtype.itemsize for x in leaves))


def _seconds(call, repeats: int) -> list[float]:
    """Wall seconds of `repeats` calls of call() after one warm-up call."""
    jax.block_until_ready(call())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        times.append(time.perf_counter() - t0)
    return times


def _compiled(prog, *args) -> tuple[object, float]:
    t0 = time.perf_counter()
    compiled = prog.lower(*args).compile()
    return compiled, time.perf_counter() - t0


def time_stage(fn, consts, xs, repeats: int) -> tuple[float, float]:
    """(median seconds per application over the K stacked steps of xs, compile seconds)."""
    compiled, jit_s = _compiled(_scan_over(fn, len(consts)), *consts, *xs)
    k = jax.tree_util.tree_leaves(xs)[0].shape[0]
    return statistics.median(_seconds(lambda: compiled(*consts, *xs), repeats)) / k, jit_s


def time_feedback(fn, consts, init, k: int, repeats: int) -> tuple[float, float]:
    """(median seconds per step, compile seconds) of k steps of carry -> fn(*consts, carry)
    in one scan: the whole step as a rollout runs it, each step on the last one's output."""
    @jax.jit
    def run(consts, init):
        return jax.lax.scan(lambda c, _: (fn(*consts, c), None), init, None, length=k)[0]

    compiled, jit_s = _compiled(run, consts, init)
    return statistics.median(_seconds(lambda: compiled(consts, init), repeats)) / k, jit_s


# ---- the roofline of this CPU --------------------------------------------------------------
def peak_flops(repeats: int = 3) -> float:
    """FP32 FLOP/s of one fused elementwise program doing 8 independent multiply-add chains of
    64 rounds per element (1,032 FLOPs per 8 bytes moved): compute-bound, vectorised, both
    cores (XLA splits the loop), as the portable ISA compiles it."""
    n, chains, rounds = 1 << 21, 8, 64

    def kernel(x):
        ys = [x + jnp.float32(c) for c in range(chains)]
        for _ in range(rounds):
            ys = [y * jnp.float32(0.999) + jnp.float32(1e-3) for y in ys]
        out = ys[0]
        for y in ys[1:]:
            out = out + y
        return out

    f, x = jax.jit(kernel), jnp.ones((n,), jnp.float32)
    best = min(_seconds(lambda: f(x), repeats))
    return (chains + 2 * chains * rounds + chains - 1) * n / best


def memory_bandwidth(repeats: int = 3) -> float:
    """Bytes per second read plus written by a 256 MiB scaled copy (y = 2 x)."""
    n = 1 << 26
    f, x = jax.jit(lambda x: x * jnp.float32(2.0)), jnp.ones((n,), jnp.float32)
    return 2.0 * 4 * n / min(_seconds(lambda: f(x), repeats))


# ---- inputs: a real mid-episode batch -------------------------------------------------------
def _artifacts(n_worlds: int):
    try:
        run = load(limit=n_worlds)
        seeds = list(run.seeds)
        return run.actor, run.editor_params, run.editor_cfg, seeds, "shipped"
    except (ArtifactError, FileNotFoundError, ValueError) as e:
        from lae_jax import classifier as clf
        from lae_jax import lcwm
        ecfg = lae_editor.EditorConfig()
        eparams = {"classifier": clf.init_classifier(jax.random.PRNGKey(1)),
                   "lcwm": lcwm.init_lcwm(jax.random.PRNGKey(2), "gru", ecfg.edit_dim)}
        actor = lae_policy.init_policy(jax.random.PRNGKey(0))["actor"]
        return (actor, eparams, ecfg, list(range(LAE_EVAL[0], LAE_EVAL[0] + n_worlds)),
                f"random ({type(e).__name__})")


def record(cfg: EnvConfig, actor, eparams, ecfg, state, carry, k: int):
    """k consecutive steps of the LAE run from (state, carry): the states before each step and
    the editor's buffers, stacked (k, B, ...)."""
    lae_act = act_fns.edited(ecfg)

    @jax.jit
    def run(state, carry):
        def body(c, _):
            carry, st = c
            new_carry, a, _ = lae_act(carry, st.obs)
            nxt = batched_step(cfg, st, a)
            rec = (st, carry.state, carry.flagged_steps, carry.edited_steps, carry.t,
                   carry.first_edit_step, carry.first_edit_obs, a)
            return (new_carry, nxt), rec
        return jax.lax.scan(body, (carry, state), None, length=k)[1]

    return run(state, carry)


def stages(cfg: EnvConfig, actor, eparams, ecfg, rec, carry):
    """name -> ("scan", fn, consts, xs) for a stage applied to each recorded step, or
    ("feedback", fn, consts, init) for a whole step iterated on its own output."""
    st, es, flagged_steps, edited_steps, t, first_step, first_obs, acts = rec
    w, obs = st.pipeline_state, st.obs
    vm = jax.vmap
    pcfg = lae_policy.PolicyConfig()
    cmd = 0.5 * (acts + 1.0)
    prep = jax.jit(lambda w, obs, es: _derived(cfg, actor, pcfg, ecfg, w, obs, es))
    u, needs, z1, z2, part, flagged, edited = prep(w, obs, es)

    def sub(pos, vel, rot, omega, motor, cmd, noise, on_floor):
        return vm(lambda *a: physics_substep(cfg, *a))(pos, vel, rot, omega, motor, cmd, noise,
                                                       on_floor)[:6]

    def det(pos, obstacles):
        return vm(lambda p, o: detect(cfg, p, o)[0])(pos, obstacles)

    def dwash(pos, rot, vel, omega, obstacles, u):
        def one(p, r, v, om, o, uu):
            _, (rel, dist, _, _) = detect(cfg, p, o)
            return downwash(cfg, rel, dist, r, v, om, uu)
        return vm(one)(pos, rot, vel, omega, obstacles, u)

    def responses(pos, vel, rot, omega, obstacles, contact, pair, u):
        return vm(lambda *a: resolve(cfg, *a))(pos, vel, rot, omega, obstacles, contact, pair, u)

    def reward(pos, goal, radius, rot, omega, act, contact, events, obstacles, scale):
        def one(p, gl, gr, r, om, a, c, ev, o, s):
            _, (_, dist, _, _) = detect(cfg, p, o)
            gap = (sdf(p[:, :2], o, cfg) - cfg.vehicle.arm
                   if _reward.needs_obstacle_gap(cfg) else None)
            x = _reward.RewardInputs(pos=p, prev_pos=p, goal=gl, goal_radius=gr, rot=r,
                                     omega=om, action=a, contact=c, events=ev, dist=dist,
                                     obstacle_gap=gap, penalty_scale=s)
            return _reward.reward(cfg, x), _reward.reward_terms(cfg, x)
        return vm(one)(pos, goal, radius, rot, omega, act, contact, events, obstacles, scale)

    def dense_draws(w):
        return vm(lambda ww: draws(_env.response_key(ww), cfg.n_drones))(w)

    def needed_draws(w, needs):
        return sparse_draws(cfg, vm(_env.response_key)(w), needs)

    def env_step(s, a):
        return batched_step(cfg, s, a)

    base_act = act_fns.base(pcfg)
    lae_act = act_fns.edited(ecfg, ("edited",))

    def base_step(actor, s):
        _, a, _ = base_act(actor, s.obs)
        return env_step(s, a)

    def lae_step(c_s):
        c, s = c_s
        c, a, _ = lae_act(c, s.obs)
        return c, env_step(s, a)

    def counts(s, o, fl, ed, fs, es_, t_, f0, f1):
        c = act_fns.EditedCarry(None, None, s, fs, es_, fs, t_, f0, f1)
        c = act_fns.counted(c, s, o, {"flagged": fl, "edited": ed, "bad_input": fl & ed,
                                      "bad_output": fl & ~ed})
        return (c.flagged_steps, c.edited_steps, c.fallback_steps, c.t, c.first_edit_step,
                c.first_edit_obs)

    s0 = jax.tree.map(lambda x: x[0], st)
    return {
        f"sim/physics sub-step (one of {cfg.sim_substeps})": (
            "scan", sub, (), (w.pos, w.vel, w.rot, w.omega, w.motor, cmd, w.thrust_noise,
                              w.contact[..., FLOOR])),
        "sim/orthonormalise": ("scan", vm(orthonormalise), (), (w.rot,)),
        f"sim/draws of every drone: {N_UNIFORMS} hashed uniforms, 18 normals": (
            "scan", dense_draws, (), (w,)),
        "sim/draws of the drones that read them (the step's)": (
            "scan", needed_draws, (), (w, needs)),
        "sim/collision detection": ("scan", det, (), (w.pos, w.obstacles)),
        "sim/downwash (with detection)": (
            "scan", dwash, (), (w.pos, w.rot, w.vel, w.omega, w.obstacles, u)),
        "sim/detection, downwash, responses (resolve)": (
            "scan", responses, (), (w.pos, w.vel, w.rot, w.omega, w.obstacles, w.contact,
                                    w.pair_contact, u)),
        "sim/observation": ("scan", vm(lambda ww: observe(cfg, ww)), (), (w,)),
        "sim/reward (with detection)": (
            "scan", reward, (), (w.pos, w.goal, w.goal_radius, w.rot, w.omega, acts, w.contact,
                                 w.events, w.obstacles, w.penalty_scale)),
        "sim/env.step": ("scan", env_step, (), (st, acts)),
        "filter/CBF safety filter (defaults)": (
            "scan", vm(lambda ww, a: safety.filter_actions(cfg, safety.CBFConfig(), ww, a)[0]),
            (), (w, acts)),
        "policy/encode (obs -> Z1)": (
            "scan", lambda p, o: lae_policy.encode(p, o, pcfg), (actor,), (obs,)),
        "policy/mix (Z1 -> Z2)": ("scan", lambda p, z: lae_policy.mix(p, z, pcfg), (actor,),
                                  (z1,)),
        "policy/act (Z2 -> action)": ("scan", lambda p, z: lae_policy.act(p, z, pcfg),
                                      (actor,), (z2,)),
        "policy/forward": ("scan", lambda p, o: lae_policy.forward(p, o, pcfg)[0], (actor,),
                           (obs,)),
        "lae/classifier (the trigger)": (
            "scan", lambda p, z: triggers.flag(p, z, ecfg), (eparams,), (z1,)),
        "lae/LCWM GRU (the edit)": (
            "scan", lambda p, h, z: strategies.edit(p, h, z), (eparams,), (es.buffer, part)),
        "lae/editor.step (Algorithm 1)": (
            "scan", lambda p, s, z: lae_editor.step(p, s, z, ecfg), (eparams,), (es, z1)),
        "lae/policy + LAE (lae_forward)": (
            "scan", lambda p, e, s, o: lae_editor.lae_forward(p, e, s, o, ecfg)[:2],
            (actor, eparams), (es, obs)),
        "eval/counts and first edits": (
            "scan", counts, (), (es, obs, flagged, edited, flagged_steps, edited_steps, t,
                                 first_step, first_obs)),
        "step/base: policy + env.step (fed back)": ("feedback", base_step, (actor,), s0),
        "step/LAE: all of it (fed back)": ("feedback", lae_step, (), (carry, s0)),
    }


def _derived(cfg, actor, pcfg, ecfg, w, obs, es):
    vm = jax.vmap
    u = vm(vm(lambda ww: draws(_env.response_key(ww), cfg.n_drones)[0]))(w)
    needs = vm(vm(lambda ww: contacts(cfg, ww.pos, ww.rot, ww.obstacles, ww.contact,
                                      ww.pair_contact).needs_draws))(w)
    z1 = lae_policy.encode(actor, obs, pcfg)
    z2 = lae_policy.mix(actor, z1, pcfg)
    part = z1[..., ecfg.edit_slice]
    return u, needs, z1, z2, part, es.count > 0, es.count >= ecfg.history_n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--worlds", type=int, default=512, help="the evaluation's batch")
    ap.add_argument("--warmup", type=int, default=300, help="policy steps flown before profiling")
    ap.add_argument("--steps", type=int, default=20, help="recorded steps each stage runs over")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", default=None, help="profile only stages whose name contains this")
    ap.add_argument("--json", default=None, help="also write the JSON object to this file")
    args = ap.parse_args()
    if args.worlds < 1 or args.steps < 1 or args.repeats < 1 or args.warmup < 0:
        ap.error("--worlds, --steps and --repeats must be >= 1, --warmup >= 0")

    cfg = EnvConfig()
    actor, eparams, ecfg, seeds, what = _artifacts(args.worlds)
    worlds = make_worlds(cfg, seeds[: args.worlds])
    b = worlds.obs.shape[0]
    carry = act_fns.edited_carry(actor, eparams, ecfg, (b, cfg.n_drones))
    state = worlds
    if args.warmup:
        res = rollout(cfg, act_fns.edited(ecfg), carry, worlds, args.warmup)
        state, carry = res.state, res.carry
    rec = record(cfg, actor, eparams, ecfg, state, carry, args.steps)
    drones = b * cfg.n_drones
    flagged = float(jnp.mean(carry.state.count > 0))

    peak, bw = peak_flops(), memory_bandwidth()
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, artifacts: "
          f"{what}; {b} worlds x {cfg.n_drones} drones, steps {args.warmup} to "
          f"{args.warmup + args.steps} ({flagged:.0%} of drones flagged at {args.warmup})")
    print(f"roofline: peak {peak / 1e9:.1f} GFLOP/s (FP32, portable ISA, both cores), memory "
          f"{bw / 1e9:.1f} GB/s")
    print(f"{'stage':<44} {'ns':>7} {'XLA FLOP':>9} {'XLA B':>7} {'in+out B':>8} "
          f"{'bound ns':>8} {'x bound':>7}   (per drone-step)")
    rows = {}
    for name, (kind, fn, consts, xs) in stages(cfg, actor, eparams, ecfg, rec, carry).items():
        if args.only and args.only not in name:
            continue
        if kind == "scan":
            sec, jit_s = time_stage(fn, consts, xs, args.repeats)
            one = (*consts, *jax.tree.map(lambda x: x[0], xs))
        else:
            sec, jit_s = time_feedback(fn, consts, xs, args.steps, args.repeats)
            one = (*consts, xs)
        cost = _cost(fn, one)
        io = _io_bytes(fn, one) / drones
        ns = sec / drones * 1e9
        flops = cost.get("flops", 0.0) / drones
        byts = cost.get("bytes", 0.0) / drones
        bound = max(flops / peak, io / bw) * 1e9
        rows[name] = {"ns_per_drone_step": round(ns, 1), "xla_flops": round(flops, 1),
                      "xla_bytes": round(byts, 1), "io_bytes": round(io, 1),
                      "bound_ns": round(bound, 2),
                      "times_bound": round(ns / bound, 1) if bound > 0 else None,
                      "jit_s": round(jit_s, 2)}
        xb = f"{ns / bound:>7.1f}" if bound > 0 else f"{'-':>7}"
        print(f"{name:<44} {ns:>7.1f} {flops:>9.0f} {byts:>7.0f} {io:>8.0f} {bound:>8.2f} {xb}")
    result = {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
              "worlds": b, "drones": cfg.n_drones, "warmup": args.warmup, "steps": args.steps,
              "artifacts": what, "peak_flops": round(peak), "bandwidth_bytes_s": round(bw),
              "stages": rows}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    print(json.dumps(result))


if __name__ == "__main__":
    from envs import numerics

    numerics.pin()  # the portable numerics, before the first JAX computation
    main()
