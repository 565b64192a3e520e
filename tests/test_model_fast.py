"""The fast frequency response (impedance method) against the direct 13 x 13 solve; the modal
form (poles, residues, decay times) as the one home used by the plan."""
import sys
import threading

import numpy as np
import pytest

from model import build_model, halfbody, impedance, modes, shipped_subjects
from model.body import relative_response_direct
from model.elements import FREE_NAMES, assemble

ALL = [(sid, v) for sid in sorted(shipped_subjects()) for v in (1, 2, 3, 4)]
GRID = np.concatenate([np.linspace(0.05, 80.0, 1500), [87.02, 127.70, 200.0]])


@pytest.fixture(scope="module")
def models():
    return {key: build_model(key[0], variant=key[1]) for key in ALL}


@pytest.mark.parametrize("key", ALL)
def test_impedance_method_equals_the_direct_solve(models, key):
    m = models[key]
    fast = m.frf_all(GRID)
    direct = m.frf_all(GRID, method="direct")
    assert fast.shape == direct.shape == (GRID.size, 13)
    # every output at every frequency, normwise over the 13 masses: 1e-9 relative
    normwise = np.linalg.norm(fast - direct, axis=1) / np.linalg.norm(direct, axis=1)
    assert normwise.max() < 1e-9
    rel = np.abs(fast - direct) / np.abs(direct)
    if key[1] != 2:
        assert rel.max() < 1e-9                   # and elementwise, every output
    else:
        # Model 2 (central torso at tissue modulus): the upper body hangs on a 0.45 kN/m spring
        # and its response is 1e-8..1e-6 of the input, where K_ii - ω² m_i cancels; in double
        # precision neither method reaches 1e-9 elementwise there. Against the exact answer
        # (the direct solve refined in extended precision), up to 50 Hz (the protocols' range):
        band = GRID <= 50.0
        ref = refined_direct(m, GRID[band])
        err_fast = (np.abs(fast[band] - ref) / np.abs(ref)).max()
        err_direct = (np.abs(direct[band] - ref) / np.abs(ref)).max()
        assert err_fast < 5e-9 and err_fast < 4 * err_direct
        assert normwise.max() < 1e-9


def refined_direct(m, f, rounds=3):
    """Direct solve with iterative refinement; the dynamic stiffness K + jωC − ω²M and the
    residuals in numpy's longdouble (forming K_ii − ω² m_i in double loses digits)."""
    L = np.longdouble
    w = 2 * np.pi * f.astype(L)
    M, K, C = (x.astype(L) for x in (m.mass_kg, m.stiffness_N_per_m, m.damping_N_s_per_m))
    kc = K[None] + 1j * w[:, None, None] * C[None]
    ZL = kc - (w * w)[:, None, None] * M[None]
    bL = kc.sum(axis=2)
    Z = ZL.astype(complex)
    x = np.linalg.solve(Z, bL.astype(complex)[..., None])[..., 0]
    for _ in range(rounds):
        r = bL - np.einsum("fij,fj->fi", ZL, x.astype(np.clongdouble))
        x = x + np.linalg.solve(Z, r.astype(complex)[..., None])[..., 0]
    return x


def test_impedance_solution_satisfies_the_equations_of_motion():
    """(K + jωC − ω²M) T = (K + jωC) 1 with the assembled matrices, to rounding."""
    m = build_model("us-50th-male")
    f = np.array([0.7, 5.3, 17.0, 41.0])
    T = m.frf_all(f)
    w = 2 * np.pi * f
    for i in range(f.size):
        kc = m.stiffness_N_per_m + 1j * w[i] * m.damping_N_s_per_m
        Z = kc - w[i] ** 2 * m.mass_kg
        assert np.allclose(Z @ T[i], kc.sum(axis=1), rtol=1e-12, atol=1e-9 * np.abs(kc).max())


