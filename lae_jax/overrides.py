"""The one override mechanism of every config-backed command: `--set FIELD=VALUE`, dotted for
nested configs, applied to a frozen dataclass.

    cfg = apply(TrainConfig(), parse(["lr=3e-4", "env.n_drones=1", "replay.enabled=false"]))

Values are parsed as JSON where they are JSON (numbers, true/false, lists), else kept as
strings, then converted to the field's type (an int where a float is declared, a list where a
tuple is). An unknown field or a value the config refuses raises `envs.ConfigError` naming it.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import typing
from typing import Any

from envs.config import ConfigError


def parse(items: list[str]) -> dict[str, Any]:
    """`FIELD=VALUE` items -> {dotted field: value}."""
    over = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item}: expected FIELD=VALUE, e.g. --set lr=3e-4")
        key, text = item.split("=", 1)
        try:
            value = json.loads(text.strip())
        except json.JSONDecodeError:
            value = text.strip()
        over[key.strip()] = value
    return over


def field_names(cls) -> list[str]:
    """Every dotted field of a (nested) config dataclass."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        sub = hints.get(f.name)
        if dataclasses.is_dataclass(sub):
            out += [f"{f.name}.{n}" for n in field_names(sub)]
        else:
            out.append(f.name)
    return out


def apply(cfg, overrides: dict[str, Any]):
    """A copy of the frozen dataclass `cfg` with the dotted `overrides` set."""
    for key, value in overrides.items():
        cfg = _set(cfg, key.split("."), value, key)
    return cfg


def _set(obj, parts: list[str], value, key: str):
    cls = type(obj)
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(obj)]
    head = parts[0]
    if head not in names:
        close = difflib.get_close_matches(head, names, n=2)
        hint = f"; did you mean {' or '.join(close)}?" if close else ""
        raise ConfigError(f"--set {key}: {cls.__name__} has no field '{head}'{hint}")
    current = getattr(obj, head)
    if len(parts) > 1:
        if not dataclasses.is_dataclass(current):
            raise ConfigError(f"--set {key}: '{head}' is a value, not a config with fields")
        new = _set(current, parts[1:], value, key)
    else:
        new = _convert(hints[head], current, value, key)
    try:
        return dataclasses.replace(obj, **{head: new})
    except (TypeError, ValueError) as e:
        raise ConfigError(f"--set {key}={json.dumps(value)}: {e}") from e


def _convert(hint, current, value, key: str):
    def bad(what: str):
        return ConfigError(f"--set {key}: expected {what}, got {json.dumps(value)}")

    if dataclasses.is_dataclass(current):
        raise bad(f"fields of {type(current).__name__} (set them as {key}.FIELD=...)")
    if isinstance(current, bool) or hint is bool:
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if isinstance(current, int) and hint is int:
        if isinstance(value, float) and value.is_integer():
            return int(value)  # 4e8 written for an int field
        if not isinstance(value, int) or isinstance(value, bool):
            raise bad("an integer")
        return value
    if isinstance(current, float):
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise bad("a number")
        return float(value)
    if isinstance(current, tuple):
        if not isinstance(value, list):
            raise bad("a list, e.g. [1, 2]")
        return tuple(value)
    if current is None and value is None:
        return None
    return value
