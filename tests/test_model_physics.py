"""Physics of the assembled model: limits, symmetry, energy balance, state space vs FRF."""
import numpy as np
import pytest

from model import (FREE_NAMES, SEGMENT_NAMES, build_model, shipped_subjects)

ALL = [(sid, v) for sid in sorted(shipped_subjects()) for v in (1, 2, 3, 4)]
SYM_PAIRS = [("RUA", "LUA"), ("RLA", "LLA"), ("RUL", "LUL"), ("RLL", "LLL")]
AXIAL = ("H", "N", "UT", "CT", "LT")


@pytest.fixture(scope="module")
def models():
    return {(sid, v): build_model(sid, variant=v) for sid, v in ALL}


@pytest.mark.parametrize("key", ALL)
def test_static_limits(models, key):
    m = models[key]
    f = np.array([1e-6, 1e-4])
    for name in SEGMENT_NAMES:
        assert np.allclose(m.transmissibility(f, to=name), 1.0, atol=1e-6), name
    am = m.apparent_mass_kg(f)
    assert np.allclose(am, m.total_mass_kg, rtol=1e-6)
    assert m.total_mass_kg == pytest.approx(sum(s.mass_kg for s in m.segments))


@pytest.mark.parametrize("key", ALL)
def test_matrices(models, key):
    m = models[key]
    M, K, C = m.mass_kg, m.stiffness_N_per_m, m.damping_N_s_per_m
    assert M.shape == K.shape == C.shape == (13, 13)
    assert np.allclose(K, K.T) and np.allclose(C, C.T)
    assert np.all(np.linalg.eigvalsh(K) > 0)          # grounded through the feet springs
    assert np.all(np.diag(M) > 0) and np.count_nonzero(M - np.diag(np.diag(M))) == 0
    # a rigid motion of all 13 masses only stretches the springs to the feet (K13, K14)
    row = K @ np.ones(13)
    expect = np.zeros(13)
    for k in m.springs:
        if k.between[1] in ("RF", "LF"):
            expect[FREE_NAMES.index(k.between[0])] += k.stiffness_N_per_m
    assert np.allclose(row, expect, rtol=1e-9, atol=1e-6 * K.max())


def test_feet_are_the_platform(models):
    m = models[("us-50th-male", 3)]
    f = np.linspace(0.5, 80, 50)
    assert np.array_equal(m.transmissibility(f, to="RF"), np.ones_like(f, dtype=complex))
    assert m.free_names == FREE_NAMES and len(FREE_NAMES) == 13
    assert [s.name for s in m.segments] == list(SEGMENT_NAMES)
    assert [k.name for k in m.springs] == [f"K{i}" for i in range(1, 15)]


@pytest.mark.parametrize("key", ALL)
def test_modes(models, key):
    m = models[key]
    f = m.natural_frequencies_hz()
    phi = m.mode_shapes()
    assert f.shape == (13,) and np.all(np.diff(f) >= 0) and np.all(f > 0)
    assert np.allclose(phi.T @ m.mass_kg @ phi, np.eye(13), atol=1e-8)
    w2 = (2 * np.pi * f) ** 2
    assert np.allclose(m.stiffness_N_per_m @ phi, m.mass_kg @ phi * w2, rtol=1e-7,
                       atol=1e-6 * m.stiffness_N_per_m.max())


@pytest.mark.parametrize("key", ALL)
def test_left_right_symmetric_modes(models, key):
    """Every mode is either symmetric (R = L) or antisymmetric (R = −L, trunk at rest)."""
    m = models[key]
    phi = m.mode_shapes()
    ix = {n: i for i, n in enumerate(FREE_NAMES)}
    n_anti = 0
    for j in range(13):
        v = phi[:, j] / np.abs(phi[:, j]).max()
        sym = all(abs(v[ix[r]] - v[ix[l]]) < 1e-6 for r, l in SYM_PAIRS)
        anti = all(abs(v[ix[r]] + v[ix[l]]) < 1e-6 for r, l in SYM_PAIRS) and \
            all(abs(v[ix[a]]) < 1e-6 for a in AXIAL)
        assert sym != anti, j
        n_anti += anti
    assert n_anti == 4      # arms (2) and legs (2) moving in opposition


def test_antisymmetric_modes_not_excited(models):
    m = models[("us-50th-male", 3)]
    f = np.linspace(1, 60, 200)
    T = m.frf_all(f)
    ix = {n: i for i, n in enumerate(FREE_NAMES)}
    for r, l in SYM_PAIRS:
        assert np.allclose(T[:, ix[r]], T[:, ix[l]], rtol=1e-9)


