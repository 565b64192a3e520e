"""The emergency stop of a session (:class:`EmergencyStop`), an object of its own.

Any fault, Ctrl-C, operator stop or exception ends here: ``ABOR`` first (the controller ramps
down at its abort slew, 50 V/s, and turns the output off), then the fault Event, then ``OUTP?``
is polled until it reads 0. When the controller does not answer (dead or garbled line), the feet
signal is watched instead until the platform is quiet (the controller's own watchdog stops it
when the host falls silent) and the operator is told loudly. Rig time is measured on the
acquisition's newest received sample, or wall time x speed when the stream is gone. Nothing
here may raise: every step is tried, sinks' errors are swallowed (the stop comes first).
Units: s of rig time, m/s².
"""
from __future__ import annotations

import signal
import threading
import time

from protocols.drive import Drive
from protocols.emitter import Emitter
from protocols.options import EngineOptions


class EmergencyStop:
    """Stops the rig of ``drive`` (its exciter, acquisition and rig clock), reporting through
    ``emitter``. ``quiet_m_s2``: feet rms (m/s²) below which the platform counts as stopped
    when the controller cannot confirm it. ``options``: ``speed`` (rig per wall time, for the
    wall-clock fallbacks), ``watchdog_s``, ``stop_timeout_wall_s``."""

    def __init__(self, drive: Drive, emitter: Emitter, options: EngineOptions, quiet_m_s2: float):
        self.drive, self.emitter, self.opt = drive, emitter, options
        self.ex, self.fs = drive.ex, drive.fs
        self.quiet_m_s2 = float(quiet_m_s2)

    def stop(self, cause: str, fault_kind: str) -> None:
        """ABOR at once, then verify OUTP? = 0, recording how long it took (rig time). The
        fault Event carries ``fault_kind``. Never raises."""
        old = None
        if threading.current_thread() is threading.main_thread():
            old = signal.signal(signal.SIGINT, signal.SIG_IGN)      # a 2nd Ctrl-C must not stop this
        try:
            self._abort_and_verify(cause, fault_kind)
        finally:
            self.drive.output_is_on = False
            if old is not None:
                signal.signal(signal.SIGINT, old)

    def _front_or_none(self) -> int | None:
        try:
            return self.drive.front()
        except Exception:  # noqa: BLE001 - the stream may be the fault
            return None

    def _rig_elapsed(self, t_wall0: float, front0: int | None) -> float:
        """Rig time since (t_wall0, front0): from the acquisition's front (samples received)
        when the stream runs, else from the wall clock times the rig's speed (an upper bound)."""
        front1 = self._front_or_none() if front0 is not None else None
        if front1 is not None:
            return (front1 - front0) / self.fs
        return (time.monotonic() - t_wall0) * self.opt.speed

    def _abort_and_verify(self, cause: str, fault_kind: str) -> None:
        t0 = time.monotonic()
        front0 = self._front_or_none()   # no I/O: the acquisition's buffer index
        abort_error = None
        try:
            self.ex.abort()              # first: nothing may delay the stop
        except Exception as exc:  # noqa: BLE001 - keep trying to verify
            abort_error = exc
        self.emitter.event_safe("fault", cause, fault=fault_kind,
                                front_sample=front0 if front0 is not None else -1)
        verified, last_error, stream_ok = False, None, True
        quiet_since, observed = None, None
        # long enough to see the controller's watchdog stop the drive if the line is dead
        budget = max(self.opt.stop_timeout_wall_s, (self.opt.watchdog_s + 1.0) / self.opt.speed + 0.5)
        t1 = time.monotonic()
        while time.monotonic() - t1 < budget:
            try:
                if not self.ex.output_on():
                    verified = True
                    break
            except Exception as exc:  # noqa: BLE001
                last_error = exc
                try:
                    self.ex.abort()
                except Exception:  # noqa: BLE001
                    pass
            if not stream_ok:
                time.sleep(0.002)
                continue
            # the controller does not confirm: watch the platform itself stop (its watchdog
            # turns the drive off once the host falls silent); read up to the rig's 'now'
            target = max(self._front_or_none() or 0, self.drive.samples + 1)
            while stream_ok and self.drive.samples < target and observed is None:
                first = self.drive.samples
                rms = self.drive.tail_block(drive_known_off=False)   # unconfirmed: NaN V
                stream_ok = rms is not None
                if rms is not None and rms < self.quiet_m_s2:
                    quiet_since = first if quiet_since is None else quiet_since
                    if self.drive.samples - quiet_since >= 0.2 * self.fs:
                        ref = front0 if front0 is not None else first
                        observed = max(0.0, (quiet_since - ref) / self.fs)
                else:
                    quiet_since = None
            if observed is not None and last_error is not None:
                break               # the controller does not answer; the platform is quiet
        took = self._rig_elapsed(t0, front0)
        event = self.emitter.event_safe
        if verified:
            event("abort", f"drive off verified (OUTP? = 0) {took:.3f} s rig time after the "
                       f"fault was detected", drive_off_s=took, verified=True,
                       abort_error=str(abort_error or ""))
        else:
            stopper = ("drive-enable line or controller watchdog" if self.ex.enable_line != "none"
                       else "controller watchdog")
            seen = (f"; the feet signal went quiet {observed:.2f} s rig time after the fault "
                    f"({stopper})" if observed is not None else
                    "; the platform was NOT seen to stop")
            event("abort", f"DRIVE OFF NOT VERIFIED: the exciter controller does not answer "
                  f"({last_error or abort_error}){seen}. Press the E-stop and check the rig!",
                  drive_off_s=took, verified=False,
                  observed_off_s=observed if observed is not None else -1.0)
        # a little raw data after the stop, so the recording shows the ramp-down
        if stream_ok:
            t_end = max(self.drive.samples, front0 or 0) + int(0.6 * self.fs)
            while stream_ok and self.drive.samples < t_end and \
                    time.monotonic() - t1 < budget + 1.0:
                stream_ok = self.drive.tail_block(drive_known_off=verified) is not None
