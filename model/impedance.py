"""The fast frequency response: the impedance method on the model's tree (thesis §2.3).

The 13 free masses and the 14 springs form a tree (Table 2.2: H–N–UT, UT–CT–LT, the arms on UT,
the legs on LT) whose only links to the platform are K13 and K14 (the feet). The dynamic
stiffness ``Z(ω) = K + jωC − ω²M`` therefore has the tree's sparsity, and ``Z T = (K + jωC) 1``
(the transmissibility, see :mod:`model.body`) is solved exactly by eliminating the leaves
towards a root and substituting back: no fill-in. This is the "impedance method" by which the
thesis obtained its responses (§2.3): each eliminated subtree is replaced by its dynamic
stiffness seen from its parent, ``Z_p ← Z_p − k*² / Z_i`` with ``k* = k + jωc``.

Speed: the masses are taken level by level (all nodes at one depth from the root LT together:
CT RUL LUL, then UT RLL LLL, then N RUA LUA, then H RLA LLA), so one elimination or
substitution step is one numpy operation on a (3, …, F) block, vectorised over the frequencies
and over a batch of subjects: about 30 numpy calls per evaluation whatever the number of
frequencies. What does not depend on frequency is :func:`coefficients` (the factors of 1, s,
s² of every k* and Z, in blocks of three rows, one per level), which one product with the
powers of s (:func:`powers_of_s`) turns into the values at every frequency; a model keeps it
(``BodyModel.frf_coefficients``), the damping fit keeps the masses' and springs' part
(:func:`fixed_coefficients`, :func:`coefficients_of_dashpots`). Large batches are evaluated in
cache-sized blocks (:data:`BLOCK_POINTS`). :data:`TREE` is the plan, computed once from
SPRING_TABLE and checked against the tree the evaluation is written for. At the protocol's 37
frequencies one call costs about as much as two solves of the 13 x 13 system (Python's and
numpy's per-call overhead, not arithmetic: benchmarks/bench_model.py).

Accuracy: tested against the 13 x 13 direct solve (tests/test_model_fast.py) to 1e-9 relative
for every output of Models 1, 3 and 4, and against a 40-digit reference; only Model 2's
head above 40 Hz (|T| ≈ 1e-6, the tissue-modulus torso isolates it) differs from the direct
solve by a few 1e-9, where the direct solve itself is off the reference by as much. The modal
sum of :mod:`model.modal` is not used for the FRF: its terms cancel where the response is tiny
(1e-6 relative error there for Model 2).
Units: kg, N/m, N·s/m, Hz in; dimensionless complex transmissibility out.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .elements import BASE_NAMES, FREE_NAMES, SPRING_TABLE

TWO_PI = 2.0 * np.pi
ROOT = "LT"


@dataclasses.dataclass(frozen=True)
class Level:
    """The nodes at one depth: tree positions ``start:stop`` (their springs to the parent at
    spring positions ``start - 1:stop - 1``); their parents either one node (``parent``) or
    the consecutive positions ``parent_start:parent_start + (stop - start)`` in the same order
    (``parent`` None); ``loaded``: some node of this level carries a platform load (its subtree
    holds a foot link); ``odd``: at an odd depth from the root."""

    start: int
    stop: int
    parent: int | None
    parent_start: int | None
    loaded: bool
    odd: bool = False            # at an odd depth from the root


@dataclasses.dataclass(frozen=True)
class Tree:
    """The elimination plan. Tree position p holds free mass ``nodes[p]`` (FREE_NAMES index);
    spring position s < 12 is the spring from tree position s + 1 to its parent, positions 12
    and up the platform links, ``springs[s]`` (SPRING_TABLE index); ``ground[g]`` is the tree
    position of platform link 12 + g; ``unorder`` maps tree order back to FREE_NAMES order."""

    nodes: tuple[int, ...]
    springs: tuple[int, ...]
    ground: slice
    levels: tuple[Level, ...]
    unorder: np.ndarray


def _plan() -> Tree:
    idx = {x: i for i, x in enumerate(FREE_NAMES)}
    adj: dict[int, list[tuple[int, int]]] = {i: [] for i in range(len(FREE_NAMES))}
    ground_links = []
    for j, (_, upper, lower, _) in enumerate(SPRING_TABLE):
        if upper in idx and lower in idx:
            adj[idx[upper]].append((idx[lower], j))
            adj[idx[lower]].append((idx[upper], j))
        else:
            ground_links.append((idx[upper] if upper in idx else idx[lower], j))
    parent, spring, depth = {idx[ROOT]: None}, {}, {idx[ROOT]: 0}
    frontier = [idx[ROOT]]
    while frontier:                                   # breadth first: depth of every node
        nxt = []
        for node in frontier:
            for other, j in adj[node]:
                if other not in depth:
                    parent[other], spring[other], depth[other] = node, j, depth[node] + 1
                    nxt.append(other)
        frontier = nxt
    if len(depth) != len(FREE_NAMES) or len(SPRING_TABLE) != len(FREE_NAMES) - 1 + len(ground_links):
        raise AssertionError("the springs of SPRING_TABLE do not form a tree over FREE_NAMES")
    nodes = [idx[ROOT]]
    loaded_nodes = {n for n, _ in ground_links}
    for n in list(loaded_nodes):                      # a load reaches the root through ancestors
        while parent[n] is not None:
            n = parent[n]
            loaded_nodes.add(n)
    levels = []
    for d in range(1, max(depth.values()) + 1):
        pos = {n: p for p, n in enumerate(nodes)}
        at_d = sorted((n for n in depth if depth[n] == d), key=lambda n: (pos[parent[n]], n))
        start = len(nodes)
        nodes += at_d
        parents = [pos[parent[n]] for n in at_d]
        if len(set(parents)) == 1:
            lev = Level(start, len(nodes), parents[0], None, False)
        elif parents == list(range(parents[0], parents[0] + len(parents))):
            lev = Level(start, len(nodes), None, parents[0], False)
        else:
            raise AssertionError(f"level {d}: parents {parents} are neither one node nor a run")
        levels.append(dataclasses.replace(lev, loaded=any(n in loaded_nodes for n in at_d),
                                          odd=bool(d % 2)))
    pos = {n: p for p, n in enumerate(nodes)}
    ground_pos = sorted(pos[n] for n, _ in ground_links)
    ground_links.sort(key=lambda t: pos[t[0]])
    if ground_pos != list(range(ground_pos[0], ground_pos[0] + len(ground_pos))):
        raise AssertionError("the platform links are not on consecutive tree positions")
    springs = tuple(spring[n] for n in nodes[1:]) + tuple(j for _, j in ground_links)
    return Tree(nodes=tuple(nodes), springs=springs,
                ground=slice(ground_pos[0], ground_pos[-1] + 1), levels=tuple(levels),
                unorder=np.argsort(nodes))


TREE = _plan()
_N = len(TREE.nodes)


# The elimination below is written out for this tree (the thesis' Table 2.2): checked here.
_EXPECTED = (Level(1, 4, 0, None, True, True), Level(4, 7, None, 1, True, False),
             Level(7, 10, 4, None, False, True), Level(10, 13, None, 7, False, False))
if TREE.levels != _EXPECTED or TREE.ground != slice(5, 7):
    raise AssertionError("model.impedance.response is written for the tree LT <- (CT RUL LUL) "
                         "<- (UT RLL LLL) <- (N RUA LUA) <- (H RLA LLA), feet on RLL LLL; "
                         f"SPRING_TABLE now gives {TREE}")
#: Rows of :func:`coefficients`, in 10 blocks of 3 (one level of the tree each): the diagonal
#: Z = K_ii + s C_ii + s² m_i of the root (LT, then 2 empty rows) and of levels 1..4 (blocks
#: 0-4); the springs k* = k + s c from the nodes of levels 1..4 to their parents (5-8); and the
#: platform's push g = k + s c of the foot links on the nodes of level 2 (9: UT's row empty).
BLOCKS = 10
ROWS = 3 * BLOCKS
_K_BLOCKS = (5, 6, 7, 8)
_G_BLOCK = 9


def _row_of(position: int, spring: bool = False) -> int:
    """Row of the Z (or, with ``spring``, the k*) of tree position ``position``."""
    if position == 0:
        assert not spring
        return 0
    level = next(i for i, lev in enumerate(TREE.levels) if lev.start <= position < lev.stop)
    block = _K_BLOCKS[level] if spring else level + 1
    return 3 * block + position - TREE.levels[level].start


def _maps() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The linear maps from mass (13), spring (14) and dashpot (14) values, FREE_NAMES and
    SPRING_TABLE order, to the coefficients (30 rows x 3 powers of s, flat)."""
    mm, mk, mc = (np.zeros((n, ROWS, 3)) for n in (_N, len(SPRING_TABLE), len(SPRING_TABLE)))
    for p, node in enumerate(TREE.nodes):
        mm[node, _row_of(p), 2] = 1.0                        # Z: s² m
    for row, j in enumerate(TREE.springs):
        for out, power in ((mk, 0), (mc, 1)):                # k, c: powers 0 and 1 of s
            if row < _N - 1:                                 # the spring of position row + 1
                child = row + 1
                out[j, _row_of(child, spring=True), power] = 1.0
                out[j, _row_of(child), power] += 1.0                    # Z: on both ends
                out[j, _row_of(_parent_position(child)), power] += 1.0
            else:                                            # a platform link
                p = TREE.ground.start + row - (_N - 1)
                out[j, _row_of(p), power] += 1.0
                out[j, 3 * _G_BLOCK + p - TREE.levels[1].start, power] = 1.0
    return tuple(x.reshape(x.shape[0], -1) for x in (mm, mk, mc))


