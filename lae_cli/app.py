"""The `lae` command: the one entry point of lae-jax, on top of every package (envs <- lae_jax <-
loops, export <- experiments <- lae_cli; nothing imports this package).

    lae --help
    lae COMMAND --help

The flags of every command are generated from its dataclasses (`lae_cli.cli`): a command's own
options and, for `train-policy`, `pipeline`, `sweep` and `table1`, the library config it runs.
Every bad input -- an unknown flag, a value of the wrong type or out of range, a missing or
mismatched artifact, a seed outside its range, an unreadable file -- ends here: one line naming
the flag or file, exit code 2, no traceback. A failure of the run itself keeps its traceback
(exit 1). A Ctrl-C (exit 130) or SIGTERM (143) stops the run and says in one line what it kept
and how to resume (`lae_cli.signals`).
"""

from __future__ import annotations

import dataclasses
import errno
import os
import sys

import jax

from envs import ConfigError
from lae_cli import editor_commands, evaluation_commands, policy_commands, study_commands, tools
from lae_cli.cli import UsageError, build_parser, parse
from lae_cli.signals import StopOnSignal
from lae_jax.errors import ArtifactError, WriteError
from lae_jax.lock import OutputLock
from loops import sharding, stopping


def _in_order(*groups) -> tuple:
    """The commands of `groups`, the LAE ones in the order a user meets them (`lae --help`,
    the README's command table), then the policy commands and the tools."""
    by_name = {c.name: c for g in groups for c in g.COMMANDS}
    first = ("demo", "pipeline", "select-configs", "evaluate", "fit-gain", "sweep", "table1",
             "sensitivity")
    return (*(by_name.pop(n) for n in first), *by_name.values())


COMMANDS = _in_order(evaluation_commands, editor_commands, study_commands, policy_commands,
                     tools)
DESCRIPTION = ("Latent Activation Editing for multi-quadrotor policies (JAX): train a base "
               "policy, fit the editor on its latents, and evaluate the edited policy against it.")


def parser(only: str | None = None):
    """The `lae` parser (with `only`, that command's flags alone: `lae_cli.cli.build_parser`)."""
    return build_parser(COMMANDS, description=DESCRIPTION,
                        epilog="`lae COMMAND --help` describes each command.", only=only)


def main(argv: list[str] | None = None, parser_=None) -> int:
    """`lae ARGV`: the exit code. `parser_`: a parser to reuse (`parser(only=...)`; tests that
    run many command lines of one command)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    names = [c.name for c in COMMANDS]
    name = next((a for a in argv if a in names), None)
    prefix = f"lae{' ' + name if name else ''}"
    command = options = None
    background = _Background()
    stop = StopOnSignal()
    try:
        # a Ctrl-C or SIGTERM that a library swallows still stops the run's next unit of work
        with stop, stopping.stop_when(stop.received):
            command, options, config = parse(COMMANDS, argv, parser_ or parser(only=name))
            check_environment()
            output = command.writes(options) if command.writes is not None else None
            if _distributed_follower():
                output = None  # process 0 writes and holds the lock; the others only compute
            if output is not None and "--out" not in argv and _has_default_out(command):
                print(f"{prefix}: writing to {output} (--out chooses another place)",
                      file=sys.stderr)
            with background:
                if output is None:
                    return background.done(_run(command, options, config))
                with OutputLock(output, f"lae {command.name}") as lock:
                    if lock.stale:
                        print(f"{prefix}: note: {output} was being written by {lock.stale}, which "
                              "ended without finishing; its outputs are checked as usual",
                              file=sys.stderr)
                    return background.done(_run(command, options, config))
    except KeyboardInterrupt:
        kept = command.kept(options) if command is not None and command.kept else \
            "nothing of this run was kept"
        print(f"{prefix}: {stop.word()}; {kept}", file=sys.stderr)
        return stop.exit_code()
    except (UsageError, ArtifactError, ConfigError, FileNotFoundError, NotADirectoryError,
            PermissionError) as e:  # bad input: one clear line
        print(f"{prefix}: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # the run could not write its output: one line naming it, exit 1
        where = e.filename if getattr(e, "filename", None) else None
        what = str(e) if isinstance(e, WriteError) or where is None else \
            f"{where}: cannot write ({e.strerror})"
        print(f"{prefix}: {what}", file=sys.stderr)
        return 2 if e.errno == errno.ENAMETOOLONG else 1  # a name no file can have: bad input


def _distributed_follower() -> bool:
    """Whether this is a process other than 0 of a multi-process run (LAE_DISTRIBUTED=1):
    the process group is joined here, before anything else touches JAX's devices."""
    return sharding.maybe_initialize_distributed() and jax.process_index() != 0


