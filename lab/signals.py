"""Signals of one ``wbv sweep``, from the start of :func:`lab.session.run_sweep` to its end.

While the engine runs: SIGUSR1 toggles pause/resume at the next step boundary; SIGINT (Ctrl-C)
and SIGTERM stop the sweep safely at the next block (ramp-down, drive off, recording closed).

During start-up (reading the inputs, starting the simulated rig, opening the rig; nothing moves
and no recording exists yet): SIGINT and SIGTERM are noted and the start-up stops at its next
checkpoint (:meth:`SweepSignals.check`, and at the latest when the engine is attached) with
:class:`StartupStopped`: one line, exit 130 (Ctrl-C) or 3 (SIGTERM), nothing moved, no file.
SIGUSR1 during start-up requests a pause at the first step boundary (a second one cancels it).
Signals that came even earlier, during the program's imports, were held since its first line
(:mod:`lab.early_signals`) and are taken over by :meth:`SweepSignals.install` in the same way.

Once a stop is under way (start-up stopped, or the engine has ended) a further SIGINT/SIGTERM
prints one line and is otherwise ignored, so that closing the rig (python-can's bus shutdown,
the controller's final ABOR) is never cut short.
"""
from __future__ import annotations

import signal
import sys
from typing import Any, TextIO

from lab import early_signals
from lab.options import EXIT_ABORTED, EXIT_INTERRUPTED

_SIGNALS = (signal.SIGUSR1, signal.SIGINT, signal.SIGTERM)


class StartupStopped(Exception):
    """SIGINT/SIGTERM arrived during start-up; ``status`` is the exit status."""

    def __init__(self, message: str, status: int):
        super().__init__(message)
        self.status = status


class SweepSignals:
    """The handlers of one sweep session; :meth:`install` at the start, :meth:`restore` at the
    end (both do nothing outside the main thread). ``err``: where the one-line notes go."""

    def __init__(self, err: TextIO | None = None):
        self.err = err or sys.stderr
        self.engine: Any = None
        self.stop_signal: int | None = None      # SIGINT/SIGTERM seen during start-up
        self.pause_requested = False             # SIGUSR1 seen during start-up (toggles)
        self.closing = False                     # the engine has ended: the rig is closing
        self._old: dict | None = None
        self._told_closing = False

    def install(self) -> "SweepSignals":
        """Install the handlers; signals held since the program's first line
        (:mod:`lab.early_signals`) are taken over, in their order, as if they came now."""
        try:
            self._old = {s: signal.signal(s, self._on_signal) for s in _SIGNALS}
        except ValueError:                       # not in the main thread
            self._old = None
            return self
        held, before = early_signals.take()
        if before is not None:                   # restore() gives back what was there first
            self._old = {s: before.get(s, h) for s, h in self._old.items()}
        for signum in held:
            self._on_signal(signum, None)
        return self

    def restore(self) -> None:
        for sig, handler in (self._old or {}).items():
            signal.signal(sig, handler)
        self._old = None

    # -- the phases ---------------------------------------------------------------------------
    def check(self) -> None:
        """A start-up checkpoint: raise :class:`StartupStopped` if a stop was signalled."""
        if self.stop_signal is not None:
            if self.stop_signal == signal.SIGINT:
                raise StartupStopped("interrupted (Ctrl-C) during start-up: nothing moved, "
                                     "no recording", EXIT_INTERRUPTED)
            raise StartupStopped("terminated (SIGTERM) during start-up: nothing moved, "
                                 "no recording", EXIT_ABORTED)

    def attach(self, engine: Any) -> None:
        """From now on signals go to ``engine``; a stop signalled before raises here (before
        the engine runs, so before any recording exists); a pause requested is passed on."""
        self.engine = engine
        self.check()
        if self.pause_requested:
            engine.request_pause()
            self._note("pause requested during start-up (SIGUSR1): the sweep pauses at the "
                       "first step boundary (SIGUSR1 again resumes)")

    def detach(self) -> None:
        """The engine has ended (drive off): from now on stops are ignored with a note."""
        self.engine = None
        self.closing = True

    # -- the handler --------------------------------------------------------------------------
    def _on_signal(self, signum: int, _frame: Any) -> None:
        engine = self.engine
        if engine is not None:
            if signum == signal.SIGUSR1:
                engine.toggle_pause()
            elif signum == signal.SIGINT:
                engine.interrupt()
            else:
                engine.request_stop("terminated (SIGTERM)")
            return
        if signum == signal.SIGUSR1:
            if not self.closing and self.stop_signal is None:
                self.pause_requested = not self.pause_requested
            return
        if self.closing or self.stop_signal is not None:
            if not self._told_closing:
                self._told_closing = True
                self._note("stopping: the sweep has ended, closing the rig - please wait"
                           if self.closing else "stopping the start-up, please wait")
            return
        self.stop_signal = signum

    def _note(self, text: str) -> None:
        try:
            print(f"wbv: {text}", file=self.err, flush=True)
        except Exception:  # noqa: BLE001 - a closed stderr must not break a stop
            pass
