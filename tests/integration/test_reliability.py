"""The reliability cases, each as a test: bad input is one line and exit 2 before any work, one
writer per output, requests honoured or refused, Ctrl-C and a full disk end in one line with
nothing half-written left (docs/reliability.md). The concurrency, Ctrl-C and disk cases run `lae`
as a subprocess, as a user would; the rest call `lae_cli.main` in this process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from tiny_runs import TINY

from lae_cli import main
from lae_cli.signals import StopOnSignal
from lae_jax.errors import ArtifactError, WriteError
from lae_jax.figures_io import save_figure
from lae_jax.lock import LOCK
from loops import stopping
from loops.config import TrainConfig

ROOT = Path(__file__).resolve().parents[2]
CACHE: dict[str, str] = {}  # one compilation cache for this module's `lae` processes


@pytest.fixture(scope="module", autouse=True)
def _compilation_cache(tmp_path_factory):
    CACHE.update(JAX_COMPILATION_CACHE_DIR=str(tmp_path_factory.mktemp("jax_cache")),
                 JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    yield
    CACHE.clear()


def _env(extra=None) -> dict:
    return {**os.environ, **CACHE, **(extra or {})}


def _lae(*argv, env=None, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lae_cli", *argv], capture_output=True,
                          text=True, timeout=300, cwd=kw.pop("cwd", ROOT), env=_env(env), **kw)


def _interruptible() -> None:
    """In the child before exec: SIGINT back to its default, so that Python installs its
    KeyboardInterrupt handler. A suite started as a background job of a non-interactive shell
    (`bash -c 'pytest ... &'`) runs with SIGINT ignored, every child inherits that, and the
    Ctrl-C these tests send would never arrive."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})


def _start(*argv) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "lae_cli", *argv], cwd=ROOT, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_interruptible)


def _one_line(err: str, prefix: str = "lae") -> str:
    err = err.strip()
    assert "Traceback" not in err and "\n" not in err and err.startswith(prefix), err
    return err


def _main(capsys, *argv) -> tuple[int, str]:
    rc = main(list(argv))
    return rc, capsys.readouterr().err.strip()


def _tiny_config(tmp_path) -> Path:
    """TINY run for 400 chunks (long enough to be interrupted; one program for every test)."""
    import dataclasses

    path = tmp_path / "tiny.json"
    path.write_text(dataclasses.replace(
        TINY, total_agent_steps=TINY.steps_per_chunk * 400).to_json())
    return path


# ---- 1. a silent wrong result ------------------------------------------------------------
@pytest.mark.parametrize("value", ["nan", ".nan", "inf", "-1", "1.5"])
def test_1_a_threshold_that_means_nothing_is_refused(value, capsys, tmp_path):
    rc, err = _main(capsys, "evaluate", "--limit", "2", "--threshold", value,
                    "--out", str(tmp_path / "d"))
    assert rc == 2 and "--threshold" in _one_line(err, "lae evaluate: ")
    assert not (tmp_path / "d").exists()


def _wait_until_locked(run: Path) -> None:
    import fcntl

    deadline = time.time() + 120
    while time.time() < deadline:
        if (run / LOCK).exists():
            with open(run / LOCK) as f:
                try:
                    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    fcntl.flock(f, fcntl.LOCK_UN)
                except BlockingIOError:
                    return
        time.sleep(0.05)
    pytest.fail(f"no process took the lock of {run}")


# ---- 2. two writers, one run (and 5: Ctrl-C before the first chunk) -----------------------
@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_2_a_second_writer_is_refused_before_any_work(tmp_path):

    cfg = _tiny_config(tmp_path)
    run = tmp_path / "run"
    first = _start("train-policy", "--out", str(run), "--config", str(cfg), "--no_progress")
    try:
        _wait_until_locked(run)
        second = _lae("train-policy", "--out", str(run), "--config", str(cfg), "--seed", "2",
                      "--no_progress")
        err = _one_line(second.stderr, "lae train-policy: ")
        assert second.returncode == 2 and str(run) in err and "pid" in err, err
        if (run / "config.json").exists():
            assert json.loads((run / "config.json").read_text())["seed"] != 2
    finally:
        first.send_signal(signal.SIGINT)  # 5: Ctrl-C while it starts (compiles)
        _, err = first.communicate(timeout=300)
    assert first.returncode == 130, err
    _one_line(err, "lae train-policy: interrupted; ")
    assert not list(run.rglob("*orbax-checkpoint-tmp*"))
    assert not (run / LOCK).exists()  # released and removed at exit


