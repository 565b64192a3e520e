"""Motion is bounded by the plan, in rig time (:class:`MotionBound`).

**Rig time is the rig's 'now'**: the acquisition's newest received sample
(``EngineAcquisition.newest_sample``), not the samples the engine has read and checked so far. A
loop that lags (a busy host, a stalled sink) reads old blocks while the platform runs on; every
wait of the engine is counted in samples read, so without this bound a lagging loop would
stretch every settle and dwell by its lag (issue 10: 6,746 s of motion recorded for a 35 s plan).

Motion is rig time with the output on. It is bounded in *windows*, each with the plan's
allowance for it (:func:`window_allowances_s`, from ``plan.Step``: the ramp-out of the previous
step before a rest, the ramp-in, the level control the plan assumes, the settle and the longest
dwell the protocol allows, ``measure_max_s``), plus a margin:

    bound = allowance x (1 + STEP_MARGIN_FRACTION) + STEP_MARGIN_S        (per window)
    bound = total allowance x (1 + SESSION_MARGIN_FRACTION) + SESSION_MARGIN_S   (session)

The per-window margin (x1.5 + 5 s) covers what the plan cannot know: extra level updates and
re-convergences while settling (the fake rig's quick sweep takes up to 1.33 x the allowance at
6 Hz; the simulated rig's standard sweep 0.2-0.8 x). The windows are: the loop check, each step
(from the end of the previous step to its StepResult), the final ramp-out. The session's dose
is bounded as its motion: the predicted dose (``exposure.predict_sine_exposure``) of every
window's bound at its step's frequency and at the top of the abort band
(level x 10^(abort_band_db/20), the most the level may be without a fault).

Past a bound the engine faults (SafetyFault, kind ``motion_bound`` or ``dose_bound``, the
message names the bound): the emergency stop ramps down and the session ends aborted (exit 3).
A step's own window past its bound is an ``UnreachableStep``: where the protocol says
``on_unreachable_step = "skip"`` the engine ramps the drive down in a window of its own (the
ramp's time, :meth:`MotionBound.start_ramp_down`) and goes on with the next step; the session's
motion and dose bounds still hold over everything.

The loop itself: when the rig's 'now' is more than ``lag_limit_s`` (the controller watchdog's
time) ahead of the samples checked, the safety conditions look at data too old to protect
anyone and the controller poll would feed the watchdog for a loop that does not keep up:
SafetyFault ``loop_lag``, checked before the poll. A loop that stops altogether sends no poll,
so the controller's watchdog stops the platform. Units: s of rig time, samples.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

from protocols.exposure import ExposureMeter, predict_sine_exposure
from protocols.plan import Step
from protocols.safety import SafetyFault, UnreachableStep

STEP_MARGIN_FRACTION = 0.5
STEP_MARGIN_S = 5.0
SESSION_MARGIN_FRACTION = 0.25
SESSION_MARGIN_S = 30.0


def window_bound_s(allowance_s: float) -> float:
    """The motion a window may take: its allowance plus the per-window margin, s."""
    return allowance_s * (1.0 + STEP_MARGIN_FRACTION) + STEP_MARGIN_S


def session_bound_s(allowance_s: float) -> float:
    """The motion a session may take: its total allowance plus the session margin, s."""
    return allowance_s * (1.0 + SESSION_MARGIN_FRACTION) + SESSION_MARGIN_S


def window_allowances_s(steps: Sequence[Step]) -> list[float]:
    """The plan's motion allowance (s) of each step's window (from the end of the previous
    step to this step's result: the previous step's ramp-out before a rest, this step's
    ramp-in, level control, settle and longest dwell), then of the final ramp-out."""
    out = []
    prev_ramp_out = 0.0
    for st in steps:
        out.append(prev_ramp_out + st.ramp_in_s + st.level_control_s + st.settle_s
                   + st.measure_max_s)
        prev_ramp_out = st.ramp_out_s
    out.append(prev_ramp_out)
    return out


class MotionBound:
    """Counts motion on the rig's 'now' and faults past the plan's bounds (module doc).

    ``steps``: the steps this session runs; ``loop_check_allowance_s``: the loop check's motion
    allowance; ``meter``: the session's exposure meter (this session's dose); ``limits``: the
    protocol's ``Limits`` (abort band); ``lag_limit_s``: the controller watchdog's time;
    ``fs``: sample rate, Hz."""

    def __init__(self, steps: Sequence[Step], loop_check_allowance_s: float, meter: ExposureMeter,
                 limits: Any, lag_limit_s: float, fs: float):
        self.fs, self.meter, self.lag_limit_s = float(fs), meter, float(lag_limit_s)
        self.steps = tuple(steps)
        self.windows = [loop_check_allowance_s] + window_allowances_s(self.steps)
        self.session_allowance_s = sum(self.windows)
        self.session_bound_s = session_bound_s(self.session_allowance_s)
        top = 10.0 ** (limits.abort_band_db / 20.0)
        level0 = self.steps[0].level_m_s2_peak if self.steps else 0.0
        freqs = [self.steps[0].frequency_hz if self.steps else 1.0] + \
            [st.frequency_hz for st in self.steps] + [self.steps[-1].frequency_hz if self.steps else 1.0]
        levels = [level0] + [st.level_m_s2_peak for st in self.steps] + [level0]
        dose = predict_sine_exposure([(a * top, f, window_bound_s(w))
                                      for a, f, w in zip(levels, freqs, self.windows)])
        self.a8_bound_m_s2, self.vdv_bound_m_s175 = dose.a8_m_s2, dose.vdv_m_s175
        self.motion_samples = 0           # this session's motion so far (rig's now), samples
        self.window_samples = 0
        self.window_name = "the loop check"
        self.window_allowance_s = self.windows[0]
        self.window_is_step = False       # a step's own window (past its bound: UnreachableStep)
        self._last_front: int | None = None

    @property
    def motion_s(self) -> float:
        return self.motion_samples / self.fs

    def start_window(self, k: int, name: str) -> None:
        """Window ``k`` (0: the loop check, 1..n: the steps, n + 1: the final ramp-out) begins."""
        self.window_name = name
        self.window_allowance_s = self.windows[min(k, len(self.windows) - 1)]
        self.window_samples = 0
        self.window_is_step = 1 <= k < len(self.windows) - 1

    def start_ramp_down(self, name: str, allowance_s: float) -> None:
        """A window of its own for the ramp-down after a skipped step (``allowance_s``: the
        ramp's time, s); the session's bounds go on counting."""
        self.window_name = name
        self.window_allowance_s = float(allowance_s)
        self.window_samples = 0
        self.window_is_step = False

    def observe(self, front: int, checked: int, output_on: bool) -> None:
        """The rig's 'now' is sample ``front`` (count received), the loop has checked
        ``checked`` samples, the output is (believed) on: count the motion since the last
        observation; SafetyFault past a bound."""
        last = front if self._last_front is None else self._last_front
        advanced = max(0, front - last)
        self._last_front = max(front, last)
        if output_on:
            self.motion_samples += advanced
            self.window_samples += advanced
        lag_s = (front - checked) / self.fs
        if lag_s > self.lag_limit_s:
            raise SafetyFault(f"the control loop lags the rig by {lag_s:.1f} s of rig time (more "
                              f"than the watchdog's {self.lag_limit_s:g} s): its checks are too "
                              "old to protect the subject", "loop_lag")
        w = self.window_samples / self.fs
        if w > window_bound_s(self.window_allowance_s):
            fault = UnreachableStep if self.window_is_step else SafetyFault
            raise fault(f"motion bound: {self.window_name} moved {w:.1f} s of rig time; the "
                        f"plan allows {self.window_allowance_s:.1f} s (bound "
                        f"{window_bound_s(self.window_allowance_s):.1f} s with the margin)",
                        "motion_bound")
        if self.motion_s > self.session_bound_s:
            raise SafetyFault(f"motion bound: the session moved {self.motion_s:.1f} s of rig time; "
                              f"the plan allows {self.session_allowance_s:.1f} s (bound "
                              f"{self.session_bound_s:.1f} s with the margin)", "motion_bound")

    def check_dose(self) -> None:
        """This session's dose (the meter) within the plan's dose bound; SafetyFault if not."""
        x = self.meter.summary()
        for name, got, bound, unit in (("A(8)", x.a8_m_s2, self.a8_bound_m_s2, "m/s²"),
                                       ("VDV", x.vdv_m_s175, self.vdv_bound_m_s175, "m/s^1.75")):
            if got > bound and math.isfinite(bound):
                raise SafetyFault(f"dose bound: this session's {name} reached {got:.3g} {unit}; "
                                  f"the plan's motion bound allows {bound:.3g} {unit}",
                                  "dose_bound")
