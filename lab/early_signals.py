"""Signals that arrive before ``wbv`` has set anything up: held from the first line of the
program (:mod:`wbvcli.entry`), before the imports of the chosen command (several seconds for
``wbv sweep``: scipy, h5py, python-can), and handed to whoever takes them over.

Without this, a SIGTERM or SIGUSR1 in those seconds killed ``wbv`` silently (their default
action) and a Ctrl-C gave a traceback from inside some import. Now:

* ``wbv sweep`` takes them over (:meth:`lab.signals.SweepSignals.install`): a SIGINT/SIGTERM
  held ends the start-up at its first checkpoint with one line (exit 130 / 3, nothing moved,
  no file), a SIGUSR1 held asks for a pause at the first step boundary;
* every other command releases them once its imports are done (:func:`release`): the handlers
  from before come back and each held signal is delivered to them (Ctrl-C: ``wbv: interrupted``,
  exit 130).

What no Python program can cover: the interpreter's own start-up before the first line of
``wbv`` runs (about 40 ms measured on this machine, more under load). A signal there has its
default effect (SIGTERM/SIGUSR1: the process ends without a word; nothing moved and nothing
was written then either).

Only :mod:`signal` is imported here, so holding costs nothing.
"""
from __future__ import annotations

import signal

HELD = (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1)

_pending: list[int] = []
_previous: dict | None = None       # the handlers before hold(), while holding


def _note(signum: int, _frame) -> None:
    _pending.append(signum)


def hold() -> None:
    """From now on SIGINT, SIGTERM and SIGUSR1 are only noted (in the main thread)."""
    global _previous
    if _previous is None:
        try:
            _previous = {s: signal.signal(s, _note) for s in HELD}
        except ValueError:          # not the main thread: nothing to hold
            _previous = None


def holding() -> bool:
    return _previous is not None


def take() -> tuple[list[int], dict | None]:
    """For a successor that has installed its own handlers already: the signals held so far
    (in order of arrival) and the handlers from before :func:`hold` (None if not holding);
    holding ends."""
    global _previous
    previous, _previous = _previous, None
    pending = list(_pending)
    _pending.clear()
    return pending, previous


def release() -> None:
    """Stop holding: restore the handlers from before :func:`hold`, then deliver each held
    signal to them (a Ctrl-C then raises KeyboardInterrupt here)."""
    if _previous is None:
        return
    for sig, handler in _previous.items():
        signal.signal(sig, handler)
    pending, _ = take()
    for sig in pending:
        signal.raise_signal(sig)
