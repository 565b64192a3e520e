"""The sweep engine: executes a plan (a tuple of ``protocols.plan.Step``) against a rig.

Bluesky's plan/RunEngine split: the plan is data, :class:`SweepEngine` does the work and emits
records (``protocols.records``) to sinks; it knows nothing of HDF5 or consoles. It is composed
of small parts, each in its own module:

- ``protocols.interfaces``: what the engine needs of a rig (``EngineRig``: exciter,
  acquisition, the rig's drive limit) as ``typing.Protocol`` classes, and the ``Phase`` enum;
- ``protocols.drive.Drive``: the block loop in rig time (record, meter, heartbeat, safety
  conditions per block) and the drive commands (ramps, frequency moves, ramp-out);
- ``protocols.level.LevelLoop``: level control of the feet;
- ``protocols.stepper.StepRunner``: the loop check and one step (move, converge, settle,
  measure, estimate, StepResult + ExposureSummary);
- ``protocols.rests.Rests``: rests and pauses (drive off, heartbeat kept);
- ``protocols.emergency.EmergencyStop``: ABOR, verification, what the recording shows of it;
- ``protocols.exposure.ExposureMeter``: the session's dose from the feet signal.

Time is rig time: the acquisition's sample counter / sample rate. Any fault (SafetyFault,
daq.DaqError, a recording that cannot be written: ``records.RecordingFault``), an operator stop, Ctrl-C or any exception ends in the emergency stop; then an
ExposureSummary and SessionEnded (status ``aborted`` or ``failed``) and the sinks are closed.
Units: SI (m/s² peak, V peak, Hz, s).
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Sequence

from daq.errors import DaqError
from protocols import records as R
from protocols.bounds import MotionBound
from protocols.drive import Drive, StopRequest
from protocols.emergency import EmergencyStop
from protocols.emitter import Emitter, utc_now
from protocols.estimate import estimate_step
from protocols.exposure import ExposureMeter
from protocols.interfaces import EnginePlatform, EngineRig, Phase
from protocols.level import LevelLoop
from protocols.loop_check import loop_check_allowance_s
from protocols.options import EngineOptions
from protocols.plan import Step
from protocols.platform_gain import PlatformPrior
from protocols.rests import Operator, PauseRequest, Rests
from protocols.safety import (DailyDose, OperatorAbort, SafetyFault, UnreachableStep,
                              check_ceilings, motion_conditions)
from protocols.spec import CEILINGS, Protocol
from protocols.stepper import Estimator, StepRunner

__all__ = ["EngineOptions", "Operator", "SweepEngine", "utc_now"]


def platform_prior(cal: EnginePlatform | None) -> PlatformPrior | None:
    """The rig's empty-platform calibration (``[platform]`` of the rig file) as the prior of
    the drive prediction (``protocols.platform_gain``); None without one."""
    if cal is None:
        return None
    return PlatformPrior(cal.moving_mass_kg, cal.stiffness_N_per_m, cal.damping_N_s_per_m,
                         cal.force_per_volt_N, cal.relative_uncertainty)


def session_options(speed: float, rig_clock_held: bool) -> EngineOptions:
    """The engine's options for a session at ``speed`` (rig time per wall time, simulated rigs
    only; at most 1000 for the wall-clock fallbacks) on a rig whose clock waits for the host
    (``rig_clock_held``: the simulated rig's clock service, ``daq.timing.SimulatedRigTime``)
    or not (hardware). On the rig's clock the watchdog is what the rig file says (2 s), and a
    wait for the predictor's background fit costs no rig time (the rig holds where the host
    stopped reading), so the engine waits for it to finish (up to 30 s wall) rather than the
    0.3 s that hardware can spare: at ``--speed max`` a step's measurement takes ~50 ms of
    wall time, less than a fit on a busy host, and a prediction from an older fit (or, before
    the first, from nothing) made the same sweep's figures depend on the host's load
    (in-50th-male, one seed: 1.204 and 1.26 motion / (settle + measure)). Without it, the
    heartbeat's wall-clock jitter is scaled by the speed."""
    wall_speed = min(speed, 1000.0)
    if rig_clock_held:
        return EngineOptions(speed=wall_speed, watchdog_s=2.0, fit_wait_wall_s=30.0)
    return EngineOptions(speed=wall_speed, watchdog_s=max(2.0, 0.5 * wall_speed))


def model_predictions(model: Any) -> dict[str, Any]:
    """What the engine takes of the predicting model (``model.BodyModel``), as keyword arguments
    of :class:`SweepEngine`: ``predict`` (head/feet transmissibility), ``loading`` (apparent mass
    at the feet, kg) and ``modes`` (poles and residues of head and feet force), so the session
    and the tests' harness compose it alike."""
    return {"predict": lambda f: complex(model.transmissibility(f, to="H")),
            "loading": model.apparent_mass_kg, "modes": model.modes(("H", "force"))}


