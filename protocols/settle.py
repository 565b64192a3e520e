"""The settle of a step with its level check inside it (:class:`Settle`), for the step runner
(``protocols.stepper``): the wait the step needs anyway for its transients, whose first part is a
level fit that catches a miss at once (updated inside the settle), and whose end decides whether
the step has landed; and how long the settle after a small level update must be.
Units: Hz, m/s² peak, s of rig time.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from protocols.drive import Drive
from protocols.estimate import (fit_amplitude, fit_with_known_ring, fit_with_ring, sine_fit,
                                whole_cycles)
from protocols.interfaces import Phase
from protocols.level import LevelController
from protocols.options import EngineOptions
from protocols.plan import Step

SMALL_UPDATE = 2.5    # an update within this x the tolerance: one level fit after it, no settle
RING_BAND = 2.5       # a known ringing mode is fitted beside the level up to this x its frequency


class Settle:
    """The settle of the steps on ``drive`` (its block loop and clock), with the engine's
    ``options`` and the protocol's ``limits`` (``spec.Limits``: its abort band, dB)."""

    def __init__(self, drive: Drive, options: EngineOptions, limits: Any):
        self.drive, self.opt, self.limits = drive, options, limits
        self.ringing = True       # the last early window drifted (a mode still rings) or none
        self.ring: tuple[float, float] | None = None   # a known ringing mode (Hz, decay 1/s)

    def use_ring(self, ring: Any) -> bool:
        """Take ``ring`` (an ``estimate.RingFit``: the ringing the loop check's probe fitted, the
        loaded platform's mode) as the known ringing mode where it is a plausible lightly damped
        mode that the probe's frequency change rang clearly (damping ratio 0.005-0.3, at least
        5 % of the probe's level: on the simulated rig ~30 %; a rig without it leaves a fit of
        the noise); whether it was taken."""
        if (ring is None or not ring.ring_hz > 0 or not 0.005 <= ring.ring_damping_ratio <= 0.3
                or not ring.ring_m_s2_peak >= 0.05 * abs(ring.amplitude)):
            return False
        self.ring = (float(ring.ring_hz), float(ring.ring_decay_per_s))
        return True

    def windows(self, f: float) -> tuple[float, float]:
        """(the short wait before a level fit, the fit's length), s, at ``f`` Hz: the level
        loop's (``level_settle_cycles``, ``level_fit_cycles``), or where a ringing mode is known
        (``ring``: the loaded platform's, from the loop check's probe) and ``f`` is within
        ``RING_BAND`` x its frequency, ``ring_settle_cycles`` and ``ring_fit_cycles``: the
        ringing is fitted beside the level (:meth:`fit_end`), so the fit need not wait for it
        to decay (at 2.5 Hz on the simulated rig 2.8 s of level loop windows, 1.0 s so)."""
        opt = self.opt
        if self._ring_at(f) is not None:
            return (max(opt.ring_settle_cycles / f, opt.level_settle_s),
                    max(opt.ring_fit_cycles / f, opt.level_fit_s))
        return (max(opt.level_settle_cycles / f, opt.level_settle_s),
                max(opt.level_fit_cycles / f, opt.level_fit_s))

    def _ring_at(self, f: float) -> tuple[float, float] | None:
        """The known ringing mode where it is fitted beside the level at ``f``: within
        ``RING_BAND`` x its frequency, and where a fit over ``ring_fit_cycles`` tells it from
        the drive's own sine, by their frequencies (a quarter of a beat over the window) or by
        its decay (to 60 % over it): at its own frequency an undamped ringing is the level."""
        if self.ring is None or not f <= RING_BAND * self.ring[0]:
            return None
        ring_hz, decay = self.ring
        window_s = max(self.opt.ring_fit_cycles / f, self.opt.level_fit_s)
        if abs(f - ring_hz) * window_s < 0.25 and decay * window_s < 0.5:
            return None
        return self.ring

    def resettle_s(self, step: Step, change: float) -> float:
        """The settle after a small level update (relative drive change ``change``), s. A linear
        plant's transient scales with the change: the step's settle lets the transient of a
        whole change decay to 1 % (the model's ``model_fraction``, or the protocol's cycles and
        seconds where longer), so that of a change ``x`` is below 1 % after the fraction
        ln(100 x) / ln(100) of it. At least one level fit (the fit over its end decides
        again), after the level loop's short settle where the change is beyond ``SMALL_UPDATE``
        x the tolerance (a smaller change's last part ramps over a cycle or two and its ringing
        is a fraction of it: on the simulated rig the level over the measurement windows stayed
        within 0.8 %, the landing window's own, after such updates) or where the step's early
        window drifted (``ringing``: a lightly damped mode still rings, and a fit right after
        the update sees it: in-50th-male at 2.5 Hz landed within the window and measured
        +1.21 %), at most the step's settle."""
        f = step.frequency_hz
        x = abs(change)
        if x >= 1.0:
            return step.settle_s
        fraction = max(0.0, math.log(100.0 * x) / math.log(100.0)) if x > 0 else 0.0
        small = x <= SMALL_UPDATE * step.tolerance and not self.ringing
        short, fit_s = self.windows(f)
        least = (0.0 if small else short) + fit_s
        return min(step.settle_s, max(least, fraction * step.settle_s))

    def run(self, step: Step, land: LevelController, check_early: bool,
            seconds: float | None = None, change: float = 0.0,
            elapsed: float = 0.0) -> tuple[float, bool]:
        """Wait ``seconds`` (default ``step.settle_s``) at the current drive, checking the
        level inside it: (feet m/s² peak over the end of the settle, a miss seen early). With
        ``check_early`` its first short wait and level fit (:meth:`windows`) are a level fit
        (phase LEVEL, outside the abort band's watch); a level there beyond what the step may still
        land from (:meth:`_early_miss`) ends the settle at once (it would only be waited out
        to be updated).

        ``elapsed`` (s of rig time): how much of the settle has passed already, since the
        move's frequency change (``Drive.moved_at``), while the drive was raised to the step's
        level after it (the raise is part of the transient the settle waits out: the plan's
        settle bounds that of a sine switched on at once, which a raise over cycles excites
        less, ``plan.transient_settle_s``). What is left is waited, but never less than the
        early fit after the raise's end (or the whole settle, where that is shorter), and the
        fit over the end of the settle (its later half, at least one fit) leaves out the level
        loop's short settle after the raise's end (the ring of its end, ``Drive.set_drive``)."""
        d, opt, f = self.drive, self.opt, step.frequency_hz
        short, fit_s = self.windows(f)
        parts: list[np.ndarray] = []
        total = step.settle_s if seconds is None else seconds
        left = total
        end_s = min(total, max(fit_s, 0.5 * total))
        if elapsed > 0:
            left = max(total - elapsed, min(total, short + fit_s))
            end_s = min(left, max(fit_s, 0.5 * total), max(left - short, fit_s))
        if check_early:
            early_s = min(left, short + fit_s)
            feet, _h, _ = d.collect(early_s, Phase.LEVEL)
            parts.append(feet)
            left -= len(feet) / d.fs
            a = self.fit_end(feet, f, fit_s)
            drift = self._drift(feet, f, fit_s)
            self.ringing = drift is None or drift > opt.ring_drift
            if drift is not None and self.ringing and self._ring_at(f) is None:
                a = self._without_ringing(feet, f, a)
            if math.isfinite(a) and abs(land.error(a)) > self._early_miss(step, drift, change):
                return a, True
        if left > 0.5 / d.fs:
            feet, _h, _ = d.collect(left, Phase.SETTLE)
            parts.append(feet)
        feet = np.concatenate(parts) if parts else np.zeros(0)
        return self.fit_end(feet, f, end_s), False

    def _drift(self, feet: np.ndarray, f: float, fit_s: float) -> float | None:
        """The relative difference of the level fits over the two halves of the last ``fit_s``
        of ``feet`` (the settle's early window): what a transient still moves; None where the
        halves are too short to fit."""
        half_n = int(round(0.5 * fit_s * self.drive.fs))
        a1 = self.fit_end(feet[:len(feet) - half_n], f, 0.5 * fit_s)
        a2 = self.fit_end(feet, f, 0.5 * fit_s)
        if not (a1 > 0 and a2 > 0 and math.isfinite(a1 + a2)):
            return None
        return abs(a2 / a1 - 1.0)

    def _without_ringing(self, feet: np.ndarray, f: float, plain: float) -> float:
        """The level (m/s² peak) of the settle's early window ``feet`` with the free ringing
        of a lightly damped mode fitted beside it (``estimate.fit_with_ring``: the sine at
        ``f``, a constant, one decaying sine), where the halves of the plain fit (``plain``)
        drift beyond ``ring_drift``: after a large move near the loaded platform's mode (~2.4-2.6
        Hz on the simulated rig, decaying at ~1.2 /s) the plain fit over the window's last 4
        cycles still sees the ringing. Measured (in-50th-male on the us-50th-male model, the
        early windows of the standard sweep): at 2.5 Hz plain -32.2 %, with the ringing -30.7 %,
        the level the settle ended at -30.6 %; at 3 Hz -21.3 %, -22.5 %, -22.0 %; so the
        update from it lands instead of needing a second (us-50th-male at 3 Hz, drift 0.4-0.6
        %: plain -3.6 %, with the ringing -3.3 %, the update then ended +0.5 % against +0.7 %
        from the plain fit, the landing window's edge). Taken only where the ringing fit
        explains the window (its residual at most half the plain fit's and 2 % of the level),
        else ``plain``."""
        fs = self.drive.fs
        try:
            ring = fit_with_ring(feet, fs, f)
        except ValueError:
            return plain
        plain_rms = sine_fit(feet, fs, f, harmonics=1).residual_rms
        a = abs(ring.amplitude)
        if a > 0 and ring.residual_rms <= min(0.5 * plain_rms, 0.02 * a):
            return a
        return plain

    def _early_miss(self, step: Step, drift: float | None, change: float) -> float:
        """How far off the target (fraction) the early fit of the settle may be and the step
        still land (``drift``: :meth:`_drift` of its window): beyond it the miss is updated at
        once, inside the settle, instead of after it.

        The landing window (``land_fraction`` x the tolerance) plus what the early fit cannot
        yet tell from the level at the end of the settle, the move's transient still in it,
        estimated from the drift between the fits over the two halves of the early window
        (twice it, at least ``early_margin`` x the tolerance for noise and the rig's drift). An
        estimate, not a bound: a transient much slower than the window may leave more, and then
        the fit over the end of the settle decides again (a second update), so a wrong early
        call costs motion, never the level measured. On the simulated rig (in-50th-male on the
        us-50th-male model, every step of the standard sweep, 2-50 Hz) the early fit and the
        fit over the end of the settle agreed within 0.13 %. Never more lenient than the fixed
        allowance: beyond ``gross_fraction`` x the tolerance, or after a large drive change
        (``change``, relative) beyond 0.15 x the change (a lightly damped mode's ringing, the
        loaded platform's near 2.5 Hz: +4 % after a 60 % change that had landed) but never
        beyond half the protocol's abort band (a level left that far off would pass the band
        later in the settle), a level is a miss at once; that allowance is also the rule where
        the halves are too short to fit."""
        opt, tol = self.opt, step.tolerance
        band = 1.0 - 10.0 ** (-self.limits.abort_band_db / 20.0)
        gross = max(opt.gross_fraction * tol, min(0.15 * change, 0.5 * band))
        if drift is None:
            return gross                  # halves too short to fit: the fixed allowance
        return min(gross, opt.land_fraction * tol + max(2.0 * drift, opt.early_margin * tol))

    def fit_end(self, feet: np.ndarray, f: float, seconds: float) -> float:
        """Feet amplitude (m/s² peak) over the last whole cycles of the last ``seconds``; with
        the known ringing mode beside it where :meth:`windows` says so
        (``estimate.fit_with_known_ring``)."""
        n = min(len(feet), int(round(seconds * self.drive.fs)))
        if whole_cycles(n, self.drive.fs, f) == 0:
            return math.nan
        ring = self._ring_at(f)
        if ring is not None:
            return fit_with_known_ring(feet[len(feet) - n:], self.drive.fs, f, *ring)
        return fit_amplitude(feet[len(feet) - n:], self.drive.fs, f)
