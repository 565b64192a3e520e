"""Whole-body vibration exposure: ISO 2631-1 Wk weighting, A(8) and VDV, daily limits.

Wk (vertical, standing/seated; ISO 2631-1:1997 Annex A, ISO 8041) is the product of
band-limiting (2nd-order high-pass f1 = 0.4 Hz and low-pass f2 = 100 Hz, Q1 = Q2 = 1/√2), an
acceleration-velocity transition (f3 = f4 = 12.5 Hz, Q4 = 0.63) and an upward step
(f5 = 2.37 Hz, Q5 = 0.91, f6 = 3.35 Hz, Q6 = 0.91), gain K = 1.
:func:`wk_gain` is its analytic magnitude; :func:`wk_sos` realises it digitally as four
second-order sections, each analog section mapped by the bilinear transform prewarped at its own
frequency: f1, √(f5 f6), and for the low-pass 1.3 f2 and the transition 2 f4, chosen so that the
sections' warping errors cancel over 0.5-80 Hz (max |error| 0.11 % at 1 kHz sampling, 0.8 % at
500 Hz; prewarping at f2 and f4 gives 1.4 %, no prewarping several percent near 80 Hz).

Exposure (EU directive 2002/44/EC): A(8) = a_w √(T / 8 h) with a_w the Wk-weighted rms over the
exposure time T; several exposures of a day combine as the energy sum √(Σ A(8)_i²). The
vibration dose value VDV = (∫ a_w(t)⁴ dt)^¼ in m/s^1.75; doses combine as (Σ VDV_i⁴)^¼.
A sine of weighted peak â for T seconds has a_w = â/√2 and VDV = â (3T/8)^¼.
Units: m/s², Hz, s; VDV in m/s^1.75.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from protocols.records import ExposureSummary

EIGHT_HOURS_S = 8 * 3600.0
F1, F2, F3, F4, F5, F6 = 0.4, 100.0, 12.5, 12.5, 2.37, 3.35
Q1 = Q2 = 1.0 / math.sqrt(2.0)
Q4, Q5, Q6 = 0.63, 0.91, 0.91
K = 1.0
#: the daily limits' field names (``spec.ExposureLimits``, ``records.ExposureSummary``)
LIMIT_FIELDS = ("a8_action_m_s2", "a8_limit_m_s2", "vdv_action_m_s175", "vdv_limit_m_s175")


def _sections() -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Analog sections (b, a) in s (rad/s), each with its prewarping frequency (Hz)."""
    w = {k: 2 * math.pi * v for k, v in dict(f1=F1, f2=F2, f3=F3, f4=F4, f5=F5, f6=F6).items()}
    hp = (np.array([1.0, 0.0, 0.0]), np.array([1.0, w["f1"] / Q1, w["f1"] ** 2]), F1)
    lp = (np.array([0.0, 0.0, w["f2"] ** 2]), np.array([1.0, w["f2"] / Q2, w["f2"] ** 2]), 1.3 * F2)
    # transition: (1 + s/w3) / (1 + s/(Q4 w4) + s²/w4²)
    tr = (np.array([0.0, 1.0 / w["f3"], 1.0]), np.array([1.0 / w["f4"] ** 2, 1.0 / (Q4 * w["f4"]), 1.0]), 2.0 * F4)
    # upward step: (1 + s/(Q5 w5) + s²/w5²)/(1 + s/(Q6 w6) + s²/w6²) (w5/w6)², i.e. the ratio
    # of the monic polynomials (gain (f5/f6)² = 0.5 at dc, 1 at high frequency)
    st = (np.array([1.0, w["f5"] / Q5, w["f5"] ** 2]) * K,
          np.array([1.0, w["f6"] / Q6, w["f6"] ** 2]), math.sqrt(F5 * F6))
    return [hp, lp, tr, st]


def wk_gain(freq_hz) -> np.ndarray | float:
    """|Wk(j 2π f)| (analytic), dimensionless; f in Hz (scalar or array)."""
    f = np.asarray(freq_hz, dtype=float)
    s = 2j * np.pi * f
    h = np.ones_like(s)
    for b, a, _ in _sections():
        h = h * np.polyval(b, s) / np.polyval(a, s)
    g = np.abs(h)
    return float(g) if g.ndim == 0 else g