@pytest.mark.parametrize("key", ALL)
def test_energy_balance(models, key):
    """Steady state: mean power the platform puts in = mean power the dashpots dissipate."""
    m = models[key]
    f = np.array([1.0, 3.0, 5.5, 12.0, 27.0, 45.0])
    w = 2 * np.pi * f
    a_b = 1.0
    v_b = a_b / (1j * w)
    T = m.frf_all(f)                                  # absolute accelerations / a_b
    v = T * v_b[:, None]                              # absolute velocities of free masses
    force = m.apparent_mass_kg(f) * a_b               # platform on subject
    p_in = 0.5 * np.real(force * np.conj(v_b))
    vel = {n: v[:, i] for i, n in enumerate(FREE_NAMES)}
    vel["RF"] = vel["LF"] = v_b
    p_diss = sum(0.5 * k.damping_N_s_per_m * np.abs(vel[k.between[0]] - vel[k.between[1]]) ** 2
                 for k in m.springs)
    assert np.all(p_in > 0)
    assert np.allclose(p_in, p_diss, rtol=1e-8)


@pytest.mark.parametrize("key", ALL)
def test_state_space_matches_frf(models, key):
    m = models[key]
    outs = ("H", "CT", "RLL", "force", "LF")
    ss = m.state_space(outs)
    assert ss.input_name == "platform_acceleration_m_s2" and ss.output_names == outs
    assert ss.A.shape == (26, 26) and ss.B.shape == (26, 1)
    assert ss.C.shape == (5, 26) and ss.D.shape == (5, 1)
    f = np.linspace(0.1, 100, 300)
    s = 1j * 2 * np.pi * f
    # C (sI − A)^-1 B + D, independently of StateSpace.frequency_response
    X = np.linalg.solve(s[:, None, None] * np.eye(26) - ss.A, np.broadcast_to(ss.B, (f.size, 26, 1)))
    H = (ss.C @ X)[..., 0] + ss.D[:, 0]
    for i, name in enumerate(outs):
        ref = m.apparent_mass_kg(f) if name == "force" else m.transmissibility(f, to=name)
        assert np.allclose(H[:, i], ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max()), name
    assert np.allclose(ss.frequency_response(f), H.T)


def test_state_space_time_domain_steady_sine(models):
    """Filtering a platform sine through the state space gives |T| and phase at the head."""
    from scipy.signal import lsim
    m = models[("us-50th-male", 3)]
    ss = m.state_space(("H",))
    f0, fs = 5.0, 2000.0
    t = np.arange(0, 12.0, 1 / fs)
    u = np.sin(2 * np.pi * f0 * t)
    _, y, _ = lsim((ss.A, ss.B, ss.C, ss.D), u, t)
    T = m.transmissibility(f0)
    tail = t > 8.0
    expect = np.abs(T) * np.sin(2 * np.pi * f0 * t[tail] + np.angle(T))
    assert np.max(np.abs(y[tail] - expect)) < 2e-3 * np.abs(T)


def test_vectorised_shapes(models):
    m = models[("us-50th-male", 1)]
    f = np.linspace(1, 50, 24).reshape(4, 6)
    assert m.transmissibility(f).shape == (4, 6)
    assert m.apparent_mass_kg(f).shape == (4, 6)
    assert np.allclose(m.transmissibility(f).ravel(), m.transmissibility(f.ravel()))
    assert np.ndim(m.transmissibility(7.0)) == 0
    with pytest.raises(ValueError):
        m.transmissibility(f, to="XX")


def test_decay_time_constants(models):
    m = models[("us-50th-male", 3)]
    tau = m.decay_time_constants_s()
    assert np.all(tau > 0) and np.all(np.diff(tau) <= 0)
    poles = m.poles()
    assert np.all(poles.real < 0)
    head = m.decay_time_constants_s(outputs=("H",))
    assert head.size < tau.size and head[0] < tau[0]     # invisible antisymmetric arm mode


def test_damping_per_segment_and_series(models):
    m = models[("us-50th-male", 3)]
    for s in m.segments:
        assert s.damping_N_s_per_m == pytest.approx(
            2 * s.damping_ratio * np.sqrt(s.stiffness_N_per_m * s.mass_kg))
    seg = {s.name: s for s in m.segments}
    k9 = m.spring("K9")
    b = [seg[n].damping_N_s_per_m for n in ("LT", "RUL")]
    assert k9.damping_N_s_per_m == pytest.approx(b[0] * b[1] / (b[0] + b[1]))
    assert m.spring("K13").damping_N_s_per_m == pytest.approx(seg["RF"].damping_N_s_per_m)


def test_to_dict_contract(models):
    import json
    d = models[("us-50th-male", 3)].to_dict()
    assert list(d) == ["subject", "variant", "segments", "springs", "natural_frequencies_hz",
                       "notes"]
    json.dumps(d)
    seg_keys = {"name", "shape", "a_cm", "b_cm", "c_cm", "volume_cm3", "mass_kg",
                "stiffness_kN_per_m", "damping_N_s_per_m"}
    assert all(seg_keys <= set(s) for s in d["segments"]) and len(d["segments"]) == 15
    assert all({"name", "between", "stiffness_kN_per_m", "damping_N_s_per_m"} <= set(k)
               for k in d["springs"])
    assert d["springs"][2]["between"] == ["UT", "CT"]
    assert d["natural_frequencies_hz"] == sorted(d["natural_frequencies_hz"])
