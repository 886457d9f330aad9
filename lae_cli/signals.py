"""Ctrl-C (SIGINT) and SIGTERM while `lae` runs a command: the run stops at once, or at the end
of the unit of work it is in, and says in one line what it kept and how to resume.

    stop = StopOnSignal()
    with stop, stopping.stop_when(stop.received):
        ...                      # KeyboardInterrupt, or loops.stopping.Stopped a little later
    stop.exit_code()             # 130 after SIGINT, 143 after SIGTERM

Each signal raises KeyboardInterrupt where the main thread is and is remembered as well: JAX's
compile path catches bare exceptions around calls into XLA, so a KeyboardInterrupt that lands
just after a long compile can be swallowed there, and one that lands in a garbage-collection
callback (JAX registers one) or a `__del__` is swallowed by Python itself, which would print it
as "Exception ignored in ..." with a traceback. The long loops check `received` (every batch of
worlds, training chunk and fitting epoch) and stop there, with what they saved whole; the
swallowed KeyboardInterrupt is not printed (`sys.unraisablehook`), every other unraisable
exception is, as before. Only the command installs these handlers, only while it runs, and only
in the main thread.
"""

from __future__ import annotations

import signal
import sys
import threading

HANDLED = (signal.SIGINT, signal.SIGTERM)
EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}  # 128 + the signal's number
WORDS = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated"}


class StopOnSignal:
    """While entered: SIGINT and SIGTERM raise KeyboardInterrupt and are remembered
    (`received`, `signum`); on exit the previous handlers are back."""

    def __init__(self):
        self.signum: int | None = None
        self._previous: dict[int, object] = {}
        self._previous_hook = None

    def received(self) -> bool:
        """Whether a SIGINT or SIGTERM came while entered (the loops' stop condition)."""
        return self.signum is not None

    def _on_signal(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum
        raise KeyboardInterrupt

    def _on_unraisable(self, unraisable) -> None:
        # Our own KeyboardInterrupt, swallowed where Python cannot raise (a gc callback, a
        # __del__): `received` already says so and the loops stop at their next check.
        if issubclass(unraisable.exc_type, KeyboardInterrupt) and self.signum is not None:
            return
        (self._previous_hook or sys.__unraisablehook__)(unraisable)

    def __enter__(self) -> StopOnSignal:
        self.signum = None
        self._previous = {}
        if threading.current_thread() is threading.main_thread():
            for s in HANDLED:
                self._previous[s] = signal.signal(s, self._on_signal)
            self._previous_hook, sys.unraisablehook = sys.unraisablehook, self._on_unraisable
        return self

    def __exit__(self, *exc) -> None:
        for s, previous in self._previous.items():
            signal.signal(s, previous)
        self._previous = {}
        if self._previous_hook is not None:
            sys.unraisablehook, self._previous_hook = self._previous_hook, None

    def word(self) -> str:
        """'terminated' after SIGTERM, else 'interrupted' (a Ctrl-C, or one Python raised)."""
        return WORDS.get(self.signum, "interrupted")

    def exit_code(self) -> int:
        """143 after SIGTERM, else 130."""
        return EXIT_CODES.get(self.signum, 130)
