"""The linear part of the rig as one discrete system, stepped in fixed blocks by matrix products.

Everything after the amplifier's static nonlinearity is linear and time-invariant, so exciter,
lever, platform, the standing subject (the model's state space, input platform acceleration,
outputs head acceleration and the force the platform exerts on the subject) and both nodes'
anti-alias filters form one continuous system

    input  i      coil current (A)
    states [x_p, v_p, z_subject..., aa_feet..., aa_head...]
    outputs [feet_m_s2 (anti-aliased), head_m_s2 (anti-aliased), platform_displacement_m]

Platform equation (platform-referred mass M, stiffness k, damping c, force per amp G):
``M a_p = G i - k x_p - c v_p - F_subject`` with ``F_subject = C_F z + D_F a_p``.
It is discretised exactly for a first-order-hold input (as ``scipy.signal.cont2discrete(...,
"foh")``, here with ``scipy.linalg.expm``: importing scipy.signal would cost the rig's start-up
about 0.7 s) and
stepped ``block`` samples at a time: ``y = O x + T u``, ``x' = Φ x + Γ u`` (C-speed products, no
Python loop per sample). The anti-alias filter is identical on both channels, so the head/feet
ratio at any frequency is exactly the subject's transmissibility.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import scipy.linalg

from sim_hardware.params import RigParams

OUT_FEET, OUT_HEAD, OUT_DISP = 0, 1, 2


@dataclasses.dataclass(frozen=True, eq=False)
class ContinuousPlant:
    """ẋ = A x + B i, y = C x + D i (SI; i in A)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray

    def frequency_response(self, freq_hz) -> np.ndarray:
        """Complex response per ampere, shape (3, n_freq): feet m/s², head m/s², displacement m."""
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
        s = 2j * np.pi * f
        n = self.A.shape[0]
        x = np.linalg.solve(s[:, None, None] * np.eye(n) - self.A[None],
                            np.broadcast_to(self.B, (f.size,) + self.B.shape))
        h = self.C[None] @ x + self.D[None]
        return h[:, :, 0].T


def butter_lowpass_ss(order: int, wc_rad_s: float):
    """(A, B, C, D) of the analog Butterworth low-pass of ``order`` with cutoff ``wc_rad_s``
    (rad/s, unity DC gain), in the controller canonical form: exactly
    ``scipy.signal.tf2ss(*scipy.signal.butter(order, wc_rad_s, analog=True))`` (tested)."""
    m = np.arange(-order + 1, order, 2)
    poles = -np.exp(1j * np.pi * m / (2 * order)) * wc_rad_s
    a = np.real(np.poly(poles))                   # a[0] == 1
    num = np.zeros(order + 1)
    num[-1] = wc_rad_s ** order
    A = np.zeros((order, order))
    A[0] = -a[1:]
    A[1:, :-1] = np.eye(order - 1)
    B = np.eye(order, 1)
    C = num[None, 1:] - np.outer(num[0], a[1:])
    D = np.array([[num[0]]])
    return A, B, C, D


def discretise_foh(A, B, C, D, dt_s: float):
    """(Ad, Bd, Cd, Dd) of the continuous system for a first-order-hold input over steps of
    ``dt_s`` (s): exactly ``scipy.signal.cont2discrete(..., method="foh")`` (tested)."""
    n, m = A.shape[0], B.shape[1]
    em = np.zeros((n + 2 * m, n + 2 * m))
    em[:n, :n] = A * dt_s
    em[:n, n:n + m] = B * dt_s
    em[n:n + m, n + m:] = np.eye(m)
    ms = scipy.linalg.expm(em)
    ms11, ms12, ms13 = ms[:n, :n], ms[:n, n:n + m], ms[:n, n + m:]
    return ms11, ms12 - ms13 + ms11 @ ms13, C, D + C @ ms13