#: for each free mass (FREE_NAMES order), its row among the 15 of the result's 5 blocks
_UNORDER = np.array([_row_of(p) for p in TREE.unorder])


def _parent_position(child: int) -> int:
    for lev in TREE.levels:
        if lev.start <= child < lev.stop:
            return lev.parent if lev.parent is not None else lev.parent_start + child - lev.start
    raise AssertionError(child)


_MAP_MASS, _MAP_SPRING, _MAP_DASHPOT = _maps()


def coefficients(mass_kg, spring_N_per_m, dashpot_N_s_per_m) -> np.ndarray:
    """The frequency-independent part of an evaluation, (30, ..., 3) real: the :data:`ROWS`
    rows (the masses' Z = K_ii + s C_ii + s² m_i, the springs' k* = k + s c and the platform's
    push, level by level), the batch dimensions, and per row the factors of 1, s, s² (s = jω). Linear in the inputs:
    (..., 13) masses (kg), (..., 14) springs (N/m) and dashpots (N·s/m) in FREE_NAMES /
    SPRING_TABLE order. Keep it to evaluate one model again (:func:`response`); where only
    the dashpots change, :func:`coefficients_of_dashpots` adds them to a fixed part."""
    m = np.asarray(mass_kg, dtype=float)
    k = np.asarray(spring_N_per_m, dtype=float)
    c = np.asarray(dashpot_N_s_per_m, dtype=float)
    return _arrange(m @ _MAP_MASS + k @ _MAP_SPRING + c @ _MAP_DASHPOT)


