"""The `lae` command: the one entry point of lae-jax, on top of every package (envs <- lae_jax <-
loops, export <- experiments <- lae_cli; nothing imports this package).

    lae --help
    lae COMMAND --help

This module stays light so that what goes wrong while the packages load -- a bad environment
variable such as LAE_NUMERICS -- is one line too; the command itself is `lae_cli.app`.
"""

from __future__ import annotations

import sys
import warnings


def _one_line(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"lae: warning: {' '.join(str(message).split())}", file=file or sys.stderr)


def main(argv: list[str] | None = None, parser_=None) -> int:
    """`lae ARGV`'s exit code (`lae_cli.app.main`)."""
    warnings.showwarning = _one_line  # a library warning is one line on stderr
    try:
        from envs import numerics

        numerics.pin()  # before anything compiles: XLA reads its flags when its backend starts
        from lae_cli.compile_cache import enable  # (not `from lae_cli import`: that asks
        # this module's __getattr__ first, which loads lae_cli.app)

        enable()  # a second run reads back what the first compiled
        from lae_cli import app
    except ValueError as e:  # the environment is refused (LAE_NUMERICS, envs.numerics)
        print(f"lae: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C while the packages load
        print("lae: interrupted before it began; nothing was written", file=sys.stderr)
        return 130
    return app.main(argv, parser_)


def entry() -> None:
    """The console script: `main`, then out without the interpreter's teardown after Ctrl-C or
    a write error (XLA's and Orbax's threads can crash or print tracebacks while it runs)."""
    code = main()
    if code in (1, 130, 143):  # a write failed, or interrupted: threads may still be winding down
        import os

        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


def __getattr__(name: str):
    """What `lae_cli.app` holds (COMMANDS, parser, parse, ...), read from there on first use."""
    if name.startswith("__") or name == "app":
        raise AttributeError(f"module 'lae_cli' has no attribute {name!r}")
    import importlib

    app = importlib.import_module("lae_cli.app")
    try:
        return getattr(app, name)
    except AttributeError:
        raise AttributeError(f"module 'lae_cli' has no attribute {name!r}") from None
