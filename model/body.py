"""The assembled vibratory model (:class:`BodyModel`): its matrices and responses (SI).

Coordinates for the dynamics are displacements of the 13 free masses *relative to the platform*
``z = x − x_b``: ``M z̈ + C ż + K z = −M 1 a_b`` (a rigid-body motion stretches no spring).
Transmissibility of the free masses ``T(ω) = (K + jωC − ω²M)⁻¹ (K + jωC) 1``; the feet move
with the platform (T = 1). The frequency response is evaluated by the impedance method on the
model's tree (:mod:`model.impedance`; what it needs of the model is computed once and kept,
:attr:`BodyModel.frf_coefficients`: 20x to 100x faster than a solve per frequency);
``method="direct"`` solves the 13 x 13 system per frequency instead (the reference).
Built by :func:`model.build_model` (module :mod:`model.build`).
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Sequence

import numpy as np
import scipy.linalg

from . import impedance
from .elements import BASE_NAMES, Segment, Spring
from .modal import TWO_PI, Modes, StateSpace, decay_time_constants_s, read_only
from .subject import SEGMENT_NAMES

METHODS = ("impedance", "direct")


def relative_response_direct(M, K, C, freq_hz) -> np.ndarray:
    """T = (K + jωC − ω²M)⁻¹ (K + jωC) 1 by one batched solve, shape (*f.shape, n)."""
    f = np.asarray(freq_hz, dtype=float)
    w = TWO_PI * f.reshape(-1)
    kc = K[None] + 1j * w[:, None, None] * C[None]
    Z = kc - (w * w)[:, None, None] * M[None]
    rhs = kc.sum(axis=2)[..., None]
    return np.linalg.solve(Z, rhs)[..., 0].reshape(f.shape + (M.shape[0],))


def state_matrices(M, K, C) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A (2n x 2n), B (2n), and the absolute-acceleration rows (n x 2n) of ``[z; ż]``."""
    n = M.shape[0]
    Minv = np.diag(1.0 / np.diag(M))
    acc_rows = np.hstack([-Minv @ K, -Minv @ C])   # absolute acceleration of the free masses
    A = np.block([[np.zeros((n, n)), np.eye(n)], [acc_rows]])
    B = np.concatenate([np.zeros(n), -np.ones(n)])
    return A, B, acc_rows


