"""`lae evaluate` over two processes (jax.distributed on localhost, gloo between them) gives
bitwise the one-process report; only process 0 writes (docs/performance.md, the launch)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

LAE = [sys.executable, "-m", "lae_cli"]
ARGS = ["evaluate", "--limit", "4", "--batch", "4", "--no_progress", "--no_figures"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("JAX_COORDINATOR", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID",
                                "LAE_DISTRIBUTED"))}
    env.update(extra)
    return env


def _without_run_facts(report: dict) -> dict:
    return {k: v for k, v in report.items() if k not in ("timing", "devices")}


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_two_processes_give_the_one_process_report(tmp_path: Path):
    port = _free_port()
    multi, single = tmp_path / "two", tmp_path / "one"
    procs = [subprocess.Popen(LAE + ARGS + ["--out", str(multi)], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True,
                              env=_env(LAE_DISTRIBUTED="1",
                                       JAX_COORDINATOR_ADDRESS=f"localhost:{port}",
                                       JAX_NUM_PROCESSES="2", JAX_PROCESS_ID=str(i)))
             for i in range(2)]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    for i, (p, out) in enumerate(zip(procs, outs, strict=True)):
        assert p.returncode == 0, f"process {i}:\n{out[-3000:]}"
    # after the two, not beside them: three compiling processes on CI's 2 cores starve the
    # other xdist worker's timed tests
    one = subprocess.run(LAE + ARGS + ["--out", str(single)], capture_output=True, text=True,
                         env=_env(), timeout=600)
    assert one.returncode == 0, one.stderr[-3000:]

    two_report = json.loads((multi / "evaluation.json").read_text())
    one_report = json.loads((single / "evaluation.json").read_text())
    assert two_report["devices"] == 2 and one_report["devices"] == 1
    assert _without_run_facts(two_report) == _without_run_facts(one_report)
    # both processes print the report; only process 0 wrote it
    assert "wrote" in outs[0] and "wrote" not in outs[1]
    assert "total collisions" in outs[1]


def test_a_partial_process_group_is_refused(tmp_path: Path):
    r = subprocess.run(LAE + ARGS + ["--out", str(tmp_path / "x")], capture_output=True,
                       text=True, timeout=300,
                       env=_env(LAE_DISTRIBUTED="1", JAX_NUM_PROCESSES="2"))
    assert r.returncode == 2
    assert "JAX_COORDINATOR_ADDRESS" in r.stderr and "JAX_PROCESS_ID" in r.stderr
    assert not (tmp_path / "x").exists()


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-v"]))
