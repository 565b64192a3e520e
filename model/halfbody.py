"""The fast frequency response of a left/right symmetric model: the half body, from the platform.

Where left and right are equal (every model built from measurements: one set of measurements
gives both sides), the response is too: T_left = T_right, as the solution of
``Z T = (K + jωC) 1`` is unique and the mirror maps the system onto itself. The left masses
then drop out (:data:`HALF`): the two legs are one chain from the platform to LT, the arms one
branch on UT, and both feet's links one link to the platform. That tree has one root, the
platform, whose T = 1 is known, so eliminating towards it (the impedance method, thesis §2.3:
``z_p ← z_p − a b k*² / z_i``) leaves no right-hand side, and the substitution back is a
product: T of a mass is ``p T`` of its neighbour towards the platform, ``p = a k* / z`` (z the
mass's dynamic stiffness with everything beyond it eliminated, a the copies of that neighbour
the mass is linked to, b the copies of the mass linked to the neighbour). No sum of terms in
the substitution. The same evaluation in extended precision from the same coefficients agrees
with it to 1e-13 for Models 1, 3, 4 and to 3e-11 for Model 2, whose upper-body responses fall
to 1e-10 of the input at 200 Hz (tests/test_model_fast.py).

Speed: one product with the powers of s gives the 26 rows' values, 13 numpy calls eliminate,
one division gives every ratio, 3 calls multiply them out: about 20 calls of ~0.3 µs on rows
of 37 values at the protocol's grid, each on contiguous rows of the same shape (a call that
broadcasts costs about twice as much there; the ufuncs are called by name with their output
given, an operator costs more). A model's :func:`evaluator` keeps its working arrays and their
views (about 11.5 µs a call at 37 frequencies against 0.48 ms for the naive loop:
benchmarks/bench_model.py). :mod:`model.impedance` chooses this evaluation whenever the
coefficients are exactly symmetric, the whole tree's otherwise.
Units: as :mod:`model.impedance`.
"""
from __future__ import annotations

import numpy as np

from .elements import BASE_NAMES, FREE_NAMES, SPRING_TABLE
from .tree import mass_row, spring_row
from .workspace import Workspace, kept

#: the mirror pairs (right, left) of FREE_NAMES and of SPRING_TABLE
MIRROR_MASSES = (("RUA", "LUA"), ("RLA", "LLA"), ("RUL", "LUL"), ("RLL", "LLL"))
MIRROR_SPRINGS = (("K4", "K5"), ("K6", "K7"), ("K9", "K10"), ("K11", "K12"), ("K13", "K14"))
#: The half body (module docstring), rooted at the platform: each mass (the right one of a
#: pair), its neighbour towards the platform ("" the platform) and the spring between.
HALF = (("RLL", "", "K13"), ("RUL", "RLL", "K11"), ("LT", "RUL", "K9"), ("CT", "LT", "K8"),
        ("UT", "CT", "K3"), ("N", "UT", "K2"), ("RUA", "UT", "K4"), ("H", "N", "K1"),
        ("RLA", "RUA", "K6"))


def _plan():
    """Check :data:`HALF` against SPRING_TABLE and the mirror; return, per mass, a (copies of
    its neighbour it is linked to) and b (copies of it that its neighbour is linked to), and
    for each FREE_NAMES mass its row in HALF."""
    mirror = {x: y for pair in MIRROR_MASSES + (BASE_NAMES,) for x, y in (pair, pair[::-1])}
    springs = {name: (upper, lower) for name, upper, lower, _ in SPRING_TABLE}
    for right, left in MIRROR_SPRINGS:
        if tuple(mirror.get(n, n) for n in springs[right]) not in (springs[left],
                                                                    springs[left][::-1]):
            raise AssertionError(f"{right} and {left} are not mirror images")
    links = [(u, lo) for u, lo in springs.values()]
    a, b = [], []
    for mass, towards, spring in HALF:
        ends = set(springs[spring])
        other = towards or next(iter(ends - {mass}), "")
        if ends != {mass, other} or (not towards and other not in BASE_NAMES):
            raise AssertionError(f"{spring} does not link {mass} to {towards or 'the platform'}")
        if not towards:
            a.append(1), b.append(1)
            continue
        pair, own = {towards, mirror.get(towards, towards)}, {mass, mirror.get(mass, mass)}
        a.append(sum(1 for u, lo in links if {u, lo} & {mass} and {u, lo} & pair))
        b.append(sum(1 for u, lo in links if {u, lo} & {towards} and {u, lo} & own))
    names = [m for m, _, _ in HALF]
    parents = [names.index(t) if t else -1 for _, t, _ in HALF]
    if parents != [-1, 0, 1, 2, 3, 4, 4, 5, 6] or \
            sorted(names + [mirror[n] for n in names if n in mirror]) != sorted(FREE_NAMES):
        raise AssertionError("model.halfbody.block is written for the chain platform - "
                             "RLL - RUL - LT - CT - UT, with N - H and RUA - RLA on UT")
    rows = [names.index(n) if n in names else names.index(mirror[n]) for n in FREE_NAMES]
    return np.array(a, float), np.array(b, float), np.array(rows)


_A, _B, _UNORDER = _plan()
_SPRING_INDEX = {x[0]: j for j, x in enumerate(SPRING_TABLE)}
_Z_ROWS = np.array([mass_row(m) for m, _, _ in HALF])
_K_ROWS = np.array([spring_row(_SPRING_INDEX[s]) for _, _, s in HALF])
_RIGHT_ROWS = np.array([mass_row(r) for r, _ in MIRROR_MASSES]
                       + [spring_row(_SPRING_INDEX[r]) for r, _ in MIRROR_SPRINGS])
