"""The thesis' lumped leg and trunk figures (sections 3.1 and 3.2), from a built model.

Section 3.1 compares the models with measured leg and trunk stiffnesses: the leg is the springs
K9, K11, K13 in series (lower torso to foot, one side), the trunk K1, K2, K3, K8 in series (head
to lower torso). Section 3.2 gives the leg's damping ratio ζ_leg = C_leg / (2 √(K_leg m_leg))
with C_leg the dashpots C9, C11, C13 in series, and the same for the two partial combinations
"lower leg and feet" (segments RLL, RF) and "upper and lower legs" (RUL, RLL), from the
segments' own S_i and B_i in series.

Reading followed: the thesis does not say which mass ``m_leg`` is. It is taken as the mass of
the segments of that leg (RUL + RLL + RF for the whole leg; the two segments for a partial
combination). That reading is the one that fits the thesis' text: for the US male it gives
ζ_leg ≈ 0.44, "comparable to" the measured 0.52-0.67 "though on a lower side", and with the two
partial combinations (≈ 0.70, ≈ 0.84) the three values "bracket" those data, as the thesis says;
half the body mass (the leg carrying its share of the body) would give ≈ 0.26, far below.
Right side used; the model is left/right symmetric. Units: N/m, N·s/m, kg; ratios dimensionless.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class LegTrunk:
    leg_stiffness_N_per_m: float            # K9, K11, K13 in series
    trunk_stiffness_N_per_m: float          # K1, K2, K3, K8 in series
    leg_damping_N_s_per_m: float            # C9, C11, C13 in series
    leg_mass_kg: float                      # RUL + RLL + RF
    leg_damping_ratio: float                # C_leg / (2 sqrt(K_leg m_leg))
    lower_leg_foot_damping_ratio: float     # segments RLL, RF in series
    upper_lower_leg_damping_ratio: float    # segments RUL, RLL in series

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def _series(*values: float) -> float:
    return 1.0 / sum(1.0 / v for v in values)


def _ratio(damping: float, stiffness: float, mass: float) -> float:
    return damping / (2.0 * math.sqrt(stiffness * mass))


def leg_and_trunk(model) -> LegTrunk:
    """The lumped figures of a :class:`model.BodyModel` (see the module docstring)."""
    seg = {s.name: s for s in model.segments}
    spring = {k.name: k for k in model.springs}
    k_leg = _series(*(spring[n].stiffness_N_per_m for n in ("K9", "K11", "K13")))
    c_leg = _series(*(spring[n].damping_N_s_per_m for n in ("K9", "K11", "K13")))
    m_leg = sum(seg[n].mass_kg for n in ("RUL", "RLL", "RF"))

    def partial(a: str, b: str) -> float:
        return _ratio(_series(seg[a].damping_N_s_per_m, seg[b].damping_N_s_per_m),
                      _series(seg[a].stiffness_N_per_m, seg[b].stiffness_N_per_m),
                      seg[a].mass_kg + seg[b].mass_kg)

    return LegTrunk(
        leg_stiffness_N_per_m=k_leg,
        trunk_stiffness_N_per_m=_series(*(spring[n].stiffness_N_per_m
                                          for n in ("K1", "K2", "K3", "K8"))),
        leg_damping_N_s_per_m=c_leg, leg_mass_kg=m_leg,
        leg_damping_ratio=_ratio(c_leg, k_leg, m_leg),
        lower_leg_foot_damping_ratio=partial("RLL", "RF"),
        upper_lower_leg_damping_ratio=partial("RUL", "RLL"))
