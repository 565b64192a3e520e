"""The drive the loaded platform needs per feet acceleration (V per m/s² peak), predicted for a
new frequency before the drive moves there, with how far the prediction can be trusted.

Physics (electrodynamic exciter through a lever on a sprung platform, the subject standing on
it): the force per volt is a constant and the platform obeys ``M a = F - k x - c v - F_s`` with
``F_s = M_app(f) a``, the subject's apparent mass at the feet. So the drive per acceleration is

    |V / a|(f) = s |M - k / ω² - j c / ω + μ M_app(f / λ)|      (ω = 2π f)

with ``M_app`` the **predicting model's** apparent mass (``BodyModel.apparent_mass_kg``) and six
unknowns fitted to the converged steps: ``s`` (V/N), the platform's moving mass ``M`` (kg),
suspension stiffness ``k`` (N/m) and damping ``c`` (N s/m), and ``μ``, ``λ``: how much heavier
and how much stiffer (frequency scale) the person on the platform is than the model predicts.
A real plant differs from any such form (amplifier compression, a subject unlike the model), so
the fit's ratio to the measurement at the nearest converged step corrects it (the residual
varies slowly where the form is right). Without a model (``apparent_mass`` None) or with too
few points the prediction falls back on :class:`protocols.level.GainMemory`.

The uncertainty ``u`` (a fraction) of a prediction is what the predictions of this session
have actually missed by: the larger of the last two steps' realised errors, x1.5, at least
0.3 % (fit and noise), and large (0.9) until four frequencies are known or when the nearest
converged step is more than an octave away. The step runner aims at the prediction only when
``u`` is within the level tolerance, else below it (see :mod:`protocols.stepper`).
Units: Hz, V peak, m/s² peak, kg.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.optimize import least_squares

from protocols.level import GainMemory

UNKNOWN = 0.9             # the uncertainty of a prediction that rests on (almost) nothing
MIN_UNCERTAINTY = 0.003   # fit, noise and drift of a well-known plant, fraction
MIN_FREQUENCIES = 4       # distinct converged frequencies before the physical form is trusted
SAME_FREQUENCY = 0.01     # a frequency measured before, at a smaller level (the loop check)
LEARN_FRACTION = 0.5      # of the form's last miss taken off the next prediction
LOCAL_OCTAVES = 0.3       # a fit toward the next frequency weighs the points within ~this

_SCALE = np.array([50.0, 3e4, 300.0, 1.0, 0.2])        # typical M, k, c, μ, λ
_LOW = np.array([0.0, 0.0, 0.0, 0.3, 0.6])
_HIGH = np.array([5e3, 1e7, 1e5, 4.0, 1.6])
_STARTS = ((50.0, 0.0, 0.0, 1.0, 1.0), (50.0, 3e4, 300.0, 1.0, 1.0),
           (200.0, 1e5, 1e3, 1.0, 1.0), (20.0, 1e4, 100.0, 1.0, 1.0))


@dataclass(frozen=True)
class PlatformPrior:
    """The empty platform's dynamics referred to the platform (the rig's exciter, lever and
    platform without a subject), from an empty-platform calibration (the rig file's
    ``[platform]`` table): what the physical form's ``M``, ``k``, ``c`` and ``1/s`` are before
    any step has been measured.

    moving_mass_kg: moving mass, kg; stiffness_N_per_m: suspension stiffness, N/m;
    damping_N_s_per_m: viscous damping, N s/m; force_per_volt_N: platform force per volt of
    drive in the amplifier's linear range, N/V; relative_uncertainty: one standard deviation of
    each, as a fraction of it.
    """

    moving_mass_kg: float
    stiffness_N_per_m: float
    damping_N_s_per_m: float
    force_per_volt_N: float
    relative_uncertainty: float = 0.05


class PlatformGain:
    """Converged points (frequency Hz -> V per m/s² peak) and the prediction from them.
    ``platform``: the empty platform's calibration, when the rig file gives one."""

    def __init__(self, apparent_mass_kg: Callable[[float], complex] | None = None,
                 platform: PlatformPrior | None = None):
        self.platform = platform
        self.memory = GainMemory()
        self.errors: list[float] = []       # realised prediction errors (predicted / actual - 1)
        self._grid = self._mass = None
        if apparent_mass_kg is not None:          # tabulated once: 0.3 % apart in frequency
            self._grid = np.geomspace(0.1, 300.0, 2700)
            try:                                   # a vectorised model (BodyModel) at once
                mass = np.asarray(apparent_mass_kg(self._grid), dtype=complex)
            except (TypeError, ValueError):
                mass = None
            if mass is None or mass.shape != self._grid.shape:
                mass = np.array([complex(apparent_mass_kg(float(f))) for f in self._grid])
            self._mass = mass
        self.probes: dict[float, float] = {}   # probed frequency (Hz) -> its uncertainty
        self.form_errors: list[tuple[float, float]] = []   # (Hz, the form's own miss there)
        self._form_predictions: dict[float, float] = {}   # Hz -> the form's prediction
        self.last_source = "none"               # what the last prediction rested on
        self._fit: tuple[np.ndarray, float] | None = None
        self._fit_points: dict[float, float] = {}      # the points self._fit was made from
        self._last_q: np.ndarray | None = None
        self._worker: threading.Thread | None = None

    @property
    def points(self) -> dict[float, float]:
        return self.memory.points

    def __bool__(self) -> bool:
        return bool(self.memory)

    def remember(self, frequency_hz: float, drive_v_peak: float, feet_m_s2_peak: float,
                 predicted: float | None = None) -> None:
        """A converged step; with ``predicted`` (the V per m/s² predicted for it before), its
        realised prediction error is kept for the uncertainty of the next predictions."""
        if not (feet_m_s2_peak > 0 and drive_v_peak > 0):
            return
        self.memory.remember(frequency_hz, drive_v_peak, feet_m_s2_peak)
        self.probes.pop(float(frequency_hz), None)       # a converged step replaces a probe
        if predicted is not None and predicted > 0:
            actual = drive_v_peak / feet_m_s2_peak
            self.errors.append(predicted / actual - 1.0)
            form = self._form_predictions.get(float(frequency_hz))
            if form is not None:
                self.form_errors.append((float(frequency_hz), form / actual - 1.0))

    def remember_probe(self, frequency_hz: float, drive_v_peak: float, feet_m_s2_peak: float,
                       uncertainty: float, predicted: float | None = None) -> None:
        """A probe: the gain measured at a small drive at a frequency still to come, with its
        uncertainty (a fraction: transient left and noise). A step there predicts from it
        (:meth:`predict`, at least ``SAME_FREQUENCY``: the amplifier's gain changes a little
        with level); ``predicted`` (the physical form's prediction for it before) is a
        realised error of the form like a step's."""
        if not (feet_m_s2_peak > 0 and drive_v_peak > 0):
            return
        self.memory.remember(frequency_hz, drive_v_peak, feet_m_s2_peak)
        self.probes[float(frequency_hz)] = max(SAME_FREQUENCY, float(uncertainty))
        if predicted is not None and predicted > 0:
            self.errors.append(predicted / (drive_v_peak / feet_m_s2_peak) - 1.0)

    # ------------------------------------------------------------------ fitting in the background
    def start_fit(self, toward_hz: float | None = None) -> None:
        """Fit the physical form to the points known now in a background thread (a fit takes
        0.05-0.5 s of CPU; the engine keeps reading blocks and polling the controller, whose
        watchdog must hear from it, meanwhile). :meth:`predict` uses the newest finished fit
        (the form changes little from one point to the next); the nearest point's own value
        always comes from the points as they are then. ``toward_hz``: the frequency to be
        predicted next (the next step): the points near it weigh more (``LOCAL_OCTAVES``), so
        a subject unlike the model is fitted where it matters."""
        if self._mass is None or len(self.memory.points) < MIN_FREQUENCIES or self.fitting():
            return
        points = dict(self.memory.points)
        self._worker = threading.Thread(target=self._fit_now, args=(points, toward_hz),
                                        daemon=True, name="platform-gain-fit")
        self._worker.start()

    def fitting(self) -> bool:
        """True while a background fit runs (wait for it, reading blocks, before predicting)."""
        return self._worker is not None and self._worker.is_alive()

    def wait_fit(self, timeout_wall_s: float) -> None:
        """Wait up to ``timeout_wall_s`` of wall time for a running background fit (a warm fit
        takes ~10 ms; the first, from four starts, ~0.25 s). The engine's thread is held that
        long at most, far within the controller watchdog's time; on the simulated rig its
        clock waits meanwhile (back-pressure), so the prediction does not depend on how busy
        the host is unless a fit takes longer."""
        if self._worker is not None:
            self._worker.join(timeout_wall_s)

    def _fit_now(self, points: dict[float, float], toward_hz: float | None = None) -> None:
        fit = self._fitted_to(points, toward_hz)
        self._fit, self._fit_points = fit, points

    # ------------------------------------------------------------------ prediction
    def predict(self, frequency_hz: float) -> tuple[float | None, float]:
        """(V per m/s² peak or None when nothing is known, uncertainty as a fraction)."""
        f = float(frequency_hz)
        pts = self.memory.points
        if not pts:
            return None, UNKNOWN
        near = min(pts, key=lambda x: abs(math.log(x / f)))
        distance_oct = abs(math.log2(f / near))
        # the physical form once a background fit of enough points has finished (never fitted
        # here: a fit in the engine's thread would starve the controller's heartbeat)
        physical = (self._mass is not None and len(pts) >= MIN_FREQUENCIES
                    and self._fit is not None)
        if physical:
            q, s = self._fit
            g = s * self._shape(q, f) * pts[near] / (s * self._shape(q, near))
            self._form_predictions[f] = g
            # the form's misses run on from one step to the next where the subject differs
            # from the model (in-50th-male on the us-50th-male model: -0.8, -0.9, -1.2, -1.1 %
            # at 14-17 Hz): half the last miss, where it was within half an octave, is taken
            # off (learning the ratio of measured to predicted as the sweep goes)
            if self.form_errors:
                f_last, e_last = self.form_errors[-1]
                if abs(math.log2(f / f_last)) <= 0.5:
                    g /= 1.0 + LEARN_FRACTION * e_last
        else:
            g = self.memory.predict(f)
        if distance_oct < 0.01 and near in self.probes:  # probed here (a smaller level)
            self.last_source = "probe"
            return pts[near], self.probes[near]
        if distance_oct < 0.01 and not self.errors:    # measured here before (the loop check)
            self.last_source = "probe"
            return pts[near], SAME_FREQUENCY
        self.last_source = "physical" if physical else "memory"
        if not physical or distance_oct > 1.0 or not self.errors:
            return g, UNKNOWN
        if len(self.errors) == 1:                # one realised error: trusted three times it
            return g, min(max(MIN_UNCERTAINTY, 3.0 * abs(self.errors[0])), UNKNOWN)
        u = max(MIN_UNCERTAINTY, 1.5 * max(abs(e) for e in self.errors[-2:]))
        return g, min(u, UNKNOWN)

    def _mapp(self, f: np.ndarray | float, lam: float) -> np.ndarray:
        x = np.log(np.atleast_1d(np.asarray(f, float)) / lam)
        lg = np.log(self._grid)
        return np.interp(x, lg, self._mass.real) + 1j * np.interp(x, lg, self._mass.imag)

    def _shape(self, q: np.ndarray, f) -> np.ndarray | float:
        w = 2 * np.pi * np.atleast_1d(np.asarray(f, float))
        z = np.abs(q[0] - q[1] / w ** 2 - 1j * q[2] / w + q[3] * self._mapp(f, q[4]))
        return z if np.ndim(f) else float(z[0])

    def _fitted_to(self, points: dict[float, float],
                   toward_hz: float | None = None) -> tuple[np.ndarray, float]:
        """Least squares on log |V/a| over ``points`` (the scale s in closed form), from the
        last fit and one fixed start (four starts the first time); weakly held to μ = λ = 1
        where the points do not decide. With ``toward_hz`` each point weighs
        exp(-(octaves from it / LOCAL_OCTAVES)² / 2) (+0.001): where the form cannot follow
        the plant everywhere (a subject unlike the model: on the simulated rig the global
        fit's residual waves by ±7 %), it follows it near the next prediction (the median
        miss of in-50th-male on the us-50th-male model fell from 1.9 % to 0.8 % offline)."""
        fs = np.array(sorted(points))
        lg = np.log([points[f] for f in fs])
        prior = np.array([50.0, 0.0, 0.0, 1.0, 1.0])
        w = (np.ones_like(fs) if toward_hz is None else
             np.exp(-0.5 * (np.log2(fs / toward_hz) / LOCAL_OCTAVES) ** 2) + 1e-3)
        sw = np.sqrt(w)

        def residual(q: np.ndarray) -> np.ndarray:
            r = np.log(self._shape(q, fs)) - lg
            m = np.sum(w * r) / np.sum(w)
            return np.concatenate([sw * (r - m), 0.01 * (q[3:] - prior[3:]) / _SCALE[3:]])

        best = None
        starts = [np.array(x) for x in _STARTS] if self._last_q is None else \
            [np.clip(self._last_q, _LOW, _HIGH), np.array(_STARTS[1])]
        for start in starts:
            sol = least_squares(residual, start, bounds=(_LOW, _HIGH), x_scale=_SCALE)
            if best is None or sol.cost < best.cost:
                best = sol
        q = self._last_q = best.x
        s = float(np.exp(np.sum(w * (lg - np.log(self._shape(q, fs)))) / np.sum(w)))
        return q, s
