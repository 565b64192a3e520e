"""Biodynamic model of a standing person (the thesis' 15-segment vibratory model).

Pure computation; imports nothing of the rest of the project. SI inside (m, kg, N/m, N·s/m,
Hz, s); cm and kN/m only at the edges and named so. See docs/model.md.
"""
from .body import (BASE_NAMES, CONVENTIONS, E_BONE_PA, E_SEGMENT_PA, E_TISSUE_PA, FREE_NAMES,
                   SPRING_TABLE, VARIANTS, BodyModel, Segment, Spring, StateSpace, build_model,
                   torso_ellipsoid_cm)
from .lumped import LegTrunk, leg_and_trunk
from .subject import (ANTHROPOMETRY_KEYS, DEFAULT_DAMPING_RATIO, SEGMENT_NAMES, Subject,
                      SubjectError, load_subject, parse_subject, resolve_subject,
                      shipped_subjects)

__all__ = [
    "load_subject", "parse_subject", "Subject", "SubjectError", "shipped_subjects",
    "resolve_subject", "build_model", "BodyModel", "Segment", "Spring", "StateSpace",
    "SEGMENT_NAMES", "ANTHROPOMETRY_KEYS", "FREE_NAMES", "BASE_NAMES", "VARIANTS", "CONVENTIONS",
    "DEFAULT_DAMPING_RATIO", "SPRING_TABLE", "E_BONE_PA", "E_TISSUE_PA", "E_SEGMENT_PA",
    "torso_ellipsoid_cm", "LegTrunk", "leg_and_trunk",
]
