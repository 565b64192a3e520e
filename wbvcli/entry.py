"""The ``wbv`` program: the console script and ``python -m wbvcli``.

Its first line holds SIGINT, SIGTERM and SIGUSR1 (:mod:`lab.early_signals`), before anything
heavy is imported; the command then takes them over (``wbv sweep``) or releases them
(:func:`wbvcli.main.main`).
"""
from lab import early_signals

early_signals.hold()

from wbvcli.main import main  # noqa: E402 - after the signals are held, on purpose

__all__ = ["main"]
