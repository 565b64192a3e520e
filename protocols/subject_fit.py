"""The rig subject's own modes, fitted to the head/feet transmissibility measured so far, and the
apparent mass at the feet that follows from them (for :mod:`protocols.platform_gain`).

The predicting model's head/feet transmissibility ``T(s)`` and apparent mass ``M(s)`` (force
on the subject per platform acceleration, kg) share the body's poles:
``T(s) = Σ_k r_k / (s - p_k)`` and ``M(s) = D + Σ_k R_k / (s - p_k)`` (:class:`model.Modes`
with outputs ``("H", "force")``). A person unlike the model has other modes: a frequency and
a damping ratio per mode that no scale common to all of them reaches (in-50th-male against
us-50th-male: the whole-body mode 5.44 -> 6.32 Hz, ζ 0.19 -> 0.20; 18.4 -> 19.8 Hz;
27.23 -> 27.45 Hz; 34.5 -> 36.7 Hz: x 1.16, 1.075, 1.008, 1.063). The measured T is very
accurate (its |T| within ~0.03 % of the rig subject's) and complex, so it shows a mode's
frequency and damping directly, also from points below it.

Fit: each visible, underdamped mode pair of the model (:func:`visible_modes`) gets
``ln λ_k`` (its frequency scale), ``ln`` of its damping ratio's scale and a complex
``ln`` scale of its head residue (the mode shape is not the model's either), each held by a
prior (``SIGMA_LN_LAMBDA``, ``SIGMA_LN_ZETA``, ``SIGMA_RESIDUE``); least squares on the
measured T against the family, each point ± ``SIGMA_T`` x (|T| + ``T_FLOOR``) (the family
misses the subject's T by about that: the other modes' shapes; the floor keeps a deep
anti-resonance, |T| 0.03 at 22.5 Hz for us-50th-male, from deciding alone). The apparent
mass then has the fitted poles and the model's force residues (scaled with the mode's
frequency, as a uniformly stiffer body's would be): what is left of the subject's mass and
mode shapes, the physical form's ``μ``, ``λ`` and the residual's trend take up.

Offline (benchmarks/bench_prediction.py), in-50th-male on the us-50th-male model with the
subject's true poles and the model's residues: 33/37 steps within 0.8 % (22/37 with the
model's poles).
Units: Hz, rad/s for poles, kg for the apparent mass; T dimensionless.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

SIGMA_LN_SCALE = 0.15    # prior: the subject's frequency scale (ln), all modes
SIGMA_LN_LAMBDA = 0.1    # prior: a mode's frequency scale (ln) beyond it
SIGMA_LN_ZETA = 0.3      # prior: its damping ratio's scale (ln)
SIGMA_RESIDUE = 0.3      # prior: its head residue's complex scale (ln)
SIGMA_T = 0.01           # the family's miss of a subject's T, fraction of |T| + T_FLOOR
T_FLOOR = 0.2
MAX_ZETA = 0.95          # an adapted mode stays underdamped
VISIBLE = 1e-6           # a mode is visible where its visibility is above this x the largest
_PARAMS = 4              # per mode: ln λ, ln ζ scale, ln |residue| scale, its phase (rad)


def visible_modes(poles: np.ndarray, visibility: np.ndarray) -> list[int]:
    """Indices of the upper-half-plane poles of the visible, underdamped modes, by frequency."""
    big = visibility.max()
    out = [k for k, p in enumerate(poles)
           if p.imag > 1e-9 * abs(p) and visibility[k] > VISIBLE * big and -p.real / abs(p) < 0.5]
    return sorted(out, key=lambda k: abs(poles[k]))


class SubjectModes:
    """The model's modes (``modes``: a :class:`model.Modes` of the outputs ``("H", "force")``)
    and a fit of the adapted ones to measured head/feet transmissibilities."""

    def __init__(self, modes):
        p = np.asarray(modes.poles_rad_s, complex)
        self.residues = np.asarray(modes.residues, complex)
        self.feedthrough_kg = float(np.real(modes.feedthrough[1]))
        self.poles = p
        self.adapted = visible_modes(p, np.asarray(modes.visibility()))
        pair = set(self.adapted)
        for k in self.adapted:                    # and each one's conjugate
            pair.add(int(np.argmin(np.abs(p - np.conj(p[k])))))
        self.fixed = [k for k in range(len(p)) if k not in pair]
        self.theta = np.zeros(1 + _PARAMS * len(self.adapted))

    def _terms(self, theta: np.ndarray):
        """(poles, head residues, force residues) of the adapted modes (upper half-plane)."""
        k = np.array(self.adapted)
        th = theta[1:].reshape(-1, _PARAMS)
        p0 = self.poles[k]
        scale = np.exp(theta[0] + th[:, 0])
        zeta = np.minimum(MAX_ZETA, -p0.real / np.abs(p0) * np.exp(th[:, 1]))
        w = np.abs(p0) * scale
        p = w * (-zeta + 1j * np.sqrt(1.0 - zeta * zeta))
        r_h = self.residues[0, k] * scale * np.exp(th[:, 2] + 1j * th[:, 3])
        r_f = self.residues[1, k] * scale
        return p, r_h, r_f

    def response(self, freq_hz, theta: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(T, apparent mass kg) of the adapted modes at ``freq_hz`` (array), complex."""
        theta = self.theta if theta is None else theta
        s = 1j * 2.0 * math.pi * np.atleast_1d(np.asarray(freq_hz, float))
        p, r_h, r_f = self._terms(theta)
        a = 1.0 / (s[:, None] - p[None, :])
        b = 1.0 / (s[:, None] - np.conj(p)[None, :])
        t = a @ r_h + b @ np.conj(r_h)
        m = self.feedthrough_kg + a @ r_f + b @ np.conj(r_f)
        if self.fixed:
            g = math.exp(theta[0])
            c = g / (s[:, None] - g * self.poles[self.fixed][None, :])
            t = t + c @ self.residues[0, self.fixed]
            m = m + c @ self.residues[1, self.fixed]
        return t, m

    def mass_terms(self, theta: np.ndarray | None = None) -> tuple[float, np.ndarray, np.ndarray]:
        """The apparent mass as poles and residues: (feedthrough kg, poles rad/s, residues
        kg rad/s), ``M(s) = feedthrough + Σ residues / (s - poles)`` over every mode (the adapted
        ones and their conjugates, and the fixed ones): what :meth:`response` sums."""
        theta = self.theta if theta is None else theta
        p, _r_h, r_f = self._terms(theta)
        poles = [p, np.conj(p)]
        res = [r_f, np.conj(r_f)]
        if self.fixed:
            g = math.exp(theta[0])
            poles.append(g * self.poles[self.fixed])
            res.append(g * self.residues[1, self.fixed])
        return self.feedthrough_kg, np.concatenate(poles), np.concatenate(res)

    def fit(self, heads: dict[float, complex]) -> np.ndarray:
        """Fit the adapted modes to ``heads`` (Hz -> measured head/feet, complex); keeps and
        returns the parameters (zeros: the model's own modes)."""
        if not heads:
            return self.theta
        fs = np.array(sorted(heads))
        tm = np.array([heads[f] for f in fs])
        weight = 1.0 / (SIGMA_T * (np.abs(tm) + T_FLOOR))
        prior = np.concatenate([[SIGMA_LN_SCALE], np.tile(
            [SIGMA_LN_LAMBDA, SIGMA_LN_ZETA, SIGMA_RESIDUE, SIGMA_RESIDUE], len(self.adapted))])

        def residual(theta: np.ndarray) -> np.ndarray:
            d = (self.response(fs, theta)[0] - tm) * weight
            return np.concatenate([d.real, d.imag, theta / prior])

        sol = least_squares(residual, self.theta, x_scale=prior, xtol=1e-8, ftol=1e-8)
        self.theta = sol.x
        return self.theta

    def frequencies_hz(self, theta: np.ndarray | None = None) -> np.ndarray:
        """The adapted modes' undamped natural frequencies, Hz."""
        p = self._terms(self.theta if theta is None else theta)[0]
        return np.abs(p) / (2.0 * math.pi)
