"""The thesis' published tables (3.4, 3.5, 3.6) against the model's own computation.

Where a printed value cannot be reproduced from its own formula, the test says so: either an
explicit comparison with the documented reason, or a strict xfail naming the misprint.
Tolerances: 0.5 % where the thesis rounds its inputs (it used E = 13.0 MPa where √(E_b E_t) is
13.019 MPa, +0.15 %, and prints semi-axes to 3-4 digits).
"""
import math

import pytest

from model import E_SEGMENT_PA, E_TISSUE_PA, build_model, load_subject
from model import geometry

E = E_SEGMENT_PA
REL = 5e-3
#: from Table 3.1 instead of the printed semi-axes: these differ by up to 0.4 % (e.g. upper-leg
#: c printed 27.93, (L2 − L17 − L23)/2 = 27.825 cm), on top of the 0.15 % E rounding.
ANTH_REL = 6e-3

# Table 3.4 (printed): name -> (a, b, c in cm, M kg, S kN/m)
TABLE_3_4 = {
    "H": (7.785, 7.785, 9.931, 3.044, 680.5),
    "N": (6.02, 6.02, 1.13, 0.207, 3576.0),
    "UT": (16.43, 11.66, 9.385, 9.105, 2279.0),
    "RUA": (5.239, 5.239, 18.77, 2.322, 163.0),
    "RLA": (4.629, 4.629, 24.33, 1.91, 98.1),
    "CT": (14.11, 10.76, 21.33, 16.33, 783.3),
    "LT": (17.72, 11.6, 12.11, 12.59, 1893.0),
    "RUL": (3.926, 3.926, 27.93, 7.827, 140.2),
    "RLL": (3.304, 5.304, 23.11, 3.443, 135.7),
    "RF": (4.674, 12.7, 6.909, 1.198, 938.0),
}
# Table 3.5 (printed): name -> (shape, a, b, c, M, S)
TABLE_3_5 = {
    "H": (7.785, 7.785, 9.931, 2.219, 681.05),
    "N": (6.02, 6.02, 1.13, 0.249, 6007.66),
    "UT": (16.45, 11.66, 9.385, 19.82, 2086.0),
    "RUA": (5.239, 5.239, 18.77, 2.83, 298.64),
    "RLA": (2.84, 4.629, 24.33, 1.76, 110.34),
    "CT": (14.11, 10.77, 21.55, 9.01, 1437.0),
    "LT": (17.72, 11.6, 12.11, 13.77, 3445.84),
    "RUL": (5.926, 8.04, 27.93, 7.29, 349.73),
    "RLL": (3.35, 5.72, 23.11, 2.26, 157.02),
    "RF": (4.674, 12.7, 6.909, 0.753, 958.0),
}
# Table 3.6 (printed), columns K1 K2 K3 K4,5 K6,7 K8 K9,10 K11,12 K13,14
TABLE_3_6_COLS = ("K1", "K2", "K3", "K4", "K6", "K8", "K9", "K11", "K13")
TABLE_3_6 = {
    1: (680.5, 1392.0, 584.2, 152.1, 98.1, 555.1, 130.5, 68.9, 958.0),
    2: (680.5, 1392.0, 0.454, 152.1, 98.1, 0.454, 130.5, 68.9, 958.0),
    3: (680.5, 1392.0, 295.02, 152.1, 98.1, 287.44, 130.5, 68.9, 958.0),
    4: (681.0, 1548.36, 950.86, 260.75, 110.34, 1014.09, 317.5, 108.36, 958.0),
}


def s_ellipsoid_kN(a, b, c, modulus=E):
    return geometry.stiffness_N_per_m("ellipsoid", a / 100, b / 100, c / 100, modulus) / 1e3


def rel(x, y):
    return abs(x / y - 1)


# ---------------------------------------------------------------------------- Table 3.4: S
@pytest.mark.parametrize("name", ["H", "N", "UT", "RUA", "RLA", "LT", "RLL"])
def test_table_3_4_stiffness_from_its_printed_semi_axes(name):
    a, b, c, _, s = TABLE_3_4[name]
    if name == "RLL":          # printed a = 3.304 is a misprint of 5.304 (a = b = L27/2π)
        a = b
    assert rel(s_ellipsoid_kN(a, b, c), s) < REL


def test_table_3_4_central_torso_printed_c_is_a_misprint():
    a, b, c, _, s = TABLE_3_4["CT"]
    # printed c = 21.33 gives +1.5 %; Table 3.2's (L17 + L18)/4 = 21.557 (Table 3.5 prints 21.55)
    # gives the printed S within 0.4 %.
    assert rel(s_ellipsoid_kN(a, b, c), s) > 0.01
    assert rel(s_ellipsoid_kN(a, b, 21.557), s) < REL


