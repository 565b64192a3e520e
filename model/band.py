"""A band of plausible responses around a subject's a-priori prediction (Monte Carlo).

:func:`prediction_band` draws ``samples`` models of the subject from documented input
uncertainties (:class:`Uncertainties`; docs/model.md, "Prediction band", cites each) and returns
the 5th and 95th percentiles of |T| at each frequency beside the nominal prediction:

1. **Anthropometric measurement error**: every measurement L1…L31 independently normal with the
   standard deviation of its kind (:data:`MEASUREMENT_SD_CM`): the maximum allowable errors of
   ISO 20685-1 (4 mm heights, breadths and small girths; 5 mm segment lengths and depths; 9 mm
   large girths; 2 mm head and foot), taken as one standard deviation; the body mass with
   :data:`MASS_SD_KG` (0.2 kg, our assumption: a scale read to 0.1 kg, light clothing; its share
   of the band is negligible, the mass only scales the density). A draw that makes a segment
   geometrically impossible (the neck length L1 − L2 − L6 is only a few cm) is drawn again. A
   subject given as a segment table (no anthropometry) has nothing to perturb here.
2. **Segment modulus**: one factor on every stiffness at E = √(E_b E_t) per draw, log-normal
   with σ_ln = :data:`MODULUS_SIGMA_LN` = ln(55.3 / 19.7) / 2.326 = 0.44: the spread of the leg
   stiffness (∝ E in the model: K9, K11, K13 in series) among the five subjects of Greene and
   McMahon (1979), 19.7–55.3 kN/m, that the thesis compares its models with (§3.1), the range
   of five normal draws being 2.326 σ on average. The thesis' moduli are single values (E_b 22.6
   GPa, E_t 7.5 kPa, Goldman and von Gierke), their combination "a questionable matter"
   (assumption 6); the leg stiffness is the one measured stiffness it gives a range of. An upper
   estimate: the five subjects also differ in size, which a measured subject's model knows. The
   tissue part at E_t (Models 2, 3) is unchanged.
3. **Damping ratios**: per group (left and right tied), the subject's ratio times a factor
   log-uniform over the width of the closure's range for that group (chapter 4: feet and
   legs 1–1.5, lower torso 0.5–1.0, central torso 0.01–0.2, upper torso 0.002–0.015, hands
   0.001–0.01), centred on the subject's value; head and neck, single values in the closure,
   stay fixed. Centred because the subject's ratios are the best estimate the prediction uses
   (the thesis' chosen set sits at the top of the legs' and lower torso's ranges: sampling the
   ranges themselves would put the prediction at the band's edge).
Each spread can be scaled (:class:`Uncertainties`): the band widens with it and collapses onto
the nominal at zero (tests/test_model_band.py).
Units: Hz, dimensionless transmissibility (magnitudes).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .damping import CLOSURE_RANGES, GROUPS, DampingModel
from .elements import FREE_NAMES
from .subject import ANTHROPOMETRY_KEYS, SEGMENT_NAMES, Subject, SubjectError

#: ISO 20685-1 maximum allowable error per kind of measurement (cm), used as one standard
#: deviation of a manual measurement
ISO_20685_ALLOWABLE_ERROR_CM = {"height": 0.4, "breadth": 0.4, "small girth": 0.4,
                                "segment length": 0.5, "depth": 0.5, "large girth": 0.9,
                                "head": 0.2, "foot": 0.2}
MEASUREMENT_KIND = {
    "standing_height": "height", "shoulder_height": "height", "armpit_height": "height",
    "waist_height": "height", "seated_height": "height", "knee_height_seated": "height",
    "ankle_height": "height",
    "head_length": "head", "head_breadth": "head", "head_to_chin_height": "head",
    "shoulder_breadth": "breadth", "chest_breadth": "breadth", "waist_breadth": "breadth",
    "hip_breadth": "breadth",
    "chest_depth": "depth", "waist_depth": "depth", "buttock_depth": "depth",
    "shoulder_to_elbow_length": "segment length", "forearm_hand_length": "segment length",
    "neck_circumference": "small girth", "biceps_circumference": "small girth",
    "elbow_circumference": "small girth", "forearm_circumference": "small girth",
    "wrist_circumference": "small girth", "upper_leg_circumference": "small girth",
    "knee_circumference": "small girth", "calf_circumference": "small girth",
    "ankle_circumference": "small girth",
    "thigh_circumference": "large girth",
    "foot_breadth": "foot", "foot_length": "foot",
}
assert set(MEASUREMENT_KIND) == set(ANTHROPOMETRY_KEYS)
MEASUREMENT_SD_CM = {k: ISO_20685_ALLOWABLE_ERROR_CM[v] for k, v in MEASUREMENT_KIND.items()}
MASS_SD_KG = 0.2
#: Greene and McMahon (1979), as the thesis cites them (§3.1): five subjects' leg stiffness
LEG_STIFFNESS_RANGE_KN_PER_M = (19.7, 55.3)
LEG_STIFFNESS_SUBJECTS = 5
MEAN_RANGE_OF_5_NORMALS = 2.326          # E[max − min] of 5 standard normal draws (d2)
MODULUS_SIGMA_LN = (math.log(LEG_STIFFNESS_RANGE_KN_PER_M[1] / LEG_STIFFNESS_RANGE_KN_PER_M[0])
                    / MEAN_RANGE_OF_5_NORMALS)
DEFAULT_SAMPLES = 200
MAX_SAMPLES = 20000
QUANTILES = (0.05, 0.95)


@dataclasses.dataclass(frozen=True)
class Uncertainties:
    """The spreads the band draws from, each as a factor on its documented value (1: as
    documented; 0: that input exact; 2: twice as uncertain). ``damping`` scales the log-width of
    every closure range."""

    anthropometry: float = 1.0
    modulus: float = 1.0
    damping: float = 1.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < math.inf:
                raise ValueError(f"uncertainty {f.name} must be a finite number >= 0 (got {v!r})")

    def to_dict(self) -> dict:
        return {"measurement_sd_cm": {k: v * self.anthropometry
                                      for k, v in MEASUREMENT_SD_CM.items()},
                "mass_sd_kg": MASS_SD_KG * self.anthropometry,
                "modulus_sigma_ln": MODULUS_SIGMA_LN * self.modulus,
                "damping_log_width": {g: math.log(hi / lo) * self.damping
                                      for g, (lo, hi) in CLOSURE_RANGES.items() if lo != hi}}


@dataclasses.dataclass(frozen=True)
class Band:
    frequency_hz: np.ndarray
    nominal: np.ndarray            # complex T of the subject's model
    p05: np.ndarray                # 5th percentile of |T|
    p95: np.ndarray                # 95th percentile of |T|
    samples: int
    redrawn: int                   # anthropometric draws refused as impossible and drawn again
    to: str
    sources: tuple[str, ...]
    widened: np.ndarray            # bool per frequency: p05/p95 moved out to the nominal
    uncertainties: Uncertainties = Uncertainties()

    def to_dict(self) -> dict:
        return {"transmissibility_p05": self.p05.tolist(),
                "transmissibility_p95": self.p95.tolist(),
                "band": {"samples": self.samples, "sources": list(self.sources),
                         "quantiles": list(QUANTILES), "redrawn": self.redrawn,
                         "widened_to_nominal_hz": self.frequency_hz[self.widened].tolist(),
                         "uncertainties": self.uncertainties.to_dict()}}


def _perturbed_subject(subject: Subject, rng, scale: float = 1.0) -> Subject:
    anth = {k: v + rng.normal(0.0, MEASUREMENT_SD_CM[k] * scale)
            for k, v in subject.anthropometry_cm.items()}
    return dataclasses.replace(subject, anthropometry_cm=anth,
                               mass_kg=subject.mass_kg + rng.normal(0.0, MASS_SD_KG * scale))


SOURCES = ("anthropometry", "modulus", "damping")


def prediction_band(subject: Subject, freq_hz, *, samples: int = DEFAULT_SAMPLES,
                    variant: int = 3, convention: str = "table-3.2", to: str = "H",
                    seed: int = 0, sources=SOURCES,
                    uncertainties: Uncertainties = Uncertainties()) -> Band:
    """The 5–95 % band of |T| (segment ``to`` over the platform) at ``freq_hz``.

    ``sources``: which of :data:`SOURCES` vary (all by default; one alone shows its share);
    ``uncertainties``: their spreads, as factors on the documented ones.
    Where the nominal falls outside the percentiles (a sharp notch or peak that every
    perturbed draw moves away from: the arms' antiresonance near 22 Hz), the band is widened
    to include it, and ``Band.widened`` says where."""
    sources = tuple(sources)
    unknown = set(sources) - set(SOURCES)
    if unknown:
        raise ValueError(f"unknown sources {sorted(unknown)} (of {SOURCES})")
    if isinstance(samples, bool) or not isinstance(samples, int) or not 2 <= samples <= MAX_SAMPLES:
        raise ValueError(f"samples must be an integer 2..{MAX_SAMPLES} (got {samples!r})")
    f = np.asarray(freq_hz, dtype=float).reshape(-1)
    rng = np.random.default_rng(seed)
    nominal = DampingModel.from_subject(subject, variant, convention)
    masses, at_e, fixed, zetas = [], [], [], []
    redrawn = 0
    groups = [g for g in GROUPS if CLOSURE_RANGES[g][0] != CLOSURE_RANGES[g][1]]
    base = nominal.damping_ratio
    width = np.array([np.log(CLOSURE_RANGES[g][1] / CLOSURE_RANGES[g][0]) for g in groups])
    while len(masses) < samples:
        if subject.anthropometry_cm is not None and "anthropometry" in sources:
            try:
                dm = DampingModel.from_subject(
                    _perturbed_subject(subject, rng, uncertainties.anthropometry), variant,
                    convention)
            except SubjectError:
                redrawn += 1
                if redrawn > 10 * samples:
                    raise ValueError("anthropometric draws are impossible too often") from None
                continue
        else:
            dm = nominal
        factor = np.exp(rng.uniform(-0.5, 0.5, size=len(groups)) * width
                        * uncertainties.damping) \
            if "damping" in sources else np.ones(len(groups))
        first = [base[SEGMENT_NAMES.index(GROUPS[g][0])] for g in groups]
        zetas.append(dm.zeta_from_groups(groups, np.array(first) * factor))
        masses.append(dm.segment_mass_kg)
        at_e.append(dm.stiffness_at_E_N_per_m)
        fixed.append(dm.stiffness_fixed_N_per_m)
    e = np.exp(rng.normal(0.0, MODULUS_SIGMA_LN * uncertainties.modulus, size=samples)) \
        if "modulus" in sources \
        else np.ones(samples)
    batch = DampingModel(model=nominal.model, segment_mass_kg=np.array(masses),
                         stiffness_at_E_N_per_m=np.array(at_e),
                         stiffness_fixed_N_per_m=np.array(fixed))
    T = batch.frf_all(np.array(zetas), f, e)
    mags = np.abs(_column(T, to))
    t_nom = _column(nominal.frf_all(base, f), to)
    p05, p95 = np.quantile(mags, QUANTILES, axis=0)
    n = np.abs(t_nom)
    widened = (n < p05) | (n > p95)
    return Band(frequency_hz=f, nominal=t_nom, p05=np.minimum(p05, n), p95=np.maximum(p95, n),
                samples=samples, redrawn=redrawn, to=to, sources=sources, widened=widened,
                uncertainties=uncertainties)


def _column(T, to: str):
    if to in ("RF", "LF"):
        return np.ones(T.shape[:-1], dtype=complex)
    return T[..., FREE_NAMES.index(to)]
