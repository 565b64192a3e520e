"""An accelerometer node's signal chain: true (anti-aliased) acceleration → + bias + white noise
(+ postural sway on the head) → saturation at the sensor range → int16 at the DBC's LSB.

Sensor faults act here: ``stuck`` freezes the output, ``clipping`` lowers the range,
``sensor_fault`` sets the status bit with invalid (full-scale negative) samples.
"""
from __future__ import annotations

import math

import numpy as np

INT16_MIN, INT16_MAX = -32768, 32767


class SensorChain:
    """One node's sensor. Units: m/s²; ``lsb_m_s2`` per count."""

    def __init__(self, rng: np.random.Generator, lsb_m_s2: float, range_m_s2: float,
                 noise_m_s2_rms: float, bias_m_s2: float, sway: tuple = ()):
        self.rng = rng
        self.lsb = lsb_m_s2
        self.range = range_m_s2
        self.noise = noise_m_s2_rms
        self.bias = bias_m_s2
        self.sway = sway                    # ((amplitude m/s², freq Hz, phase rad), ...)
        self.stuck_raw: int | None = None
        self.clip_range: float | None = None
        self.fault = False
        self._last_raw = 0

    def sample(self, accel_m_s2: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """(raw int16 samples, per-sample clipping mask, sensor_fault) at times t_s (s)."""
        x = accel_m_s2 + self.bias + self.noise * self.rng.standard_normal(accel_m_s2.shape)
        for amp, f, ph in self.sway:
            x = x + amp * np.sin(2 * math.pi * f * t_s + ph)
        rng = min(self.range, self.clip_range) if self.clip_range is not None else self.range
        clipped = np.abs(x) >= rng
        x = np.clip(x, -rng, rng)
        raw = np.clip(np.rint(x / self.lsb), INT16_MIN, INT16_MAX).astype(np.int16)
        if self.fault:
            raw[:] = INT16_MIN
        elif self.stuck_raw is not None:
            raw[:] = self.stuck_raw
            clipped = np.zeros(raw.shape, dtype=bool)
        if raw.size:
            self._last_raw = int(raw[-1])
        return raw, clipped, self.fault

    def freeze(self) -> None:
        self.stuck_raw = self._last_raw
