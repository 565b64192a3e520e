"""The model as a function of its damping ratios (and segment modulus): arrays in, FRF out.

For identification, sensitivity and the prediction band the masses and geometry of a subject
stay fixed while the segment damping ratios ζ (and, optionally, the segment modulus E) vary.
:class:`DampingModel` holds what does not vary and evaluates the transmissibility of a whole
batch of parameter sets at once (``impedance.transmissibility``, no model rebuilt):

* ``B_i = 2 ζ_i √(S_i M_i)`` (eq. 2.5), dashpots = series combinations (Table 2.2);
* with a modulus factor ``e = E / E₀``: every segment stiffness at E scales by e, the tissue
  part of the central torso in Models 2 and 3 (at E_t) does not.

Parameter groups tie left and right (a standing person is taken as symmetric): ``feet`` (RF,
LF), ``upper_legs``, ``lower_legs``, ``upper_arms``, ``lower_arms``, and ``LT``, ``CT``,
``UT``, ``N``, ``H``. :data:`CLOSURE_RANGES` are the thesis' ranges of ζ (chapter 4, the
closure): feet and legs 1–1.5, lower torso 0.5–1.0, central torso 0.01–0.2, upper torso
0.002–0.015, hands (arms) 0.001–0.01, neck 0.015, head 0.004. The closure gives single values for
neck and head; where a single value v must serve as a range (a fit that frees them, a band),
``[v/10, 10 v]`` is used (Table 3.8 tried the neck from 0.001 to 0.05).
"""
from __future__ import annotations

import dataclasses
import functools

import numpy as np

from . import impedance
from .body import BodyModel
from .build import build_model
from .elements import E_SEGMENT_PA, E_TISSUE_PA, FREE_NAMES, spring_values
from .subject import SEGMENT_NAMES, Subject

GROUPS = {
    "feet": ("RF", "LF"), "upper_legs": ("RUL", "LUL"), "lower_legs": ("RLL", "LLL"),
    "LT": ("LT",), "CT": ("CT",), "UT": ("UT",),
    "upper_arms": ("RUA", "LUA"), "lower_arms": ("RLA", "LLA"), "N": ("N",), "H": ("H",),
}
#: aliases accepted where groups are named (``--free``)
GROUP_ALIASES = {"legs": ("upper_legs", "lower_legs"), "arms": ("upper_arms", "lower_arms"),
                 "hands": ("upper_arms", "lower_arms")}
DEFAULT_FREE = ("feet", "upper_legs", "lower_legs", "LT", "CT", "UT")

#: the thesis' closure (chapter 4): ranges of the segment damping ratios
CLOSURE_RANGES = {
    "feet": (1.0, 1.5), "upper_legs": (1.0, 1.5), "lower_legs": (1.0, 1.5),
    "LT": (0.5, 1.0), "CT": (0.01, 0.2), "UT": (0.002, 0.015),
    "upper_arms": (0.001, 0.01), "lower_arms": (0.001, 0.01),
    "N": (0.015, 0.015), "H": (0.004, 0.004),
}
SINGLE_VALUE_SPAN = 10.0     # a single closure value v serves as the range [v/10, 10 v]

_SEG_INDEX = {x: i for i, x in enumerate(SEGMENT_NAMES)}
_FREE_SEGMENTS = np.array([_SEG_INDEX[x] for x in FREE_NAMES])


def group_of(segment: str) -> str:
    for g, segs in GROUPS.items():
        if segment in segs:
            return g
    raise KeyError(segment)


def resolve_groups(names) -> tuple[str, ...]:
    """Group names from group names, aliases or segment names (either side names the pair), in
    :data:`GROUPS` order; ValueError names the unknown one."""
    out: set[str] = set()
    for raw in names:
        name = raw.strip()
        if name in GROUPS:
            out.add(name)
        elif name in GROUP_ALIASES:
            out.update(GROUP_ALIASES[name])
        elif name in _SEG_INDEX:
            out.add(group_of(name))
        else:
            raise ValueError(f"unknown segment or group {name!r} (segments "
                             f"{' '.join(SEGMENT_NAMES)}; groups {' '.join(GROUPS)}, "
                             f"{' '.join(GROUP_ALIASES)})")
    return tuple(g for g in GROUPS if g in out)


def closure_bounds(group: str, widen: float = 1.0) -> tuple[float, float]:
    """(low, high) damping ratio of ``group`` from the closure, widened by the factor
    ``widen`` >= 1 (low / widen, high * widen)."""
    if not widen >= 1.0:
        raise ValueError(f"widen must be >= 1 (got {widen!r})")
    lo, hi = CLOSURE_RANGES[group]
    if lo == hi:
        lo, hi = lo / SINGLE_VALUE_SPAN, hi * SINGLE_VALUE_SPAN
    return lo / widen, hi * widen