def test_2_an_interleaved_metrics_log_is_detected(tmp_path):
    from loops.loop import read_rows, write_rows

    rows = [{"chunk": i, "x": i} for i in range(3)]
    write_rows(tmp_path / "a.jsonl", rows)
    write_rows(tmp_path / "b.jsonl", [{"chunk": 0, "x": 99}])
    assert read_rows(tmp_path / "a.jsonl", 10) == read_rows(tmp_path / "a.jsonl", 10)
    lines = (tmp_path / "a.jsonl").read_text().splitlines(keepends=True)
    foreign = (tmp_path / "b.jsonl").read_text()
    for spliced in (lines[:1] + [foreign] + lines[1:],  # another run's row in between
                    lines[:2] + [json.dumps({"chunk": 0, "x": 99}) + "\n"],  # one unchained
                    [lines[0], lines[2]]):  # a row lost
        (tmp_path / "m.jsonl").write_text("".join(spliced))
        with pytest.raises(ArtifactError, match="does not follow"):
            read_rows(tmp_path / "m.jsonl", 10)


# ---- 3. a request silently changed --------------------------------------------------------
def test_3_steps_that_are_not_whole_chunks_are_refused_with_the_nearest(capsys, tmp_path):
    chunk = TrainConfig().steps_per_chunk
    rc, err = _main(capsys, "train-policy", "--out", str(tmp_path / "r"),
                    "--total_agent_steps", "1000")
    assert rc == 2 and "--total_agent_steps" in _one_line(err, "lae train-policy: ")
    assert f"{chunk}" in err and "1,000" in err
    rc, err = _main(capsys, "train-policy", "--out", str(tmp_path / "r"),
                    "--total_agent_steps", "-5")
    assert rc == 2 and "--total_agent_steps" in err and "schedule" not in err
    assert not (tmp_path / "r").exists()


def test_3_a_run_recorded_before_the_rule_reads_as_the_run_it_was():
    """It trained the chunks covering its request, on schedules spanning the request."""
    old = {**TrainConfig().to_dict(), "total_agent_steps": 440_000_000}
    cfg = TrainConfig.from_dict(old)
    assert (cfg.total_agent_steps, cfg.schedule_agent_steps, cfg.n_chunks) == \
        (440_401_920, 440_000_000, 420)
    shipped = TrainConfig.from_file(ROOT / "lae_jax/assets/policy/config.json")
    assert shipped.n_chunks == 420 and shipped.schedule_steps == 440_000_000
    whole = {**TrainConfig().to_dict(), "total_agent_steps": 440_401_920}
    assert TrainConfig.from_dict(whole) == TrainConfig()


# ---- 4. numerics switched without a word --------------------------------------------------
def test_4_native_numerics_warn_once_and_a_bad_value_is_one_line():
    native = _lae("eval-policy", "--help", env={"LAE_NUMERICS": "native"})
    assert native.returncode == 0
    warned = [line for line in native.stderr.splitlines() if "LAE_NUMERICS" in line]
    assert len(warned) == 1 and "portable" in warned[0], native.stderr
    bogus = _lae("eval-policy", "--count", "2", env={"LAE_NUMERICS": "bogus"})
    assert bogus.returncode == 2 and "LAE_NUMERICS" in _one_line(bogus.stderr, "lae: ")


