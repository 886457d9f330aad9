"""The `lae` command line, generated from the config tree (jsonargparse does the parsing).

A command is a `Command`: its own options, a frozen dataclass whose fields are its flags, and,
for a command that runs a library config (`TrainConfig`, `PipelineConfig`), that config too,
whose fields become flags at the top level, nested ones dotted (`--env.n_drones 4`), with
`--config FILE` (JSON) for many at once. A flag is a field: its name, type, default and choices
are the dataclass's, its help the field's comment, so a flag means one thing in every command
and cannot drift from the code. Booleans of the options are switches (`--json`,
`--no_progress`); those of a config take a value (`--env.stochastic true`).

Every bad input is one line naming the flag, exit code 2: `parse` raises `UsageError` for what
the parser refuses (an unknown flag, a value of the wrong type) and the configs' own checks
raise `ConfigError` naming the flag, e.g. `--env.n_drones: must be an integer >= 1, got 0`.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import io
import re
import tokenize
import typing
from collections.abc import Callable
from functools import cache
from typing import Any

from jsonargparse import (
    ActionConfigFile,
    ActionYesNo,
    ArgumentParser,
    DefaultHelpFormatter,
    Namespace,
)

from envs import ConfigError


@dataclasses.dataclass(frozen=True)
class Command:
    name: str
    help: str  # one line, for `lae --help` and the README's command table
    run: Callable[..., int]  # run(options) or run(options, config) -> exit code
    options: type  # a dataclass: the command's own flags
    config: type | None = None  # a library config dataclass whose fields are flags too
    # the output the command writes, locked while it runs (one writer per output): a directory,
    # or a file (its lock lives beside it); None: it writes nothing
    writes: Callable[[Any], Any] | None = None
    # after Ctrl-C: what of the run is kept and how to go on, one sentence
    kept: Callable[[Any], str] | None = None


class UsageError(ValueError):
    """A command line the parser refuses; the message is one line naming the flag."""


# ---- help from the fields' comments --------------------------------------------------------
@cache
def field_docs(cls: type) -> dict[str, str]:
    """{field: its comment} from the dataclass's source: the comment ending the field's line,
    else the block of comment lines right above it ('' when there is neither)."""
    try:
        lines, _ = inspect.getsourcelines(cls)
    except (OSError, TypeError):
        return {}
    names = {f.name for f in dataclasses.fields(cls)}
    comments: dict[int, str] = {}  # line -> comment text
    code_lines: set[int] = set()
    try:
        for tok in tokenize.generate_tokens(io.StringIO("".join(lines)).readline):
            if tok.type == tokenize.COMMENT:
                comments[tok.start[0]] = tok.string.lstrip("#").strip()
            elif tok.type not in (tokenize.NL, tokenize.NEWLINE, tokenize.INDENT,
                                  tokenize.DEDENT, tokenize.ENDMARKER):
                code_lines.add(tok.start[0])
    except (tokenize.TokenError, IndentationError):
        return {}
    docs: dict[str, str] = {}
    for i, line in enumerate(lines, start=1):
        m = re.match(r"\s+(\w+)\s*:", line)
        if not m or m.group(1) not in names or m.group(1) in docs:
            continue
        if i in comments and i in code_lines:
            docs[m.group(1)] = comments[i]
            continue
        above, j = [], i - 1
        while j in comments and j not in code_lines:
            above.insert(0, comments[j])
            j -= 1
        docs[m.group(1)] = " ".join(above)
    return docs


def _class_help(cls: type) -> str:
    doc = inspect.getdoc(cls) or ""
    if doc.startswith(cls.__name__ + "("):  # the signature dataclasses write when undocumented
        return cls.__name__
    return doc.split("\n\n")[0].replace("\n", " ")


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


# ---- building the parser -------------------------------------------------------------------
def _add_options(parser: ArgumentParser, cls: type) -> None:
    """The command's own flags: one per field; booleans as --x / --no_x switches; a nested
    dataclass as its dotted fields."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        hint, default, text = hints[f.name], _default(f), docs.get(f.name, "")
        if dataclasses.is_dataclass(hint):
            parser.add_class_arguments(hint, f.name, help=text or _class_help(hint),
                                       default=default if default is not dataclasses.MISSING
                                       else None)
            continue
        kw: dict[str, Any] = {"help": text}
        if default is dataclasses.MISSING:
            kw["required"] = True
        else:
            kw["default"] = default
        if hint is bool:
            parser.add_argument(f"--{f.name}", action=ActionYesNo, **kw)
        else:
            parser.add_argument(f"--{f.name}", type=hint, **kw)


