"""The head acceleration a subject's model predicts from the measured feet signal, sample by sample.

:class:`HeadPredictor` filters the feet (platform) acceleration, m/s², through the model's
state-space form (``BodyModel.state_space(("H",))``: input platform acceleration, output
absolute head acceleration, both m/s²), discretised **exactly** at the sample rate with a
first-order hold (``scipy.signal.cont2discrete(..., method="foh")``, the matrix exponential of
the augmented system). The first-order hold is exact for an input that is linear between
samples; a zero-order hold assumes a staircase and delays the output by half a sample (9° of
phase at 50 Hz sampled at 1 kHz), which would show as a false phase lag against the measured
head. The simulated rig discretises its plant the same way (``sim_hardware/plant.py``).

The state is carried across blocks and across gaps in the sample clock (a gap, e.g. acquisition
stopped during a rest, is bridged with zero input: the platform at rest). A block is filtered
with precomputed block matrices (``y = O x + T u``, ``x' = Φ x + Γ u``), so the cost per block
is two matrix-vector products, no Python loop per sample. Lost samples (NaN) are bridged by
linear interpolation for the filter's input, and the prediction at those samples is NaN.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model import SubjectError, build_model, parse_subject

#: blocks are filtered in pieces of at most this many samples (block-matrix size)
MAX_PIECE = 256


@dataclass
class _BlockMatrices:
    O: np.ndarray       # (n, states)  output from the initial state
    T: np.ndarray       # (n, n)       lower-triangular Toeplitz: output from the inputs
    Phi: np.ndarray     # (states, states)  state after n samples from the initial state
    Gam: np.ndarray     # (states, n)  state after n samples from the inputs


class HeadPredictor:
    """Discrete-time head prediction of one subject's model at one sample rate.

    ``A, B, C, D``: the continuous state space (SI), single input, single output (head).
    """

    def __init__(self, A, B, C, D, sample_rate_hz: float):
        self.sample_rate_hz = float(sample_rate_hz)
        A, B = np.asarray(A, float), np.asarray(B, float).reshape(-1, 1)
        C, D = np.asarray(C, float).reshape(1, -1), np.asarray(D, float).reshape(1, 1)
        import scipy.signal           # on first use: its import costs wbv's start-up about 1 s
        Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((A, B, C, D), 1.0 / self.sample_rate_hz,
                                                       method="foh")
        self.Ad, self.Bd = Ad, Bd[:, 0]
        self.Cd, self.Dd = Cd[0], float(Dd[0, 0])
        self.x = np.zeros(A.shape[0])
        self.next_sample: int | None = None      # sample index the state belongs to
        self._last_u = 0.0
        self._cache: dict[int, _BlockMatrices] = {}

    @classmethod
    def from_model(cls, model, sample_rate_hz: float) -> "HeadPredictor":
        ss = model.state_space(("H",))
        return cls(ss.A, ss.B, ss.C, ss.D, sample_rate_hz)

    def reset(self) -> None:
        self.x = np.zeros_like(self.x)
        self.next_sample = None
        self._last_u = 0.0

    def _matrices(self, n: int) -> _BlockMatrices:
        m = self._cache.get(n)
        if m is None:
            ns = self.Ad.shape[0]
            powers = np.empty((n + 1, ns, ns))
            powers[0] = np.eye(ns)
            for k in range(1, n + 1):
                powers[k] = powers[k - 1] @ self.Ad
            O = np.einsum("j,kjl->kl", self.Cd, powers[:n])               # C Ad^k
            h = np.concatenate([[self.Dd], O[:n - 1] @ self.Bd])         # impulse response
            idx = np.arange(n)
            lag = idx[:, None] - idx[None, :]
            T = np.where(lag >= 0, h[np.clip(lag, 0, n - 1)], 0.0)
            Gam = np.einsum("kjl,l->jk", powers[n - 1::-1][:n], self.Bd)  # Ad^(n-1-j) Bd
            m = _BlockMatrices(O, T, powers[n], Gam)
            self._cache[n] = m
        return m

    def _advance_gap(self, n_samples: int) -> None:
        """Carry the state over ``n_samples`` without data (zero input: platform at rest)."""
        if n_samples > 0:
            self.x = np.linalg.matrix_power(self.Ad, int(n_samples)) @ self.x
            self._last_u = 0.0

    def process(self, first_sample: int, feet_m_s2: np.ndarray) -> np.ndarray:
        """Predicted head acceleration, m/s², for the samples ``first_sample ...`` of
        ``feet_m_s2`` (m/s²). Blocks must come in sample order; a block that starts before the
        state's sample (a new session's clock) restarts from rest."""
        u = np.asarray(feet_m_s2, float)
        if self.next_sample is None or first_sample < self.next_sample:
            self.reset()
        elif first_sample > self.next_sample:
            self._advance_gap(first_sample - self.next_sample)
        lost = ~np.isfinite(u)
        if lost.any():
            u = _bridge(u, lost, self._last_u)
        y = np.empty(u.size)
        for a in range(0, u.size, MAX_PIECE):
            piece = u[a:a + MAX_PIECE]
            m = self._matrices(piece.size)
            y[a:a + piece.size] = m.O @ self.x + m.T @ piece
            self.x = m.Phi @ self.x + m.Gam @ piece
        if u.size:
            self._last_u = float(u[-1])
        self.next_sample = int(first_sample) + u.size
        y[lost] = np.nan
        return y


def _bridge(u: np.ndarray, lost: np.ndarray, before: float) -> np.ndarray:
    """Linear interpolation over lost samples; the value before the block at its start."""
    idx = np.arange(u.size)
    good = ~lost
    if not good.any():
        return np.full(u.size, before)
    return np.interp(idx, np.concatenate([[-1], idx[good]]),
                     np.concatenate([[before], u[good]]))


def predicting_model(subject_source: str, model_parameters: dict, *,
                     origin: str = "recording:/subject/source"):
    """(BodyModel or None, note): the session's predicting model rebuilt from the subject text
    and the variant (and convention, if recorded) in ``model_parameters``
    (``BodyModel.to_dict()``). The rebuilt model's natural frequencies are compared with the
    recorded ones; a difference (a model of another wbvlab version) is said in the note.
    None (and why) when the text is not a valid subject file."""
    params = model_parameters if isinstance(model_parameters, dict) else {}
    try:
        subject = parse_subject(subject_source or "", origin)
        kwargs = {"variant": int(params.get("variant", 3))}
        if params.get("convention"):
            kwargs["convention"] = str(params["convention"])
        model = build_model(subject, **kwargs)
    except (SubjectError, ValueError, TypeError, KeyError) as exc:
        return None, f"no predicted head signal: the model cannot be rebuilt ({exc})"
    recorded = np.asarray(params.get("natural_frequencies_hz") or [], float)
    mine = np.asarray(model.natural_frequencies_hz(), float)
    if recorded.size and (recorded.shape != mine.shape or
                          not np.allclose(np.sort(recorded), np.sort(mine), rtol=1e-6)):
        return model, ("the model rebuilt from the recorded subject differs from the recorded "
                       "one (natural frequencies); the predicted head uses the rebuilt model")
    return model, ""
