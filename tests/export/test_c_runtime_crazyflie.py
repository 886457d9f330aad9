"""The Crazyflie adapter's observation mapping against the simulator's own observation, and
its host unit test. Needs a C compiler."""

import ctypes
import subprocess

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from envs import EnvConfig, controller_act_fn, make_worlds, rollout
from export.c_binding import C_RUNTIME, WARN, compiler

pytestmark = pytest.mark.skipif(compiler() is None, reason="no C compiler (cc/gcc/clang)")
CF = C_RUNTIME / "crazyflie"


class Vec3(ctypes.Structure):
    _fields_ = [("x", ctypes.c_float), ("y", ctypes.c_float), ("z", ctypes.c_float)]


class Self(ctypes.Structure):
    _fields_ = [("pos", Vec3), ("vel", Vec3), ("qx", ctypes.c_float), ("qy", ctypes.c_float),
                ("qz", ctypes.c_float), ("qw", ctypes.c_float), ("gyro_deg_s", Vec3)]


class Neighbour(ctypes.Structure):
    _fields_ = [("pos", Vec3), ("vel", Vec3), ("valid", ctypes.c_int32)]


class Column(ctypes.Structure):
    _fields_ = [("x", ctypes.c_float), ("y", ctypes.c_float), ("radius", ctypes.c_float)]


@pytest.fixture(scope="module")
def adapter(tmp_path_factory):
    out = tmp_path_factory.mktemp("cf") / "libcf.so"
    subprocess.run([compiler(), *WARN, "-O2", "-fPIC", "-shared", str(CF / "lae_cf_adapter.c"),
                    "-lm", "-o", str(out)], check=True, capture_output=True, text=True)
    return ctypes.CDLL(str(out))


def _v(a):
    return Vec3(*map(float, a))


def test_observation_mapping_matches_simulator(adapter):
    env = EnvConfig()
    res = rollout(env, controller_act_fn(env), (), make_worlds(env, np.arange(3) + 77), 60)
    w, obs_sim = res.state.pipeline_state, np.asarray(res.state.obs)
    checked = 0
    for b in range(3):
        pos, vel = np.asarray(w.pos[b]), np.asarray(w.vel[b])
        rot, omega = np.asarray(w.rot[b]), np.asarray(w.omega[b])
        goal, obst = np.asarray(w.goal[b]), np.asarray(w.obstacles[b])
        cols = (Column * len(obst))(*[Column(float(x), float(y), env.obstacle_radius)
                                      for x, y in obst])
        for i in range(env.n_drones):
            q = Rotation.from_matrix(rot[i].astype(np.float64)).as_quat()  # (x, y, z, w)
            me = Self(_v(pos[i]), _v(vel[i]), *map(float, q), _v(np.degrees(omega[i])))
            others = [j for j in range(env.n_drones) if j != i]
            nbs = (Neighbour * len(others))(*[Neighbour(_v(pos[j]), _v(vel[j]), 1)
                                              for j in others])
            out = (ctypes.c_float * 40)()
            adapter.lae_cf_build_obs(ctypes.byref(me), ctypes.byref(_v(goal[i])), nbs,
                                     len(others), cols, len(obst), out)
            np.testing.assert_allclose(np.array(out), obs_sim[b, i], atol=2e-5, rtol=1e-5,
                                       err_msg=f"world {b} drone {i}")
            checked += 1
    assert checked == 24
    # the worlds are not trivial: drones moving and tilted, neighbours within reach
    assert np.abs(obs_sim[..., 3:6]).max() > 0.3 and np.abs(obs_sim[..., 19:22]).min() < 10


def test_adapter_unit_test_passes(tmp_path):
    exe = tmp_path / "test_adapter"
    subprocess.run([compiler(), *WARN, "-O1", "-g", f"-I{CF}", str(CF / "test_adapter.c"),
                    str(CF / "lae_cf_adapter.c"), "-lm", "-o", str(exe)], check=True,
                   capture_output=True, text=True)
    out = subprocess.run([str(exe)], capture_output=True, text=True)
    assert out.returncode == 0 and "adapter PASS" in out.stdout, out.stdout