# ---- 5. Ctrl-C ----------------------------------------------------------------------------
def _signal_after_checkpoint(tmp_path, chunk: int, signum):
    """A tiny `lae train-policy` run sent `signum` once checkpoint `chunk` is written: (its run
    directory, the process, its stderr)."""
    run = tmp_path / "run"
    proc = _start("train-policy", "--out", str(run), "--config", str(_tiny_config(tmp_path)),
                  "--no_progress")
    deadline = time.time() + 240
    while not (run / "checkpoints" / f"chunk_{chunk:06d}" / "manifest.json").exists() and \
            time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=300)
    return run, proc, err


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_5_ctrl_c_after_checkpoints_is_one_line_and_what_was_saved_resumes(tmp_path):
    from loops.checkpoint import checkpoint_dirs
    from loops.loop import read_rows

    run, proc, err = _signal_after_checkpoint(tmp_path, 3, signal.SIGINT)
    err = _one_line(err, "lae train-policy: interrupted; the last checkpoint is chunk_")
    assert proc.returncode == 130 and f"lae train-policy --out {run} --resume" in err
    assert not list(run.rglob("*orbax-checkpoint-tmp*"))
    # What was saved is whole: the log's chain holds, and `--resume` (bitwise so after a kill:
    # test_kill_resume) takes it up; interrupted again at once, it says so again.
    last = int(checkpoint_dirs(run)[-1].name.split("_")[1])
    assert [r["chunk"] for r in read_rows(run / "metrics.jsonl", last - 1)] == list(range(last))
    again = _start("train-policy", "--out", str(run), "--resume", "--no_progress")
    _wait_until_locked(run)
    again.send_signal(signal.SIGINT)
    _, err = again.communicate(timeout=300)
    assert again.returncode == 130 and "--resume" in _one_line(err, "lae train-policy: ")


# ---- 6. a full disk ------------------------------------------------------------------------
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_5_a_signal_a_library_swallows_still_stops_the_next_unit_of_work(signum):
    """JAX's compile path wraps calls into XLA in bare `except:`; a KeyboardInterrupt raised
    there is lost (in CI, a Ctrl-C during a resumed run's compile let it train to the end)."""
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    stop = StopOnSignal()
    with stop, stopping.stop_when(stop.received):
        try:
            os.kill(os.getpid(), signum)
            time.sleep(5)  # the handler runs here, in the main thread
            pytest.fail("no KeyboardInterrupt")
        except KeyboardInterrupt:
            pass  # what the library does
        with pytest.raises(stopping.Stopped):
            stopping.check()  # every batch of worlds, training chunk and fitting epoch
    stopping.check()  # off again once the command is over
    assert (stop.exit_code(), stop.word()) == \
        ((130, "interrupted") if signum == signal.SIGINT else (143, "terminated"))
    assert {s: signal.getsignal(s) for s in before} == before


def test_5_a_signal_in_a_gc_callback_is_silent_and_still_stops(monkeypatch):
    """A signal whose KeyboardInterrupt lands in a garbage-collection callback (JAX registers
    one) is swallowed by Python, which printed it with a traceback in CI ("Exception ignored
    in: <function _xla_gc_callback>"): now silent, remembered, and the next unit of work stops.
    Any other exception in such a callback still reaches the hook that was there before."""
    import gc

    printed = []  # what Python's default hook would have printed
    monkeypatch.setattr(sys, "unraisablehook", lambda u: printed.append(u.exc_type))

    def signal_here(phase, info):
        if phase == "start":
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the handler runs at a bytecode boundary in here
                pass

    def fails(phase, info):
        raise ValueError("a real bug in a callback")

    def collect_with(callback):
        gc.callbacks.append(callback)
        try:
            gc.collect()
        finally:
            gc.callbacks.remove(callback)

    stop = StopOnSignal()
    with stop, stopping.stop_when(stop.received):
        collect_with(signal_here)
        assert stop.received() and printed == []
        with pytest.raises(stopping.Stopped):
            stopping.check()
        collect_with(fails)
    assert printed == [ValueError, ValueError]  # the start and stop phases
    assert sys.unraisablehook is not stop._on_unraisable  # the previous hook is back


