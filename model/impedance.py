"""The fast frequency response: the impedance method on the model's tree (thesis §2.3).

The 13 free masses and the 14 springs form a tree (:mod:`model.tree`) whose only links to the
platform are K13 and K14 (the feet). The dynamic stiffness ``Z(ω) = K + jωC − ω²M`` therefore
has the tree's sparsity, and ``Z T = (K + jωC) 1`` (the transmissibility, see
:mod:`model.body`) is solved exactly by eliminating the leaves towards a root and substituting
back: no fill-in. This is the "impedance method" by which the thesis obtained its responses
(§2.3): each eliminated subtree is replaced by its dynamic stiffness seen from its parent,
``Z_p ← Z_p − k*² / Z_i`` with ``k* = k + jωc``.

Two evaluations, the same numbers to rounding (tests/test_model_fast.py):

- where left and right are exactly equal (every model built from one set of measurements, the
  damping fit with left and right tied, the prediction band's draws): the half body rooted at
  the platform (:mod:`model.halfbody`), about 20 numpy calls per evaluation;
- otherwise the whole tree rooted at LT, level by level (all nodes at one depth together: CT RUL
  LUL, then UT RLL LLL, then N RUA LUA, then H RLA LLA), about 30 numpy calls (:func:`_block`).

Both are vectorised over the frequencies and over a batch of subjects, so the number of calls
does not grow with the points. What does not depend on frequency is the coefficients (factors
of 1, s, s² of every k* and Z: :func:`model.tree.coefficients`, and the half body's from them),
which one product with the powers of s (:func:`powers_of_s`) turns into the values at every
frequency; a model keeps them (``BodyModel``: :func:`evaluator`). Large batches are evaluated in
cache-sized blocks (:data:`BLOCK_POINTS`). At the protocol's 37 frequencies a call is Python's
and numpy's per-call overhead, not arithmetic (benchmarks/bench_model.py).

Accuracy: tested against the 13 x 13 direct solve (tests/test_model_fast.py) to 1e-9 relative
for every output of Models 1, 3 and 4, and against an extended-precision reference; only Model
2's upper body above 40 Hz (|T| ≈ 1e-6 and below, the tissue-modulus torso isolates it)
differs from the direct solve by a few 1e-9, where the direct solve itself is off the reference
by as much (every evaluation in double, LAPACK's included, is off a 40-digit solve there by up
to 7e-10 at 40-80 Hz and 4e-8 at 200 Hz, while the half body's arithmetic adds at most 3e-11
to its double coefficients: see :mod:`model.halfbody`). The modal sum
of :mod:`model.modal` is not used for the FRF: its terms cancel where the response is tiny
(1e-6 relative error there for Model 2).
Units: kg, N/m, N·s/m, Hz in; dimensionless complex transmissibility out.
"""
from __future__ import annotations

import math

import numpy as np

from . import halfbody
from .tree import BLOCKS, ROWS, TREE, UNORDER_ROWS  # noqa: F401 - TREE, ROWS: the plan
from .tree import N_FREE as _N
from .tree import coefficients, coefficients_of_dashpots, fixed_coefficients  # noqa: F401

TWO_PI = 2.0 * np.pi


def transmissibility(mass_kg, spring_N_per_m, dashpot_N_s_per_m, freq_hz) -> np.ndarray:
    """Absolute acceleration of the 13 free masses over platform acceleration (complex).

    ``mass_kg`` (..., 13) in FREE_NAMES order; ``spring_N_per_m``, ``dashpot_N_s_per_m``
    (..., 14) in SPRING_TABLE order; leading dimensions are a batch of subjects.
    Returns (..., F, 13) for F = the flattened ``freq_hz``."""
    return response(coefficients(mass_kg, spring_N_per_m, dashpot_N_s_per_m), freq_hz)


def powers_of_s(freq_hz) -> np.ndarray:
    """(3, F) complex: 1, s, s² at s = j 2π f (exact: s² = −ω² + 0j) for the flattened
    ``freq_hz`` (Hz), for :func:`response_at`."""
    f = np.asarray(freq_hz, dtype=float).reshape(-1)
    powers = np.zeros((3, 2 * f.size))              # real and imaginary parts side by side
    powers[0, ::2] = 1.0
    w = powers[1, 1::2]
    _mul(f, TWO_PI, w)                              # s = 0 + jω
    _mul(w, _mul(f, -TWO_PI), powers[2, ::2])      # s² = −ω² + 0j
    return powers.view(complex)


def response(coef, freq_hz) -> np.ndarray:
    """The transmissibility (..., F, 13), FREE_NAMES order, from :func:`coefficients`
    (30, ..., 3) at the frequencies ``freq_hz`` (flattened, F). A left/right symmetric model
    (or batch: every model of it) is evaluated on the half body, any other on the whole tree."""
    half = halfbody.coefficients(coef)
    powers = powers_of_s(freq_hz)
    if half is not None:
        return response_at(half, powers, halfbody.block)
    return response_at(coef, powers)