def _add_config(parser: ArgumentParser, cls: type) -> None:
    """A library config's fields as top-level flags (nested ones dotted), help from the
    comments of each class, and --config FILE."""
    parser.add_class_arguments(cls, None, help=_class_help(cls))
    parser.add_argument("--config", action=ActionConfigFile,
                        help=f"a JSON file of {cls.__name__} fields (as a run's config.json); "
                             "flags after it override it")


class _Formatter(DefaultHelpFormatter):
    """jsonargparse's help, with types named as in the code (`Path`, not `<class 'Path'>`)."""

    def _get_type_str(self, action) -> str | None:
        text = super()._get_type_str(action)
        return None if text is None else _CLASS.sub(lambda m: m.group(1).rsplit(".", 1)[-1],
                                                    text)


def _example(value: Any) -> str | None:
    """A tuple default as the command line takes it: `[10.0,10.0,10.0]`."""
    if isinstance(value, tuple) and value and all(isinstance(v, (int, float, str)) for v in value):
        return "[" + ",".join(str(v) for v in value) + "]"
    return None


def _set_help(parser: ArgumentParser, classes: tuple[type, ...]) -> None:
    """The help of every generated flag that has none: its field's comment; a tuple's
    metavar is its default as the command line takes it (`--env.room_size [10.0,10.0,10.0]`)."""
    for flag, action in parser._option_string_actions.items():  # argparse's own table
        if flag.startswith("--") and _example(action.default) is not None:
            action.metavar = _example(action.default)
        if not flag.startswith("--") or action.help not in (None, "", argparse.SUPPRESS):
            continue
        for cls in classes:
            owner, name = _resolve(cls, action.dest)
            if owner is not None:
                action.help = field_docs(owner).get(name, "")
                break


def _resolve(cls: type, dest: str) -> tuple[type | None, str]:
    """The dataclass that declares the dotted field `dest` of `cls`, and the field's name."""
    parts = dest.split(".")
    owner = cls
    for part in parts[:-1]:
        hint = typing.get_type_hints(owner).get(part)
        if not dataclasses.is_dataclass(hint):
            return None, parts[-1]
        owner = hint
    if parts[-1] not in {f.name for f in dataclasses.fields(owner)}:
        return None, parts[-1]
    return owner, parts[-1]


def build_parser(commands: tuple[Command, ...], prog: str = "lae", description: str = "",
                 epilog: str = "", only: str | None = None) -> ArgumentParser:
    """The parser of every command; with `only`, the other commands' flags are left out (the
    command line names one command: building the others' costs a second at each start)."""
    # allow_abbrev False: a mistyped or shortened flag is an error, never another field
    parser = ArgumentParser(prog=prog, description=description, epilog=epilog,
                            exit_on_error=False, default_env=False, allow_abbrev=False,
                            formatter_class=_Formatter)
    parser.add_argument("--version", action="version", version=f"{prog} {_version()}",
                        help="print the version of lae-jax and exit")
    sub = parser.add_subcommands(required=True, dest="command")
    for c in commands:
        p = ArgumentParser(description=c.help, exit_on_error=False, allow_abbrev=False,
                           usage=synopsis(c), formatter_class=_Formatter)
        if only is None or c.name == only:
            _add_options(p, c.options)
            if c.config is not None:
                _add_config(p, c.config)
            _set_help(p, (c.options,) + ((c.config,) if c.config is not None else ()))
        sub.add_subcommand(c.name, p, help=c.help)
    return parser


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("lae-jax")
    except PackageNotFoundError:  # run from a source tree that was not installed
        return "(not installed)"


