"""The benchmarks run at a tiny size (their figures are read by people, never asserted)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_profile_step_prints_every_stage_and_the_roofline(tmp_path: Path):
    out = tmp_path / "p.json"
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "profile_step.py"), "--worlds", "2",
                        "--warmup", "2", "--steps", "2", "--repeats", "1",
                        "--json", str(out)], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(r.stdout.strip().splitlines()[-1])
    assert result == json.loads(out.read_text())
    assert result["peak_flops"] > 1e8 and result["bandwidth_bytes_s"] > 1e8
    names = list(result["stages"])
    for prefix in ("sim/", "filter/", "policy/", "lae/", "eval/", "step/"):
        assert any(n.startswith(prefix) for n in names), (prefix, names)
    for name, row in result["stages"].items():
        assert row["ns_per_drone_step"] > 0 and row["io_bytes"] > 0, (name, row)
    assert result["stages"]["sim/reward (with detection)"]["xla_flops"] > 0


def test_profile_step_refuses_bad_sizes():
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "profile_step.py"), "--steps", "0"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--steps" in r.stderr


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_edit_share_prints_the_shares_and_the_capacities(tmp_path: Path):
    out = tmp_path / "e.json"
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "edit_share.py"), "--worlds", "2",
                        "--steps", "150", "--json", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(r.stdout.strip().splitlines()[-1])
    assert result == json.loads(out.read_text())
    assert result["rows"] == 16 and len(result["per_100_steps"]) == 2
    assert 0.0 <= result["edited_share"] <= 1.0
    for v in result["capacities"].values():
        assert 0.0 <= v["steps_that_fit"] <= 1.0 and 0.0 < v["rows_computed"] <= 1.0


def test_edit_share_refuses_bad_sizes():
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "edit_share.py"), "--worlds", "0"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--worlds" in r.stderr


def test_c_runtime_refuses_a_directory_without_headers(tmp_path: Path):
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "c_runtime.py"), "--gen",
                        str(tmp_path / "none")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "lae_config.h" in r.stderr and "lae export" in r.stderr
    assert "Traceback" not in r.stderr


def test_edit_share_refuses_a_missing_configuration_file(tmp_path: Path):
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "edit_share.py"), "--configs",
                        str(tmp_path / "none.json")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "none.json" in r.stderr and "Traceback" not in r.stderr


def test_closed_loop_refuses_bad_sizes():
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "closed_loop.py"), "--steps", "0"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--steps" in r.stderr


@pytest.mark.parametrize("script, args, named", [
    ("sim_throughput.py", ["--worlds", "0"], "--worlds"),
    ("sim_throughput.py", ["--drones", "0"], "--drones"),
    ("ppo_throughput.py", ["--worlds", "0"], "--worlds"),
    ("lae_eval.py", ["--configs", "0"], "--configs"),
    ("lae_eval.py", ["--policy", "no_such_run"], "no_such_run")])
def test_benchmarks_refuse_bad_input_in_one_line(script, args, named):
    r = subprocess.run([sys.executable, str(ROOT / "bench" / script), *args],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and named in r.stderr and "Traceback" not in r.stderr, r.stderr