_LEFT_ROWS = np.array([mass_row(lo) for _, lo in MIRROR_MASSES]
                      + [spring_row(_SPRING_INDEX[lo]) for _, lo in MIRROR_SPRINGS])
#: rows of :func:`coefficients`: Z of the 9 masses of HALF, a k* of their links towards
#: the platform, then a b k*² of the links of HALF[1:] (what eliminating a mass takes from
#: its neighbour's Z)
ROWS = 3 * len(HALF) - 1


def coefficients(coef):
    """The half body's coefficients (26, ..., 3) from :func:`model.tree.coefficients`
    (30, ..., 3), or None when left and right differ in any model of the batch (exactly equal
    values are required; a model built from one set of measurements has them)."""
    c = np.asarray(coef)
    if not np.array_equal(c[_RIGHT_ROWS], c[_LEFT_ROWS]):
        return None
    shape = (-1,) + (1,) * (c.ndim - 1)
    k = c[_K_ROWS[1:]]                              # k, c, 0 (N/m, N s/m)
    square = np.empty_like(k)                       # (k + s c)² = k² + 2kc s + c² s²
    np.multiply(k[..., 0], k[..., 0], square[..., 0])
    np.multiply(k[..., 0], 2.0 * k[..., 1], square[..., 1])
    np.multiply(k[..., 1], k[..., 1], square[..., 2])
    return np.concatenate([c[_Z_ROWS], c[_K_ROWS] * _A.reshape(shape),
                           square * (_A * _B)[1:].reshape(shape)])


def block(half, powers) -> np.ndarray:
    """The transmissibility (..., F, 13), FREE_NAMES order, of the half body in one piece, from
    :func:`coefficients` (26, ..., 3) at the frequencies given by ``powers`` (3, F) (see
    :func:`model.impedance.powers_of_s`)."""
    return _Workspace((half @ powers.view(float)).view(complex)).run()   # as impedance._block


def from_values(A) -> np.ndarray:
    """:func:`block` from the rows' values at every frequency, A (26, ..., F) complex (any
    complex dtype; A is overwritten)."""
    return _Workspace(A).run()


def evaluator(half):
    """``freq_hz -> transmissibility (F, 13)`` for one model's :func:`coefficients` (26, 3) and
    a 1-D float array of frequencies (Hz): :func:`block`, with its working arrays and their
    views kept per number of frequencies and thread (:func:`model.workspace.kept`). Each call
    returns a new array."""
    return kept(half, _Workspace)


class _Workspace(Workspace):
    """The evaluation on the rows' values A (26, ..., F), overwritten: its working arrays and
    the views of rows it uses (rows of A: Z of RLL RUL LT CT UT N RUA H RLA 0-8, a k* 9-17,
    a b k*² of RUL LT CT UT N RUA H RLA 18-25)."""

    def __init__(self, A, powers=False):
        super().__init__(A, powers)
        shape = A.shape[1:]
        T = np.empty((9,) + shape, A.dtype)
        y = np.empty((2,) + shape, A.dtype)
        self.T = T
        self.views = (A[5:7], A[24:26], A[7:9], y, A[22:24], A[4], y[0], y[1],
                      A[3], A[21], A[2], A[20], A[1], A[19], A[0], A[18],
                      A[9:18], A[:9], T[:5], T[7:9], T[5:7], T[5:9], T[4])

    def run(self) -> np.ndarray:
        """Each line one numpy call on contiguous rows of the same shape for all subjects and
        frequencies (a call that broadcasts costs twice as much at the protocol's 37
        frequencies; the ufuncs are called by name: an operator costs more)."""
        (z_nu, kk_ha, z_ha, y, kk_nu, z_ut, y_n, y_ua, z_ct, kk_ut, z_lt, kk_ct, z_ul, kk_lt,
         z_ll, kk_ul, ka, z, chain, ends, t_nu, upper, t_ut) = self.views
        T = self.T
        y1 = y[0]
        _div(kk_ha, z_ha, y)                        # H, RLA onto N, RUA
        _sub(z_nu, y, z_nu)
        _div(kk_nu, z_nu, y)                        # N and both arms onto UT
        _sub(z_ut, y_n, z_ut)
        _sub(z_ut, y_ua, z_ut)
        _div(kk_ut, z_ut, y1)                       # down the chain to the feet
        _sub(z_ct, y1, z_ct)
        _div(kk_ct, z_ct, y1)
        _sub(z_lt, y1, z_lt)
        _div(kk_lt, z_lt, y1)                       # LT onto each upper leg (it has two)
        _sub(z_ul, y1, z_ul)
        _div(kk_ul, z_ul, y1)
        _sub(z_ll, y1, z_ll)
        _div(ka, z, T)                              # p: T = p T(towards the platform), 1 there
        _accumulate(chain, 0, None, chain)          # RLL RUL LT CT UT: products along the chain
        _mul(ends, t_nu, ends)                      # H, RLA: p p of N, RUA
        _mul(upper, t_ut, upper)                    # N RUA H RLA: times T of UT
        out = T.take(_UNORDER, 0)                   # FREE_NAMES order, node first (new array)
        return out.T if out.ndim == 2 else out.transpose(tuple(range(1, out.ndim)) + (0,))


_mul, _div, _sub, _accumulate = np.multiply, np.divide, np.subtract, np.multiply.accumulate