def _signal():
    """scipy.signal, imported on first use: importing it costs about 1 s, which ``wbv`` start-up
    need not pay before the rig runs (``wbv sweep`` imports it while the simulated rig starts)."""
    from scipy import signal
    return signal


def wk_sos(fs: float) -> np.ndarray:
    """Wk as digital second-order sections (scipy ``sos`` layout, shape (4, 6)) at fs (Hz).

    A prewarp frequency at or above 0.45 fs (the low-pass at low sample rates) is lowered to
    0.45 fs. Agreement with :func:`wk_gain` is tested to 80 Hz (see the module doc).
    """
    if not (fs > 0 and math.isfinite(fs)):
        raise ValueError(f"fs must be positive and finite (got {fs})")
    rows = []
    for b, a, f_warp in _sections():
        fw = min(f_warp, 0.45 * fs)
        ww = 2 * math.pi * fw
        k = ww / math.tan(ww / (2 * fs))          # prewarped bilinear: s = k (z-1)/(z+1)
        bz, az = _signal().bilinear(b, a, fs=k / 2)
        bz = np.pad(bz, (3 - len(bz), 0)) if len(bz) < 3 else bz
        rows.append(np.concatenate([bz / az[0], az / az[0]]))
    return np.array(rows)


def fill_lost(x) -> np.ndarray:
    """Lost samples (NaN, ±inf) replaced by linear interpolation between the valid samples on
    either side; before the first and after the last valid sample, that sample's value (all
    lost: zeros). The one treatment of lost samples for exposure, after the fact and live
    (:class:`ExposureMeter` gives the same result block by block): conservative, a gap is not
    counted as stillness. m/s²."""
    x = np.asarray(x, dtype=float)
    good = np.isfinite(x)
    if good.all():
        return x
    if not good.any():
        return np.zeros_like(x)
    idx = np.arange(x.size)
    return np.interp(idx, idx[good], x[good])


def weighted(x, fs: float) -> np.ndarray:
    """The Wk-weighted signal (m/s²) of x sampled at fs (Hz); lost samples first filled by
    :func:`fill_lost`."""
    return _signal().sosfilt(wk_sos(fs), fill_lost(x))


def weighted_rms(x, fs: float) -> float:
    """Wk-weighted rms acceleration a_w of x (m/s²) sampled at fs (Hz), m/s² rms."""
    y = weighted(x, fs)
    return float(np.sqrt(np.mean(y ** 2))) if y.size else 0.0


def a8(aw_rms: float, duration_s: float) -> float:
    """Daily exposure A(8) = a_w √(T / 8 h), m/s² (a_w in m/s² rms, T in s)."""
    return float(aw_rms) * math.sqrt(float(duration_s) / EIGHT_HOURS_S)


def combine_a8(values: Iterable[float]) -> float:
    """A(8) of several exposures in one day: √(Σ A(8)_i²), m/s²."""
    return math.sqrt(sum(float(v) ** 2 for v in values))


def vdv(x, fs: float) -> float:
    """Vibration dose value (∫ a_w⁴ dt)^¼ of x (m/s²) at fs (Hz), m/s^1.75."""
    y = weighted(x, fs)
    return float(np.sum(y ** 4) / fs) ** 0.25


def vdv_sine(a_peak: float, f: float, duration_s: float) -> float:
    """VDV of a sine of a_peak (m/s² peak, unweighted) at f (Hz) for duration_s (s), m/s^1.75."""
    return float(a_peak) * float(wk_gain(f)) * (3.0 * float(duration_s) / 8.0) ** 0.25


def combine_vdv(values: Iterable[float]) -> float:
    """VDV of several exposures: (Σ VDV_i⁴)^¼, m/s^1.75."""
    return sum(float(v) ** 4 for v in values) ** 0.25


def _get(obj: Any, *names: str) -> float:
    for n in names:
        v = obj.get(n) if isinstance(obj, dict) else getattr(obj, n, None)
        if v is not None:
            return float(v)
    raise TypeError(f"{obj!r} has none of {names}")