# ---- parsing -------------------------------------------------------------------------------
def _value(ns: Any, key: str) -> Any:
    return ns[key] if isinstance(ns, Namespace) else getattr(ns, key)


def build(cls: type, ns: Any, path: str = "") -> Any:
    """`cls` from the parsed values `ns` (a Namespace, a dict of a --config file, or an
    instance), nested dataclasses first. A field's own check that fails names the flag:
    `EnvConfig.n_drones: ...` becomes `--env.n_drones: ...`."""
    if isinstance(ns, cls):
        return ns
    if isinstance(ns, dict):
        ns = Namespace(**ns)
    hints = typing.get_type_hints(cls)
    kw = {}
    for f in dataclasses.fields(cls):
        if f.name not in ns:
            continue
        v = _value(ns, f.name)
        if dataclasses.is_dataclass(hints[f.name]) and v is not None:
            v = build(hints[f.name], v, f"{path}{f.name}.")
        kw[f.name] = v
    try:
        return cls(**kw)
    except (TypeError, ValueError) as e:  # ConfigError included
        raise ConfigError(_flag_named(str(e), cls, path)) from None


def _flag_named(message: str, cls: type, path: str) -> str:
    head = f"{cls.__name__}."
    if message.startswith(head):
        return f"--{path}{message[len(head):]}"
    return f"--{path.rstrip('.')}: {message}" if path else message


_KEY = re.compile(r'Parser key "([^"]+)":')
_GIVEN = re.compile(r"(?:Given value|Got value):\s*(.*)")
_CLASS = re.compile(r"<class '([\w.]+)'>")


def _type_names(text: str) -> list[str]:
    names = []
    for t in _CLASS.findall(text):
        t = {"NoneType": "null", "pathlib.Path": "a path", "Path": "a path"}.get(
            t, t.rsplit(".", 1)[-1])
        if t not in names:
            names.append(t)
    return names


def one_line(message: str) -> str:
    """jsonargparse's multi-line refusal as one line naming the flag, e.g.
    `--limit: expected int or null, got '3.0'`."""
    required = re.search(r"the following arguments are required: (.*)", message)
    if required:  # jsonargparse names them cmd.field
        flags = [f"--{k.strip().split('.', 1)[-1]}" for k in required.group(1).split(",")]
        return f"missing {', '.join(flags)} (required)"
    keys = _KEY.findall(message)  # a nested dataclass names its key, then the field's
    if not keys:
        return " ".join(part.strip() for part in message.splitlines() if part.strip())
    # a group's file names its key twice (`env`, then `env.n_drones`): each part once
    parts = [p for k in keys for p in k.split(".")]
    flag = "--" + ".".join(p for i, p in enumerate(parts) if i == 0 or p != parts[i - 1])
    sub = re.search(r"Subtypes:\s*\[(.*?)\]", message)
    literal = re.search(r"Literal\[(.*?)\]", message)
    if literal:
        what = "one of " + literal.group(1).replace("'", "")
    else:
        names = _type_names(sub.group(1) if sub else message)
        what = " or ".join(names) if names else "another value"
    given = _GIVEN.findall(message)
    got = given[-1].strip() if given else "?"
    return f"{flag}: expected {what}, got {got!r}"


