"""The batch of worlds split over devices gives the one-device results bit for bit.

Two CPU devices are emulated in a subprocess (the XLA flag must be set before JAX starts)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from loops import sharding as sh

ROOT = Path(__file__).resolve().parents[2]

# Selection and evaluation on a random policy, 6 worlds in chunks of 4 (the last one padded):
# on 2 devices each chunk is 2 + 2 worlds.
SCRIPT = r"""
import json, sys
from envs import numerics
numerics.pin()
import jax, numpy as np
from envs import EnvConfig
from lae_jax import classifier as clf, lcwm
from lae_jax.editor import EditorConfig
from lae_jax.policy import init_policy
from lae_jax.seeds import LAE_EVAL
from loops import colliding_configs, evaluate as ev, sharding as sh

env = EnvConfig(episode_steps=200)
actor = init_policy(jax.random.PRNGKey(3))["actor"]
c = clf.init_classifier(jax.random.PRNGKey(1))
c["params"]["logit"]["bias"] = c["params"]["logit"]["bias"] + 1.3
editor = {"classifier": c, "lcwm": lcwm.init_lcwm(jax.random.PRNGKey(2), "gru", 20)}
seeds = list(range(LAE_EVAL[0], LAE_EVAL[0] + 6))
mesh = sh.world_mesh()
checks = {"devices": len(jax.devices())}
x = sh.put_batch(np.arange(4 * len(jax.devices())), mesh)
checks["shards"] = len(x.addressable_shards)
try:
    sh.put_batch(np.arange(2 * len(jax.devices()) + 1), mesh)
    checks["odd_batch_refused"] = len(jax.devices()) == 1
except ValueError:
    checks["odd_batch_refused"] = True
sel = colliding_configs.select(actor, env, seeds[0], count=2, batch=4, progress=False)
r = ev.evaluate_lae(actor, editor, EditorConfig(), env, seeds, batch=4, progress=False)
out = {k: np.asarray(v) for k, v in r.per_drone.items()}
out.update({"pc_" + k: np.asarray(v) for k, v in r.per_config.items()})
out["selected"] = np.asarray(sel.seeds)
np.savez(sys.argv[1], **out)
checks["report"] = r.to_json()
del checks["report"]["timing"]
print(json.dumps(checks))
"""


def _run(tmp_path: Path, devices: int):
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                        f" --xla_force_host_platform_device_count={devices}").strip()
    env["JAX_PLATFORMS"] = "cpu"
    out = tmp_path / f"d{devices}.npz"
    p = subprocess.run([sys.executable, "-c", SCRIPT, str(out)], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1]), dict(np.load(out))


@pytest.mark.parametrize("n,size", [(1, 2), (5, 6), (6, 6), (7, 8)])
def test_padded_size_and_pad_to(n, size):
    class TwoDevices:  # only the device count matters
        devices = np.empty(2, object)

    assert sh.padded_size(n, TwoDevices()) == size
    x = np.arange(n * 3).reshape(n, 3)
    p = sh.pad_to(x, size)
    assert p.shape == (size, 3) and np.array_equal(p[:n], x)
    assert (p[n:] == x[-1]).all()


def test_pad_to_refuses_bad_sizes():
    with pytest.raises(ValueError, match="exceeds"):
        sh.pad_to(np.arange(5), 4)
    with pytest.raises(ValueError, match="empty"):
        sh.pad_to(np.arange(0), 4)


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_two_devices_match_one_device_bit_for_bit(tmp_path):
    one, a = _run(tmp_path, 1)
    two, b = _run(tmp_path, 2)
    assert one["devices"] == 1 and two["devices"] == 2
    assert two["shards"] == 2 and two["odd_batch_refused"]
    assert one["report"]["devices"] == 1 and two["report"]["devices"] == 2
    for r in (one, two):
        r["report"].pop("devices")
    assert one["report"] == two["report"]  # every metric and statistic
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes(), k
    assert a["edit_fraction"].sum() > 0  # the editor did act
