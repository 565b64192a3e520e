"""The model's tree and the impedance method's coefficients (what does not depend on f).

The 13 free masses and the 14 springs form a tree (Table 2.2: H–N–UT, UT–CT–LT, the arms on UT,
the legs on LT) whose only links to the platform are K13 and K14 (the feet). :data:`TREE` is
the elimination plan rooted at LT, computed once from SPRING_TABLE and checked against the tree
that :mod:`model.impedance` is written for. :func:`coefficients` are the factors of 1, s, s²
(s = jω) of every spring's k* = k + s c and every mass's Z = K_ii + s C_ii + s² m_i, in blocks
of three rows, one per level: linear in the masses, springs and dashpots; a model keeps them
(``BodyModel.frf_coefficients``), the damping fit keeps the masses' and springs' part
(:func:`fixed_coefficients`, :func:`coefficients_of_dashpots`).
Units: kg, N/m, N·s/m.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .elements import FREE_NAMES, SPRING_TABLE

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
N_FREE = len(TREE.nodes)


# The elimination below is written out for this tree (the thesis' Table 2.2): checked here.
_EXPECTED = (Level(1, 4, 0, None, True, True), Level(4, 7, None, 1, True, False),
             Level(7, 10, 4, None, False, True), Level(10, 13, None, 7, False, False))
if TREE.levels != _EXPECTED or TREE.ground != slice(5, 7):
    raise AssertionError("model.impedance._block is written for the tree LT <- (CT RUL LUL) "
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


def row_of(position: int, spring: bool = False) -> int:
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
    mm, mk, mc = (np.zeros((n, ROWS, 3)) for n in (N_FREE, len(SPRING_TABLE), len(SPRING_TABLE)))
    for p, node in enumerate(TREE.nodes):
        mm[node, row_of(p), 2] = 1.0                        # Z: s² m
    for row, j in enumerate(TREE.springs):
        for out, power in ((mk, 0), (mc, 1)):                # k, c: powers 0 and 1 of s
            if row < N_FREE - 1:                                 # the spring of position row + 1
                child = row + 1
                out[j, row_of(child, spring=True), power] = 1.0
                out[j, row_of(child), power] += 1.0                    # Z: on both ends
                out[j, row_of(_parent_position(child)), power] += 1.0
            else:                                            # a platform link
                p = TREE.ground.start + row - (N_FREE - 1)
                out[j, row_of(p), power] += 1.0
                out[j, 3 * _G_BLOCK + p - TREE.levels[1].start, power] = 1.0
    return tuple(x.reshape(x.shape[0], -1) for x in (mm, mk, mc))


#: for each free mass (FREE_NAMES order), its row among the 15 of the result's 5 blocks
UNORDER_ROWS = np.array([row_of(p) for p in TREE.unorder])


def _parent_position(child: int) -> int:
    for lev in TREE.levels:
        if lev.start <= child < lev.stop:
            return lev.parent if lev.parent is not None else lev.parent_start + child - lev.start
    raise AssertionError(child)


_MAP_MASS, _MAP_SPRING, _MAP_DASHPOT = _maps()


def coefficients(mass_kg, spring_N_per_m, dashpot_N_s_per_m) -> np.ndarray:
    """The frequency-independent part of an evaluation, (30, ..., 3) real: the :data:`ROWS`
    rows (the masses' Z = K_ii + s C_ii + s² m_i, the springs' k* = k + s c and the platform's
    push, level by level), the batch dimensions, and per row the factors of 1, s, s² (s = jω).
    Linear in the inputs: (..., 13) masses (kg), (..., 14) springs (N/m) and dashpots
    (N·s/m) in FREE_NAMES / SPRING_TABLE order. Keep it to evaluate one model again
    (:func:`model.impedance.response`); where only the dashpots change,
    :func:`coefficients_of_dashpots` adds them to a fixed part."""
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


def spring_row(j: int) -> int:
    """Row of :func:`coefficients` holding k + s c of spring ``j`` (SPRING_TABLE index)."""
    r = TREE.springs.index(j)
    if r < N_FREE - 1:
        return row_of(r + 1, spring=True)
    return 3 * _G_BLOCK + TREE.ground.start + r - (N_FREE - 1) - TREE.levels[1].start


def mass_row(name: str) -> int:
    """Row of :func:`coefficients` holding Z of free mass ``name``."""
    return row_of(TREE.nodes.index(FREE_NAMES.index(name)))
