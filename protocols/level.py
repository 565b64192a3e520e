"""Closed-loop level control of the feet acceleration: amplitude fits and the drive update.

The level loop holds the feet (platform) acceleration at a target in m/s² peak by adjusting the
drive amplitude (V peak at the amplifier input). One *update* is one multiplicative correction
``V <- V * target / measured``, bounded to a gain change of ``[min_ratio, max_ratio]`` per update
(default x0.5 ... x2) and never above the drive ceiling. The measured amplitude is a
least-squares sine fit at the known frequency over the last whole cycles
(``protocols.estimate.fit_amplitude``; lost samples, NaN, are left out).

A :class:`GainMemory` remembers the drive per unit feet acceleration (V per m/s² peak) of each
converged step, and predicts the drive for the next frequency (log-log extrapolation from the two
nearest converged steps, bounded), so the loop starts close to the answer.

:class:`LevelLoop` is the engine's level control on the rig (through ``protocols.drive``): a
settled level fit, the check of the predicted head and feet before the drive is raised, one
update; when to fit and update is the step runner's (``protocols.stepper``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocols.drive import Drive
from protocols.estimate import fit_amplitude
from protocols.interfaces import Phase
from protocols.options import EngineOptions
from protocols.safety import SafetyFault, UnreachableStep


def gain_low(g: float, u: float) -> float:
    """The low end of a predicted V per m/s² peak ``g`` of uncertainty ``u`` (fraction) that a
    limit check before a move assumes (:meth:`LevelLoop.check_new_frequency`: the highest feet
    level the move can give): g (1 - u), for u up to 0.5."""
    return g * (1.0 - min(u, 0.5))


@dataclass
class LevelController:
    """The multiplicative drive update of the level loop.

    target_m_s2_peak: feet target, m/s² peak; tolerance: fraction (0.02 = ±2 %);
    max_drive_v_peak: drive ceiling, V peak; min_ratio/max_ratio: bounds of one update's gain
    change (dimensionless).
    """

    target_m_s2_peak: float
    tolerance: float
    max_drive_v_peak: float
    min_ratio: float = 0.5
    max_ratio: float = 2.0

    def error(self, measured_m_s2_peak: float) -> float:
        """Level error as a fraction: measured / target - 1."""
        return measured_m_s2_peak / self.target_m_s2_peak - 1.0

    def within(self, measured_m_s2_peak: float) -> bool:
        return abs(self.error(measured_m_s2_peak)) <= self.tolerance

    def update(self, drive_v_peak: float, measured_m_s2_peak: float,
               max_ratio: float | None = None) -> float:
        """The next drive, V peak (unclamped by the ceiling: the caller refuses a drive above
        ``max_drive_v_peak`` as saturation rather than silently running below the target).
        ``max_ratio`` overrides the upper bound (the first update from a probe drive at a known
        fraction f of the prediction may go up to 2/f). A measurement that is not a positive
        number leaves the drive unchanged (never raise the drive on a bad fit)."""
        if not (measured_m_s2_peak > 0 and math.isfinite(measured_m_s2_peak)):
            return drive_v_peak
        hi = self.max_ratio if max_ratio is None else max_ratio
        ratio = self.target_m_s2_peak / measured_m_s2_peak
        ratio = min(hi, max(self.min_ratio, ratio))
        return drive_v_peak * ratio


@dataclass
class GainMemory:
    """Drive per feet acceleration (V per m/s² peak) of converged steps, by frequency (Hz)."""

    points: dict[float, float] = field(default_factory=dict)
    max_extrapolation: float = 1.5      # bound on the slope-based correction (x / ÷)

    def remember(self, frequency_hz: float, drive_v_peak: float, feet_m_s2_peak: float) -> None:
        if feet_m_s2_peak > 0 and drive_v_peak > 0:
            self.points[float(frequency_hz)] = drive_v_peak / feet_m_s2_peak

    def __bool__(self) -> bool:
        return bool(self.points)

    def predict(self, frequency_hz: float) -> float | None:
        """Predicted V per m/s² peak at ``frequency_hz``, or None when nothing is known."""
        if not self.points:
            return None
        fs = sorted(self.points, key=lambda f: abs(math.log(f / frequency_hz)))
        f1 = fs[0]
        g1 = self.points[f1]
        if len(fs) < 2 or f1 == frequency_hz:
            return g1
        f2 = fs[1]
        g2 = self.points[f2]
        lo, hi = sorted((f1, f2))
        slope = math.log(g1 / g2) / math.log(f1 / f2)
        corr = math.exp(slope * math.log(frequency_hz / f1))
        if lo <= frequency_hz <= hi:         # interpolation: trust it
            return g1 * corr
        bound = self.max_extrapolation
        return g1 * min(bound, max(1.0 / bound, corr))


class LevelLoop:
    """Level control of the feet on the rig: ``drive`` (the block loop and drive commands),
    ``limits`` (the protocol's ``Limits``: platform and head m/s² peak), ``max_drive_v_peak``.
    ``noise_m_s2_peak`` (feet fit amplitude with the drive off, from the loop check) decides
    whether a first fit can be trusted for a large update."""

    def __init__(self, drive: Drive, options: EngineOptions, limits: Any, max_drive_v_peak: float):
        self.drive, self.opt, self.limits = drive, options, limits
        self.max_drive_v_peak = float(max_drive_v_peak)
        self.noise_m_s2_peak = 0.0
        self.last_feet_m_s2_peak = 0.0    # the last level fit (feet), m/s² peak
        self.last_head_m_s2_peak = 0.0    # ... and the head over the same window

    def fit_settled(self, f: float) -> tuple[float, float]:
        """The feet level (m/s² peak) at the present drive, for an update to the target, and
        the relative spread of its last two windows: after the level loop's short settle
        (``level_settle_cycles``, ``level_settle_s``), level fits over consecutive windows of
        ``level_fit_cycles`` / ``level_fit_s`` until two agree within ``fit_agree`` (the
        transient of the move has decayed: near a lightly damped mode, e.g. the loaded
        platform's near 2.5 Hz on the simulated rig, one short fit missed by 3 % and cost two
        more updates), at most ``fit_max_windows``; the level is that of the last two windows
        together (the head's too, kept for :meth:`check_predicted`). The spread is 1 when only
        one window was fitted."""
        d, opt = self.drive, self.opt
        d.run_for(max(opt.level_settle_cycles / f, opt.level_settle_s), Phase.LEVEL)
        n_s = max(opt.level_fit_cycles / f, opt.level_fit_s)
        last = None
        spread = 1.0
        for _ in range(max(1, opt.fit_max_windows)):
            feet, head, _ = d.collect(n_s, Phase.LEVEL)
            amp = fit_amplitude(feet, d.fs, f)
            self.last_feet_m_s2_peak, self.last_head_m_s2_peak = amp, fit_amplitude(head, d.fs, f)
            if last is not None:
                spread = abs(amp / last[2] - 1.0) if last[2] > 0 else 1.0
                both_f, both_h = np.concatenate((last[0], feet)), np.concatenate((last[1], head))
                self.last_feet_m_s2_peak = fit_amplitude(both_f, d.fs, f)
                self.last_head_m_s2_peak = fit_amplitude(both_h, d.fs, f)
                if last[2] > 0 and spread <= opt.fit_agree:
                    break
            last = (feet, head, amp)
        return self.last_feet_m_s2_peak, spread

    def check_predicted(self, v: float) -> None:
        """Before raising the drive to ``v``: the feet and head it will give (the last fit
        scaled by v / drive, linear) must stay within the platform and head limits, so a limit
        is refused before it is reached rather than tripped after."""
        d = self.drive
        if d.drive <= 0 or v <= d.drive:
            return
        k = v / d.drive
        self._refuse_beyond_limits(d.freq, self.last_feet_m_s2_peak * k,
                                   self.last_head_m_s2_peak * k, "would reach", "not raising the drive")

    def check_new_frequency(self, frequency_hz: float, v: float, gain_low: float | None,
                            head_per_feet: float) -> None:
        """Before moving to ``frequency_hz`` at ``v`` V peak: the feet level it can give (``v``
        over the low end of the predicted V per m/s², ``gain_low``) and the head level
        (that x ``head_per_feet``) must stay within the platform and head limits."""
        if not gain_low or gain_low <= 0 or v <= 0:
            return
        feet = v / gain_low
        self._refuse_beyond_limits(frequency_hz, feet, feet * head_per_feet, "would reach",
                                   "not moving there")

    def _refuse_beyond_limits(self, f: float, feet: float, head: float, verb: str,
                              refusal: str) -> None:
        """SafetyFault (``head_limit`` / ``feet_limit``) when a predicted level passes a limit."""
        if head > self.limits.head_m_s2_peak:
            raise SafetyFault(f"head acceleration {verb} {head:.3g} m/s² peak at {f:g} Hz (limit "
                              f"{self.limits.head_m_s2_peak:g}): {refusal}", "head_limit")
        if feet > self.limits.platform_m_s2_peak:
            raise SafetyFault(f"platform (feet) acceleration {verb} {feet:.3g} m/s² peak at "
                              f"{f:g} Hz (limit {self.limits.platform_m_s2_peak:g}): {refusal}",
                              "feet_limit")

    def update(self, ctl: LevelController, a: float, max_ratio: float | None = None) -> None:
        """One update of the drive from the feet level ``a`` (m/s² peak) measured at it:
        refused above the ceiling (``drive_max``) and where the platform or head limit would be
        passed. ``max_ratio`` (a larger first step up) only when ``a`` is above 1 % of the
        target and 5x the noise of the loop check."""
        d = self.drive
        trusted = a > max(0.01 * ctl.target_m_s2_peak, 5.0 * self.noise_m_s2_peak)
        v = ctl.update(d.drive, a, max_ratio if trusted else None)
        if v > ctl.max_drive_v_peak * (1 + 1e-9):
            raise UnreachableStep(f"drive saturation: {v:.2f} V peak would be needed at "
                                  f"{d.freq:g} Hz (max drive {ctl.max_drive_v_peak:g} V)",
                                  "drive_max")
        self.check_predicted(v)
        d.set_drive(v, Phase.LEVEL, finish=True)
