"""Every field of every config refuses what it cannot mean, through the command line.

The walk covers every dataclass a command's flags come from (its options and the library config
it runs, nested ones included), so a new field cannot skip it: for each field, values it must
refuse -- the wrong type, NaN and infinity for a float, a value past each bound it declares
(`envs.checks`: an int is >= 0 unless it says otherwise, a seed lies in [0, 2**32)), a choice
that is not one -- go to `lae` as the user would type them, and each must end in one line naming
the flag, exit code 2, before any work."""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Literal

import pytest

from envs.checks import bounds_of
from lae_cli import COMMANDS, main, parser

# Stand-ins for the flags a command requires (nothing runs: the checks refuse first).
REQUIRED = {"out": "o", "param": "threshold", "values": "0.5", "configs": "v.json",
            "dataset": "d", "run": "r"}


def _strip(hint):
    args = typing.get_args(hint)
    if type(None) in args:
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return rest[0]
    return hint


def _bad_numbers(cls, f, hint) -> list[str]:
    b = bounds_of(cls, f)
    is_int = hint is int
    step = 1 if is_int else 1.0
    out = []
    if b.ge is not None:
        out.append(b.ge - step)
    if b.gt is not None:
        out.append(b.gt)
    if b.le is not None:
        out.append(b.le + step)
    if b.lt is not None:
        out.append(b.lt)
    return [str(int(v)) if is_int else repr(float(v)) for v in out]


def _bad_values(cls, f) -> list[str]:
    """What field `f` of `cls` must refuse, as typed on the command line."""
    hint = _strip(typing.get_type_hints(cls)[f.name])
    origin = typing.get_origin(hint)
    if hint is int:
        return ["abc", "1.5", *_bad_numbers(cls, f, hint)]
    if hint is float:
        return ["abc", ".nan", ".inf", "-.inf", *_bad_numbers(cls, f, hint)]
    if hint is bool:
        return ["3"]
    if origin is Literal:
        return ["not_a_choice"]
    if origin is tuple:
        args = typing.get_args(hint)
        default = f.default
        if typing.get_origin(args[0]) is Literal:
            return ["[not_a_choice]"]
        if args[0] in (int, float) and isinstance(default, tuple) and default:
            bad = _bad_numbers(cls, f, args[0])
            wrong_length = "[" + ", ".join(["1.0"] * (len(default) + 1)) + "]"
            rows = [wrong_length] if Ellipsis not in args else []
            rows += ["[" + ", ".join([b] + [repr(x) for x in default[1:]]) + "]" for b in bad]
            return rows + ["[abc]"]
    return []  # str, Path: any string is one (what it names is checked when it is read)


def _walk(cls, prefix: str, command: str, seen: set, out: list) -> None:
    for f in dataclasses.fields(cls):
        hint = _strip(typing.get_type_hints(cls)[f.name])
        if dataclasses.is_dataclass(hint):
            if hint not in seen:
                seen.add(hint)
                _walk(hint, f"{prefix}{f.name}.", command, seen, out)
            continue
        option_switch = prefix == "" and hint is bool and cls is _options_of(command)
        if option_switch:  # --json / --no_json: a switch takes no value to refuse
            continue
        for value in _bad_values(cls, f):
            out.append((command, f"--{prefix}{f.name}", value, f"{cls.__name__}.{f.name}"))


def _options_of(name: str):
    return next(c.options for c in COMMANDS if c.name == name)


def _cases():
    seen: set = set()
    out: list = []
    for c in COMMANDS:
        for cls in (c.options, c.config):
            if cls is not None and cls not in seen:
                seen.add(cls)
                _walk(cls, "", c.name, seen, out)
    return out