def coefficients_of_dashpots(fixed_flat, dashpot_N_s_per_m) -> np.ndarray:
    """:func:`coefficients` from the masses' and springs' part kept flat (``fixed_flat``, from
    :func:`fixed_coefficients`) and dashpots (..., 14) N·s/m."""
    return _arrange(fixed_flat + np.asarray(dashpot_N_s_per_m, dtype=float) @ _MAP_DASHPOT)


def fixed_coefficients(mass_kg, spring_N_per_m) -> np.ndarray:
    """The masses' and springs' part of :func:`coefficients`, flat (..., 90) real."""
    return (np.asarray(mass_kg, dtype=float) @ _MAP_MASS
            + np.asarray(spring_N_per_m, dtype=float) @ _MAP_SPRING)


def _arrange(flat: np.ndarray) -> np.ndarray:
    out = flat.reshape(flat.shape[:-1] + (ROWS, 3))
    return np.ascontiguousarray(np.moveaxis(out, -2, 0))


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
    (or batch) is evaluated on the half body (:func:`half_coefficients`), any other one on the
    whole tree."""
    half = half_coefficients(coef)
    powers = powers_of_s(freq_hz)
    if half is not None:
        return response_at(half, powers, _half_block)
    return response_at(coef, powers)


def evaluator(coef):
    """``freq_hz -> transmissibility (F, 13)`` for one model's :func:`coefficients` (30, 3),
    what a model keeps (``BodyModel``): the half body's coefficients computed once where left
    and right are equal, the whole tree's evaluation otherwise."""
    half = half_coefficients(coef)
    if half is None:
        return lambda freq_hz: response_at(coef, powers_of_s(freq_hz))
    half = np.ascontiguousarray(half)

    def frf(freq_hz):
        powers = powers_of_s(freq_hz)
        if powers.shape[1] <= BLOCK_POINTS:
            return _half_block(half, powers)
        return response_at(half, powers, _half_block)
    return frf


