"""No traceback from any file or environment a user hands over, and nothing left behind by a
refusal.

Every JSON file the tool reads goes through one reader (`lae_jax.files.read_json`): the table
below walks each reader with each kind of damage (bytes that are not UTF-8, bad syntax, a
constant JSON does not have, the wrong shape, a field of the wrong type, an edit its checksum
catches) and asserts one `ArtifactError` (or, for `--against`, `ConfigError`) of one line naming
the file. Then the command line: each case of the issue that filed this, through the real
dispatcher (one line, exit 2, nothing written), and every command that writes refused on a bad
input with nothing created.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from envs import ConfigError
from lae_cli import main
from lae_jax.assets import shipped
from lae_jax.errors import ArtifactError


def _edit_json(path: Path, change) -> None:
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))


def _set(key, value):
    def change(doc):
        node = doc
        *parents, last = key.split(".")
        for k in parents:
            node = node[k]
        node[last] = value
    return change


# ---- the readers: (make a good file under tmp -> its path, read it, the wrong-type edit,
#      an edit of the right type that only the checksum catches, or None where it has none)
def _policy(tmp: Path) -> Path:
    shutil.copytree(shipped("policy"), tmp / "policy")
    return tmp / "policy" / "manifest.json"


def _editor(tmp: Path) -> Path:
    shutil.copytree(shipped("editor"), tmp / "editor")
    return tmp / "editor" / "manifest.json"


def _edit_spec(tmp: Path) -> Path:
    shutil.copytree(shipped("editor"), tmp / "editor")
    return tmp / "editor" / "edit_spec.json"


def _configs(tmp: Path) -> Path:
    shutil.copy(shipped("eval_configs"), tmp / "eval_configs.json")
    return tmp / "eval_configs.json"


def _train_config(tmp: Path) -> Path:
    shutil.copy(shipped("policy") / "config.json", tmp / "config.json")
    return tmp / "config.json"


def _against(tmp: Path) -> Path:
    per = {"seeds": [1, 2], "base_collisions": [1, 1], "edited_collisions": [0, 1]}
    (tmp / "evaluation.json").write_text(json.dumps({"per_config": per}))
    return tmp / "evaluation.json"


def _metrics(tmp: Path) -> Path:
    from loops.loop import write_rows

    write_rows(tmp / "metrics.jsonl", [{"chunk": 0, "x": 1.5}, {"chunk": 1, "x": 2.5}])
    return tmp / "metrics.jsonl"


def _read_manifest(path):
    from lae_jax.run_artifact import read_manifest

    return read_manifest(path.parent)


def _read_spec(path):
    from lae_jax import edit_spec

    return edit_spec.read(path.parent)


def _read_configs(path):
    from lae_jax.eval_configs import read_configs

    return read_configs(path)


def _read_train_config(path):
    from loops.config import TrainConfig

    return TrainConfig.from_file(path)


def _read_against(path):
    from experiments.report import read_against

    return read_against(path, [1, 2])


def _read_metrics(path):
    from loops.loop import read_rows

    return read_rows(path, 10)


READERS = {
    "policy manifest": (_policy, _read_manifest, _set("config", 5), _set("created", "x")),
    "editor manifest": (_editor, _read_manifest, _set("kind", ["x"]), _set("created", "x")),
    "edit spec": (_edit_spec, _read_spec, _set("site", 5), _set("policy_fingerprint", "0" * 64)),
    "evaluation configurations": (_configs, _read_configs, _set("seeds", 5),
                                  _set("created", "x")),
    "--config (TrainConfig)": (_train_config, _read_train_config, _set("lr", "x"), None),
    "--against": (_against, _read_against, _set("per_config.seeds", 5), None),
    "metrics log": (_metrics, _read_metrics, None, None),
}


def _flip_high_bit(path: Path) -> None:
    b = bytearray(path.read_bytes())
    b[min(40, len(b) - 1)] |= 0x80
    path.write_bytes(bytes(b))


def _truncate(path: Path) -> None:  # as a write cut short: the last line's end is lost
    path.write_bytes(path.read_bytes().rstrip()[:-2])


def _nan(path: Path) -> None:
    text = path.read_text()
    path.write_text(text.replace("1", "NaN", 1) if path.suffix == ".jsonl" else
                    text.rstrip().rstrip("}") + ', "nan_field": NaN}')


def _not_an_object(path: Path) -> None:
    path.write_text("[1, 2, 3]\n")


DAMAGE = {"bytes that are not UTF-8": (_flip_high_bit, "not UTF-8"),
          "bad syntax": (_truncate, "not valid JSON"),
          "a constant JSON does not have": (_nan, "NaN"),
          "not an object": (_not_an_object, "JSON object"),
          "a field of the wrong type": ("wrong_type", None),
          "an edit only its checksum catches": ("checksum", "checksum")}


@pytest.mark.parametrize("damage", list(DAMAGE))
@pytest.mark.parametrize("reader", list(READERS))
def test_every_reader_refuses_every_damage_in_one_line_naming_the_file(reader, damage,
                                                                         tmp_path):
    make, read, wrong_type, checksum = READERS[reader]
    path = make(tmp_path)
    read(path)  # the good file reads
    how, says = DAMAGE[damage]
    if how == "wrong_type":
        if wrong_type is None:
            pytest.skip("its rows have no typed field beyond 'chunk' (the chain test holds it)")
        _edit_json(path, wrong_type)
    elif how == "checksum":
        if checksum is None:
            pytest.skip("this file carries no checksum")
        _edit_json(path, checksum)
    else:
        how(path)
    with pytest.raises((ArtifactError, ConfigError)) as e:
        read(path)
    message = str(e.value)
    assert str(path) in message and "\n" not in message, message
    if says is not None:
        assert says in message, message


def test_a_field_of_the_wrong_type_is_named():
    from lae_jax.files import check_fields

    with pytest.raises(ArtifactError, match=r"^F: field 'seeds' must be a list of integers, "
                                            r"got \[1, 2.5\]$"):
        check_fields({"seeds": [1, 2.5]}, "F", {"seeds": [int]})
    with pytest.raises(ArtifactError, match=r"^F: missing field 'count'$"):
        check_fields({}, "F", {"count": int})
    with pytest.raises(ArtifactError, match="must be an integer, got true"):
        check_fields({"count": True}, "F", {"count": int})  # a bool is not a count
    assert check_fields({"x": 1}, "F", {}, optional={"x": float, "y": str}) == {"x": 1}


# ---- the command line: each case of the issue, one line, exit 2, nothing written ----------
def _run(capsys, argv) -> tuple[int, str]:
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err.strip()
    return rc, err


def _one_line(err: str, prefix: str) -> str:
    lines = [x for x in err.splitlines() if "(--out chooses another place)" not in x]
    assert len(lines) == 1 and lines[0].startswith(prefix) and "Traceback" not in err, err
    return lines[0]


def _tree(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*")}


CASES = {
    "a policy manifest with a flipped high bit": (
        lambda t: _flip_high_bit(_policy(t)),
        ["evaluate", "--limit", "2", "--policy", "{t}/policy", "--out", "{t}/o"],
        "policy/manifest.json: damaged"),
    "an editor manifest with a flipped high bit": (
        lambda t: _flip_high_bit(_editor(t)),
        ["evaluate", "--limit", "2", "--editor", "{t}/editor", "--out", "{t}/o"],
        "editor/manifest.json: damaged"),
    "evaluation configurations with a flipped high bit": (
        lambda t: _flip_high_bit(_configs(t)),
        ["evaluate", "--limit", "2", "--configs", "{t}/eval_configs.json", "--out", "{t}/o"],
        "eval_configs.json: damaged"),
    '"seeds": 5': (lambda t: _edit_json(_configs(t), _set("seeds", 5)),
                   ["evaluate", "--configs", "{t}/eval_configs.json", "--out", "{t}/o"],
                   "field 'seeds' must be a list of integers, got 5"),
    '"env": 5': (lambda t: _edit_json(_configs(t), _set("env", 5)),
                 ["evaluate", "--configs", "{t}/eval_configs.json", "--out", "{t}/o"],
                 "field 'env' must be an object, got 5"),
    "an empty evaluation-configuration file": (
        lambda t: (t / "empty.json").write_text("{}"),
        ["evaluate", "--configs", "{t}/empty.json", "--out", "{t}/new"],
        "not an evaluation-configuration file"),
    "--configs a directory": (lambda t: (t / "d").mkdir(),
                              ["evaluate", "--configs", "{t}/d", "--out", "{t}/o"],
                              "select-configs --out {t}/d/eval_configs.json"),
    "--config a missing file": (lambda t: None,
                                ["train-policy", "--out", "{t}/T", "--config", "{t}/missing.json"],
                                "--config: {t}/missing.json: no such file"),
    "--env a missing file": (lambda t: None,
                             ["train-policy", "--out", "{t}/T", "--env", "{t}/missing.json"],
                             "--env: {t}/missing.json: no such file"),
    "--env a file of the wrong field type": (
        lambda t: (t / "env.json").write_text('{"n_drones": "x"}'),
        ["train-policy", "--out", "{t}/T", "--env", "{t}/env.json"],
        "--env.n_drones: expected int"),
    "--env.room_size as the help shows it": (
        lambda t: None, ["simulate", "--env.room_size", "10", "--out", "{t}/o"],
        "such as [10.0,10.0,10.0]"),
    "--eval_json with a flipped high bit": (
        lambda t: (t / "e.json").write_bytes(b'{"a": "\xff"}'),
        ["ship-policy", "--run", "{t}/run", "--eval_json", "{t}/e.json", "--dest", "{t}/dest"],
        "e.json: damaged"),
    "an output path over 255 characters": (
        lambda t: None, ["simulate", "--count", "1", "--out", "{t}/" + "a" * 300],
        "File name too long"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_each_bad_file_is_one_line_exit_2_and_nothing_written(case, tmp_path, capsys,
                                                              monkeypatch):
    make, argv, says = CASES[case]
    monkeypatch.chdir(tmp_path)
    make(tmp_path)
    before = _tree(tmp_path)
    rc, err = _run(capsys, [a.replace("{t}", str(tmp_path)) for a in argv])
    line = _one_line(err, f"lae {argv[0]}: ")
    assert rc == 2 and says.replace("{t}", str(tmp_path)) in line, (rc, line)
    assert _tree(tmp_path) == before, _tree(tmp_path) - before


@pytest.mark.slow  # scans seeds with the shipped policy (compiles the replay): CI's second step
def test_a_scan_that_finds_too_few_names_the_flags_as_spelled(tmp_path, capsys):
    rc, err = _run(capsys, ["select-configs", "--count", "10", "--max_scan", "1", "--out",
                            tmp_path / "F.json", "--no_progress"])
    line = _one_line(err, "lae select-configs: ")
    assert rc == 2 and "found only 0 of 10" in line and "raise --max_scan or lower --count" \
        in line, line
    assert _tree(tmp_path) == set()


def test_jax_enable_x64_is_refused_in_one_line(tmp_path, capsys):
    import jax

    jax.config.update("jax_enable_x64", True)
    try:
        rc, err = _run(capsys, ["simulate", "--count", "1", "--out", tmp_path / "o"])
    finally:
        jax.config.update("jax_enable_x64", False)
    assert rc == 2 and "unset JAX_ENABLE_X64" in _one_line(err, "lae simulate: JAX_ENABLE_X64")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("error", [AssertionError(), RuntimeError("Unable to initialize backend "
                                                                   "'cuda': " + "word " * 80)])
def test_a_platform_this_machine_lacks_is_one_line_cut_at_a_word(error, tmp_path, capsys,
                                                                 monkeypatch):
    import jax

    def devices(*a, **k):
        raise error

    monkeypatch.setenv("JAX_PLATFORMS", "cuda")
    monkeypatch.setattr(jax, "devices", devices)
    rc, err = _run(capsys, ["simulate", "--count", "1", "--out", tmp_path / "o"])
    line = _one_line(err, "lae simulate: JAX_PLATFORMS=cuda: no such device here (")
    assert rc == 2 and line.endswith("); unset it to run on the CPU"), line
    assert "wor)" not in line and "wo)" not in line and " w)" not in line, line


def test_xla_flags_that_void_the_portable_numerics_warn_once_naming_them():
    import os
    import subprocess
    import sys

    code = ("import warnings\nwarnings.simplefilter('error')\nfrom envs import numerics\n"
            "try:\n    numerics.pin()\nexcept RuntimeWarning as w:\n    print(w)\n"
            "print('portable', numerics.is_portable())\n")
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "ONEDNN_MAX_CPU_ISA",
                                                              "LAE_NUMERICS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**env, "XLA_FLAGS": "--xla_cpu_max_isa=AVX2"}, check=True).stdout
    assert "XLA_FLAGS sets --xla_cpu_max_isa=AVX2 over the portable --xla_cpu_max_isa=AVX" \
        in out and "not the portable ones" in out, out
    clean = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env={**env, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"},
                           check=True).stdout
    assert clean.strip() == "portable True", clean  # a flag the pin does not touch: no word


def test_version_and_readable_help_types(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"lae {version('lae-jax')}"
    from lae_cli import COMMANDS
    from lae_cli.docs import cli_reference

    text = cli_reference()  # every command's --help (docs/cli.md, which test_docs holds to it)
    assert text.count("usage: lae ") == len(COMMANDS)
    assert "<class" not in text, text[text.index("<class") - 80:][:160]
    assert "--env.room_size [10.0,10.0,10.0]" in text


# ---- every command that writes: refused on a bad input, it creates and locks nothing -------
def _bad_policy(t: Path) -> Path:
    (t / "bad_policy").mkdir()
    return t / "bad_policy"


REFUSED = {
    "demo": ["demo", "--out", "{t}/out"],  # with its shipped configurations damaged (below)
    "pipeline": ["pipeline", "--out", "{t}/out", "--policy", "{t}/bad_policy"],
    "select-configs": ["select-configs", "--out", "{t}/out/c.json", "--policy",
                       "{t}/bad_policy"],
    "evaluate": ["evaluate", "--configs", "{t}/empty.json", "--out", "{t}/out"],
    "fit-gain": ["fit-gain", "--out", "{t}/out", "--policy", "{t}/bad_policy"],
    "sweep": ["sweep", "--param", "threshold", "--values", "0.5", "--configs", "{t}/empty.json",
              "--out", "{t}/out"],
    "table1": ["table1", "--configs", "{t}/empty.json", "--out", "{t}/out"],
    "train-policy": ["train-policy", "--out", "{t}/out", "--resume"],
    "pick-checkpoint": ["pick-checkpoint", "--run", "{t}/bad_policy", "--out", "{t}/out"],
    "ship-policy": ["ship-policy", "--run", "{t}/bad_policy", "--dest", "{t}/out"],
    "distill-policy": ["distill-policy", "--out", "{t}/out", "--teacher", "{t}/bad_policy"],
    "eval-policy": ["eval-policy", "--policy", "{t}/bad_policy", "--count", "2", "--figure",
                    "{t}/out/f.png"],
    "simulate": ["simulate", "--env.n_drones", "0", "--out", "{t}/out"],
    "export": ["export", "--policy", "{t}/bad_policy", "--out", "{t}/out"],
}


def test_the_refusal_table_covers_every_command_that_writes():
    from lae_cli import COMMANDS

    assert {c.name for c in COMMANDS if c.writes is not None} == set(REFUSED)


@pytest.mark.parametrize("name", list(REFUSED))
def test_a_refused_command_creates_and_locks_nothing(name, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _bad_policy(tmp_path)
    (tmp_path / "empty.json").write_text("{}")
    if name == "demo":
        import experiments.demo

        real = experiments.demo.shipped
        monkeypatch.setattr(experiments.demo, "shipped", lambda asset, regime: (
            tmp_path / "empty.json" if asset == "eval_configs" else real(asset, regime)))
    before = _tree(tmp_path)
    rc, err = _run(capsys, [a.replace("{t}", str(tmp_path)) for a in REFUSED[name]])
    _one_line(err, f"lae {name}: ")
    assert rc == 2, err
    assert _tree(tmp_path) == before, sorted(_tree(tmp_path) - before)