def combine_today(summaries: Iterable[Any]) -> tuple[float, float]:
    """(A(8) m/s², VDV m/s^1.75) of several exposures of one day (anything with ``a8_m_s2``
    and ``vdv_m_s175``, e.g. ``records.ExposureSummary``, mappings with those keys, or
    ``(a8, vdv)`` pairs): :func:`combine_a8` and :func:`combine_vdv`."""
    pairs = [(float(e[0]), float(e[1])) if isinstance(e, (tuple, list))
             else (_get(e, "a8_m_s2"), _get(e, "vdv_m_s175")) for e in summaries]
    return combine_a8(p[0] for p in pairs), combine_vdv(p[1] for p in pairs)


class _SosBlocks:
    """The cascade of second-order sections ``sos`` on blocks of ``n`` samples by matrix
    products, ``y = O z + T x``, ``z' = Φ z + Γ x``, whose state ``z`` is exactly sosfilt's
    ``zi`` (direct form II transposed, section by section; ``zi.reshape(-1)``), so a block of
    another length goes through sosfilt with the same state. Equal to sosfilt to rounding
    (tested); one block of 100 samples costs about a tenth of a sosfilt call, whose Python
    overhead dominates at that size."""

    def __init__(self, sos: np.ndarray, n: int):
        k = sos.shape[0]
        m = 2 * k
        A, B = np.zeros((m, m)), np.zeros(m)
        cu, du = np.zeros(m), 1.0              # a section's input in terms of (z, x)
        for j in range(k):
            b0, b1, b2, _a0, a1, a2 = sos[j]
            i1, i2 = 2 * j, 2 * j + 1
            cy, dy = b0 * cu, b0 * du          # y = b0 u + z1
            cy[i1] += 1.0
            A[i1], B[i1] = b1 * cu - a1 * cy, b1 * du - a1 * dy     # z1' = b1 u - a1 y + z2
            A[i1, i2] += 1.0
            A[i2], B[i2] = b2 * cu - a2 * cy, b2 * du - a2 * dy     # z2' = b2 u - a2 y
            cu, du = cy, dy
        C, D = cu, du
        powers = [np.eye(m)]
        for _ in range(n):
            powers.append(A @ powers[-1])
        h = np.array([D] + [C @ powers[i] @ B for i in range(n - 1)])   # impulse response
        idx = np.arange(n)
        lag = idx[:, None] - idx[None, :]
        self.n = n
        self.O = np.stack([C @ powers[i] for i in range(n)])
        self.T = np.where(lag >= 0, h[np.clip(lag, 0, n - 1)], 0.0)
        self.Phi = powers[n]
        self.Gamma = np.stack([powers[n - 1 - j] @ B for j in range(n)], axis=1)

    def filter(self, x: np.ndarray, zi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z = zi.reshape(-1)
        return self.O @ z + self.T @ x, (self.Phi @ z + self.Gamma @ x).reshape(zi.shape)


class ExposureMeter:
    """A session's exposure from its feet (platform) signal, block by block (live) or at once
    (after the fact: :func:`exposure_of_signal`); both give the same figures.

    The feet signal (m/s²) is Wk-weighted continuously (:func:`wk_sos`, the filter state kept
    across blocks) after :func:`fill_lost`: a run of lost samples is filled once the next valid
    sample arrives (exactly as :func:`weighted` fills the whole signal), and a run still open is
    filled provisionally with the last valid sample for :meth:`summary`. ∫a_w² dt and ∫a_w⁴ dt
    run over every sample given (rests add their noise: conservative); ``motion_s`` counts the
    samples given with ``motion=True`` (the drive on). A(8) = √(∫a_w² dt / 8 h) (the 8-hour
    reference :data:`EIGHT_HOURS_S`), VDV = (∫a_w⁴ dt)^¼, a_w rms = √(∫a_w² dt / motion_s).
    Today's figures combine this session with today's earlier exposure of the subject
    (``a8_before_m_s2``, ``vdv_before_m_s175``: see :func:`combine_today`).
    """

    def __init__(self, sample_rate_hz: float, a8_before_m_s2: float = 0.0,
                 vdv_before_m_s175: float = 0.0, limits: Any = None):
        self.fs = float(sample_rate_hz)
        #: the daily limits in force, carried by every summary (a ``spec.ExposureLimits`` or a
        #: mapping with its field names; None: not known, NaN in the summary)
        self.limits = tuple(math.nan if limits is None else _get(limits, n) for n in LIMIT_FIELDS)
        self.sos = wk_sos(self.fs)
        self.zi = np.zeros((self.sos.shape[0], 2))     # filter at rest before the session
        self._blocks: _SosBlocks | None = None          # the engine's block size, by products
        self.sum2 = 0.0            # ∫a_w² dt over the samples filtered so far, m²/s³
        self.sum4 = 0.0            # ∫a_w⁴ dt, m⁴/s⁷
        self.motion_s = 0.0        # time with the drive on, s
        self.a8_before = float(a8_before_m_s2)
        self.vdv_before = float(vdv_before_m_s175)
        self._last_valid: float | None = None   # the last valid sample filtered, m/s²
        self._open_gap = 0                       # lost samples after it, not yet filtered

    def add(self, feet_m_s2, motion: bool) -> None:
        """Add the next consecutive block of the feet signal (m/s², NaN where lost)."""
        x = np.asarray(feet_m_s2, dtype=float).ravel()
        if motion:
            self.motion_s += x.size / self.fs
        good = np.flatnonzero(np.isfinite(x))
        if good.size == 0:
            self._open_gap += x.size
            return
        last = int(good[-1])
        seg = np.concatenate((np.full(self._open_gap, np.nan), x[:last + 1]))
        if self._last_valid is not None:       # interpolate from the last valid sample on
            seg = fill_lost(np.concatenate(([self._last_valid], seg)))[1:]
        else:
            seg = fill_lost(seg)
        self._integrate(seg, commit=True)
        self._last_valid, self._open_gap = float(x[last]), x.size - 1 - last

    def _integrate(self, x: np.ndarray, commit: bool) -> tuple[float, float]:
        if commit and self._blocks is None and 32 <= x.size <= 256:
            self._blocks = _SosBlocks(self.sos, x.size)    # the first block's size: the engine's
        if self._blocks is not None and x.size == self._blocks.n:
            y, zi = self._blocks.filter(x, self.zi)
        else:
            y, zi = _signal().sosfilt(self.sos, x, zi=self.zi)
        s2 = self.sum2 + float(np.dot(y, y)) / self.fs
        s4 = self.sum4 + float(np.sum(y ** 4)) / self.fs
        if commit:
            self.zi, self.sum2, self.sum4 = zi, s2, s4
        return s2, s4

    def integrals(self) -> tuple[float, float]:
        """(∫a_w² dt m²/s³, ∫a_w⁴ dt m⁴/s⁷) of every sample given so far (an open gap filled
        with the last valid sample)."""
        if self._open_gap == 0:
            return self.sum2, self.sum4
        fill = self._last_valid if self._last_valid is not None else 0.0
        return self._integrate(np.full(self._open_gap, fill), commit=False)

    def summary(self) -> ExposureSummary:
        """This session's exposure so far, and today's with the earlier sessions."""
        s2, s4 = self.integrals()
        aw = math.sqrt(s2 / self.motion_s) if self.motion_s > 0 else 0.0
        a8_s = math.sqrt(s2 / EIGHT_HOURS_S)
        vdv_s = s4 ** 0.25
        return ExposureSummary(self.motion_s, aw, a8_s, vdv_s,
                               combine_a8((a8_s, self.a8_before)),
                               combine_vdv((vdv_s, self.vdv_before)), *self.limits)


def exposure_of_signal(feet_m_s2, sample_rate_hz: float, motion_s: float, *,
                       a8_before_m_s2: float = 0.0, vdv_before_m_s175: float = 0.0,
                       limits: Any = None) -> ExposureSummary:
    """A session's exposure after the fact from its whole recorded feet signal (m/s², NaN where
    lost) at ``sample_rate_hz`` (Hz), with ``motion_s`` the time with the drive on (s): the
    same figures as the live :class:`ExposureMeter` (same weighting, same treatment of lost
    samples). The ``*_today`` fields add ``a8_before_m_s2``/``vdv_before_m_s175``; ``limits``
    as for the meter."""
    meter = ExposureMeter(sample_rate_hz, a8_before_m_s2, vdv_before_m_s175, limits)
    meter.add(feet_m_s2, motion=False)
    meter.motion_s = float(motion_s)
    return meter.summary()


@dataclass(frozen=True)
class PredictedExposure:
    motion_s: float         # time with the drive on, s
    aw_m_s2_rms: float      # Wk-weighted rms over motion_s, m/s² rms
    a8_m_s2: float          # A(8) of this exposure, m/s²
    vdv_m_s175: float       # VDV of this exposure, m/s^1.75


def predict_sine_exposure(segments: Iterable[tuple[float, float, float]]) -> PredictedExposure:
    """Exposure of a sequence of sines, each (a_peak m/s² peak, f Hz, duration s)."""
    t = energy = dose = 0.0
    for a_peak, f, dur in segments:
        aw_peak = float(a_peak) * float(wk_gain(f))
        t += dur
        energy += (aw_peak ** 2 / 2.0) * dur
        dose += aw_peak ** 4 * 3.0 * dur / 8.0
    aw = math.sqrt(energy / t) if t > 0 else 0.0
    return PredictedExposure(motion_s=t, aw_m_s2_rms=aw, a8_m_s2=a8(aw, t), vdv_m_s175=dose ** 0.25)


@dataclass(frozen=True)
class ExposureCheck:
    status: str             # "ok", "warning" or "refuse"
    reason: str             # one line
    a8_today_m_s2: float    # earlier today combined with this one, m/s²
    vdv_today_m_s175: float

    @property
    def ok(self) -> bool:
        return self.status != "refuse"


def check_exposure(predicted: Any, earlier_today: Iterable[Any], limits: Any) -> ExposureCheck:
    """Judge today's exposure of a subject if this protocol runs.

    ``predicted``: this session's exposure (anything with ``a8_m_s2`` and ``vdv_m_s175``, e.g.
    :class:`PredictedExposure`); ``earlier_today``: the same for earlier sessions of the subject
    today (e.g. ``records.ExposureSummary``, dicts, or ``(a8, vdv)`` pairs); ``limits``: a
    ``spec.ExposureLimits`` (or mapping with its field names). Refuses when today's A(8) or VDV
    including this session would exceed the limit value, warns above the action value.
    """
    a8_now, vdv_now = _get(predicted, "a8_m_s2"), _get(predicted, "vdv_m_s175")
    a8_before, vdv_before = combine_today(earlier_today)
    a8_day = combine_a8([a8_before, a8_now])
    vdv_day = combine_vdv([vdv_before, vdv_now])
    lim = {n: _get(limits, n) for n in LIMIT_FIELDS}
    a8_txt = (f"today's A(8) would be {a8_day:.3g} m/s² (earlier {a8_before:.3g}, "
              f"this protocol {a8_now:.3g})")
    vdv_txt = (f"today's VDV would be {vdv_day:.3g} m/s^1.75 (earlier {vdv_before:.3g}, "
               f"this protocol {vdv_now:.3g})")
    if a8_day > lim["a8_limit_m_s2"]:
        st, why = "refuse", f"{a8_txt}, above the limit value {lim['a8_limit_m_s2']:g} m/s²"
    elif vdv_day > lim["vdv_limit_m_s175"]:
        st, why = "refuse", f"{vdv_txt}, above the limit value {lim['vdv_limit_m_s175']:g} m/s^1.75"
    elif a8_day > lim["a8_action_m_s2"]:
        st, why = "warning", f"{a8_txt}, above the action value {lim['a8_action_m_s2']:g} m/s²"
    elif vdv_day > lim["vdv_action_m_s175"]:
        st, why = "warning", f"{vdv_txt}, above the action value {lim['vdv_action_m_s175']:g} m/s^1.75"
    else:
        st, why = "ok", (f"today's A(8) {a8_day:.3g} m/s² and VDV {vdv_day:.3g} m/s^1.75 are "
                         "below the action values")
    return ExposureCheck(st, why, a8_day, vdv_day)