def test_5_a_library_loop_stops_only_when_its_caller_says():
    """The library installs no handler: a loop's stop condition is its caller's (default
    never), passed in or set around the call."""
    import numpy as np

    from envs import EnvConfig
    from loops import batch_run

    def fly(worlds):
        return {"s": worlds.pipeline_state.seed * 2}

    before = signal.getsignal(signal.SIGTERM)
    env = EnvConfig(n_drones=2)
    seeds = np.arange(8)
    out, _ = batch_run.run_seeds(fly, (), env, seeds, batch=4, progress=False)
    assert out["s"].tolist() == (seeds * 2).tolist()
    chunks = []
    with pytest.raises(stopping.Stopped):
        batch_run.run_seeds(fly, (), env, seeds, batch=4, progress=False,
                            consume=lambda o, s, i: chunks.append(i),
                            should_stop=lambda: len(chunks) >= 1)
    assert chunks == [0]  # stopped after the first whole chunk
    with stopping.stop_when(lambda: True), pytest.raises(stopping.Stopped):
        batch_run.run_seeds(fly, (), env, seeds, batch=4, progress=False)
    assert signal.getsignal(signal.SIGTERM) is before  # nothing installed on the way


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_5_sigterm_is_one_line_exit_143_and_what_was_saved_resumes(tmp_path):
    from loops.checkpoint import checkpoint_dirs

    run, proc, err = _signal_after_checkpoint(tmp_path, 1, signal.SIGTERM)
    err = _one_line(err, "lae train-policy: terminated; the last checkpoint is chunk_")
    assert proc.returncode == 143 and f"lae train-policy --out {run} --resume" in err
    assert checkpoint_dirs(run) and not list(run.rglob("*orbax-checkpoint-tmp*"))


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_6_a_full_disk_is_one_line_and_leaves_no_temporary(tmp_path):
    cfg = _tiny_config(tmp_path)
    run = tmp_path / "run"
    args = " ".join([sys.executable, "-m", "lae_cli", "train-policy", "--out", str(run),
                     "--config", str(cfg), "--no_progress"])
    # no compilation cache: its writes would hit the limit first (JAX warns, our line follows)
    done = subprocess.run(["bash", "-c", f"ulimit -f 20; exec {args}"], cwd=ROOT,
                          env=_env({"JAX_ENABLE_COMPILATION_CACHE": "false"}),
                          capture_output=True, text=True, timeout=300)
    err = _one_line(done.stderr, "lae train-policy: ")
    assert done.returncode == 1 and "cannot write" in err and str(run) in err, err
    assert not list(run.rglob("*orbax-checkpoint-tmp*")) and not list(run.rglob("*.tmp"))


class _FullDisk:
    def savefig(self, path, **_kw):
        Path(path).write_bytes(b"half a png")
        raise OSError(27, "File too large")

    def clf(self):
        pass


def test_6_a_figure_that_cannot_be_written_is_a_write_error_naming_it(tmp_path):
    with pytest.raises(WriteError, match=r"fig3\.png: cannot write \(File too large\)"):
        save_figure(_FullDisk(), tmp_path / "fig3.png")
    assert not any(tmp_path.iterdir())  # nothing half-written under any name


def test_6_the_figure_writers_all_go_through_save_figure():
    """No `.savefig(` outside `save_figure` in the product (docstrings aside)."""
    import re

    found = []
    for path in [*ROOT.glob("envs/*.py"), *ROOT.glob("lae_jax/**/*.py"),
                 *ROOT.glob("loops/*.py"), *ROOT.glob("experiments/*.py"),
                 *ROOT.glob("lae_cli/*.py"), *ROOT.glob("export/*.py")]:
        code = re.sub(r'"""(?:.|\n)*?"""', "", path.read_text())
        if path.name == "figures_io.py":
            code = code.replace("fig.savefig(tmp,", "")
        found += [f"{path.relative_to(ROOT)}" for _ in re.finditer(r"\.savefig\(", code)]
    assert not found, found