#: points (subjects x frequencies) evaluated per block: the working arrays of a block stay in
#: the processor's cache (measured on the project's 2 cores: 200 subjects x 37 frequencies in
#: blocks of 1024 points 1.8 ms, in blocks of 4096 4.4 ms, in one piece 2.6 ms)
BLOCK_POINTS = 1024


def response_at(coef, powers, block=None) -> np.ndarray:
    """:func:`response` at the frequencies given by their :func:`powers_of_s` (3, F), which a
    caller evaluating many models at the same frequencies keeps; ``block`` is the evaluation
    the coefficients are for (default: the whole tree's, :func:`coefficients`; the half
    body's: ``_half_block`` with :func:`half_coefficients`). Large batches are evaluated in
    blocks of about :data:`BLOCK_POINTS` points."""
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
    out = T.reshape((15,) + T.shape[2:]).take(_UNORDER, 0)     # FREE_NAMES order, node first
    return out.T if out.ndim == 2 else out.transpose(tuple(range(1, out.ndim)) + (0,))


# -- the half body: left and right equal ---------------------------------------------------
#: the mirror pairs (right, left) of FREE_NAMES and of SPRING_TABLE
MIRROR_MASSES = (("RUA", "LUA"), ("RLA", "LLA"), ("RUL", "LUL"), ("RLL", "LLL"))
MIRROR_SPRINGS = (("K4", "K5"), ("K6", "K7"), ("K9", "K10"), ("K11", "K12"), ("K13", "K14"))
#: The half body, rooted at the platform: each mass (the right one of a pair), its neighbour
#: towards the platform ("" the platform) and the spring between. Where left and right are equal
#: the response is too (T_left = T_right: the solution is unique and the mirror maps the system
#: onto itself), so the left masses drop out: the two legs are one chain from the platform to
#: LT, the arms one branch on UT, and both feet's links to the platform one link. The tree then
#: has one root, the platform, whose T = 1 is known: eliminating towards it leaves no right-hand
#: side, and T of a mass is p T of its neighbour with p = a k* / z (z: the mass's dynamic
#: stiffness with everything beyond it eliminated; a: copies of the neighbour it is linked to).
#: No sum of terms in the substitution: T is a product of such ratios, exact to rounding even
#: where it is tiny (Model 2's head).
HALF = (("RLL", "", "K13"), ("RUL", "RLL", "K11"), ("LT", "RUL", "K9"), ("CT", "LT", "K8"),
        ("UT", "CT", "K3"), ("N", "UT", "K2"), ("RUA", "UT", "K4"), ("H", "N", "K1"),
        ("RLA", "RUA", "K6"))


def _half_plan():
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
        raise AssertionError("model.impedance._half_block is written for the chain platform - "
                             "RLL - RUL - LT - CT - UT, with N - H and RUA - RLA on UT")
    rows = [names.index(n) if n in names else names.index(mirror[n]) for n in FREE_NAMES]
    return np.array(a, float), np.array(b, float), np.array(rows)


_HALF_A, _HALF_B, _HALF_UNORDER = _half_plan()
_FREE_INDEX = {x: i for i, x in enumerate(FREE_NAMES)}
_SPRING_INDEX = {x[0]: j for j, x in enumerate(SPRING_TABLE)}
_POSITION = {node: p for p, node in enumerate(TREE.nodes)}


def _spring_row(j: int) -> int:
    """Row of :func:`coefficients` holding k + s c of spring ``j`` (SPRING_TABLE index)."""
    r = TREE.springs.index(j)
    if r < _N - 1:
        return _row_of(r + 1, spring=True)
    return 3 * _G_BLOCK + TREE.ground.start + r - (_N - 1) - TREE.levels[1].start


def _mass_row(name: str) -> int:
    return _row_of(_POSITION[_FREE_INDEX[name]])


