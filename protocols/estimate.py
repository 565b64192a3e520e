"""Sine estimation at a known frequency (IEEE Std 1057 three-parameter fit) and the step estimate.

Model of a channel over the window: ``x[n] = a cos(ω t_n) + b sin(ω t_n) + c`` (+ harmonics
k = 2..K when asked, fitted jointly), ``t_n = (n + first_sample) / fs``, solved by linear least
squares. The complex amplitude (peak) is ``X = a − j b`` so that ``x = |X| cos(ω t + arg X) + c``;
``arg`` is the phase in radians (cosine reference). Lost samples (NaN or inf) are dropped from
the fit, never interpolated. The window should hold a whole number of cycles
(:func:`whole_cycles`): then the regressors are orthogonal and the standard uncertainties reduce
to the textbook ``u(|X|) = σ √(2/N)`` and ``u(arg X) = σ/|X| √(2/N)`` rad, with σ the rms of the
residual after the fundamental, its harmonics and the offset are removed (N − p degrees of
freedom). With gaps the uncertainties come from the exact least-squares covariance.
Assumption: the residual is white and uncorrelated between channels.
SNR (dB) = 20 log10(signal rms / residual rms), signal rms = |X|/√2.
:func:`fit_with_ring` fits the sine beside the free ringing of a lightly damped mode that a
frequency change excited (the first step's probe, the early fit of a step's settle).
Units: as the input (m/s² for accelerations), frequencies Hz, phases rad or deg as named.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

HARMONICS = 5          # THD from harmonics 2..5 (those below 0.45 fs)


@dataclass(frozen=True)
class SineFit:
    """The fit of one channel. Units of the input signal (peak amplitudes)."""

    amplitude: complex          # complex amplitude X (peak), x = |X| cos(ωt + arg X) + offset
    amplitude_peak: float       # |X|
    phase_rad: float            # arg X, (-π, π]
    offset: float               # fitted dc
    residual_rms: float         # rms of what no fitted term explains (harmonics removed)
    n: int                      # samples used (finite ones)
    u_amplitude_peak: float     # standard uncertainty of |X|
    u_phase_rad: float          # standard uncertainty of arg X, rad
    harmonics: tuple[complex, ...]   # complex amplitudes of 2f, 3f, ... (peak)
    thd: float                  # sqrt(sum |X_k|²) / |X|, fraction
    snr_db: float               # 20 log10((|X|/√2) / residual_rms)

    @property
    def phase_deg(self) -> float:
        return math.degrees(self.phase_rad)


@dataclass(frozen=True)
class StepEstimate:
    """Transmissibility head/feet of one measurement window."""

    transmissibility: float     # |H/F|
    phase_deg: float            # arg(H/F), degrees, (-180, 180]
    u_transmissibility: float   # standard uncertainty of |H/F| (absolute)
    u_phase_deg: float          # standard uncertainty of arg(H/F), degrees
    feet_m_s2_peak: float
    head_m_s2_peak: float
    snr_db: float               # head channel
    snr_feet_db: float
    thd_feet: float
    thd_head: float
    n_samples: int              # whole-cycle window length used (before dropping lost samples)
    feet: SineFit
    head: SineFit

    @property
    def u_transmissibility_rel(self) -> float:
        return self.u_transmissibility / self.transmissibility if self.transmissibility else math.inf


def whole_cycles(n_available: int, fs: float, f: float) -> int:
    """The largest number of samples ≤ n_available spanning a whole number of cycles of f at
    sample rate fs (rounded to the nearest sample); 0 when not even one cycle fits."""
    k = math.floor(n_available * f / fs + 1e-9)
    while k > 0:
        n = int(round(k * fs / f))
        if n <= n_available:
            return n
        k -= 1
    return 0


def sine_fit(x, fs: float, f: float, *, harmonics: int = HARMONICS, first_sample: int = 0) -> SineFit:
    """Fit a sine of known frequency f (Hz) to x sampled at fs (Hz); see the module doc.

    ``harmonics=1`` is the plain three-parameter fit (then THD is 0 and the residual holds any
    distortion). ``first_sample`` puts t = 0 at sample index 0 of the acquisition clock, so that
    phases of windows at different places are comparable. Raises ValueError when fewer finite
    samples than 2 x the number of parameters remain.
    """
    x = np.asarray(x, dtype=float)
    if not (fs > 0 and f > 0 and math.isfinite(fs) and math.isfinite(f)):
        raise ValueError(f"fs and f must be positive and finite (got fs={fs}, f={f})")
    orders = [k for k in range(1, max(1, harmonics) + 1) if k == 1 or k * f < 0.45 * fs]
    good = np.isfinite(x)
    n_idx = np.flatnonzero(good)
    p = 2 * len(orders) + 1
    if n_idx.size < 2 * p:
        raise ValueError(f"{n_idx.size} finite samples are too few for a {p}-parameter fit")
    y = x[good]
    phase = 2.0 * np.pi * f * ((n_idx + first_sample) / fs)
    cols = []
    for k in orders:
        cols += [np.cos(k * phase), np.sin(k * phase)]
    cols.append(np.ones_like(phase))
    M = np.column_stack(cols)
    # normal equations: the columns are near-orthogonal over >= 1 cycle, so the Gram matrix is
    # well conditioned, and this is ~10x faster than an SVD-based lstsq for tall M
    G_inv = np.linalg.inv(M.T @ M)
    coef = G_inv @ (M.T @ y)
    r = y - M @ coef
    N = y.size
    sigma = math.sqrt(float(r @ r) / (N - p))
    a, b = float(coef[0]), float(coef[1])
    X = complex(a, -b)
    A = abs(X)
    # covariance of (a, b): sigma² (MᵀM)⁻¹, top-left block
    cov = sigma ** 2 * G_inv[:2, :2]
    if A > 0:
        g_amp = np.array([a, b]) / A                   # d|X|/d(a, b)
        g_ph = np.array([b, -a]) / A ** 2              # d atan2(-b, a)/d(a, b)
        u_amp = math.sqrt(max(float(g_amp @ cov @ g_amp), 0.0))
        u_ph = math.sqrt(max(float(g_ph @ cov @ g_ph), 0.0))
    else:
        u_amp, u_ph = math.sqrt(float(np.trace(cov)) / 2.0), math.pi
    harm = tuple(complex(coef[2 * i], -coef[2 * i + 1]) for i in range(1, len(orders)))
    thd = math.sqrt(sum(abs(h) ** 2 for h in harm)) / A if A > 0 else math.inf
    snr = 20.0 * math.log10((A / math.sqrt(2.0)) / sigma) if sigma > 0 and A > 0 else \
        (math.inf if A > 0 else -math.inf)
    return SineFit(amplitude=X, amplitude_peak=A, phase_rad=math.atan2(X.imag, X.real),
                   offset=float(coef[-1]), residual_rms=sigma, n=N, u_amplitude_peak=u_amp,
                   u_phase_rad=u_ph, harmonics=harm, thd=thd, snr_db=snr)


def fit_last_cycles(x, fs: float, f: float, first_sample: int = 0) -> complex:
    """Complex amplitude X (peak, phase on the acquisition clock: ``x[0]`` is sample
    ``first_sample``) of the plain three-parameter fit (:func:`sine_fit`, ``harmonics=1``) over
    the *last* whole cycles of ``x`` (:func:`whole_cycles`). Level control and the safety
    conditions use this: the newest samples count.

    Returns ``nan+nanj`` when ``x`` holds less than one whole cycle of f or too few finite
    samples for the fit (every caller treats a non-finite amplitude as "no measurement": the
    level loop never raises the drive on it, a safety window skips it)."""
    x = np.asarray(x, dtype=float)
    n = whole_cycles(x.size, fs, f)
    if n == 0:
        return complex(math.nan, math.nan)
    try:
        return sine_fit(x[x.size - n:], fs, f, harmonics=1,
                        first_sample=first_sample + x.size - n).amplitude
    except ValueError:              # too few finite samples (lost on the wire)
        return complex(math.nan, math.nan)


def fit_amplitude(x, fs: float, f: float) -> float:
    """Peak amplitude of the sine at f (Hz) over the last whole cycles of ``x`` (units of x);
    nan when there is less than one whole cycle (see :func:`fit_last_cycles`)."""
    return abs(fit_last_cycles(x, fs, f))


@dataclass(frozen=True)
class RingFit:
    """:func:`fit_with_ring` of one window: ``amplitude`` the complex amplitude of the sine at
    the drive frequency (m/s² peak, phase at the window's first sample), the free ringing's
    frequency (Hz), decay rate (1/s) and amplitude at the window's start (m/s² peak), and the
    rms of what neither explains (m/s²)."""

    amplitude: complex
    ring_hz: float
    ring_decay_per_s: float
    ring_m_s2_peak: float
    residual_rms: float

    @property
    def ring_damping_ratio(self) -> float:
        """The ringing mode's damping ratio, decay / (2 pi frequency) (light damping)."""
        return self.ring_decay_per_s / (2.0 * math.pi * self.ring_hz)


def _finite(x, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """The finite samples of ``x`` and their times from its first sample (s)."""
    x = np.asarray(x, dtype=float)
    k = np.flatnonzero(np.isfinite(x))
    return x[k], k / fs


def _solve_with_ring(y: np.ndarray, t: np.ndarray, f: float, ring_hz: float,
                     ring_decay_per_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear least squares of ``y`` at times ``t`` (s) as cos and sin at ``f`` Hz, a constant,
    and cos and sin at ``ring_hz`` decaying at ``ring_decay_per_s``: (the five amplitudes,
    the residual)."""
    w, wr = 2.0 * math.pi * f, 2.0 * math.pi * ring_hz
    e = np.exp(-ring_decay_per_s * t)
    m = np.column_stack([np.cos(w * t), np.sin(w * t), np.ones_like(t),
                         e * np.cos(wr * t), e * np.sin(wr * t)])
    c, *_ = np.linalg.lstsq(m, y, rcond=None)
    return c, y - m @ c


def fit_with_ring(x: np.ndarray, fs: float, f: float) -> RingFit:
    """Least squares of ``x`` (m/s², sampled at ``fs`` Hz, NaN for lost samples) as a sine at
    ``f`` Hz, a constant and one exponentially decaying sine: the free ringing of a mode that a
    frequency change excited. Linear in the four amplitudes and the constant; the ringing's
    frequency (0.25 x ... 12 x f, at most 0.4 fs) and decay (0 ... 50 /s) by a coarse grid, then
    ``scipy.optimize.least_squares`` (variable projection: the amplitudes solved for each
    trial). Raises ValueError for fewer than 20 finite samples."""
    y, t = _finite(x, fs)
    if y.size < 20:
        raise ValueError(f"{y.size} finite samples are too few for a ringing fit")
    top_hz = min(12.0 * f, 0.4 * fs)

    def solve(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _solve_with_ring(y, t, f, p[0], p[1])

    grid = [(fn, decay) for fn in np.geomspace(0.25 * f, top_hz, 48) for decay in (0.3, 1.0, 3.0, 10.0)]
    start = min(grid, key=lambda p: float(np.sum(solve(np.array(p))[1] ** 2)))
    res = least_squares(lambda p: solve(p)[1], np.array(start), bounds=([0.2 * f, 0.0], [top_hz, 50.0]),
                        x_scale=[f, 1.0])
    c, r = solve(res.x)
    return RingFit(complex(c[0], -c[1]), float(res.x[0]), float(res.x[1]), float(math.hypot(c[3], c[4])),
                   float(np.sqrt(np.mean(r ** 2))))


def fit_with_known_ring(x: np.ndarray, fs: float, f: float, ring_hz: float,
                        ring_decay_per_s: float) -> float:
    """The amplitude (m/s² peak) of the sine at ``f`` Hz in ``x`` (m/s², sampled at ``fs`` Hz,
    NaN for lost samples) fitted beside a constant and the free ringing of a mode whose
    frequency (``ring_hz``) and decay (``ring_decay_per_s``, 1/s) are known (measured before,
    :func:`fit_with_ring`): linear least squares in the five amplitudes. Where the ringing is
    that of the mode, the level is known from a few cycles right after a move: on the
    simulated rig (the loaded platform's mode, 2.37 Hz, 1.08 /s; offline, the rig's own plant,
    sensor noise at 40 dB) 2-4 cycles from the end of a move's raise gave the settled level
    within 0.2 % at 2.5-5 Hz, where plain sine fits over them were off by up to 6 % (2.5 Hz).
    A window of fewer than 20 finite samples gives nan."""
    y, t = _finite(x, fs)
    if y.size < 20:
        return math.nan
    c, _r = _solve_with_ring(y, t, f, ring_hz, ring_decay_per_s)
    return float(math.hypot(c[0], c[1]))


def wrap_deg(phase_deg: float) -> float:
    """An angle in degrees wrapped to (-180, 180]."""
    w = math.fmod(phase_deg, 360.0)
    if w <= -180.0:
        w += 360.0
    elif w > 180.0:
        w -= 360.0
    return w


def phase_deg(z: complex) -> float:
    """arg(z) in degrees, in (-180, 180] (atan2 alone may give -180)."""
    return wrap_deg(math.degrees(math.atan2(z.imag, z.real)))


def estimate_step(feet, head, fs: float, f: float, *, first_sample: int = 0,
                  harmonics: int = HARMONICS) -> StepEstimate:
    """Estimate head/feet transmissibility from one window of aligned samples (m/s²).

    The window is cut to a whole number of cycles from its start (:func:`whole_cycles`); lost
    samples (NaN) are dropped per channel. Uncertainties: relative amplitude uncertainties of the
    channels and their phase uncertainties add in quadrature (independent noise).
    """
    feet = np.asarray(feet, dtype=float)
    head = np.asarray(head, dtype=float)
    if feet.shape != head.shape or feet.ndim != 1:
        raise ValueError(f"feet and head must be 1-D of equal length (got {feet.shape}, {head.shape})")
    n = whole_cycles(feet.size, fs, f)
    if n == 0:
        raise ValueError(f"{feet.size} samples at {fs:g} Hz hold less than one cycle of {f:g} Hz")
    F = sine_fit(feet[:n], fs, f, harmonics=harmonics, first_sample=first_sample)
    H = sine_fit(head[:n], fs, f, harmonics=harmonics, first_sample=first_sample)
    if F.amplitude_peak <= 0:
        raise ValueError("feet amplitude is zero: no transmissibility")
    ratio = H.amplitude / F.amplitude
    T = abs(ratio)
    # u(T)² = (u_H/|F|)² + (T u_F/|F|)²  (first-order propagation; finite also when |H| = 0)
    u_t = math.hypot(H.u_amplitude_peak, T * F.u_amplitude_peak) / F.amplitude_peak
    u_ph = math.degrees(math.hypot(H.u_phase_rad, F.u_phase_rad))
    return StepEstimate(transmissibility=T, phase_deg=phase_deg(ratio),
                        u_transmissibility=u_t, u_phase_deg=u_ph,
                        feet_m_s2_peak=F.amplitude_peak, head_m_s2_peak=H.amplitude_peak,
                        snr_db=H.snr_db, snr_feet_db=F.snr_db, thd_feet=F.thd, thd_head=H.thd,
                        n_samples=n, feet=F, head=H)


def samples_for_uncertainty(target_u: float, snr_db: float, fs: float, f: float,
                            snr_feet_db: float | None = None) -> int:
    """Samples (a whole number of cycles, at least one) for the relative standard uncertainty of
    |H/F| to reach ``target_u`` (fraction), with head SNR ``snr_db`` and feet SNR
    ``snr_feet_db`` (default: the same), white noise: (u_T/T)² = (10^(−SNR_H/10) + 10^(−SNR_F/10))/N.
    """
    if not (target_u > 0 and fs > 0 and f > 0):
        raise ValueError("target_u, fs and f must be positive")
    snr_f = snr_db if snr_feet_db is None else snr_feet_db
    need = (10.0 ** (-snr_db / 10.0) + 10.0 ** (-snr_f / 10.0)) / target_u ** 2
    cycles = max(1, math.ceil(need * f / fs - 1e-9))
    return int(round(cycles * fs / f))
