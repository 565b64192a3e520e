"""The lumped leg/trunk figures against what the thesis says of them (sections 3.1, 3.2).

The thesis' numbers are withheld from the reference copy; what it says of them is not:
leg stiffness is the same for Models 1-3 and comparable to 37.6 kN/m (Greene & McMahon);
Model 2 underestimates and Model 4 overestimates the trunk stiffness, Models 1 and 3 lie
between; the leg damping ratio is comparable to 0.55 / 0.52 / 0.67 "though on a lower side",
and with the two partial combinations the three values bracket those measured ones.
"""
from __future__ import annotations

import math

import pytest

from model import build_model, leg_and_trunk, load_subject, resolve_subject

MEASURED_LEG_ZETA = (0.52, 0.55, 0.67)


def figures(subject_id, variant):
    return leg_and_trunk(build_model(load_subject(resolve_subject(subject_id)), variant=variant))


def test_series_combinations_by_hand():
    m = build_model(load_subject(resolve_subject("us-50th-male-table-3.4")), variant=1)
    k = {s.name: s.stiffness_N_per_m for s in m.springs}
    lt = leg_and_trunk(m)
    assert lt.leg_stiffness_N_per_m == pytest.approx(1 / (1 / k["K9"] + 1 / k["K11"] + 1 / k["K13"]))
    # from Table 3.6 (Model 1, kN/m): 130.5, 68.9, 958.0 in series
    assert lt.leg_stiffness_N_per_m / 1e3 == pytest.approx(1 / (1 / 130.5 + 1 / 68.9 + 1 / 958.0), rel=2e-3)
    assert lt.trunk_stiffness_N_per_m / 1e3 == pytest.approx(
        1 / (1 / 680.5 + 1 / 1392.0 + 1 / 584.2 + 1 / 555.1), rel=3e-3)
    seg = {s.name: s for s in m.segments}
    assert lt.leg_mass_kg == pytest.approx(seg["RUL"].mass_kg + seg["RLL"].mass_kg + seg["RF"].mass_kg)


@pytest.mark.parametrize("subject_id", ["us-50th-male-table-3.4", "us-50th-male"])
def test_leg_stiffness_same_for_models_1_to_3_and_comparable_to_measured(subject_id):
    legs = [figures(subject_id, v).leg_stiffness_N_per_m for v in (1, 2, 3)]
    assert max(legs) == pytest.approx(min(legs), rel=1e-12)
    assert 0.5 < legs[0] / 37.6e3 < 2.0


def test_trunk_model_2_under_model_4_over_models_1_3_between():
    trunk = {v: figures("us-50th-male", v).trunk_stiffness_N_per_m for v in (1, 2, 3, 4)}
    assert trunk[2] < 0.01 * min(trunk[1], trunk[3])
    assert trunk[4] > max(trunk[1], trunk[3])


@pytest.mark.parametrize("subject_id", ["us-50th-male-table-3.4", "us-50th-male"])
def test_leg_damping_on_the_lower_side_and_three_values_bracket_measured(subject_id):
    lt = figures(subject_id, 3)
    assert lt.leg_damping_ratio < min(MEASURED_LEG_ZETA)
    assert lt.leg_damping_ratio > 0.5 * min(MEASURED_LEG_ZETA)            # "comparable"
    three = (lt.leg_damping_ratio, lt.lower_leg_foot_damping_ratio, lt.upper_lower_leg_damping_ratio)
    assert min(three) < min(MEASURED_LEG_ZETA) and max(three) > max(MEASURED_LEG_ZETA)
    assert all(math.isfinite(z) and z > 0 for z in three)


def test_leg_damping_follows_the_legs_damping_ratios():
    base = load_subject(resolve_subject("us-50th-male"))
    import dataclasses
    doubled = dataclasses.replace(base, damping_ratio={
        **base.damping_ratio, **{n: 2 * base.damping_ratio[n] for n in ("RUL", "LUL", "RLL", "LLL", "RF", "LF", "LT")}})
    z1 = leg_and_trunk(build_model(base)).leg_damping_ratio
    z2 = leg_and_trunk(build_model(doubled)).leg_damping_ratio
    assert z2 == pytest.approx(2 * z1, rel=1e-9)   # every dashpot of the leg scales with its zeta