CASES = _cases()
WRONG_TYPE = ("abc", "1.5", "[abc]", "3")
# Through the command line: each field's own refusals (its bounds, infinity for a float, a choice
# that is not one) and a wrong type once per command and type (the parser's type check is the
# same code for every field of a type); every value of every field also goes to the dataclass
# itself (`test_every_value_is_refused_by_the_dataclass`).
CLI, _typed = [], set()
for _case in CASES:
    _command, _flag, _value, _field = _case
    if _value in (".nan", "-.inf"):
        continue
    if _value in WRONG_TYPE:
        if (_command, _value) in _typed:
            continue
        _typed.add((_command, _value))
    CLI.append(_case)


def test_the_walk_covers_every_config_of_every_command():
    fields = {field for *_, field in CASES}
    for name in ("EnvConfig.n_drones", "EnvConfig.obstacle_density", "TrainConfig.lr",
                 "TrainConfig.seed", "ReplayConfig.prob", "PolicyConfig.width",
                 "PipelineConfig.collect_configs", "CollectConfig.horizon_h",
                 "EditorConfig.threshold", "FitConfig.lr", "SAEConfig.scale", "Probe.trigger",
                 "EvaluateOptions.threshold", "EvaluateOptions.limit", "VehicleParams.mass"):
        assert name in fields, name
    assert len(CASES) > 300


@pytest.fixture(scope="module")
def parsers():
    return {}


@pytest.mark.parametrize("command,flag,value,field", CLI,
                         ids=[f"{c}{f}={v}" for c, f, v, _ in CLI])
def test_every_field_refuses_a_bad_value_in_one_line(command, flag, value, field, parsers,
                                                     capsys, tmp_path, monkeypatch):
    from lae_cli import app

    def accepted(*_a, **_k):  # a value that got through: fail at once, before any work
        raise AssertionError(f"{field}: `{flag} {value}` was accepted")

    monkeypatch.setattr(app, "_run", accepted)
    required = []
    for f in dataclasses.fields(_options_of(command)):
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            stand_in = REQUIRED[f.name]
            required += [f"--{f.name}", str(tmp_path / stand_in) if f.name == "out"
                         else stand_in]
    if command not in parsers:
        parsers[command] = parser(only=command)
    rc = main([command, *required, flag, value], parser_=parsers[command])
    err = capsys.readouterr().err.strip()
    assert rc == 2, f"{field}: `{flag} {value}` was accepted"
    assert err.startswith(f"lae {command}: ") and "\n" not in err and "Traceback" not in err, err
    assert flag in err, f"the error does not name {flag}: {err}"
    assert not any(Path(tmp_path).iterdir()), "work began before the check"


def _classes() -> dict:
    """Every dataclass reachable from a command, by name."""
    found: dict = {}

    def visit(cls):
        if cls.__name__ in found:
            return
        found[cls.__name__] = cls
        for f in dataclasses.fields(cls):
            h = _strip(typing.get_type_hints(cls)[f.name])
            if dataclasses.is_dataclass(h):
                visit(h)

    for c in COMMANDS:
        for cls in (c.options, c.config):
            if cls is not None:
                visit(cls)
    return found


CLASSES = _classes()


def _dataclass_of(field: str):
    return CLASSES[field.split(".")[0]]


@pytest.mark.parametrize("command,flag,value,field", CASES,
                         ids=[f"{f}={v}" for _, _, v, f in CASES])
def test_every_value_is_refused_by_the_dataclass(command, flag, value, field):
    """The same values, as the parser would read them (YAML), given to the dataclass itself:
    a `ConfigError` naming the field (a value of the wrong type included: a config built in
    Python is checked as one read from the command line or a file)."""
    import yaml

    from envs import ConfigError

    cls = _dataclass_of(field)
    name = field.split(".")[1]
    parsed = yaml.safe_load(value)
    if isinstance(parsed, list):
        parsed = tuple(parsed)
    kw = {}
    for f in dataclasses.fields(cls):
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            kw[f.name] = REQUIRED[f.name]
    kw[name] = parsed
    with pytest.raises(ConfigError, match=rf"^{cls.__name__}\.{name}: "):
        cls(**kw)