_HALF_Z_ROWS = np.array([_mass_row(m) for m, _, _ in HALF])
_HALF_K_ROWS = np.array([_spring_row(_SPRING_INDEX[s]) for _, _, s in HALF])
_RIGHT_ROWS = np.array([_mass_row(r) for r, _ in MIRROR_MASSES]
                       + [_spring_row(_SPRING_INDEX[r]) for r, _ in MIRROR_SPRINGS])
_LEFT_ROWS = np.array([_mass_row(lo) for _, lo in MIRROR_MASSES]
                      + [_spring_row(_SPRING_INDEX[lo]) for _, lo in MIRROR_SPRINGS])
#: rows of :func:`half_coefficients`: Z of the 9 masses of HALF, a k* of their links towards
#: the platform, then a b k*² of the links of HALF[1:] (what eliminating a mass takes from
#: its neighbour's Z)
HALF_ROWS = 3 * len(HALF) - 1


def half_coefficients(coef):
    """The half body's coefficients (26, ..., 3) from :func:`coefficients` (30, ..., 3), or
    None when left and right differ (in any model of the batch: exactly equal values are
    required, as the model builds them from one set of measurements)."""
    c = np.asarray(coef)
    if not np.array_equal(c[_RIGHT_ROWS], c[_LEFT_ROWS]):
        return None
    shape = (-1,) + (1,) * (c.ndim - 1)
    k = c[_HALF_K_ROWS[1:]]                              # k, c, 0 (N/m, N s/m)
    square = np.empty_like(k)                            # (k + s c)² = k² + 2kc s + c² s²
    np.multiply(k[..., 0], k[..., 0], square[..., 0])
    np.multiply(k[..., 0], 2.0 * k[..., 1], square[..., 1])
    np.multiply(k[..., 1], k[..., 1], square[..., 2])
    return np.concatenate([c[_HALF_Z_ROWS], c[_HALF_K_ROWS] * _HALF_A.reshape(shape),
                           square * (_HALF_A * _HALF_B)[1:].reshape(shape)])


def _half_block(half, powers) -> np.ndarray:
    """:func:`response_at` of the half body in one piece, from :func:`half_coefficients`.

    Rows of A (26, ..., F): Z of RLL RUL LT CT UT N RUA H RLA (0-8), a k* (9-17), a b k*² of
    RUL LT CT UT N RUA H RLA (18-25). Each line is one numpy call on contiguous rows of the same
    shape for all subjects and frequencies (a call that broadcasts costs twice as much at the
    protocol's 37 frequencies; the ufuncs are called by name: an operator costs more)."""
    A = (half @ powers.view(float)).view(complex)   # as in _block
    z_nu = A[5:7]
    _sub(z_nu, _div(A[24:26], A[7:9]), z_nu)       # H, RLA onto N, RUA
    y = _div(A[22:24], z_nu)                       # N and both arms onto UT
    z_ut = A[4]
    _sub(z_ut, y[0], z_ut)
    _sub(z_ut, y[1], z_ut)
    z_ct = A[3]                                    # down the chain to the feet
    _sub(z_ct, _div(A[21], z_ut), z_ct)
    z_lt = A[2]
    _sub(z_lt, _div(A[20], z_ct), z_lt)
    z_ul = A[1]                                    # LT onto each upper leg (it has two)
    _sub(z_ul, _div(A[19], z_lt), z_ul)
    z_ll = A[0]
    _sub(z_ll, _div(A[18], z_ul), z_ll)
    T = _div(A[9:18], A[:9])                       # p: T = p T(towards the platform); T = 1 there
    chain = T[:5]
    _accumulate(chain, 0, None, chain)             # RLL RUL LT CT UT: products along the chain
    ends = T[7:9]
    _mul(ends, T[5:7], ends)                       # H, RLA: p p of N, RUA
    upper = T[5:9]
    _mul(upper, T[4], upper)                       # N RUA H RLA: times T of UT
    out = T.take(_HALF_UNORDER, 0)                 # FREE_NAMES order, node first
    return out.T if out.ndim == 2 else out.transpose(tuple(range(1, out.ndim)) + (0,))


_mul, _div, _sub, _accumulate = np.multiply, np.divide, np.subtract, np.multiply.accumulate