class SweepEngine:
    """Run ``plan[started.first_step_index:]`` on ``rig``, emitting records to ``sinks``.

    ``protocol``: the ``protocols.spec.Protocol`` (limits, ramp rate, max drive);
    ``predict(f_hz) -> complex``: the predicting model's transmissibility H/F;
    ``loading(f_hz) -> complex``: its apparent mass at the feet, kg (how the subject loads the
    platform; the level control predicts each step's drive with it, and with the rig's
    empty-platform calibration, ``rig.config.platform``, where the rig file gives one);
    ``modes``: its modes (``BodyModel.modes(("H", "force"))``), with which the level control
    fits the subject's own modes to the measured head/feet transmissibilities and predicts the
    drive from those (``platform_gain.PlatformGain``);
    ``started``: the SessionStarted record to emit (``rig_identity`` is filled in here);
    ``exposure_before``: today's earlier exposure of this subject as (A(8) m/s², VDV m/s^1.75)
    (``protocols.exposure.combine_today``); ``estimate``: the step estimator
    (default ``protocols.estimate.estimate_step``).
    """

    def __init__(self, rig: EngineRig, plan: Sequence[Step], sinks: Sequence[R.Sink], *,
                 protocol: Protocol, predict: Callable[[float], complex],
                 started: R.SessionStarted, options: EngineOptions = EngineOptions(),
                 operator: Operator | None = None,
                 exposure_before: tuple[float, float] = (0.0, 0.0),
                 estimate: Estimator = estimate_step,
                 loading: Callable[[float], complex] | None = None, modes: Any = None):
        self.rig, self.ex, self.acq = rig, rig.exciter, rig.acquisition
        self.plan, self.protocol = tuple(plan), protocol
        self.started, self.opt = started, options
        self.first = started.first_step_index
        self.max_drive = min(protocol.max_drive_v_peak, rig.config.limits.max_drive_v_peak)
        self.exposure = ExposureMeter(self.acq.sample_rate_hz, *exposure_before,
                                      limits=protocol.exposure)
        self.stop_request = StopRequest()
        self.pause = PauseRequest()
        self.emitter = Emitter(sinks, lambda: self.drive.rig_time_s)
        self.bound = MotionBound(self.plan[self.first:],
                                 loop_check_allowance_s(self.plan, self.first, predict, options),
                                 self.exposure, protocol.limits, options.watchdog_s,
                                 self.acq.sample_rate_hz)
        dose = DailyDose(self.exposure, protocol.exposure,
                         lambda message, data: self.emitter.event("warning", message, **data))
        self.drive = Drive(rig, self.emitter, motion_conditions(protocol.limits) + [dose],
                           self.exposure, self.bound, options, self.stop_request,
                           protocol.ramp_rate_v_per_s)
        self.level = LevelLoop(self.drive, options, protocol.limits, self.max_drive)
        self.steps = StepRunner(self.drive, self.level, self.emitter, self.exposure, self.plan,
                                self.first, predict, estimate, options, self.max_drive,
                                loading, platform_prior(rig.config.platform), modes=modes,
                                may_premove=lambda: not (self.pause.is_set()
                                                         or self.stop_request.is_set()),
                                on_move=self._start_window)
        self.rests = Rests(self.drive, self.emitter, operator or Operator(), self.pause, options)
        self.emergency = EmergencyStop(self.drive, self.emitter, options,
                                       quiet_m_s2=0.05 * self.plan[self.first].level_m_s2_peak)
        self.status, self.reason, self.interrupted = "running", "", False
        self.fault_kind = ""
        self.skipped: list[int] = []              # plan indices of the steps skipped
        self.startup_warnings: list[str] = []     # emitted as Events right after SessionStarted

    # ------------------------------------------------------------------ public API
    def request_pause(self) -> None:
        """Pause at the next step boundary (drive off, heartbeat kept) until :meth:`resume`."""
        self.pause.request()

    def resume(self) -> None:
        self.pause.resume()

    def toggle_pause(self) -> None:
        self.pause.toggle()

    def request_stop(self, why: str = "operator stop") -> None:
        """Abort as soon as possible (next block): ramp down, drive off."""
        self.stop_request.request(why)

    def interrupt(self) -> None:
        """Ctrl-C, safe to call from a signal handler: abort at the next block (status aborted,
        ``interrupted`` True). A handler setting a flag is more reliable than KeyboardInterrupt,
        which Python may raise (and lose) inside a finaliser."""
        self.stop_request.request("interrupted (Ctrl-C)", interrupt=True)

    @property
    def rig_time_s(self) -> float:
        return self.drive.rig_time_s

    @property
    def phase(self) -> Phase:
        return self.drive.phase

    @property
    def results(self) -> list[R.StepResult]:
        return self.steps.results

    def run(self) -> R.SessionEnded:
        """Execute the plan; always ends with the drive off, SessionEnded emitted, sinks closed.
        Re-raises nothing but exceptions that are bugs (after the safe stop)."""
        bug: BaseException | None = None
        try:
            self._prepare()
            self.steps.loop_check()
            for step in self.plan[self.first:]:
                if step.index in self.skipped:             # while the step before it ended
                    continue
                if self.steps.moving_to != step.index:    # else its window began with its move
                    self._start_window(step)
                try:
                    if step.rest_before_s > 0 and step.index != self.first:
                        self.rests.rest(step.rest_before_s)
                    self.rests.paused()
                    self.steps.run_step(step)
                except UnreachableStep as exc:
                    if self.protocol.on_unreachable_step != "skip":
                        raise
                    # raised while moving on to the next step (its own motion bound): that one
                    # is skipped, this one was recorded (StepRunner._measure_and_record)
                    index = getattr(exc, "step_index", step.index)
                    self._skip(self.plan[index], exc)
            self.bound.start_window(len(self.plan) - self.first + 1, "the final ramp-out")
            self.drive.ramp_out()
            self.status, self.reason = "completed", f"{len(self.results)} steps completed"
            if self.skipped:
                self.reason += (f", {len(self.skipped)} skipped (steps "
                                f"{', '.join(str(i + 1) for i in self.skipped)}: "
                                "unreachable, see the skip events)")
        except KeyboardInterrupt:
            self.status, self.reason, self.interrupted = "aborted", "interrupted (Ctrl-C)", True
            self.fault_kind = "interrupt"
        except (SafetyFault, DaqError, OperatorAbort, R.RecordingFault) as exc:
            self.status, self.reason = "aborted", f"{type(exc).__name__}: {exc}"
            self.fault_kind = (exc.kind if isinstance(exc, (SafetyFault, R.RecordingFault))
                               else type(exc).__name__)
            if self.stop_request.interrupted:
                self.reason, self.interrupted, self.fault_kind = "interrupted (Ctrl-C)", True, "interrupt"
        except BaseException as exc:  # noqa: BLE001 - a bug: stop safely, then re-raise
            self.status, self.reason, bug = "failed", f"{type(exc).__name__}: {exc}", exc
            self.fault_kind = "exception"
        finally:
            if self.status != "completed":
                self.emergency.stop(self.reason, self.fault_kind)
            ended = self._finish()
        if bug is not None:
            raise bug
        return ended

    def _start_window(self, step: Step) -> None:
        """The motion-bound window of ``step`` begins (at its move, where that is made as the
        step before ends: ``StepRunner.moving_to``)."""
        self.bound.start_window(step.index - self.first + 1,
                                f"step {step.index + 1} ({step.frequency_hz:g} Hz)")

    def _skip(self, step: Step, exc: UnreachableStep) -> None:
        """The protocol says skip: record the step as skipped (an Event ``skip`` with the
        reason), ramp the drive down and off (verified; at the slew and over at least
        ``ramp_cycles`` cycles, in a motion window of its own), and go on with the next step,
        which ramps in from 0 like the step after a rest."""
        self.skipped.append(step.index)
        self.emitter.event("skip", f"step {step.index + 1} ({step.frequency_hz:g} Hz) cannot "
                           f"reach its level: skipped ({exc.cause})", index=step.index,
                           frequency_hz=step.frequency_hz, fault=exc.kind, reason=exc.cause)
        d = self.drive
        v = max(d.drive, d.high_v_peak)          # a ramp the fault interrupted: its top
        ramp_s = (v / max(min(d.ramp_rate, v * d.freq / self.opt.ramp_cycles), 0.01)
                  if d.output_is_on and d.freq > 0 else 0.0)
        self.bound.start_ramp_down(f"the ramp-down after skipping step {step.index + 1}",
                                   ramp_s + self.opt.ramp_timeout_s)
        d.ramp_out()
        d.target = 0.0
        self.steps.skipped()

    # ------------------------------------------------------------------ before and after
    def _prepare(self) -> None:
        check_ceilings(self.plan[self.first:], self.protocol, CEILINGS)   # defence in depth
        ex = self.ex
        identity = ex.identify()
        self.started = dataclasses.replace(self.started, rig_identity=identity)
        self.emitter.emit(self.started)
        for text in self.startup_warnings:
            self.emitter.event("warning", text)
        ex.abort()                       # whatever a previous session left: drive off
        ex.reset()
        ex.clear()
        stale = ex.errors()
        if stale:
            self.emitter.event("warning", f"controller error queue had {len(stale)} entries (cleared)")
        ex.set_watchdog(self.opt.watchdog_s)
        ex.set_limit(self.max_drive)
        self.drive.send_initial_slew()
        st = ex.check()
        if st.output_on:
            raise SafetyFault("exciter output on after reset", "output_on")
        self.acq.start()
        self.drive.samples = 0
        self.emitter.event("start", f"rig {identity}; watchdog {self.opt.watchdog_s:g} s; drive "
                           f"limit {self.max_drive:g} V peak", identity=identity)

    def _finish(self) -> R.SessionEnded:
        try:
            self.acq.stop()
        except Exception:  # noqa: BLE001 - the stream may be the fault
            pass
        summary = self.exposure.summary()
        ended = R.SessionEnded(self.status, self.reason, self.rig_time_s, utc_now(),
                               len(self.results), summary)
        for rec in (summary, ended):
            self.emitter.emit_safe(rec)
        self.emitter.close()
        return ended