def build_continuous(params: RigParams, subject_ss, sample_rate_hz: float) -> ContinuousPlant:
    """Couple exciter/lever/platform with the subject's state space (outputs ("H", "force"))."""
    names = tuple(subject_ss.output_names)
    iH, iF = names.index("H"), names.index("force")
    As, Bs = np.asarray(subject_ss.A, float), np.asarray(subject_ss.B, float)
    Cs, Ds = np.asarray(subject_ss.C, float), np.asarray(subject_ss.D, float)
    ns = As.shape[0]
    M = params.moving_mass_kg + float(Ds[iF, 0])     # base (feet) mass rides with the platform
    G, k, c = params.force_per_amp_N, params.stiffness_N_per_m, params.damping_N_s_per_m
    # anti-alias filter (analog Butterworth, unity DC gain)
    wc = 2 * np.pi * params.antialias_cutoff_fraction * sample_rate_hz
    Aa, Ba, Ca, Da = butter_lowpass_ss(params.antialias_order, wc)
    na = Aa.shape[0]
    n = 2 + ns + 2 * na
    sl_s = slice(2, 2 + ns)
    sl_f = slice(2 + ns, 2 + ns + na)
    sl_h = slice(2 + ns + na, n)
    # a_p = Kx x + Ki i
    Kx = np.zeros(n)
    Kx[0], Kx[1] = -k / M, -c / M
    Kx[sl_s] = -Cs[iF] / M
    Ki = G / M
    # a_H = Hx x + Hi i
    Hx = np.zeros(n)
    Hx[sl_s] = Cs[iH]
    Hx += Ds[iH, 0] * Kx
    Hi = Ds[iH, 0] * Ki
    A = np.zeros((n, n))
    B = np.zeros(n)
    A[0, 1] = 1.0
    A[1] = Kx
    B[1] = Ki
    A[sl_s, sl_s] += As
    A[sl_s] += np.outer(Bs[:, 0], Kx)
    B[sl_s] = Bs[:, 0] * Ki
    A[sl_f, sl_f] += Aa
    A[sl_f] += np.outer(Ba[:, 0], Kx)
    B[sl_f] = Ba[:, 0] * Ki
    A[sl_h, sl_h] += Aa
    A[sl_h] += np.outer(Ba[:, 0], Hx)
    B[sl_h] = Ba[:, 0] * Hi
    C = np.zeros((3, n))
    D = np.zeros(3)
    C[OUT_FEET, sl_f] = Ca[0]
    C[OUT_FEET] += Da[0, 0] * Kx
    D[OUT_FEET] = Da[0, 0] * Ki
    C[OUT_HEAD, sl_h] = Ca[0]
    C[OUT_HEAD] += Da[0, 0] * Hx
    D[OUT_HEAD] = Da[0, 0] * Hi
    C[OUT_DISP, 0] = 1.0
    return ContinuousPlant(A, B[:, None], C, D[:, None])


class BlockStepper:
    """The discretised plant stepped ``block`` samples per call (state carried between calls)."""

    def __init__(self, plant: ContinuousPlant, sample_rate_hz: float, block: int):
        dt = 1.0 / sample_rate_hz
        Ad, Bd, Cd, Dd = discretise_foh(plant.A, plant.B, plant.C, plant.D, dt)
        if np.max(np.abs(np.linalg.eigvals(Ad))) >= 1.0:
            raise ValueError("discretised rig plant is not stable")
        n, p, N = Ad.shape[0], Cd.shape[0], block
        powers = [np.eye(n)]
        for _ in range(N):
            powers.append(Ad @ powers[-1])
        O = np.stack([Cd @ powers[k] for k in range(N)])                 # (N, p, n)
        h = [Cd @ powers[k] @ Bd for k in range(N)]                        # Markov parameters
        T = np.zeros((N, p, N))
        for kk in range(N):
            T[kk, :, kk] = Dd[:, 0]
            for j in range(kk):
                T[kk, :, j] = h[kk - 1 - j][:, 0]
        self.block = N
        self.n_outputs = p
        self._O = O.reshape(N * p, n)
        self._T = T.reshape(N * p, N)
        self._Phi = powers[N]
        self._Gamma = np.stack([(powers[N - 1 - j] @ Bd)[:, 0] for j in range(N)], axis=1)
        self.x = np.zeros(n)

    def step(self, u: np.ndarray) -> np.ndarray:
        """Advance one block; ``u`` (block,) coil current (A). Returns (block, 3) outputs."""
        y = self._O @ self.x + self._T @ u
        self.x = self._Phi @ self.x + self._Gamma @ u
        return y.reshape(self.block, self.n_outputs)
