"""The sweep engine: executes a plan (a tuple of ``protocols.plan.Step``) against a rig.

Bluesky's plan/RunEngine split: the plan is data, :class:`SweepEngine` does the work and emits
records (``protocols.records``) to sinks; it knows nothing of HDF5 or consoles.

Time is rig time: the acquisition's sample counter / sample rate. The engine reads blocks
continuously (``EngineOptions.block_s`` of rig time each) from the start of the acquisition to
the end, hands every block to the sinks as a RawBlock and polls the controller (``STAT?``) once
per block; that poll is also the controller watchdog's heartbeat, so it continues during rests,
pauses and waits. Every block passes the safety conditions (``protocols.safety``).

Per step: set the frequency and a drive predicted from the previous steps' drive per m/s²
(the first step: from the loop check's probe), ramp (controller slew = protocol ramp rate),
close the level loop on the feet (fit over whole cycles after the ramp and a short settle;
bounded multiplicative update, ``protocols.level``), settle (``Step.settle_s``), measure
(``Step.measure_min_s``, longer up to ``measure_max_s`` until ``target_uncertainty`` is met),
estimate (``protocols.estimate.estimate_step``), emit StepResult + ExposureSummary. Rests
(``Step.rest_before_s``) and pauses ramp out and turn the output off; resuming ramps in again
from a fresh prediction and re-converges (a stale drive is never replayed).

Any fault (SafetyFault, daq.DaqError), an operator stop, Ctrl-C or any exception ends in
:meth:`SweepEngine._emergency_stop`: ``ABOR`` (ramp down at the controller's abort slew, output
off), then ``OUTP?`` is polled until it reads 0; an Event records the cause and the rig time it
took. Then ExposureSummary and SessionEnded (status ``aborted`` or ``failed``) and the sinks are
closed. Units: SI (m/s² peak, V peak, Hz, s).
"""
from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from daq.errors import DaqError
from protocols import records as R
from protocols.emergency import EmergencyStop, utc_now
from protocols.level import GainMemory, LevelController, fit_amplitude, fit_phasor, whole_cycles
from protocols.safety import (BlockContext, ExposureMeter, LoopCheckResult, OperatorAbort,
                              SafetyFault, check_ceilings,
                              evaluate_loop_check, loop_check_frequency, motion_conditions)


@dataclass(frozen=True)
class EngineOptions:
    """Tuning of the engine. Times are rig time (s) unless named ``_wall_s``."""

    block_s: float = 0.1               # acquisition block = safety/heartbeat period
    watchdog_s: float = 2.0            # controller watchdog (rig time); the heartbeat is per block
    level_settle_cycles: float = 3.0   # wait after a ramp before a level fit: cycles ...
    level_settle_s: float = 0.15       # ... and seconds
    level_fit_cycles: float = 4.0      # level fit window: whole cycles ...
    level_fit_s: float = 0.2           # ... and at least this long
    max_level_updates: int = 6         # more updates than this: the loop failed (fault)
    resettle_max: int = 2              # re-convergences allowed when the level drifts while settling
    converge_fraction: float = 0.6     # the loop converges to this fraction of the tolerance ...
    resettle_fraction: float = 0.85    # ... and re-converges after settling beyond this fraction
    probe_drive_v_peak: float = 0.25   # loop check: drives probe and 2 x probe, V peak
    probe_fit_s: float = 0.5
    ramp_timeout_s: float = 2.0        # a ramp may take this much longer than slew predicts
    ramp_cycles: float = 8.0           # a full-scale drive change takes at least this many cycles
    uncertainty_check_s: float = 0.5   # re-estimate the dwell's uncertainty this often
    stop_timeout_wall_s: float = 2.0   # emergency stop: give up verifying after this wall time
    rest_report_s: float = 10.0        # a countdown Event this often during a rest
    speed: float = 1.0                 # rig time per wall time (sim only), for wall-clock fallbacks


class Operator:
    """Where the engine asks the operator (rest confirmation). The default continues at once."""

    interactive = False

    def prompt(self, message: str) -> None:
        pass

    def confirmed(self) -> bool:
        return True


