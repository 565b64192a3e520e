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
frequency; a model keeps them, and its evaluator keeps its working arrays per grid size and
thread (``BodyModel``: :func:`evaluator`, :mod:`model.workspace`). Large batches are evaluated
in cache-sized blocks (:data:`BLOCK_POINTS`). At the protocol's 37 frequencies a call is
numpy's per-call overhead, not arithmetic: each step is one numpy call on contiguous rows
(benchmarks/bench_model.py: 11.5-12 µs a call on the half body, 14-15 µs on the whole tree,
against ~0.5 ms for the naive loop).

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
from .workspace import Workspace, kept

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
        fast, block, coef = kept(coef, _Tree), _block, np.asarray(coef)
    else:
        fast, block, coef = halfbody.evaluator(half), halfbody.block, half

    def frf(freq_hz):
        f = np.asarray(freq_hz, dtype=float).reshape(-1)
        if f.size <= BLOCK_POINTS:
            return fast(f)
        return response_at(coef, powers_of_s(f), block)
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
    """:func:`response_at` in one piece (the whole tree)."""
    # (30, ..., F) at every s: real coefficients times the powers' real and imaginary parts
    # side by side (one real product, read back as complex: the same numbers, 2x faster)
    return _Tree((coef @ powers.view(float)).view(complex)).run()


class _Tree(Workspace):
    """The whole tree's evaluation on the rows' values A (30, ..., F) of :func:`coefficients`
    (overwritten), node first: every step is one numpy call on the three nodes of a level (or
    the two loaded ones) for all subjects and frequencies; its working arrays and views."""

    def __init__(self, A, powers=False):
        super().__init__(A, powers)
        shape = A.shape[1:]
        q = np.empty((4, 3) + shape, A.dtype)       # q = k / z per level 1..4
        y = np.empty((3,) + shape, A.dtype)
        r = np.empty((2, 2) + shape, A.dtype)       # b / z of RUL LUL (level 1), RLL LLL (2)
        b = np.empty((2, 2) + shape, A.dtype)       # the push on RUL LUL; passed on to LT
        self.T = T = np.empty((5, 3) + shape, A.dtype)
        zr, z1, z2, z3, z4, k1, k2, k3, k4, g = A.reshape((BLOCKS, 3) + shape)
        q1, q2, q3, q4 = q
        self.views = (zr[0], z1, z2, z3, z4, k1, k2, k3, k4, g[1:], z1[1:], z2[1:], z2[0],
                      q1, q2, q3, q4, q1[1:], q2[1:], y, y[0], y[1], y[2], r[0], r[1],
                      b[0], b[1], b[1, 0], b[1, 1], T[0, 0], T[1], T[1, 1:], T[2], T[2, 1:],
                      T[2, 0], T[3], T[4])

    def run(self) -> np.ndarray:
        (z0, z1, z2, z3, z4, k1, k2, k3, k4, g, z1_legs, z2_legs, z_ut, q1, q2, q3, q4,
         q1_legs, q2_legs, y, y0, y1, y2, r1, r2, b1, bb, bb0, bb1, t_lt, t1, t1_legs, t2,
         t2_legs, t_ut, t3, t4) = self.views
        _div(k4, z4, q4)                            # H, RLA, LLA onto N, RUA, LUA
        _mul(q4, k4, y)
        _sub(z3, y, z3)
        _div(k3, z3, q3)                            # N, RUA, LUA onto UT
        _mul(q3, k3, y)
        _sub(z_ut, y0, z_ut)
        _sub(z_ut, y1, z_ut)
        _sub(z_ut, y2, z_ut)
        _div(k2, z2, q2)                            # UT, RLL, LLL onto CT, RUL, LUL
        _mul(q2, k2, y)
        _sub(z1, y, z1)
        _div(g, z2_legs, r2)                        # the feet's push b = g on RLL, LLL: b / Z
        _mul(q2_legs, g, b1)                        # and passed on to RUL, LUL
        _div(k1, z1, q1)                            # CT, RUL, LUL onto LT
        _mul(q1, k1, y)
        _sub(z0, y0, z0)
        _sub(z0, y1, z0)
        _sub(z0, y2, z0)
        _div(b1, z1_legs, r1)
        _mul(q1_legs, b1, bb)                       # the push reaching LT
        _add(bb0, bb1, t_lt)
        _div(t_lt, z0, t_lt)                        # T of LT; back: T = q T(parent) + b / Z
        _mul(q1, t_lt, t1)
        _add(t1_legs, r1, t1_legs)
        _mul(q2, t1, t2)
        _add(t2_legs, r2, t2_legs)
        _mul(q3, t_ut, t3)
        _mul(q4, t3, t4)
        T = self.T
        out = T.reshape((15,) + T.shape[2:]).take(UNORDER_ROWS, 0)   # FREE_NAMES order, node first
        return out.T if out.ndim == 2 else out.transpose(tuple(range(1, out.ndim)) + (0,))


_mul, _div, _sub, _add = np.multiply, np.divide, np.subtract, np.add
