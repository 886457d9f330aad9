"""Build the C runtime as a host shared library and call it from Python (ctypes), for the
checks against JAX, the closed-loop runs and the benchmark.

    paths = write_headers(bundle, gen_dir, vectors)
    lib = LaeLib(build_library(gen_dir, build_dir))
    z1, z2, actions = lib.forward(obs)            # obs (B, 40) -> (B, 30), (B, 30), (B, 4)
    states = lib.new_states(n, editor=True)
    thrust, flags = lib.step_many(states, obs)    # one lae_step per drone, states updated
"""

from __future__ import annotations

import ctypes
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

C_RUNTIME = Path(__file__).resolve().parent.parent / "c_runtime"
WARN = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wdouble-promotion", "-Wshadow",
        "-Wstrict-prototypes", "-Wmissing-prototypes", "-Werror"]


def compiler() -> str | None:
    """The host C compiler (cc, gcc or clang), or None."""
    for cc in ("cc", "gcc", "clang"):
        if shutil.which(cc):
            return cc
    return None


def build_library(gen_dir, build_dir, extra_flags: tuple[str, ...] = ("-O2",)) -> Path:
    """Compile c_runtime/src/lae.c against the headers in gen_dir into build_dir/liblae.so."""
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler (cc, gcc, clang) on PATH")
    out = Path(build_dir) / "liblae.so"
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [cc, *WARN, *extra_flags, "-fPIC", "-shared", f"-I{C_RUNTIME / 'include'}",
           f"-I{Path(gen_dir)}", str(C_RUNTIME / "src" / "lae.c"), "-lm", "-o", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return out


def read_config_macros(path) -> dict[str, int | str]:
    """Integer and string macros of a generated lae_config.h."""
    out: dict[str, int | str] = {}
    for m in re.finditer(r"^#define (\w+) (\S+)", Path(path).read_text(), re.M):
        v = m.group(2)
        if re.fullmatch(r"-?\d+", v):
            out[m.group(1)] = int(v)
        elif v.startswith('"'):
            out[m.group(1)] = v.strip('"')
    return out


def runtime_for(bundle, workdir, vectors=None, fmt: str = "hex") -> LaeLib:
    """Export `bundle` into workdir/gen, build workdir/build/liblae.so, load it."""
    from export.headers import write_headers

    gen = Path(workdir) / "gen"
    write_headers(bundle, gen, vectors, fmt)
    return LaeLib(build_library(gen, Path(workdir) / "build"), gen / "lae_config.h")


_F = ctypes.POINTER(ctypes.c_float)


def _p(a: np.ndarray):
    return a.ctypes.data_as(_F)


class LaeLib:
    """ctypes wrapper of liblae.so; every method takes and returns float32 numpy arrays."""

    def __init__(self, so_path, config_h):
        self.lib = ctypes.CDLL(str(so_path))
        cfg = read_config_macros(config_h)
        self.n, self.d = int(cfg["LAE_HISTORY_N"]), int(cfg["LAE_EDIT_DIM"])
        self.hidden = int(cfg["LAE_GRU_HIDDEN"])
        self.clf_hidden = int(cfg["LAE_CLF_HIDDEN"])
        self.gain_k = int(cfg["LAE_GAIN_K"]) if cfg.get("LAE_GAIN_HEAD") else 0

        class State(ctypes.Structure):
            _fields_ = [("buffer", ctypes.c_float * (self.n * self.d)),
                        ("count", ctypes.c_int32), ("editor_enabled", ctypes.c_int32)]

        class Trace(ctypes.Structure):
            _fields_ = [("z1", ctypes.c_float * 30), ("z2", ctypes.c_float * 30),
                        ("z_site", ctypes.c_float * 30), ("logit", ctypes.c_float)]

        self.State, self.Trace = State, Trace
        L = self.lib
        L.lae_classifier_logit.restype = ctypes.c_float
        L.lae_step.restype = ctypes.c_uint32
        L.lae_step_ex.restype = ctypes.c_uint32
        L.lae_step_ex.argtypes = [ctypes.POINTER(State), _F, _F, ctypes.POINTER(Trace)]
        if self.gain_k:
            L.lae_gain_edit.restype = ctypes.c_float
        L.lae_step_many.argtypes = [ctypes.POINTER(State), ctypes.c_size_t, _F, _F,
                                    ctypes.POINTER(ctypes.c_uint32)]

    # ---- the pieces ------------------------------------------------------------------------
    def forward(self, obs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs = np.ascontiguousarray(obs, np.float32).reshape(-1, 40)
        z1, z2 = np.zeros((len(obs), 30), np.float32), np.zeros((len(obs), 30), np.float32)
        act = np.zeros((len(obs), 4), np.float32)
        for i in range(len(obs)):
            self.lib.lae_policy_forward(_p(obs[i]), _p(z1[i]), _p(z2[i]), _p(act[i]))
        return z1, z2, act

    def classifier(self, z) -> tuple[np.ndarray, np.ndarray]:
        """z (B, 30) -> logits (B,), pre-ReLU hidden (B, 64)."""
        z = np.ascontiguousarray(z, np.float32).reshape(-1, 30)
        hid = np.zeros((len(z), self.clf_hidden), np.float32)
        logits = np.array([self.lib.lae_classifier_logit(_p(z[i]), _p(hid[i]))
                           for i in range(len(z))], np.float32)
        return logits, hid

    def gru_step(self, h, x) -> np.ndarray:
        h = np.ascontiguousarray(h, np.float32).reshape(-1, self.hidden)
        x = np.ascontiguousarray(x, np.float32).reshape(-1, self.d)
        out = np.zeros_like(h)
        for i in range(len(h)):
            self.lib.lae_gru_step(_p(h[i]), _p(x[i]), _p(out[i]))
        return out

    def lcwm_predict(self, history) -> np.ndarray:
        """history (B, n, d) -> (B, d)."""
        hist = np.ascontiguousarray(history, np.float32).reshape(-1, self.n, self.d)
        out = np.zeros((len(hist), self.d), np.float32)
        for i in range(len(hist)):
            self.lib.lae_lcwm_predict(_p(hist[i]), _p(out[i]))
        return out

    def gain_edit(self, history, pred) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The outcome-trained editor's head: history (B, n, d), z its last entry, the LCWM's
        prediction pred (B, d) -> the chosen gain (B,), scores (B, K), the edit (B, d)."""
        if not self.gain_k:
            raise ValueError("this runtime was exported without a gain head")
        hist = np.ascontiguousarray(history, np.float32).reshape(-1, self.n, self.d)
        pred = np.ascontiguousarray(pred, np.float32).reshape(-1, self.d)
        z = np.ascontiguousarray(hist[:, -1])
        out, scores = np.zeros_like(pred), np.zeros((len(hist), self.gain_k), np.float32)
        g = np.array([self.lib.lae_gain_edit(_p(hist[i]), _p(z[i]), _p(pred[i]), _p(out[i]),
                                             _p(scores[i])) for i in range(len(hist))],
                     np.float32)
        return g, scores, out

    # ---- the editor in the loop ------------------------------------------------------------
    def new_states(self, n: int, editor: bool = True):
        states = (self.State * n)()
        for i in range(n):
            self.lib.lae_state_init(ctypes.byref(states[i]), int(editor))
        return states

    def step_many(self, states, obs) -> tuple[np.ndarray, np.ndarray]:
        """obs (n, 40) for the n drones of `states` -> thrust (n, 4), flags (n,) uint32."""
        obs = np.ascontiguousarray(obs, np.float32).reshape(-1, 40)
        thrust = np.zeros((len(obs), 4), np.float32)
        flags = np.zeros(len(obs), np.uint32)
        self.lib.lae_step_many(states, len(obs), _p(obs), _p(thrust),
                               flags.ctypes.data_as(ctypes.POINTER(ctypes.c_uint32)))
        return thrust, flags

    def step_ex(self, state, obs) -> tuple[np.ndarray, int, dict]:
        """One drone, one step: (thrust (4,), flags, {'z1', 'z2', 'z_site', 'logit'})."""
        obs = np.ascontiguousarray(obs, np.float32).reshape(40)
        thrust = np.zeros(4, np.float32)
        tr = self.Trace()
        f = self.lib.lae_step_ex(ctypes.byref(state), _p(obs), _p(thrust), ctypes.byref(tr))
        trace = {k: np.array(getattr(tr, k), np.float32) for k in ("z1", "z2", "z_site")}
        trace["logit"] = np.float32(tr.logit)
        return thrust, int(f), trace