def test_batches_of_subjects(models):
    keys = [("us-50th-male", 3), ("in-50th-male", 1), ("in-subject-mj", 4)]
    ms = [models[k] for k in keys]
    mass = np.stack([np.diag(x.mass_kg) for x in ms])
    k = np.stack([[s.stiffness_N_per_m for s in x.springs] for x in ms])
    c = np.stack([[s.damping_N_s_per_m for s in x.springs] for x in ms])
    f = np.linspace(1, 60, 40)
    T = impedance.transmissibility(mass, k, c, f)
    assert T.shape == (3, 40, 13)
    for i, x in enumerate(ms):
        # the same to rounding: one BLAS product forms k + jωc and K_ii + jωC_ii − ω²m_i, and
        # BLAS may take another kernel (fused multiply-add or not) for a stack than for one
        assert np.allclose(T[i], x.frf_all(f), rtol=1e-13, atol=0)
        d = relative_response_direct(x.mass_kg, x.stiffness_N_per_m, x.damping_N_s_per_m, f)
        assert np.allclose(T[i], d, rtol=1e-9, atol=0)


def test_method_is_checked(models):
    with pytest.raises(ValueError, match="method"):
        models[("us-50th-male", 3)].frf_all([1.0], method="modal")


@pytest.mark.parametrize("key", [("us-50th-male", 3), ("in-subject-mj", 1)])
def test_modes_reproduce_the_response_and_give_the_decay_times(models, key):
    m = models[key]
    md = m.modes(("H",))
    f = np.linspace(0.5, 40.0, 200)
    h = m.transmissibility(f, to="H")
    assert np.allclose(md.response(f)[0], h, rtol=1e-8, atol=0)
    ss = m.state_space(("H",))
    again = modes(ss.A, ss.B, ss.C, ss.D)
    assert np.array_equal(again.residues, md.residues)
    # decay times: 1 / -Re(p), conjugate pairs once, longest first
    tau = m.decay_time_constants_s(outputs=("H",))
    assert np.all(np.diff(tau) <= 0) and np.all(tau > 0)
    p = md.poles_rad_s
    seen = md.visibility() > 1e-6 * md.visibility().max()
    expect = sorted({round(float(-1 / x.real), 12) for x in p[seen]}, reverse=True)
    assert sorted({round(float(t), 12) for t in tau}, reverse=True) == expect
    assert m.decay_time_constants_s().max() >= tau.max()


@pytest.mark.parametrize("sides", ["equal", "one model's differ"])
def test_large_batches_are_evaluated_in_blocks_with_the_same_result(models, monkeypatch, sides):
    """A batch larger than impedance.BLOCK_POINTS is cut into blocks of subjects (and of
    frequencies, for a long grid); the result is the one-piece evaluation's (to rounding: BLAS
    may form k + jωc another way for another block shape); on the half body and, with one
    model's left and right different, on the whole tree."""
    ms = [models[("us-50th-male", 3)], models[("in-subject-mj", 2)], models[("in-50th-male", 4)]]
    mass = np.stack([np.diag(x.mass_kg) for x in ms])
    k = np.stack([[s.stiffness_N_per_m for s in x.springs] for x in ms])
    c = np.stack([[s.damping_N_s_per_m for s in x.springs] for x in ms])
    if sides != "equal":
        mass[1], k[1], c[1] = _asymmetric(ms[1])
    assert (halfbody.coefficients(impedance.coefficients(mass, k, c)) is None) == (sides != "equal")
    f = np.linspace(0.5, 80.0, 50)
    whole = impedance.transmissibility(mass, k, c, f)
    for points in (60, 20, 7):            # 1 subject per block; a block is part of the grid
        monkeypatch.setattr(impedance, "BLOCK_POINTS", points)
        assert np.allclose(impedance.transmissibility(mass, k, c, f), whole, rtol=1e-13, atol=0)
        assert np.allclose(impedance.transmissibility(mass[1], k[1], c[1], f), whole[1],
                           rtol=1e-13, atol=0)
    monkeypatch.undo()
    two_d = impedance.transmissibility(mass[None], k[None], c[None], f)
    assert two_d.shape == (1, 3, 50, 13) and np.allclose(two_d[0], whole, rtol=1e-13, atol=0)