def stiffness_split(subject: Subject, variant: int, convention: str = "table-3.2"
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Segment stiffness (15, N/m) as ``at_E + fixed``: the part proportional to the segment
    modulus E and the part at the tissue modulus (Models 2 and 3's central torso), which is the
    central torso of the same geometry at E_t."""
    m = build_model(subject, variant=variant, convention=convention)
    total = np.array([s.stiffness_N_per_m for s in m.segments])
    fixed = np.zeros(len(SEGMENT_NAMES))
    if variant in (2, 3):
        m1 = build_model(subject, variant=1, convention=convention)
        fixed[_SEG_INDEX["CT"]] = m1.segment("CT").stiffness_N_per_m * E_TISSUE_PA / E_SEGMENT_PA
    return total - fixed, fixed


@dataclasses.dataclass(frozen=True, eq=False)
class DampingModel:
    """A subject's model with its damping ratios (and modulus factor) as inputs. SI.

    The per-segment arrays may carry leading batch dimensions (S, 15): a batch of subjects
    (the prediction band); ``model`` is then the nominal one (its ratios are the default)."""

    model: BodyModel
    segment_mass_kg: np.ndarray          # (15,) SEGMENT_NAMES order
    stiffness_at_E_N_per_m: np.ndarray   # (15,) the part proportional to E
    stiffness_fixed_N_per_m: np.ndarray  # (15,) the part at E_t (CT of Models 2, 3)

    @classmethod
    def from_subject(cls, subject: Subject, variant: int = 3,
                     convention: str = "table-3.2") -> "DampingModel":
        model = build_model(subject, variant=variant, convention=convention)
        at_e, fixed = stiffness_split(subject, variant, convention)
        return cls(model=model, segment_mass_kg=np.array([s.mass_kg for s in model.segments]),
                   stiffness_at_E_N_per_m=at_e, stiffness_fixed_N_per_m=fixed)

    @property
    def damping_ratio(self) -> np.ndarray:
        """The subject's own ratios (15,), SEGMENT_NAMES order."""
        return self._own_ratio.copy()

    @functools.cached_property
    def _own_ratio(self) -> np.ndarray:
        return np.array([s.damping_ratio for s in self.model.segments])

    def zeta_from_groups(self, groups, values) -> np.ndarray:
        """(..., 15) ratios: the subject's, with ``groups`` set to ``values`` (..., len)."""
        v = np.asarray(values, dtype=float)
        columns, picks = _group_columns(tuple(groups))
        z = np.empty(v.shape[:-1] + (len(SEGMENT_NAMES),))
        z[...] = self._own_ratio
        z[..., columns] = v[..., picks]
        return z

    def elements(self, zeta, modulus_factor=1.0) -> tuple[np.ndarray, np.ndarray]:
        """Spring (N/m) and dashpot (N·s/m) values (..., 14) for ratios ``zeta`` (..., 15)."""
        z = np.asarray(zeta, dtype=float)
        if _is_one(modulus_factor):
            k, root = self._at_own_modulus
            return np.broadcast_to(k, z.shape[:-1] + k.shape[-1:]), spring_values(z * root)
        e = np.asarray(modulus_factor, dtype=float)[..., None]
        S = self.stiffness_at_E_N_per_m * e + self.stiffness_fixed_N_per_m
        B = 2.0 * z * np.sqrt(S * self.segment_mass_kg)
        return spring_values(np.broadcast_to(S, B.shape)), spring_values(B)

    @functools.cached_property
    def _at_own_modulus(self) -> tuple[np.ndarray, np.ndarray]:
        """At E = E₀: the springs (..., 14) and 2 √(S_i M_i) per segment (..., 15), so that
        B_i = ζ_i 2 √(S_i M_i) (eq. 2.5)."""
        S = self.stiffness_at_E_N_per_m + self.stiffness_fixed_N_per_m
        return spring_values(S), 2.0 * np.sqrt(S * self.segment_mass_kg)

    @functools.cached_property
    def _fixed_coefficients(self) -> np.ndarray:
        """The masses' and springs' part of the impedance method's coefficients at E = E₀."""
        return impedance.fixed_coefficients(self.segment_mass_kg[..., _FREE_SEGMENTS],
                                            self._at_own_modulus[0])

    def frf_all(self, zeta, freq_hz, modulus_factor=1.0) -> np.ndarray:
        """Transmissibility of the 13 free masses, (..., F, 13), for a batch of ratios."""
        k, c = self.elements(zeta, modulus_factor)
        if _is_one(modulus_factor):        # masses and springs fixed: only the dashpots change
            coef = impedance.coefficients_of_dashpots(self._fixed_coefficients, c)
        else:
            coef = impedance.coefficients(self.segment_mass_kg[..., _FREE_SEGMENTS], k, c)
        return impedance.response(coef, freq_hz)

    def head(self, zeta, freq_hz, modulus_factor=1.0) -> np.ndarray:
        """Head transmissibility (..., F) for a batch of ratios (..., 15)."""
        return self.frf_all(zeta, freq_hz, modulus_factor)[..., _HEAD]


_HEAD = FREE_NAMES.index("H")


def _is_one(modulus_factor) -> bool:
    return isinstance(modulus_factor, (int, float)) and modulus_factor == 1.0


@functools.lru_cache(maxsize=64)
def _group_columns(groups: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """For :meth:`DampingModel.zeta_from_groups`: the segment columns of ``groups`` and, for
    each, the index of its group."""
    pairs = [(_SEG_INDEX[seg], k) for k, g in enumerate(groups) for seg in GROUPS[g]]
    return np.array([p[0] for p in pairs], dtype=int), np.array([p[1] for p in pairs], dtype=int)
