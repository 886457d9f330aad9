"""Field checks of the config dataclasses: every field refuses what it cannot mean.

    n_drones: int = field(8, ge=1)
    obstacle_density: float = field(0.2, ge=0.0, le=0.8)
    init_log_std: float = field(-1.0, ge=None)   # a float may be negative: say nothing

    def __post_init__(self):
        check(self)          # first; then the checks across fields

`check` verifies every field of a config: its type (an int is no bool, a float may be written
as an int, a tuple's items, a Literal's choices, X | None), that a float is finite (unless the
field says `finite=False`), that an int is >= 0 and a seed (a field named `seed`, `*_seed` or
`*seed_start`) lies in [0, 2**32), and the bounds the field declares. A failure is a
`ConfigError` naming the class and the field, e.g. "EnvConfig.n_drones: must be >= 1, got 0",
which the command line turns into the flag the user typed (`--env.n_drones: ...`). The bounds
are data (`bounds_of`), so a test can walk every field of every config with values each must
refuse.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, Literal

SEED_LIMIT = 2**32


class ConfigError(ValueError):
    """An invalid configuration; the message names the offending field."""


@dataclasses.dataclass(frozen=True)
class Bounds:
    """What a number field accepts. `ge=0` is the default of an int; a float has no sign rule
    unless it says one."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    finite: bool = True

    def refuse(self, value: float) -> str | None:
        """Why `value` is out of bounds, or None."""
        if isinstance(value, float) and self.finite and not math.isfinite(value):
            return f"must be a finite number, got {value!r}"
        for bound, ok, word in ((self.ge, lambda b: value >= b, ">="),
                                (self.gt, lambda b: value > b, ">"),
                                (self.le, lambda b: value <= b, "<="),
                                (self.lt, lambda b: value < b, "<")):
            if bound is not None and not ok(bound):
                return f"must be {word} {_number(bound)}, got {value!r}"
        return None


def _number(x: float) -> str:
    return f"{int(x):,}" if float(x).is_integer() and abs(x) >= 1e6 else f"{x:g}"


_UNSET = object()


def field(default: Any = dataclasses.MISSING, *, ge: Any = _UNSET, gt: float | None = None,
          le: float | None = None, lt: float | None = None, finite: bool = True) -> Any:
    """A dataclass field with its bounds. For an int, `ge` defaults to 0 (`ge=None`: any
    sign); for a float to nothing."""
    meta = {"bounds": Bounds(None if ge is _UNSET else ge, gt, le, lt, finite),
            "ge_given": ge is not _UNSET}
    return dataclasses.field(default=default, metadata=meta)


def is_seed(name: str) -> bool:
    return name == "seed" or name.endswith("_seed") or name.endswith("seed_start")


def bounds_of(cls: type, f: dataclasses.Field) -> Bounds:
    """The bounds of field `f` of `cls`, with the defaults by type and name filled in."""
    hint = _strip_optional(typing.get_type_hints(cls)[f.name])
    b = f.metadata.get("bounds", Bounds())
    if hint is int and not f.metadata.get("ge_given", False) and b.ge is None:
        b = dataclasses.replace(b, ge=0)
    if hint is int and is_seed(f.name):
        b = dataclasses.replace(b, ge=0 if b.ge is None else max(b.ge, 0),
                                lt=SEED_LIMIT if b.lt is None else min(b.lt, SEED_LIMIT))
    return b


def _strip_optional(hint: Any) -> Any:
    args = typing.get_args(hint)
    if _is_union(hint) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return rest[0] if len(rest) == 1 else hint
    return hint


def _is_union(hint: Any) -> bool:
    return typing.get_origin(hint) in (typing.Union, types.UnionType)


def _type_error(hint: Any, value: Any) -> str | None:
    """Why `value` is not of type `hint`, or None."""
    if hint is Any:
        return None
    if _is_union(hint):
        errors = [_type_error(h, value) for h in typing.get_args(hint)]
        if all(e is not None for e in errors):
            names = " or ".join(_name(h) for h in typing.get_args(hint))
            return f"expected {names}, got {value!r}"
        return None
    if hint is type(None):
        return None if value is None else f"expected null, got {value!r}"
    origin = typing.get_origin(hint)
    if origin is Literal:
        choices = typing.get_args(hint)
        return None if value in choices else f"must be one of {choices}, got {value!r}"
    if origin is tuple:
        if not isinstance(value, tuple):
            return f"expected a tuple, got {value!r}"
        args = typing.get_args(hint)
        items = args[:1] * len(value) if len(args) == 2 and args[1] is Ellipsis else args
        if len(items) != len(value):
            return f"expected {len(items)} values, got {len(value)}"
        for h, v in zip(items, value, strict=True):
            why = _type_error(h, v)
            if why:
                return why
        return None
    if hint is bool:
        return None if isinstance(value, bool) else f"expected true or false, got {value!r}"
    if hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
        return None if ok else f"expected an integer, got {value!r}"
    if hint is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        return None if ok else f"expected a number, got {value!r}"
    if hint is str:
        return None if isinstance(value, str) else f"expected a string, got {value!r}"
    if hint is Path:
        return None if isinstance(value, str | Path) else f"expected a path, got {value!r}"
    if dataclasses.is_dataclass(hint):
        return None if isinstance(value, hint) else f"expected {hint.__name__}, got {value!r}"
    return None


def _name(hint: Any) -> str:
    return "null" if hint is type(None) else getattr(hint, "__name__", str(hint))


def _numbers(hint: Any, value: Any):
    """The numbers inside a value of type `hint` (tuples included), for the bounds."""
    if isinstance(value, bool) or value is None:
        return
    if isinstance(value, int | float):
        yield value
    elif isinstance(value, tuple):
        for v in value:
            yield from _numbers(None, v)


def check(cfg: Any) -> None:
    """Raise `ConfigError` naming the first field of the config dataclass `cfg` whose value its
    type or bounds refuse (nested configs check themselves when they are made)."""
    cls = type(cfg)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        value = getattr(cfg, f.name)
        why = _type_error(hints[f.name], value)
        if why is None:
            b = bounds_of(cls, f)
            why = next((w for w in map(b.refuse, _numbers(hints[f.name], value)) if w), None)
        if why:
            raise ConfigError(f"{cls.__name__}.{f.name}: {why}")


@dataclasses.dataclass(frozen=True)
class Checked:
    """A (frozen) config dataclass whose fields `check` verifies when it is made (a class with
    checks across fields of its own calls `check(self)` first in its `__post_init__` instead).
    A dataclass itself, without fields, so that its subclasses stay pure dataclasses: the
    command line (jsonargparse) then gives their fields as dotted flags."""

    def __post_init__(self) -> None:
        check(self)