def test_damping_model_keeps_masses_and_springs_and_changes_only_the_dashpots():
    """DampingModel at the subject's own modulus (the fit without --fit-modulus) keeps the
    masses' and springs' part; it equals the evaluation from all elements, and the model."""
    from model import load_subject
    from model.damping import DampingModel
    dm = DampingModel.from_subject(load_subject("us-50th-male"), 3)
    f = np.linspace(1.0, 60.0, 37)
    z = dm.damping_ratio * np.array([[1.0], [0.5], [1.7]])
    kept = dm.frf_all(z, f)
    general = dm.frf_all(z, f, np.ones(3))            # the modulus path: everything rebuilt
    assert np.allclose(kept, general, rtol=1e-13, atol=0)
    assert np.allclose(kept[0], dm.model.frf_all(f), rtol=1e-13, atol=0)
    assert not np.allclose(kept[1], kept[0], rtol=1e-3)


# -- the half body (left and right equal) and the whole tree ---------------------------------

def _whole_tree(m, f):
    return impedance.response_at(m.frf_coefficients, impedance.powers_of_s(f))


@pytest.mark.parametrize("key", ALL)
def test_every_shipped_model_is_evaluated_on_the_half_body_and_equals_the_whole_tree(models, key):
    """Every shipped model is left/right symmetric, so its kept evaluation is the half body's;
    it is the whole tree's evaluation to rounding (both to 1e-9 of the direct solve above)."""
    m = models[key]
    assert halfbody.coefficients(m.frf_coefficients) is not None
    half, whole = m.frf_all(GRID), _whole_tree(m, GRID)
    f = GRID[:impedance.BLOCK_POINTS]                 # one block: the very same numbers
    assert np.array_equal(m.frf_all(f), halfbody.block(halfbody.coefficients(m.frf_coefficients),
                                                        impedance.powers_of_s(f)))
    assert (np.abs(half - whole) / np.abs(whole)).max() < (1e-12 if key[1] != 2 else 1e-10)
    assert np.array_equal(half[:, FREE_NAMES.index("RUL")], half[:, FREE_NAMES.index("LUL")])


@pytest.mark.parametrize("key", ALL)
def test_half_body_arithmetic_adds_only_rounding(models, key):
    """The half body's evaluation in double against the same evaluation in extended precision
    from the same coefficients and the same s = jω: 1e-12 relative at every output and
    frequency (1e-13 measured); for Model 2, whose upper-body responses fall to 1e-10 of the
    input at 200 Hz, 1e-10 (3e-11 measured). What the direct solve and this evaluation differ
    from the exact answer by there (up to 4e-8) is the double coefficients', not the method's."""
    m = models[key]
    half = halfbody.coefficients(m.frf_coefficients)
    s = impedance.powers_of_s(GRID)[1].astype(np.clongdouble)      # the same s = jω
    h = half.astype(np.longdouble)
    values = h[:, 0:1] + h[:, 1:2] * s + h[:, 2:3] * (s * s)
    extended = halfbody.from_values(values.astype(np.clongdouble))
    fast = m.frf_all(GRID)
    assert (np.abs(fast - extended) / np.abs(extended)).max() < (1e-12 if key[1] != 2 else 1e-10)


def test_model2_head_above_40_hz_against_the_direct_solve_and_the_exact_answer(models):
    """Model 2's head above 40 Hz (|T| 3e-5 down to 1e-7: the tissue-modulus torso isolates it), up
    to the dense grid's 80 Hz, for every subject: within 1e-8 of the direct solve, and off the
    exact answer (the refined solve) by no more than twice as much as the direct solve is."""
    f = np.linspace(40.0, 80.0, 161)
    head = FREE_NAMES.index("H")
    for sid in sorted(shipped_subjects()):
        m = models[(sid, 2)]
        fast, direct = m.frf_all(f)[:, head], m.frf_all(f, method="direct")[:, head]
        ref = refined_direct(m, f)[:, head]
        assert np.abs(ref).max() < 1e-4
        assert (np.abs(fast - direct) / np.abs(direct)).max() < 1e-8
        err_fast = (np.abs(fast - ref) / np.abs(ref)).max()
        err_direct = (np.abs(direct - ref) / np.abs(ref)).max()
        assert err_fast < 1e-8 and err_fast <= max(2 * err_direct, 1e-9)


def _asymmetric(m, side_scale=1.01):
    """masses, springs, dashpots of ``m`` with the left leg's masses and springs 1 % heavier
    and stiffer (a model no measurement set gives; the whole tree must serve it)."""
    mass = np.diag(m.mass_kg).copy()
    k = np.array([s.stiffness_N_per_m for s in m.springs])
    c = np.array([s.damping_N_s_per_m for s in m.springs])
    for name in ("LUL", "LLL"):
        mass[FREE_NAMES.index(name)] *= side_scale
    for j, s in enumerate(m.springs):
        if s.name in ("K10", "K12", "K14"):
            k[j] *= side_scale
    return mass, k, c


