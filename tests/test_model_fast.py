"""The fast frequency response (impedance method) against the direct 13 x 13 solve; the modal
form (poles, residues, decay times) as the one home used by the plan."""
import numpy as np
import pytest

from model import build_model, impedance, modes, shipped_subjects
from model.body import relative_response_direct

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


def test_large_batches_are_evaluated_in_blocks_with_the_same_result(models, monkeypatch):
    """A batch larger than impedance.BLOCK_POINTS is cut into blocks of subjects (and of
    frequencies, for a long grid); the result is the one-piece evaluation's (to rounding: BLAS
    may form k + jωc another way for another block shape)."""
    ms = [models[("us-50th-male", 3)], models[("in-subject-mj", 2)], models[("in-50th-male", 4)]]
    mass = np.stack([np.diag(x.mass_kg) for x in ms])
    k = np.stack([[s.stiffness_N_per_m for s in x.springs] for x in ms])
    c = np.stack([[s.damping_N_s_per_m for s in x.springs] for x in ms])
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
