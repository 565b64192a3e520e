"""Segment shapes of Table 2.1: volume and axial stiffness (SI in, SI out).

Every shape is described by three lengths ``a, b, c`` in metres, as in the thesis' tables:

* ``ellipsoid`` — semi-axes ``a, b`` (transverse) and ``c`` (vertical), truncated at ``z = ±d``
  with ``d = (1 - truncation) c`` (the thesis uses a 5 % truncation, ``d = 0.95 c``).
* ``elliptic_cylinder`` — transverse semi-axes ``a, b``, half-length ``c`` (a right circular
  cylinder is the case ``a == b``).
* ``frustum`` — a circular conical frustum with end radii ``a`` (= a1) and ``b`` (= a2) and
  half-length ``c`` (height ``h = 2c``), the convention of Tables 3.3 and 3.5.

Corrections to Table 2.1 (the printed table is not used where it is wrong):

* Ellipsoid volume: Table 2.1 prints ``a b c``; that lacks the factor 4π/3 and ignores the
  truncation. The code uses the volume of the truncated ellipsoid between ``±d``:
  ``V = π a b (2d − 2d³/(3c²))``. For Models 1–3 (all ellipsoids) any common factor cancels in
  eq. 2.1, so this choice only matters for Model 4 (mixed shapes).
* Frustum volume: Table 2.1 prints ``π a1² h + π (a2 − a1)² h / 3``, which is not the volume of
  a frustum (it is a cylinder of radius a1 plus a cone of radius a2 − a1). The code uses the
  frustum's volume ``π h (a1² + a1 a2 + a2²) / 3``.
* Stiffness formulae (eqs. 2.2–2.4) are dimensionally and physically right and are used as
  printed: ``S = E / ∫ dz / A(z)``.
"""
from __future__ import annotations

import math

import numpy as np

SHAPES = ("ellipsoid", "elliptic_cylinder", "frustum")

#: default truncation of the ellipsoids (Nigam & Malik, thesis §2.1.3): d = 0.95 c.
TRUNCATION = 0.05


def volume_m3(shape: str, a: float, b: float, c: float, truncation: float = TRUNCATION) -> float:
    """Volume of a segment (m³) from its three lengths (m)."""
    if shape == "ellipsoid":
        d = (1.0 - truncation) * c
        return math.pi * a * b * (2.0 * d - 2.0 * d**3 / (3.0 * c * c))
    if shape == "elliptic_cylinder":
        return math.pi * a * b * 2.0 * c
    if shape == "frustum":
        h = 2.0 * c
        return math.pi * h * (a * a + a * b + b * b) / 3.0
    raise ValueError(f"unknown shape {shape!r}")


def stiffness_N_per_m(shape: str, a: float, b: float, c: float, modulus_Pa: float,
                      truncation: float = TRUNCATION) -> float:
    """Axial stiffness S = E / ∫dz/A(z) (N/m) of a segment (lengths in m, modulus in Pa).

    ellipsoid (eq. 2.3): π E a b / (c ln((c+d)/(c−d))); cylinder (eq. 2.2): π E a b / (2c);
    frustum (eq. 2.4): π E a1 a2 / (2c).
    """
    if shape == "ellipsoid":
        d = (1.0 - truncation) * c
        return math.pi * modulus_Pa * a * b / (c * math.log((c + d) / (c - d)))
    if shape in ("elliptic_cylinder", "frustum"):
        return math.pi * modulus_Pa * a * b / (2.0 * c)
    raise ValueError(f"unknown shape {shape!r}")


def series(*stiffnesses: float) -> float:
    """Series combination 1 / Σ 1/k_i (springs or dashpots)."""
    return 1.0 / float(np.sum([1.0 / k for k in stiffnesses]))