def test_table_3_4_upper_leg_printed_a_is_a_misprint():
    _, _, c, _, s = TABLE_3_4["RUL"]
    # printed a = b = 3.926 cm; L25/2π = 5.927 cm (Table 3.5 prints 5.926) gives the printed S.
    assert rel(s_ellipsoid_kN(3.926, 3.926, c), s) > 0.5
    assert rel(s_ellipsoid_kN(5.926, 5.926, c), s) < REL


@pytest.mark.xfail(strict=True, reason="Table 3.4 prints RF/LF S = 938.0 kN/m, but its own "
                   "semi-axes give 959.2 kN/m; Tables 3.5 and 3.6 use 958.0 (misprint 9[35]8)")
def test_table_3_4_foot_stiffness_as_printed():
    a, b, c, _, s = TABLE_3_4["RF"]
    assert rel(s_ellipsoid_kN(a, b, c), s) < REL


def test_table_3_4_foot_stiffness_supports_958():
    a, b, c, _, _ = TABLE_3_4["RF"]
    assert rel(s_ellipsoid_kN(a, b, c), 958.0) < REL


def test_table_3_4_from_anthropometry_table_3_4_convention():
    """Segments computed from Table 3.1 with the Table 3.4 convention (UT c = L17/4, feet c=L29)."""
    m = build_model("us-50th-male", variant=1, convention="table-3.4")
    for name in ("H", "UT", "RUA", "RLA", "CT", "LT", "RUL", "RLL"):
        assert rel(m.segment(name).stiffness_kN_per_m, TABLE_3_4[name][4]) < ANTH_REL, name
    assert rel(m.segment("RF").stiffness_kN_per_m, 958.0) < REL
    assert m.segment("UT").c_cm == pytest.approx(37.54 / 4)
    assert m.segment("RF").c_cm == pytest.approx(6.91)


def test_table_3_4_from_anthropometry_table_3_2_convention():
    """Table 3.2 as printed (default): the segments Table 3.4 did not change agree, UT and feet
    follow Table 3.2 (c = L17/2, L29/2): UT stiffness halves, feet double."""
    m = build_model("us-50th-male", variant=1)
    for name in ("H", "RUA", "RLA", "CT", "LT", "RUL", "RLL"):
        assert rel(m.segment(name).stiffness_kN_per_m, TABLE_3_4[name][4]) < ANTH_REL, name
    assert rel(m.segment("UT").stiffness_kN_per_m, TABLE_3_4["UT"][4] / 2) < REL
    assert rel(m.segment("RF").stiffness_kN_per_m, 2 * 958.0) < REL


def test_table_3_4_neck_not_reproducible_from_table_3_1():
    """Table 3.4's neck axes (6.02, 1.13 cm) are not Table 3.2 applied to Table 3.1:
    L9/2π = 6.040, (L1 − L2 − L6)/2 = 1.24 cm, which give 3284.5 kN/m, not 3576 (−8.2 %)."""
    m = build_model("us-50th-male", variant=1)
    n = m.segment("N")
    assert n.a_cm == pytest.approx(37.95 / (2 * math.pi))
    assert n.c_cm == pytest.approx(1.24)
    assert rel(n.stiffness_kN_per_m, 3576.0) > 0.05
    assert n.stiffness_kN_per_m == pytest.approx(3284.5, rel=1e-3)


def test_head_stiffness_formula():
    # S1 = π E a b / (c ln((c + d)/(c − d))), d = 0.95 c
    a = b = 0.07785
    c = 0.09931
    expect = math.pi * E * a * b / (c * math.log(1.95 / 0.05))
    assert s_ellipsoid_kN(7.785, 7.785, 9.931) * 1e3 == pytest.approx(expect)
    assert expect / 1e3 == pytest.approx(681.3, abs=0.1)
    assert E == pytest.approx(13.02e6, rel=1e-3)


# ---------------------------------------------------------------------------- Table 3.4: M
def test_table_3_4_masses_trunk_and_head_proportional_to_volume():
    """Eq. 2.1 makes masses proportional to volume. Table 3.4's H, UT, CT, LT masses are (within
    1.5 %, the CT c misprint included); with the Table 3.4 convention the ratios agree."""
    m = build_model("us-50th-male", variant=1, convention="table-3.4")
    ref = m.segment("H").mass_kg / TABLE_3_4["H"][3]
    for name in ("UT", "CT", "LT"):
        r = m.segment(name).mass_kg / TABLE_3_4[name][3]
        assert abs(r / ref - 1) < 0.015, name


