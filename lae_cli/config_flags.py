"""Command-line flags generated from a config dataclass: the type, default and choices of each
come from the dataclass (and the `--set` mechanism of `lae_jax.overrides` covers the rest)."""

from __future__ import annotations

import argparse
import typing

from envs.config import ConfigError
from lae_jax import overrides

_TYPES = {"int": int, "float": float, "str": str}
_METAVARS = {int: "N", float: "X", str: "NAME"}


def add(parser, cls, flags: dict[str, str], choices: dict[str, tuple] | None = None,
        helps: dict[str, str] | None = None) -> None:
    """Add `--flag` for each {flag: dotted field} of `cls`, and `--set FIELD=VALUE`."""
    default = cls()
    for flag, field in flags.items():
        value = default
        for part in field.split("."):
            value = getattr(value, part)
        owner = default
        for part in field.split(".")[:-1]:
            owner = getattr(owner, part)
        hint = typing.get_type_hints(type(owner))[field.split(".")[-1]]
        kind = _TYPES.get(getattr(hint, "__name__", ""), str)
        text = (helps or {}).get(flag, "")
        parser.add_argument(flag, type=_integer if kind is int else kind, default=None,
                            choices=(choices or {}).get(flag),
                            metavar=None if (choices or {}).get(flag) else _METAVARS[kind],
                            help=f"{text}{'; ' if text else ''}{cls.__name__}.{field} "
                                 f"(default {value})")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help=f"override any {cls.__name__} field, dotted for nested ones "
                             "(repeatable)")


def _integer(text: str) -> int:
    """An integer, also written as 4e8."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value.is_integer():
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}")
    return int(value)


def build(cls, args, flags: dict[str, str], base=None):
    """`base` (default `cls()`) with the given flags, then the `--set` items, applied; an error
    names the flag or item it came from."""
    cfg = base if base is not None else cls()
    for flag, field in flags.items():
        value = getattr(args, flag.lstrip("-").replace("-", "_"))
        if value is not None:
            try:
                cfg = overrides.apply(cfg, {field: value})
            except ConfigError as e:
                message = str(e).split(": ", 1)[-1]
                raise ConfigError(f"{flag} {value}: {message}") from None
    return overrides.apply(cfg, overrides.parse(args.set))
