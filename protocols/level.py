"""Closed-loop level control of the feet acceleration: amplitude fits and the drive update.

The level loop holds the feet (platform) acceleration at a target in m/s² peak by adjusting the
drive amplitude (V peak at the amplifier input). One *update* is one multiplicative correction
``V <- V * target / measured``, bounded to a gain change of ``[min_ratio, max_ratio]`` per update
(default x0.5 ... x2) and never above the drive ceiling. The measured amplitude is a
least-squares sine fit at the known frequency over whole cycles (lost samples, NaN, are left out).

A :class:`GainMemory` remembers the drive per unit feet acceleration (V per m/s² peak) of each
converged step, and predicts the drive for the next frequency (log-log extrapolation from the two
nearest converged steps, bounded), so the loop starts close to the answer.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def whole_cycles(n_samples: int, sample_rate_hz: float, frequency_hz: float) -> int:
    """The largest number of samples <= n_samples spanning a whole number of cycles (at least
    one cycle when n_samples allows it, else n_samples)."""
    per_cycle = sample_rate_hz / frequency_hz
    cycles = math.floor(n_samples / per_cycle + 1e-9)
    if cycles < 1:
        return n_samples
    return min(n_samples, int(round(cycles * per_cycle)))


def fit_phasor(x: np.ndarray, sample_rate_hz: float, frequency_hz: float,
               first_sample: int = 0) -> complex:
    """Complex amplitude (peak, phase referred to sample 0 of the sample clock) of the sine at
    ``frequency_hz`` in ``x`` (three-parameter least squares: cos, sin, offset). NaN samples are
    ignored. Returns nan+nanj when fewer than 4 valid samples."""
    x = np.asarray(x, dtype=float)
    t = (first_sample + np.arange(x.size)) / sample_rate_hz
    ok = np.isfinite(x)
    if ok.sum() < 4:
        return complex(math.nan, math.nan)
    w = 2.0 * math.pi * frequency_hz * t[ok]
    basis = np.column_stack((np.cos(w), np.sin(w), np.ones(w.size)))
    (a, b, _c), *_ = np.linalg.lstsq(basis, x[ok], rcond=None)
    # x = a cos + b sin = Re{(a - j b) e^{j w t}}
    return complex(a, -b)


def fit_amplitude(x: np.ndarray, sample_rate_hz: float, frequency_hz: float) -> float:
    """Peak amplitude of the sine at ``frequency_hz`` over the last whole cycles of ``x``."""
    n = whole_cycles(len(x), sample_rate_hz, frequency_hz)
    return abs(fit_phasor(np.asarray(x)[len(x) - n:], sample_rate_hz, frequency_hz))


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

    def probe_fraction(self, frequency_hz: float) -> float:
        """Fraction of the predicted drive to start a step at (approach from below, then one
        update to the target): 0.5 within 0.2 octave of a converged step, 0.25 within 0.5
        octave, else 0.1. On the simulated rig the drive per m/s² changes by up to ~5x between
        frequencies an octave apart (the body's resonance loads the platform), so a far jump
        starts low enough to stay below the target even then."""
        if not self.points:
            return 0.1
        near = min(abs(math.log2(frequency_hz / f)) for f in self.points)
        return 0.5 if near <= 0.2 else 0.25 if near <= 0.5 else 0.1

    def predict_low(self, frequency_hz: float) -> float | None:
        """The lower of the nearest point's gain and :meth:`predict` (V per m/s² peak): the
        cautious prediction for a first drive."""
        g = self.predict(frequency_hz)
        if g is None:
            return None
        f1 = min(self.points, key=lambda f: abs(math.log(f / frequency_hz)))
        return min(g, self.points[f1])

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