def test_table_3_4_limb_masses_not_proportional_to_their_volumes():
    """Documented discrepancy: Table 3.4's limb and foot masses do not follow eq. 2.1 from its
    own semi-axes (upper leg 7.827 kg would need 58 % more volume, feet 1.198 kg 42 % less).
    The printed masses still sum to 74.68 kg, so the head, being normalised against them, comes
    out 3.137 kg (Table 3.4 convention) instead of 3.044 kg (+3 %)."""
    m = build_model("us-50th-male", variant=1, convention="table-3.4")
    assert m.segment("H").mass_kg == pytest.approx(3.137, abs=0.005)
    assert rel(m.segment("H").mass_kg, 3.044) > 0.02
    assert rel(m.segment("RUL").mass_kg, 7.827) > 0.3
    assert m.total_mass_kg == pytest.approx(74.9)


# ---------------------------------------------------------------------------- Table 3.5
def test_table_3_5_stiffness_from_table_3_3():
    m = build_model("us-50th-male", variant=4, convention="table-3.4")
    for name in ("H", "N", "UT", "RUA", "RLA", "CT", "LT", "RUL", "RF"):
        assert rel(m.segment(name).stiffness_kN_per_m, TABLE_3_5[name][4]) < REL, name
    # Table 3.5 prints UT c = 9.385 but its S = 2086 needs Table 3.3's c = L17/2 = 18.77
    assert m.segment("UT").c_cm == pytest.approx(18.77)
    # Table 3.3 prints (L2 − L17 − L23)/4 for the upper leg; Table 3.5 (27.93 cm) needs /2
    assert m.segment("RUL").c_cm == pytest.approx((146.33 - 37.54 - 53.14) / 2)


@pytest.mark.xfail(strict=True, reason="Table 3.5's lower-leg S = 157.02 kN/m is not Table 3.3's "
                   "frustum (ankle L28, knee L26: 170.9 kN/m); it matches the calf L27 instead "
                   "(157.3). Table 3.3 is followed.")
def test_table_3_5_lower_leg_stiffness():
    m = build_model("us-50th-male", variant=4, convention="table-3.4")
    assert rel(m.segment("RLL").stiffness_kN_per_m, 157.02) < REL


def test_table_3_5_lower_leg_matches_calf_circumference():
    s = geometry.stiffness_N_per_m("frustum", 21.06 / (2 * math.pi) / 100,
                                   33.32 / (2 * math.pi) / 100, 23.115 / 100, E) / 1e3
    assert rel(s, 157.02) < REL


def test_table_3_5_masses_where_consistent():
    """H, UT, RUA, LT of Table 3.5 are mutually proportional to their volumes (correct
    cylinder/truncated-ellipsoid volumes, UT with c = 18.77) within 1.5 %. The CT mass (9.01 kg)
    matches half its cylinder's volume and the foot mass a c = L29/2 ellipsoid, so the absolute
    normalisation of Table 3.5 cannot be reproduced."""
    m = build_model("us-50th-male", variant=4, convention="table-3.4")
    ref = m.segment("H").mass_kg / TABLE_3_5["H"][3]
    for name in ("UT", "RUA", "LT"):
        r = m.segment(name).mass_kg / TABLE_3_5[name][3]
        assert abs(r / ref - 1) < 0.015, name
    r_ct = m.segment("CT").mass_kg / TABLE_3_5["CT"][3]
    assert abs(r_ct / ref / 2 - 1) < 0.02       # CT: volume π a b c instead of 2 π a b c


# ---------------------------------------------------------------------------- Table 3.6
def _k(model, col):
    return model.spring(col).stiffness_kN_per_m


@pytest.mark.parametrize("variant", [1, 2, 3])
def test_table_3_6_from_published_segment_table(variant):
    """Models 1-3 from the Table 3.4 segment values (shipped as us-50th-male-table-3.4)."""
    m = build_model("us-50th-male-table-3.4", variant=variant)
    # Model 2: the printed S_CT = 783.3 scaled to E_t gives 0.451 (0.452 with E = 13.0 MPa);
    # Table 3.6's 0.454 is the CT computed from geometry (c = 21.557: 0.453): 0.6 % apart.
    tol = {"K3": 1e-2, "K8": 1e-2} if variant == 2 else {}
    for col, expect in zip(TABLE_3_6_COLS, TABLE_3_6[variant]):
        assert rel(_k(m, col), expect) < tol.get(col, 2.5e-3), (variant, col, _k(m, col))


def test_table_3_6_model3_torso_inversion_is_consistent():
    """The shipped torso stiffness is inverted from K3 = 295.02; K8 = 287.44 then follows
    independently (287.43), which checks the Model 3 reading (parallel CT at E and E_t)."""
    m = build_model("us-50th-male-table-3.4", variant=3)
    assert _k(m, "K8") == pytest.approx(287.44, rel=2e-4)
    assert m.segment("CT").stiffness_kN_per_m == pytest.approx(338.89, rel=1e-4)