@dataclasses.dataclass(frozen=True, eq=False)
class BodyModel:
    """The 15-segment vibratory model; feet on the platform, 13 free masses (SI)."""

    subject_id: str
    variant: int
    convention: str
    segments: tuple[Segment, ...]
    springs: tuple[Spring, ...]
    free_names: tuple[str, ...]
    total_mass_kg: float
    mass_kg: np.ndarray
    stiffness_N_per_m: np.ndarray
    damping_N_s_per_m: np.ndarray
    notes: tuple[str, ...]
    base_mass_kg: float = 0.0          # RF + LF, moving with the platform

    # -- lookup ---------------------------------------------------------------------------
    def segment(self, name: str) -> Segment:
        for s in self.segments:
            if s.name == name:
                return s
        raise KeyError(name)

    def spring(self, name: str) -> Spring:
        for k in self.springs:
            if k.name == name:
                return k
        raise KeyError(name)

    def _index(self, name: str) -> int | None:
        """Index among free masses, or None for a foot (moves with the platform)."""
        if name in BASE_NAMES:
            return None
        if name not in self.free_names:
            raise ValueError(f"unknown segment {name!r} (one of {' '.join(SEGMENT_NAMES)})")
        return self.free_names.index(name)

    # -- undamped modes ---------------------------------------------------------------------
    def _eig(self):
        w2, phi = scipy.linalg.eigh(self.stiffness_N_per_m, self.mass_kg)
        order = np.argsort(w2)
        return w2[order], phi[:, order]

    def natural_frequencies_hz(self) -> np.ndarray:
        """Undamped natural frequencies (Hz), ascending (13)."""
        w2, _ = self._eig()
        return np.sqrt(np.clip(w2, 0.0, None)) / TWO_PI

    def mode_shapes(self) -> np.ndarray:
        """(13, 13) mass-normalised mode shapes (φᵀMφ = I); column j ↔ natural_frequencies_hz[j].

        Rows follow ``free_names``; sign fixed so that the largest component is positive.
        """
        _, phi = self._eig()
        idx = np.argmax(np.abs(phi), axis=0)
        sign = np.sign(phi[idx, np.arange(phi.shape[1])])
        return phi * sign

    # -- frequency response -----------------------------------------------------------------
    def frf_all(self, freq_hz, method: str = "impedance") -> np.ndarray:
        """Transmissibility of all 13 free masses, shape (*f.shape, 13), columns = free_names.

        ``method``: "impedance" (default: the fast tree elimination of :mod:`model.impedance`)
        or "direct" (a 13 x 13 solve per frequency, the reference)."""
        f = np.asarray(freq_hz, dtype=float)
        if method == "impedance":
            if f.ndim == 1:
                return self._frf(f)
            return self._frf(f).reshape(f.shape + (13,))
        if method == "direct":
            return relative_response_direct(self.mass_kg, self.stiffness_N_per_m,
                                            self.damping_N_s_per_m, f)
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")

    @functools.cached_property
    def frf_coefficients(self) -> np.ndarray:
        """What the impedance method needs of this model, kept: :func:`impedance.coefficients`
        of its masses, springs and dashpots (read-only)."""
        return read_only(impedance.coefficients(
            np.diag(self.mass_kg), [k.stiffness_N_per_m for k in self.springs],
            [k.damping_N_s_per_m for k in self.springs]))

    @functools.cached_property
    def _frf(self):
        """The impedance method's evaluation for this model (:func:`impedance.evaluator`):
        on the half body where left and right are equal, kept."""
        return impedance.evaluator(self.frf_coefficients)

    def transmissibility(self, freq_hz, to: str = "H", method: str = "impedance") -> np.ndarray:
        """Complex absolute acceleration of segment ``to`` over platform acceleration."""
        i = self._index(to)
        f = np.asarray(freq_hz, dtype=float)
        if i is None:
            return np.ones(f.shape, dtype=complex)
        return self.frf_all(f, method)[..., i]

    def apparent_mass_kg(self, freq_hz, method: str = "impedance") -> np.ndarray:
        """Force the platform exerts on the subject over platform acceleration (complex kg).

        F = Σ m_i ẍ_i over all 15 masses (feet move with the platform) → total mass as f → 0.
        """
        T = self.frf_all(freq_hz, method)
        return T @ np.diag(self.mass_kg) + self.base_mass_kg

    # -- time domain ------------------------------------------------------------------------
    def state_space(self, outputs: Sequence[str] = ("H",)) -> StateSpace:
        """States [z; ż] (relative displacement/velocity of the 13 free masses, m and m/s).

        Input: platform acceleration a_b (m/s²). Output ``<segment>``: absolute acceleration
        (m/s²); ``"force"``: force the platform exerts on the subject (N).
        """
        if isinstance(outputs, str):
            outputs = (outputs,)
        n = len(self.free_names)
        M = self.mass_kg
        A, B, acc_rows = state_matrices(M, self.stiffness_N_per_m, self.damping_N_s_per_m)
        Crows, Drows = [], []
        for name in outputs:
            if name == "force":
                Crows.append(np.diag(M) @ acc_rows)
                Drows.append([self.base_mass_kg])
                continue
            i = self._index(name)
            if i is None:
                Crows.append(np.zeros(2 * n))
                Drows.append([1.0])
            else:
                Crows.append(acc_rows[i])
                Drows.append([0.0])
        states = tuple(f"z_{x}" for x in self.free_names) + tuple(f"v_{x}" for x in self.free_names)
        return StateSpace(A=read_only(A), B=read_only(B[:, None]), C=read_only(np.array(Crows)),
                          D=read_only(np.array(Drows)), output_names=tuple(outputs),
                          state_names=states)

    def modes(self, outputs: Sequence[str] = ("H",)) -> Modes:
        """Poles (rad/s) and residues of the outputs' responses to platform acceleration:
        H(s) = feedthrough + Σ_k residues[:, k] / (s − poles_rad_s[k]) (:mod:`model.modal`)."""
        return self.state_space(outputs).modes()

    def poles(self) -> np.ndarray:
        """Eigenvalues of the state matrix (rad/s), 26."""
        return np.linalg.eigvals(self.state_space().A)

    def decay_time_constants_s(self, outputs: Sequence[str] | None = None,
                               rtol: float = 1e-6) -> np.ndarray:
        """1/(−Re p) for each damped mode, longest first, s.

        A complex-conjugate pole pair is one mode (counted once); an overdamped mode gives two
        real poles, each counted (the heavily damped legs and lower torso do this).

        ``outputs`` (optional, e.g. ``("H",)``): keep only the modes that those outputs can see,
        i.e. whose residue |c v w b| / |p| is above ``rtol`` times the largest one. Without it, all
        modes are returned (the slowest is then often an antisymmetric arm mode that no
        vertical platform input excites).
        """
        if outputs is None:
            return decay_time_constants_s(self.poles())
        return self.modes(outputs).decay_time_constants_s(rtol=rtol)

    # -- description ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "subject": self.subject_id,
            "variant": self.variant,
            "segments": [s.to_dict() for s in self.segments],
            "springs": [k.to_dict() for k in self.springs],
            "natural_frequencies_hz": [float(x) for x in self.natural_frequencies_hz()],
            "notes": list(self.notes),
        }