# ---- 7. late checks -----------------------------------------------------------------------
def test_7_outputs_are_checked_before_any_work(capsys, tmp_path, monkeypatch):
    from lae_cli import policy_commands
    from lae_jax import loading

    def no_work(*_a, **_k):
        raise AssertionError("work began before the output was checked")

    monkeypatch.setattr(loading, "load", no_work)
    monkeypatch.setattr("lae_cli.evaluation_commands.load", no_work)
    monkeypatch.setattr(policy_commands, "load", no_work)
    (tmp_path / "existing").mkdir()
    rc, err = _main(capsys, "select-configs", "--out", str(tmp_path / "existing"))
    assert rc == 2 and "existing" in _one_line(err, "lae select-configs: ")
    assert not list(tmp_path.glob("*.tmp"))
    (tmp_path / "a_file").write_text("")
    monkeypatch.setattr("envs.rollout", no_work)
    rc, err = _main(capsys, "simulate", "--out", str(tmp_path / "a_file" / "under"))
    assert rc == 2 and "a_file" in _one_line(err, "lae simulate: ")
    rc, err = _main(capsys, "train-policy", "--out", str(tmp_path / "new"), "--resume",
                    "--finalise")
    assert rc == 2 and "--resume and --finalise" in _one_line(err)
    rc, err = _main(capsys, "train-policy", "--out", str(tmp_path / "new"), "--finalise")
    assert rc == 2 and "no run here" in _one_line(err)


def test_7_a_default_output_directory_is_announced(capsys, tmp_path, monkeypatch):
    from lae_cli import app

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(app, "_run", lambda *_a: 0)
    assert main(["evaluate", "--limit", "2"]) == 0
    err = capsys.readouterr().err
    assert "lae evaluate: writing to out (--out chooses another place)" in err


# ---- 8. tracebacks for plain mistakes -----------------------------------------------------
@pytest.mark.parametrize("argv,flag", [
    (["simulate", "--seed_start", "-5"], "--seed_start"),
    (["train-policy", "--out", "r", "--seed", "99999999999999999999"], "--seed"),
    (["train-policy", "--out", "r", "--seed", "-1"], "--seed"),
    (["eval-policy", "--seed_start", "4294967296"], "--seed_start"),
])
def test_8_seeds_outside_their_range_are_one_line(argv, flag, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, err = _main(capsys, *argv)
    assert rc == 2 and flag in _one_line(err, f"lae {argv[0]}: ")
    assert ("must be >= 0" if "-" in argv[-1] else "must be < 4,294,967,296") in err
    assert not any(tmp_path.iterdir())


def test_8_a_device_this_machine_lacks_is_one_line(tmp_path):
    done = _lae("eval-policy", "--count", "2", "--figure", "", env={"JAX_PLATFORMS": "gpu"},
                cwd=tmp_path)
    err = _one_line(done.stderr, "lae eval-policy: JAX_PLATFORMS=gpu")
    assert done.returncode == 2 and "unset it" in err


# ---- 9. what the checksums promise ----------------------------------------------------------
def test_9_eval_policy_warns_on_the_lae_ranges(capsys, tmp_path, monkeypatch):
    from lae_cli import policy_commands

    class Stop(Exception):
        pass

    def stop(*_a, **_k):
        raise Stop

    monkeypatch.setattr(policy_commands, "load", stop)
    for seed, warned in ((900_000_000, True), (800_000_000, True), (0, False)):
        with pytest.raises(Stop):
            main(["eval-policy", "--seed_start", str(seed), "--figure", ""])
        err = capsys.readouterr().err
        assert ("LAE is chosen and reported on" in err) is warned, err


def test_9_reliability_doc_says_what_the_checksums_do_not_detect():
    doc = (ROOT / "docs" / "reliability.md").read_text()
    for claim in ("re-sealed", "damage", "lock", "exit 130", "exit 1"):
        assert claim in doc, claim
