"""Rests and pauses of the sweep engine: the drive off, the heartbeat and the checks kept.

A **rest** (``Step.rest_before_s`` of the plan): ramp out (VOLT 0 at the slew, OUTP OFF,
verified), an Event with the duration, a countdown Event every ``rest_report_s`` of rig time,
then the operator's confirmation when the operator is interactive (polled once a block). A
**pause** (``PauseRequest``, e.g. SIGUSR1) takes effect at the next step boundary: ramp out,
wait until resumed. After either, the next step ramps in from a fresh, low start: a stale drive
is never replayed. Units: s of rig time.
"""
from __future__ import annotations


from protocols.drive import Drive
from protocols.emitter import Emitter
from protocols.interfaces import Phase
from protocols.options import EngineOptions


class Operator:
    """Where the engine asks the operator (rest confirmation). The default continues at once."""

    interactive = False

    def prompt(self, message: str) -> None:
        pass

    def confirmed(self) -> bool:
        return True


class PauseRequest:
    """Pause at the next step boundary until resumed: a plain attribute, no lock, so it is
    safe in a signal handler (see :class:`protocols.drive.StopRequest`) and between threads."""

    def __init__(self) -> None:
        self._set = False

    def request(self) -> None:
        self._set = True

    def resume(self) -> None:
        self._set = False

    def toggle(self) -> None:
        self._set = not self._set

    def is_set(self) -> bool:
        return self._set


class Rests:
    """Rests and pauses on ``drive``, reported through ``emitter``."""

    def __init__(self, drive: Drive, emitter: Emitter, operator: Operator, pause: PauseRequest,
                 options: EngineOptions):
        self.drive, self.emitter, self.operator = drive, emitter, operator
        self.pause, self.opt = pause, options

    def rest(self, duration_s: float) -> None:
        d = self.drive
        d.ramp_out()
        d.target = 0.0
        self.emitter.event("rest", f"rest: {duration_s:g} s, drive off", duration_s=duration_s)
        left = duration_s
        while left > 1e-9:
            chunk = min(left, self.opt.rest_report_s)
            d.run_for(chunk, Phase.IDLE)
            left -= chunk
            if left > 1e-9:
                self.emitter.event("rest", "countdown", remaining_s=left)
        if self.operator.interactive:
            self.operator.prompt("rest over: press Enter to continue")
            self.emitter.event("rest", "rest over: waiting for the operator")
            while not self.operator.confirmed():
                d.run_for(self.opt.block_s, Phase.IDLE)
        self.emitter.event("rest", "rest over, continuing")

    def paused(self) -> None:
        """If a pause was requested: drive off, wait (ticking) until resumed."""
        if not self.pause.is_set():
            return
        d = self.drive
        d.ramp_out()
        d.target = 0.0
        self.emitter.event("pause", "paused at a step boundary: drive off")
        while self.pause.is_set():
            d.run_for(self.opt.block_s, Phase.IDLE)
        self.emitter.event("resume", "resumed: ramping in, re-converging the level")