def evaluator(coef):
    """``freq_hz -> transmissibility (F, 13)`` (F the flattened ``freq_hz``, Hz) for one
    model's :func:`coefficients` (30, 3), what a model keeps (``BodyModel``): where left and
    right are equal the half body's evaluation (:func:`model.halfbody.evaluator`), made once,
    the whole tree otherwise."""
    half = halfbody.coefficients(coef)
    if half is None:
        return lambda freq_hz: response_at(coef, powers_of_s(freq_hz))
    fast = halfbody.evaluator(half)

    def frf(freq_hz):
        f = np.asarray(freq_hz, dtype=float).reshape(-1)
        if f.size <= BLOCK_POINTS:
            return fast(f)
        return response_at(half, powers_of_s(f), halfbody.block)
    return frf


#: points (subjects x frequencies) evaluated per block: the working arrays of a block stay in
#: the processor's cache (measured on the project's 2 cores: 200 subjects x 37 frequencies in
#: blocks of 1024 points 1.8 ms, in blocks of 4096 4.4 ms, in one piece 2.6 ms)
BLOCK_POINTS = 1024


def response_at(coef, powers, block=None) -> np.ndarray:
    """:func:`response` at the frequencies given by their :func:`powers_of_s` (3, F), which a
    caller evaluating many models at the same frequencies keeps; ``block`` is the evaluation
    the coefficients are for (default: the whole tree's, :func:`coefficients`; the half body's
    is :func:`model.halfbody.block` for :func:`model.halfbody.coefficients`). Large batches
    are evaluated in blocks of about :data:`BLOCK_POINTS` points."""
    block = block or _block
    batch, n_f = coef.shape[1:-1], powers.shape[-1]
    n_b = math.prod(batch)
    if n_b * n_f <= BLOCK_POINTS:
        return block(coef, powers)
    flat = coef.reshape(coef.shape[0], n_b, 3)
    out = np.empty((n_b, n_f, _N), complex)
    step_b = max(1, BLOCK_POINTS // n_f)
    step_f = min(n_f, BLOCK_POINTS)
    for a in range(0, n_b, step_b):
        for b in range(0, n_f, step_f):
            out[a:a + step_b, b:b + step_f] = block(flat[:, a:a + step_b],
                                                    powers[:, b:b + step_f])
    return out.reshape(batch + (n_f, _N))


def _block(coef, powers) -> np.ndarray:
    """:func:`response_at` in one piece.

    Arrays are node first, (node, ..., F): every step below is one numpy operation on a slice
    of three nodes (one level of the tree) for all subjects and frequencies at once."""
    # (30, ..., F) at every s: real coefficients times the powers' real and imaginary parts
    # side by side (one real product, read back as complex: the same numbers, 2x faster)
    A = (coef @ powers.view(float)).view(complex)
    # one view per level (blocks of 3 rows), updated in place: each step is one numpy call
    zr, z1, z2, z3, z4, k1, k2, k3, k4, g = A.reshape((BLOCKS, 3) + A.shape[1:])
    q4 = k4 / z4                                    # H, RLA, LLA onto N, RUA, LUA
    z3 -= q4 * k4
    q3 = k3 / z3                                    # N, RUA, LUA onto UT
    z_ut = z2[0]
    z_ut -= (q3 * k3).sum(axis=0)
    q2 = k2 / z2                                    # UT, RLL, LLL onto CT, RUL, LUL
    z1 -= q2 * k2
    r2 = g / z2                                     # b / Z (0 for UT)
    b1 = q2 * g                                     # the push passed on to RUL, LUL (0 for CT)
    q1 = k1 / z1                                    # CT, RUL, LUL onto LT
    z0 = zr[0]
    z0 -= (q1 * k1).sum(axis=0)
    r1 = b1 / z1
    T = np.empty((5,) + z1.shape, complex)          # back, root first: T = q T_parent + b / Z
    t0, t1, t2, t3, t4 = T
    t_lt = t0[0]                                    # (outputs given by position: faster)
    np.divide((q1 * b1).sum(axis=0), z0, t_lt)
    np.multiply(q1, t_lt, t1)
    t1 += r1
    np.multiply(q2, t1, t2)
    t2 += r2
    np.multiply(q3, t2[0], t3)
    np.multiply(q4, t3, t4)
    out = T.reshape((15,) + T.shape[2:]).take(UNORDER_ROWS, 0)   # FREE_NAMES order, node first
    return out.T if out.ndim == 2 else out.transpose(tuple(range(1, out.ndim)) + (0,))


_mul = np.multiply