class _Background:
    """While a command runs, what its library threads report (Orbax's and TensorStore's
    checkpoint writers, asyncio callbacks: thread tracebacks, absl error logs) is held back.
    After a write error or Ctrl-C it is the same failure, already said in one line, and is
    dropped; after a run that returns normally it is printed in full, since it then reports
    something nothing else did; after a run that fails with a traceback, before that traceback."""

    def __init__(self):
        self.held: list[str] = []
        self._saved = None

    def __enter__(self):
        import logging
        import threading
        import traceback

        def hold(*exc) -> None:
            self.held.append("".join(traceback.format_exception(*exc)))

        def hold_thread(args) -> None:
            if args.exc_type is not SystemExit:
                hold(args.exc_type, args.exc_value, args.exc_traceback)

        class Hold(logging.Handler):
            def emit(handler, record) -> None:  # noqa: N805
                self.held.append(f"{record.levelname}:{record.name}:{record.getMessage()}")

        absl = logging.getLogger("absl")
        self._handler = Hold(level=logging.ERROR)
        self._saved = (sys.excepthook, threading.excepthook, absl.propagate)
        sys.excepthook, threading.excepthook = hold, hold_thread
        absl.addHandler(self._handler)
        absl.propagate = False
        return self

    def done(self, code: int) -> int:
        self.show()
        return code

    def show(self) -> None:
        for text in self.held:
            print(text.rstrip(), file=sys.stderr)
        self.held.clear()

    def __exit__(self, exc_type, exc, tb) -> None:
        import logging
        import threading

        absl = logging.getLogger("absl")
        sys.excepthook, threading.excepthook, absl.propagate = self._saved
        absl.removeHandler(self._handler)
        if exc_type is None or issubclass(exc_type, (KeyboardInterrupt, OSError)):
            self.held.clear()  # the failure is said in one line
        else:
            self.show()


def _has_default_out(command) -> bool:
    return any(f.name == "out" and f.default is not dataclasses.MISSING
               for f in dataclasses.fields(command.options))


def _run(command, options, config) -> int:
    return int((command.run(options) if command.config is None
                else command.run(options, config)) or 0)


def check_environment() -> None:
    """What the environment asks of JAX that lae-jax cannot give is one line, before any work:
    64-bit arrays (JAX_ENABLE_X64: every policy, editor and golden result is float32), or a
    JAX_PLATFORMS this machine does not have."""
    if jax.config.jax_enable_x64:
        raise ConfigError(f"JAX_ENABLE_X64={os.environ.get('JAX_ENABLE_X64', '1')}: lae-jax "
                          "computes in float32 (its policies, editors and golden results are "
                          "float32, bitwise); unset JAX_ENABLE_X64")
    if not os.environ.get("JAX_PLATFORMS"):
        return
    try:
        jax.devices()
    except Exception as e:  # noqa: BLE001 - JAX raises RuntimeError, or asserts, per platform
        why = clip(str(e).splitlines()[0] if str(e).strip() else type(e).__name__)
        raise ConfigError(f"JAX_PLATFORMS={os.environ['JAX_PLATFORMS']}: no such device here "
                          f"({why}); unset it to run on the CPU") from None


def clip(text: str, width: int = 160) -> str:
    """`text` cut to about `width` characters at a word's end, '...' marking the cut."""
    text = " ".join(text.split())
    if len(text) <= width:
        return text
    return text[:width].rsplit(" ", 1)[0].rstrip(",;:(") + " ..."