def test_table_3_6_model1_k3_uses_ut_ct():
    """Table 2.2 prints K3 = S3 S4/(S3 + S4) (UT with the upper arm); the K3 of Table 3.6 (584.2)
    is UT with CT (583.0), while UT with RUA would be 152.1."""
    s = {k: v[4] for k, v in TABLE_3_4.items()}
    ut_ct = s["UT"] * s["CT"] / (s["UT"] + s["CT"])
    ut_ua = s["UT"] * s["RUA"] / (s["UT"] + s["RUA"])
    assert rel(ut_ct, 584.2) < 3e-3
    assert rel(ut_ua, 584.2) > 0.5


@pytest.mark.parametrize("variant", [1, 2])
def test_table_3_6_from_anthropometry_table_3_4_convention(variant):
    m = build_model("us-50th-male", variant=variant, convention="table-3.4")
    for col, expect in zip(TABLE_3_6_COLS, TABLE_3_6[variant]):
        if col == "K2":   # neck: see test_table_3_4_neck_not_reproducible_from_table_3_1
            assert _k(m, col) == pytest.approx(1346.2, rel=1e-3)
            continue
        assert rel(_k(m, col), expect) < ANTH_REL, (col, _k(m, col), expect)


def test_table_3_6_model3_from_anthropometry_documented_gap():
    """Model 3 from anthropometry with the documented complete-torso ellipsoid (waist section
    over the whole torso length): 322.7 kN/m where Table 3.6 implies 338.4 kN/m (−4.7 %), so K3
    and K8 come out 4.0 % low. Not a tolerance: the thesis gives no torso dimensions."""
    m = build_model("us-50th-male", variant=3, convention="table-3.4")
    backbone = m.segment("CT").stiffness_kN_per_m - 783.3 * E_TISSUE_PA / E * (785.9 / 783.3)
    assert backbone == pytest.approx(322.7, abs=0.2)
    assert _k(m, "K3") / 295.02 == pytest.approx(0.9595, abs=0.003)
    assert _k(m, "K8") / 287.44 == pytest.approx(0.9596, abs=0.003)


def test_model3_torso_overrides(tmp_path):
    text = load_subject("us-50th-male").source_text
    p = tmp_path / "s.toml"
    p.write_text(text + "\n[model3]\ntorso_stiffness_kN_per_m = 338.439\n")
    m = build_model(load_subject(p), variant=3, convention="table-3.4")
    assert m.segment("CT").stiffness_kN_per_m == pytest.approx(338.439 + 0.4527, abs=2e-3)
    p.write_text(text + "\n[model3]\ntorso_c_cm = 26.25\n")     # half the default length
    m2 = build_model(load_subject(p), variant=3)
    assert m2.segment("CT").stiffness_kN_per_m == pytest.approx(2 * 322.7 + 0.45, abs=0.5)


def test_table_3_6_model4_from_anthropometry():
    m = build_model("us-50th-male", variant=4, convention="table-3.4")
    for col, expect in zip(TABLE_3_6_COLS, TABLE_3_6[4]):
        if col in ("K3", "K11"):
            continue
        assert rel(_k(m, col), expect) < REL, (col, _k(m, col), expect)


def test_table_3_6_model4_k3_misprint():
    """Table 3.6 prints K3 = 950.86 for Model 4; Table 3.5's S_UT, S_CT give 850.86 (and the
    anthropometry 852.3): a misprint of the first digit."""
    s_ut, s_ct = TABLE_3_5["UT"][4], TABLE_3_5["CT"][4]
    assert s_ut * s_ct / (s_ut + s_ct) == pytest.approx(850.86, abs=0.01)
    m = build_model("us-50th-male", variant=4, convention="table-3.4")
    assert rel(_k(m, "K3"), 850.86) < REL


@pytest.mark.xfail(strict=True, reason="Model 4 K11 = 108.36 needs Table 3.5's lower-leg "
                   "S = 157.02 (calf L27), not Table 3.3's frustum (170.9 kN/m -> 114.8)")
def test_table_3_6_model4_k11():
    m = build_model("us-50th-male", variant=4, convention="table-3.4")
    assert rel(_k(m, "K11"), 108.36) < REL


def test_table_3_6_model4_from_table_3_5_values():
    s = {k: v[4] for k, v in TABLE_3_5.items()}

    def ser(*x):
        return 1 / sum(1 / v for v in x)

    got = (s["H"], ser(s["N"], s["UT"]), ser(s["UT"], s["CT"]), ser(s["UT"], s["RUA"]),
           s["RLA"], ser(s["CT"], s["LT"]), ser(s["LT"], s["RUL"]), ser(s["RUL"], s["RLL"]),
           s["RF"])
    for col, g, expect in zip(TABLE_3_6_COLS, got, TABLE_3_6[4]):
        if col == "K3":
            continue   # misprint, see above
        assert rel(g, expect) < REL, (col, g, expect)