def _direct(mass, k, c, f):
    return relative_response_direct(np.diag(mass), assemble(k), assemble(c), f)


@pytest.mark.parametrize("key", [("us-50th-male", 3), ("in-subject-mj", 2), ("in-50th-male", 4)])
def test_a_model_whose_left_and_right_differ_is_evaluated_on_the_whole_tree(models, key):
    mass, k, c = _asymmetric(models[key])
    coef = impedance.coefficients(mass, k, c)
    assert halfbody.coefficients(coef) is None
    f = GRID[GRID <= 80.0]
    T = impedance.evaluator(coef)(f)
    assert np.array_equal(T, impedance.transmissibility(mass, k, c, f))
    d = _direct(mass, k, c, f)
    normwise = np.linalg.norm(T - d, axis=1) / np.linalg.norm(d, axis=1)
    assert normwise.max() < 1e-9
    if key[1] != 2:
        assert (np.abs(T - d) / np.abs(d)).max() < 1e-9
    rul, lul = FREE_NAMES.index("RUL"), FREE_NAMES.index("LUL")
    assert not np.allclose(T[:, rul], T[:, lul], rtol=1e-4)       # the sides do differ


def test_a_batch_with_one_asymmetric_model_is_evaluated_on_the_whole_tree(models):
    ms = [models[("us-50th-male", 3)], models[("in-50th-male", 1)]]
    sym = [(np.diag(x.mass_kg), [s.stiffness_N_per_m for s in x.springs],
            [s.damping_N_s_per_m for s in x.springs]) for x in ms]
    asym = _asymmetric(ms[1])
    f = np.linspace(1.0, 60.0, 37)
    both = impedance.transmissibility(*(np.stack([a, b]) for a, b in zip(sym[0], asym)), f)
    assert np.allclose(both[0], ms[0].frf_all(f), rtol=1e-12, atol=0)
    assert np.allclose(both[1], _direct(*asym, f), rtol=1e-9, atol=0)
    stacked = [np.stack([a, b]) for a, b in zip(*sym)]    # both symmetric: the half body
    assert halfbody.coefficients(impedance.coefficients(*stacked)) is not None
    symmetric = impedance.transmissibility(*stacked, f)
    for i, x in enumerate(ms):
        assert np.allclose(symmetric[i], x.frf_all(f), rtol=1e-13, atol=0)


@pytest.mark.parametrize("tree", ["half body", "whole tree"])
def test_the_kept_evaluation_returns_new_arrays_and_serves_threads_alike(models, tree):
    """A model's kept evaluator reuses its working arrays per grid size and thread: every call
    returns a new array (an earlier result is not touched by a later call), a change of grid
    size or a second thread gets its own, and each result equals a fresh evaluation."""
    m = models[("us-50th-male", 3)]
    coef = m.frf_coefficients if tree == "half body" else impedance.coefficients(*_asymmetric(m))
    assert (halfbody.coefficients(coef) is None) == (tree == "whole tree")
    frf = impedance.evaluator(coef)
    f37, f50 = np.linspace(2.0, 80.0, 37), np.linspace(0.5, 60.0, 50)
    first = frf(f37)
    kept = first.copy()
    second = frf(f37 * 1.01)
    assert np.array_equal(first, kept) and not np.shares_memory(first, second)
    expect = {n: impedance.evaluator(coef)(f) for n, f in ((37, f37), (50, f50))}
    assert np.array_equal(frf(f50), expect[50]) and np.array_equal(frf(f37), expect[37])
    assert np.allclose(expect[37], impedance.response(coef, f37), rtol=1e-13, atol=0)
    results, errors = [], []

    def work(f, n):
        try:
            for _ in range(300):
                results.append(np.array_equal(frf(f), expect[n]))
        except Exception as exc:         # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=a) for a in ((f37, 37), (f50, 50), (f37, 37))]
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)           # threads switch inside evaluations
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(interval)
    assert not errors and len(results) == 900 and all(results)