def parse(commands: tuple[Command, ...], argv: list[str] | None,
          parser: ArgumentParser | None = None) -> tuple[Command, Any, Any]:
    """(command, options, config or None) of a command line. Raises `UsageError` or
    `ConfigError`, each one line naming the flag."""
    names = {c.name for c in commands}
    name = next((a for a in argv or [] if a in names), None)
    parser = parser or build_parser(commands, only=name)
    if name is not None:
        _check_files(next(c for c in commands if c.name == name), argv)
    try:
        ns = parser.parse_args(argv)
    except argparse.ArgumentError as e:
        text = str(e)
        tuple_flag = re.search(r"expected tuple", one_line(text))
        if tuple_flag:  # say the form a tuple takes, with the flag's default as the example
            flag = one_line(text).split(":", 1)[0]
            action = _action(parser, name, flag)
            if action is not None and _example(action.default):
                got = one_line(text).split(", got ", 1)[-1]
                raise UsageError(f"{flag}: expected a list in brackets such as "
                                 f"{_example(action.default)}, got {got}") from None
        if "parsing config" in text and "--config" in (argv or []):
            path = argv[argv.index("--config") + 1] if argv.index("--config") + 1 < len(argv) \
                else "?"
            why = "not a readable JSON file of the config's fields" if "Unable to load" not in \
                text else "cannot be read"
            raise UsageError(f"--config {path}: {why} ({one_line(text)[:160]})") from None
        raise UsageError(one_line(text)) from None
    except (TypeError, ValueError) as e:  # jsonargparse's own refusals of a value
        raise UsageError(one_line(str(e))) from None
    name = ns["command"]
    command = next(c for c in commands if c.name == name)
    sub = ns[name]  # each dataclass takes its own fields of it
    options = build(command.options, sub)
    config = build(command.config, sub) if command.config is not None else None
    return command, options, config


def _action(parser: ArgumentParser, command: str | None, flag: str):
    """The argparse action of `flag` in `command`'s parser (None when there is none)."""
    try:
        sub = parser._subcommands_action._name_parser_map[command]
    except (AttributeError, KeyError):
        return None
    return sub._option_string_actions.get(flag)


def _file_flags(cls: type, prefix: str = "") -> dict[str, type]:
    """{flag: dataclass} of every flag of `cls` that takes a JSON file of a dataclass's fields:
    its nested dataclasses (`--env FILE`, `--probe FILE`), at any depth."""
    out = {}
    for f in dataclasses.fields(cls):
        hint = typing.get_type_hints(cls)[f.name]
        if dataclasses.is_dataclass(hint):
            out[f"--{prefix}{f.name}"] = hint
            out.update(_file_flags(hint, f"{prefix}{f.name}."))
    return out


def _check_files(command: Command, argv: list[str]) -> None:
    """Every file a flag of `command` names as a JSON file of fields (`--config FILE`,
    `--env FILE`, ...) goes through the one reader (`lae_jax.files.read_json`) before the
    parser sees it: a missing or damaged file is one line naming the flag and the file."""
    from lae_jax.errors import ArtifactError
    from lae_jax.files import check_fields, read_json

    flags = _file_flags(command.options)
    if command.config is not None:
        flags.update(_file_flags(command.config))
        flags["--config"] = command.config
    for i, arg in enumerate(argv):
        flag, eq, value = arg.partition("=")
        if flag not in flags:
            continue
        if not eq:
            if i + 1 >= len(argv):
                continue  # the parser says the value is missing
            value = argv[i + 1]
        if value.lstrip().startswith(("{", "[")) or value in ("null", "None"):
            continue  # the fields inline, as JSON
        try:
            check_fields(read_json(value, f"a JSON file of {flags[flag].__name__} fields"),
                         value, {})
        except ArtifactError as e:
            raise UsageError(f"{flag}: {e}") from None


# ---- documentation generated from the parser -----------------------------------------------
def synopsis(command: Command) -> str:
    """`lae NAME --required VALUE ... [options]` of a command."""
    parts = [f"lae {command.name}"]
    for f in dataclasses.fields(command.options):
        if _default(f) is dataclasses.MISSING:
            parts.append(f"--{f.name} {f.name.upper()}")
    parts.append("[options]")
    return " ".join(parts)


def command_table(commands: tuple[Command, ...]) -> str:
    """The README's command table (markdown), from the same `Command`s the parser is built
    from."""
    rows = ["| command | what |", "| --- | --- |"]
    rows += [f"| `{synopsis(c)}` | {c.help} |" for c in commands]
    return "\n".join(rows) + "\n"


def help_text(commands: tuple[Command, ...], name: str, width: int = 100) -> str:
    """`lae NAME --help` as printed at a terminal `width` columns wide."""
    import contextlib
    import os

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(width)
    try:
        parser = build_parser(commands, only=name)  # the other commands' flags do not show
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            try:
                parser.parse_args([name, "--help"])
            except SystemExit:
                pass
        return out.getvalue()
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
