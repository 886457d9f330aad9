"""When a long loop ends early: a stop condition its caller passes in, checked after every unit
of work (a batch of worlds, a training chunk, a fitting epoch).

    run_seeds(program, args, seeds, batch=512, should_stop=event.is_set)
    with stop_when(event.is_set):       # or once around a whole call, for every loop inside it
        pipeline.run(cfg, out)

Left out, a loop's `should_stop` is the one the caller set with `stop_when` around it, and
else never. When it holds, the loop raises `Stopped` with what it saved whole. The library
installs no signal handler: the `lae` command turns SIGINT and SIGTERM into a stop condition.
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Callable, Iterator


class Stopped(KeyboardInterrupt):
    """The caller's stop condition held: the loop ended after a whole unit of work. A
    KeyboardInterrupt, so that code between the loop and its caller that catches `Exception`
    (a figure that must not lose a finished run) lets it through, as it does a Ctrl-C."""


def never() -> bool:
    return False


_CONDITION: contextvars.ContextVar[Callable[[], bool]] = contextvars.ContextVar(
    "should_stop", default=never)


@contextlib.contextmanager
def stop_when(should_stop: Callable[[], bool]) -> Iterator[None]:
    """Within this block (this thread, this context), `should_stop` is every loop's default."""
    token = _CONDITION.set(should_stop)
    try:
        yield
    finally:
        _CONDITION.reset(token)


def check(should_stop: Callable[[], bool] | None = None) -> None:
    """Raise `Stopped` if `should_stop` (default: the one `stop_when` set, else never) holds."""
    if (should_stop or _CONDITION.get())():
        raise Stopped