class SweepEngine(EmergencyStop):
    """Run ``plan[first_step_index:]`` on ``rig`` (a ``daq.Rig``), emitting records to ``sinks``.

    ``protocol``: the ``protocols.spec.Protocol`` (limits, ramp rate, max drive);
    ``predict(f_hz) -> complex``: the predicting model's transmissibility H/F;
    ``started``: the SessionStarted record to emit (``rig_identity`` is filled in here);
    ``exposure_before``: today's earlier exposure of this subject as (A(8) m/s², VDV m/s^1.75).
    ``estimate``: ``protocols.estimate.estimate_step``-like callable (see :meth:`_estimate`).
    """

    def __init__(self, rig: Any, plan: Sequence[Any], sinks: Sequence[Any], *, protocol: Any,
                 predict: Callable[[float], complex], started: R.SessionStarted,
                 options: EngineOptions = EngineOptions(), operator: Operator | None = None,
                 exposure_before: tuple[float, float] = (0.0, 0.0),
                 estimate: Callable[..., Any] | None = None):
        self.rig, self.ex, self.acq = rig, rig.exciter, rig.acquisition
        self.plan, self.sinks, self.protocol = tuple(plan), list(sinks), protocol
        self.predict, self.started, self.opt = predict, started, options
        self.operator = operator or Operator()
        self.first = started.first_step_index
        self.conditions = motion_conditions(protocol.limits)
        self.gains = GainMemory()
        self.fs = float(self.acq.sample_rate_hz)
        self.n_block = max(1, int(round(options.block_s * self.fs)))
        self.exposure = ExposureMeter(self.fs, *exposure_before)
        if estimate is None:
            from protocols.estimate import estimate_step as estimate
        self._estimate_fn = estimate
        self.samples = 0                  # samples read so far (rig clock)
        self.phase, self.freq, self.drive, self.target = "idle", 0.0, 0.0, 0.0
        self.output_is_on = False
        self.results: list[R.StepResult] = []
        self.status, self.reason, self.interrupted = "running", "", False
        self.fault_kind = ""
        self._pause = threading.Event()
        self._stop = threading.Event()
        self.noise_m_s2_peak = 0.0        # feet fit amplitude with the drive off (loop check)
        self.startup_warnings: list[str] = []     # emitted as Events right after SessionStarted

    # ------------------------------------------------------------------ public API
    def request_pause(self) -> None:
        """Pause at the next step boundary (drive off, heartbeat kept) until :meth:`resume`."""
        self._pause.set()

    def resume(self) -> None:
        self._pause.clear()

    def toggle_pause(self) -> None:
        (self.resume if self._pause.is_set() else self.request_pause)()

    def request_stop(self, why: str = "operator stop") -> None:
        """Abort as soon as possible (next block): ramp down, drive off."""
        self._stop_reason = why
        self._stop.set()

    def interrupt(self) -> None:
        """Ctrl-C, safe to call from a signal handler: abort at the next block (status aborted,
        ``interrupted`` True). A handler setting a flag is more reliable than KeyboardInterrupt,
        which Python may raise (and lose) inside a finaliser."""
        self._interrupt_requested = True
        self.request_stop("interrupted (Ctrl-C)")

    @property
    def rig_time_s(self) -> float:
        return self.samples / self.fs

    def run(self) -> R.SessionEnded:
        """Execute the plan; always ends with the drive off, SessionEnded emitted, sinks closed.
        Re-raises nothing but exceptions that are bugs (after the safe stop)."""
        bug: BaseException | None = None
        try:
            self._prepare()
            self._loop_check()
            for step in self.plan[self.first:]:
                self._between_steps(step)
                self._run_step(step)
            self._ramp_out()
            self.status, self.reason = "completed", f"{len(self.results)} steps completed"
        except KeyboardInterrupt:
            self.status, self.reason, self.interrupted = "aborted", "interrupted (Ctrl-C)", True
            self.fault_kind = "interrupt"
        except (SafetyFault, DaqError, OperatorAbort) as exc:
            self.status, self.reason = "aborted", f"{type(exc).__name__}: {exc}"
            self.fault_kind = getattr(exc, "kind", type(exc).__name__)
            if getattr(self, "_interrupt_requested", False):
                self.reason, self.interrupted, self.fault_kind = "interrupted (Ctrl-C)", True, "interrupt"
        except BaseException as exc:  # noqa: BLE001 - a bug: stop safely, then re-raise
            self.status, self.reason, bug = "failed", f"{type(exc).__name__}: {exc}", exc
            self.fault_kind = "exception"
        finally:
            if self.status != "completed":
                self._emergency_stop(self.reason)
            ended = self._finish()
        if bug is not None:
            raise bug
        return ended

    # ------------------------------------------------------------------ records
    def _emit(self, record: Any) -> None:
        for s in self.sinks:
            s.handle(record)

    def event(self, kind: str, message: str, **data: Any) -> None:
        self._emit(R.Event(self.rig_time_s, kind, message, utc_now(), dict(data)))

    # ------------------------------------------------------------------ blocks and heartbeat
    def _tick(self) -> tuple[Any, Any]:
        """Read one block, poll the controller (heartbeat), check safety, emit. Returns
        (block, status)."""
        if self._stop.is_set():
            raise OperatorAbort(getattr(self, "_stop_reason", "operator stop"))
        blk = self.acq.read_block(self.n_block, timeout_s=max(1.0, 4 * self.opt.block_s / self.opt.speed))
        self.samples = blk.first_sample + len(blk.feet_m_s2)
        # recorded first: a block that shows a fault is part of the recording
        self._emit(R.RawBlock(blk.first_sample, self.fs, np.asarray(blk.feet_m_s2, float),
                              np.asarray(blk.head_m_s2, float),
                              self.drive if self.output_is_on else 0.0,
                              self.freq if self.output_is_on else 0.0, int(blk.lost_samples)))
        self.exposure.add(blk.feet_m_s2, motion=self.output_is_on and self.drive > 0)
        st = self.ex.check()             # STAT?: trips raise DeviceFault; also the heartbeat
        if getattr(blk, "clipping", False):
            raise SafetyFault("a sensor reports clipping (samples at the sensor's range)", "clipping")
        ctx = BlockContext(blk.feet_m_s2, blk.head_m_s2, self.fs, blk.first_sample, self.freq,
                           self.drive, self.target, self.phase, st, int(blk.lost_samples))
        for c in self.conditions:
            c.check(ctx)
        return blk, st

    def _run_for(self, seconds: float, phase: str, *, collect: bool = False,
                 until: Callable[[Any], bool] | None = None, max_s: float | None = None):
        """Tick for ``seconds`` of rig time (or, with ``until``, until it returns True for a
        status, failing after ``max_s``). With ``collect``: (feet, head, first_sample)."""
        self._set_phase(phase)
        start = self.samples
        feet: list[np.ndarray] = []
        head: list[np.ndarray] = []
        first = None
        while True:
            blk, st = self._tick()
            if collect:
                first = blk.first_sample if first is None else first
                feet.append(blk.feet_m_s2)
                head.append(blk.head_m_s2)
            elapsed = (self.samples - start) / self.fs
            if until is not None:
                if until(st):
                    break
                if elapsed > (max_s if max_s is not None else seconds):
                    raise SafetyFault(f"timed out after {elapsed:.2f} s waiting in phase {phase}",
                                      "timeout")
            elif elapsed >= seconds - 0.5 / self.fs:
                break
        if collect:
            return np.concatenate(feet), np.concatenate(head), first
        return None

    def _set_phase(self, phase: str) -> None:
        if phase != self.phase:
            for c in self.conditions:
                c.reset()
        self.phase = phase

    def _front(self) -> int:
        """Sample index the acquisition has received up to (the rig's 'now'); the blocks being
        read may lag it (transport buffering, a busy host)."""
        newest = getattr(self.acq, "newest_sample", None)
        return int(newest()) + 1 if newest is not None else self.samples

    def _catch_up(self) -> None:
        """Read (and check, and record) the backlog up to the rig's 'now', so that the next
        samples read were acquired after the command just sent."""
        target = self._front()
        while self.samples < target:
            self._tick()

    # ------------------------------------------------------------------ drive
    def _set_drive(self, v: float, phase: str = "ramp") -> None:
        """Set the target drive and wait (heartbeat kept) until the controller's ramp ends."""
        v = float(v)
        slew = self._slew_for(v)
        ramp_s = abs(v - self.drive) / slew
        self._set_phase(phase)
        self.ex.set_amplitude(v)
        self.drive = v
        self._run_for(0.0, phase, until=lambda st: not st.ramping,
                      max_s=ramp_s + self.opt.ramp_timeout_s)
        self._catch_up()

    def _slew_for(self, v: float) -> float:
        """Slew for a change to ``v`` (V/s): the protocol's ramp rate, but a full-scale change
        takes at least ``ramp_cycles`` cycles of the frequency (a change by a fraction x of
        the drive, x * ramp_cycles). A change faster than that rings the rig's and the body's
        lightly damped modes near the drive frequency: on the simulated rig a probe-to-target
        step at 2 Hz in 0.8 s overshot the level by 35 %. Sent only when it changes."""
        slew = self.protocol.ramp_rate_v_per_s
        if self.freq > 0:
            slew = min(slew, max(v, self.drive) * self.freq / self.opt.ramp_cycles)
        slew = max(slew, 0.01)
        if abs(slew - getattr(self, "_slew", -1.0)) > 1e-6 * slew:
            self.ex.set_slew(slew)
            self._slew = slew
        return slew

    def _output_on(self, frequency_hz: float, v: float) -> None:
        self.ex.set_frequency(frequency_hz)
        self.freq = frequency_hz
        self.ex.set_amplitude(0.0)
        self.drive = 0.0
        self.ex.output(True)
        self.output_is_on = True
        self.event("drive", f"output on at {frequency_hz:g} Hz", frequency_hz=frequency_hz)
        self._set_drive(v)

    def _move_to(self, frequency_hz: float, v: float) -> None:
        """Go to a new frequency and drive without ever exceeding the predicted level: lower the
        drive before a frequency change, raise it after."""
        self._set_phase("ramp")
        if not self.output_is_on:
            self._output_on(frequency_hz, v)
            return
        if v < self.drive:
            self._set_drive(v)
        self.ex.set_frequency(frequency_hz)
        self.freq = frequency_hz
        self._catch_up()
        if v > self.drive:
            self._set_drive(v)

    def _ramp_out(self) -> None:
        """Ramp the drive to 0 at the slew rate, output off, verify."""
        if not self.output_is_on:
            return
        self._set_drive(0.0)
        self.ex.output(False)
        self.output_is_on = False
        self._run_for(0.0, "idle", until=lambda st: not st.output_on, max_s=1.0)
        if self.ex.output_on():
            raise SafetyFault("output still on after OUTP OFF", "output_on")
        self.event("drive", "drive off (ramped out)")

    def _level_fit(self) -> float:
        """Feet amplitude (m/s² peak) after a short settle, over whole cycles."""
        f = self.freq
        self._run_for(max(self.opt.level_settle_cycles / f, self.opt.level_settle_s), "level")
        n = max(self.opt.level_fit_cycles / f, self.opt.level_fit_s)
        feet, head, _first = self._run_for(n, "level", collect=True)
        a = fit_amplitude(feet, self.fs, f)
        self._last_feet_fit = a
        self._last_head_fit = fit_amplitude(head, self.fs, f)
        return a

    def _check_predicted(self, v: float) -> None:
        """Before raising the drive to ``v``: the feet and head it will give (the last fit
        scaled by v / drive, linear) must stay within the platform and head limits, so a limit
        is refused before it is reached rather than tripped after."""
        if self.drive <= 0 or v <= self.drive:
            return
        k = v / self.drive
        lim = self.protocol.limits
        feet = getattr(self, "_last_feet_fit", 0.0) * k
        head = getattr(self, "_last_head_fit", 0.0) * k
        if head > lim.head_m_s2_peak:
            raise SafetyFault(f"head acceleration would reach {head:.3g} m/s² peak at "
                              f"{self.freq:g} Hz (limit {lim.head_m_s2_peak:g}): not raising the "
                              f"drive", "head_limit")
        if feet > lim.platform_m_s2_peak:
            raise SafetyFault(f"platform (feet) acceleration would reach {feet:.3g} m/s² peak at "
                              f"{self.freq:g} Hz (limit {lim.platform_m_s2_peak:g}): not raising "
                              f"the drive", "feet_limit")

    def _converge(self, ctl: LevelController, max_updates: int,
                  first_max_ratio: float | None = None) -> tuple[int, float]:
        """Level loop: returns (updates made, last measured feet m/s² peak)."""
        updates = 0
        a = self._level_fit()
        while not ctl.within(a):
            if updates >= max_updates:
                raise SafetyFault(f"level did not converge at {self.freq:g} Hz after {updates} "
                                  f"updates (feet {a:.3g} m/s² peak, target "
                                  f"{ctl.target_m_s2_peak:.3g})", "level_loop")
            trusted = a > max(0.01 * ctl.target_m_s2_peak, 5.0 * self.noise_m_s2_peak)
            v = ctl.update(self.drive, a, first_max_ratio if updates == 0 and trusted else None)
            if v > ctl.max_drive_v_peak * (1 + 1e-9):
                raise SafetyFault(f"drive saturation: {v:.2f} V peak would be needed at "
                                  f"{self.freq:g} Hz (max drive {ctl.max_drive_v_peak:g} V)",
                                  "drive_max")
            self._check_predicted(v)
            updates += 1
            self._set_drive(v, "level")
            a = self._level_fit()
        return updates, a

    # ------------------------------------------------------------------ phases
    def _prepare(self) -> None:
        from protocols.spec import CEILINGS
        check_ceilings(self.plan[self.first:], self.protocol, CEILINGS)   # defence in depth
        ex = self.ex
        identity = ex.identify()
        self.started = dataclasses.replace(self.started, rig_identity=identity)
        self._emit(self.started)
        for text in self.startup_warnings:
            self.event("warning", text)
        ex.abort()                       # whatever a previous session left: drive off
        ex.reset()
        ex.clear()
        stale = ex.errors()
        if stale:
            self.event("warning", f"controller error queue had {len(stale)} entries (cleared)")
        ex.set_watchdog(self.opt.watchdog_s)
        ex.set_limit(self.max_drive)
        ex.set_slew(self.protocol.ramp_rate_v_per_s)
        self._slew = self.protocol.ramp_rate_v_per_s
        st = ex.check()
        if st.output_on:
            raise SafetyFault("exciter output on after reset", "output_on")
        self.acq.start()
        self.samples = 0
        self.event("start", f"rig {identity}; watchdog {self.opt.watchdog_s:g} s; drive limit "
                   f"{self.max_drive:g} V peak", identity=identity)

    @property
    def max_drive(self) -> float:
        limits = getattr(getattr(self.rig, "config", None), "limits", None)
        lim = getattr(limits, "max_drive_v_peak", None)
        return min(self.protocol.max_drive_v_peak, float(lim) if lim else math.inf)

    def _loop_check(self) -> None:
        """Small drive at one frequency: noise, then two drives; see safety.evaluate_loop_check."""
        freqs = [s.frequency_hz for s in self.plan[self.first:]]
        f = loop_check_frequency(freqs, self.predict)
        fit_s = max(self.opt.probe_fit_s, 5.0 / f)
        self.freq = f
        feet, _h, _ = self._run_for(fit_s, "idle", collect=True)
        noise = fit_amplitude(feet, self.fs, f)
        self.noise_m_s2_peak = noise
        p1 = min(self.opt.probe_drive_v_peak, 0.1 * self.max_drive)
        amps = []
        for v in (p1, 2 * p1):
            if self.output_is_on:
                self._set_drive(v, "ramp")
            else:
                self._output_on(f, v)
            self._run_for(max(self.opt.level_settle_cycles / f, self.opt.level_settle_s), "ramp")
            fe, he, first = self._run_for(fit_s, "ramp", collect=True)
            n = whole_cycles(len(fe), self.fs, f)
            pf = fit_phasor(fe[-n:], self.fs, f, first + len(fe) - n)
            ph = fit_phasor(he[-n:], self.fs, f, first + len(fe) - n)
            amps.append((pf, ph))
            self._check_probe_level(abs(pf))
        (f1, h1), (f2, h2) = amps
        res = LoopCheckResult(f, (p1, 2 * p1), (abs(f1), abs(f2)), (abs(h1), abs(h2)),
                              2 * p1 / max(abs(f2), 1e-12), (abs(f2) / max(abs(f1), 1e-12)) / 2.0,
                              h2 / f2 if abs(f2) > 0 else complex(math.nan), complex(self.predict(f)),
                              noise)
        evaluate_loop_check(res)
        self.gains.remember(f, 2 * p1, abs(f2))
        self.event("loop_check", f"loop check passed at {f:g} Hz: {abs(f2):.3g} m/s² peak at "
                   f"{2 * p1:g} V, head/feet {abs(res.transmissibility):.2f} (predicted "
                   f"{abs(res.predicted_transmissibility):.2f})", **res.to_dict())

    def _check_probe_level(self, a: float) -> None:
        target = self.plan[self.first].level_m_s2_peak
        if a > 0.75 * target:
            raise SafetyFault(f"loop check: the probe drive already gives {a:.3g} m/s² peak "
                              f"(target {target:.3g}): the rig's gain is implausibly high", "loop_check")

    def _between_steps(self, step: Any) -> None:
        if step.rest_before_s > 0 and step.index != self.first:
            self._rest(step.rest_before_s)
        if self._pause.is_set():
            self._paused()

    def _rest(self, duration_s: float) -> None:
        self._ramp_out()
        self.target = 0.0
        self.event("rest", f"rest: {duration_s:g} s, drive off", duration_s=duration_s)
        left = duration_s
        while left > 1e-9:
            chunk = min(left, self.opt.rest_report_s)
            self._run_for(chunk, "idle")
            left -= chunk
            if left > 1e-9:
                self.event("rest", "countdown", remaining_s=left)
        if self.operator.interactive:
            self.operator.prompt("rest over: press Enter to continue")
            self.event("rest", "rest over: waiting for the operator")
            while not self.operator.confirmed():
                self._run_for(self.opt.block_s, "idle")
        self.event("rest", "rest over, continuing")

    def _paused(self) -> None:
        self._ramp_out()
        self.target = 0.0
        self.event("pause", "paused at a step boundary: drive off")
        while self._pause.is_set():
            self._run_for(self.opt.block_s, "idle")
        self.event("resume", "resumed: ramping in, re-converging the level")

    def _run_step(self, step: Any) -> None:
        f, target = step.frequency_hz, step.level_m_s2_peak
        # converge to 0.6 x the tolerance, so that slow drift while settling (the body's lightly
        # damped modes load the platform, postural sway) stays inside it; re-converge beyond
        # 0.85 x the tolerance
        ctl = LevelController(target, self.opt.converge_fraction * step.tolerance, self.max_drive)
        drift = LevelController(target, self.opt.resettle_fraction * step.tolerance, self.max_drive)
        frac = self.gains.probe_fraction(f)
        v = min(target * self.gains.predict_low(f) * frac, self.max_drive)
        self.target = target
        self.event("step", f"step {step.index + 1}/{len(self.plan)}: {f:g} Hz", index=step.index,
                   frequency_hz=f)
        self._move_to(f, v)
        # the first update from the probe may go up to x20: it rests on a measurement at this
        # frequency (unless the probe's level is below 1 % of the target or 5x the noise
        # measured in the loop check: then the drive only doubles)
        updates, a = self._converge(ctl, self.opt.max_level_updates, first_max_ratio=20.0)
        for _ in range(self.opt.resettle_max + 1):
            feet, _h, _ = self._run_for(step.settle_s, "settle", collect=True)
            a = fit_amplitude(feet, self.fs, f) if len(feet) >= self.fs / f else a
            if drift.within(a):
                break
            self.event("level", f"level drifted to {ctl.error(a):+.1%} while settling: re-converging")
            extra, a = self._converge(ctl, self.opt.max_level_updates)
            updates += extra
        settle_s = step.settle_s
        self.gains.remember(f, self.drive, a)
        est, feet, head, first, measure_s = self._measure(step)
        self._step_result(step, est, updates, settle_s, measure_s, first, len(feet))

    def _measure(self, step: Any):
        f = step.frequency_hz
        feet, head, first = self._run_for(step.measure_min_s, "measure", collect=True)
        est = self._estimate(feet, head, f, first)
        while step.target_uncertainty is not None and \
                est.u_transmissibility > step.target_uncertainty * est.transmissibility and \
                len(feet) / self.fs < step.measure_max_s - 1e-9:
            more = min(self.opt.uncertainty_check_s, step.measure_max_s - len(feet) / self.fs)
            more = max(more, 1.0 / f)
            fe, he, _ = self._run_for(more, "measure", collect=True)
            feet, head = np.concatenate((feet, fe)), np.concatenate((head, he))
            est = self._estimate(feet, head, f, first)
        return est, feet, head, first, len(feet) / self.fs

    def _estimate(self, feet, head, f, first):
        """Whole cycles of the window through ``estimate_step``."""
        n = whole_cycles(len(feet), self.fs, f)
        return self._estimate_fn(feet[:n], head[:n], self.fs, f, first_sample=first)

    def _step_result(self, step, est, updates, settle_s, measure_s, first, n) -> None:
        t = complex(self.predict(step.frequency_hz))
        err = est.feet_m_s2_peak / step.level_m_s2_peak - 1.0
        res = R.StepResult(
            index=step.index, frequency_hz=step.frequency_hz, target_m_s2_peak=step.level_m_s2_peak,
            feet_m_s2_peak=est.feet_m_s2_peak, head_m_s2_peak=est.head_m_s2_peak,
            transmissibility=est.transmissibility, phase_deg=est.phase_deg,
            u_transmissibility=est.u_transmissibility, u_phase_deg=est.u_phase_deg,
            predicted_transmissibility=abs(t), predicted_phase_deg=math.degrees(np.angle(t)),
            drive_v_peak=self.drive, level_updates=updates, level_error_fraction=err,
            settle_s=settle_s, measure_s=measure_s, snr_db=est.snr_db,
            snr_feet_db=est.snr_feet_db, thd_feet=est.thd_feet, thd_head=est.thd_head,
            first_sample=first, last_sample=first + n - 1, rig_time_s=self.rig_time_s,
            exposure_s=self.exposure.motion_s)
        self.results.append(res)
        if abs(err) > step.tolerance:
            self.event("warning", f"step {step.index}: feet level {err:+.1%} off the target over "
                       "the measurement window (beyond the tolerance)")
        self._emit(res)
        self._emit(self.exposure.summary())

    # ------------------------------------------------------------------ ending
    def _finish(self) -> R.SessionEnded:
        try:
            self.acq.stop()
        except Exception:  # noqa: BLE001 - the stream may be the fault
            pass
        summary = self.exposure.summary()
        ended = R.SessionEnded(self.status, self.reason, self.rig_time_s, utc_now(),
                               len(self.results), summary)
        for rec in (summary, ended):
            self._emit_safe(rec)
        for s in self.sinks:
            try:
                s.close()
            except Exception:  # noqa: BLE001 - close every sink
                pass
        return ended
