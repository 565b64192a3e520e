"""The vibratory model of the thesis (chapters 2–3): segments, springs, M/K/C and responses.

Method (thesis §2.1–2.3, §3.1):

1. Segment shapes and lengths from the anthropometry (Table 3.2 for Models 1–3, all ellipsoids;
   Table 3.3 for Model 4, mixed shapes).
2. Masses by volume fraction, eq. 2.1: ``M_i = M V_i / Σ V_j`` (all 15 segments).
3. Axial stiffness ``S_i = E / ∫dz/A(z)`` with ``E = √(E_b E_t)`` (E_b = 22.6 GPa,
   E_t = 7.5 kPa → 13.019 MPa; the thesis rounds to 13.02 / 13.0), truncation 5 %.
   Model 2: central torso at E_t. Model 3: central torso = complete-torso ellipsoid at E in
   parallel with the central torso at E_t (see :func:`torso_ellipsoid_cm`).
4. Damping per segment ``B_i = 2 ζ_i √(S_i M_i)`` (eq. 2.5).
5. Springs K1..K14 and dashpots C1..C14 as series combinations of segments (Table 2.2, with its
   K3 row corrected: K3 (UT–CT) = S_UT S_CT / (S_UT + S_CT); the printed "S3 S4/(S3+S4)" repeats
   the K4 row and would couple the torso through the arm's stiffness).
6. Feet (RF, LF) strapped to the driven platform: 13 free masses. Topology (Table 2.2; Fig. 2.4
   is not in the reference copy): H–K1–N–K2–UT; UT–K3–CT–K8–LT; UT–K4–RUA–K6–RLA (K5, K7 left);
   LT–K9–RUL–K11–RLL–K13–RF (K10, K12, K14 left).

Coordinates for the dynamics are displacements of the 13 free masses *relative to the platform*
``z = x − x_b``: ``M z̈ + C ż + K z = −M 1 a_b`` (a rigid-body motion stretches no spring).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np
import scipy.linalg

from . import geometry
from .subject import SEGMENT_NAMES, Subject, SubjectError, load_subject

E_BONE_PA = 22.6e9
E_TISSUE_PA = 7.5e3
E_SEGMENT_PA = math.sqrt(E_BONE_PA * E_TISSUE_PA)   # 13.019 MPa
TRUNCATION = geometry.TRUNCATION

VARIANTS = (1, 2, 3, 4)
CONVENTIONS = ("table-3.2", "table-3.4")

FREE_NAMES = tuple(n for n in SEGMENT_NAMES if n not in ("RF", "LF"))
BASE_NAMES = ("RF", "LF")

#: K1..K14: (name, upper, lower, segments combined in series) — Table 2.2 (K3 corrected).
SPRING_TABLE = (
    ("K1", "H", "N", ("H",)),
    ("K2", "N", "UT", ("N", "UT")),
    ("K3", "UT", "CT", ("UT", "CT")),
    ("K4", "UT", "RUA", ("UT", "RUA")),
    ("K5", "UT", "LUA", ("UT", "LUA")),
    ("K6", "RUA", "RLA", ("RLA",)),
    ("K7", "LUA", "LLA", ("LLA",)),
    ("K8", "CT", "LT", ("CT", "LT")),
    ("K9", "LT", "RUL", ("LT", "RUL")),
    ("K10", "LT", "LUL", ("LT", "LUL")),
    ("K11", "RUL", "RLL", ("RUL", "RLL")),
    ("K12", "LUL", "LLL", ("LUL", "LLL")),
    ("K13", "RLL", "RF", ("RF",)),
    ("K14", "LLL", "LF", ("LF",)),
)

TWO_PI = 2.0 * math.pi


def _ellipsoid_axes_cm(s: Subject, convention: str) -> dict[str, tuple[str, float, float, float]]:
    """Table 3.2 (Models 1–3): name -> (shape, a, b, c) in cm."""
    L = s.L
    pi = math.pi
    ut_c = L(17) / 2 if convention == "table-3.2" else L(17) / 4
    foot_c = L(29) / 2 if convention == "table-3.2" else L(29)
    ua = ("ellipsoid", L(19) / (2 * pi), L(19) / (2 * pi), L(17) / 2)
    la = ("ellipsoid", L(21) / (2 * pi), L(21) / (2 * pi), L(18) / 2)
    ul = ("ellipsoid", L(25) / (2 * pi), L(25) / (2 * pi), (L(2) - L(17) - L(23)) / 2)
    ll = ("ellipsoid", L(27) / (2 * pi), L(27) / (2 * pi), (L(23) - L(29)) / 2)
    # Table 3.2 prints "L10/2" (shoulder breadth, 23 cm!) for the foot's a: it is L30/2 (foot
    # breadth), as Table 3.4's a = 4.674 cm shows.
    ft = ("ellipsoid", L(30) / 2, L(31) / 2, foot_c)
    return {
        "H": ("ellipsoid", L(7) / 2, L(7) / 2, L(6) / 2),
        "N": ("ellipsoid", L(9) / (2 * pi), L(9) / (2 * pi), (L(1) - L(2) - L(6)) / 2),
        "UT": ("ellipsoid", L(12) / 2, L(11) / 2, ut_c),
        "RUA": ua, "LUA": ua, "RLA": la, "LLA": la,
        "CT": ("ellipsoid", L(14) / 2, L(13) / 2, (L(17) + L(18)) / 4),
        "LT": ("ellipsoid", L(16) / 2, L(15) / 2, L(18) / 4),
        "RUL": ul, "LUL": ul, "RLL": ll, "LLL": ll, "RF": ft, "LF": ft,
    }


def _mixed_axes_cm(s: Subject, convention: str) -> dict[str, tuple[str, float, float, float]]:
    """Table 3.3 (Model 4): name -> (shape, a, b, c) in cm; frustum (a1, a2, half-length)."""
    L = s.L
    pi = math.pi
    cyl, fr, el = "elliptic_cylinder", "frustum", "ellipsoid"
    foot_c = L(29) / 2 if convention == "table-3.2" else L(29)
    ua = (cyl, L(19) / (2 * pi), L(19) / (2 * pi), L(17) / 2)
    la = (fr, L(22) / (2 * pi), L(21) / (2 * pi), L(18) / 2)
    # Table 3.3 prints (L2 - L17 - L23)/4 for the upper leg's c; Table 3.5 prints 27.93 cm
    # (= /2) and its stiffness 349.73 kN/m needs /2: /4 is a misprint.
    ul = (fr, L(25) / (2 * pi), L(24) / (2 * pi), (L(2) - L(17) - L(23)) / 2)
    ll = (fr, L(28) / (2 * pi), L(26) / (2 * pi), (L(23) - L(29)) / 2)
    # Table 3.3 prints L20/2 (elbow circumference / 2) for the foot's a: it is L30/2 (foot
    # breadth), as Table 3.5's a = 4.674 cm shows.
    ft = (el, L(30) / 2, L(31) / 2, foot_c)
    return {
        "H": (el, L(7) / 2, L(7) / 2, L(6) / 2),
        "N": (cyl, L(9) / (2 * pi), L(9) / (2 * pi), (L(1) - L(2) - L(6)) / 2),
        "UT": (cyl, L(12) / 2, L(11) / 2, L(17) / 2),
        "RUA": ua, "LUA": ua, "RLA": la, "LLA": la,
        "CT": (cyl, L(14) / 2, L(13) / 2, (L(17) + L(18)) / 4),
        "LT": (cyl, L(16) / 2, L(15) / 2, L(18) / 4),
        "RUL": ul, "LUL": ul, "RLL": ll, "LLL": ll, "RF": ft, "LF": ft,
    }


def torso_ellipsoid_cm(s: Subject) -> tuple[float, float, float]:
    """Semi-axes (a, b, c) in cm of Model 3's "complete torso as one ellipsoid".

    The thesis does not give them. Definition used here (documented in docs/model.md): the
    torso's waist cross-section (the central torso's a = L14/2, b = L13/2: the narrowest
    section, through which the backbone carries the load) over the whole torso length, i.e.
    c = the sum of the Table 3.2 half-lengths of UT, CT and LT = L17/2 + (L17+L18)/4 + L18/4
    = (1.5 L17 + L18)/2. For the US male this gives S = 322.7 kN/m where Table 3.6 implies
    338.4 kN/m (−4.7 %). Any of the three can be replaced by ``[model3] torso_a_cm`` etc.
    """
    L = s.L
    o = s.model3
    a = o.get("torso_a_cm", L(14) / 2)
    b = o.get("torso_b_cm", L(13) / 2)
    c = o.get("torso_c_cm", (1.5 * L(17) + L(18)) / 2)
    return a, b, c


@dataclasses.dataclass(frozen=True)
class Segment:
    """One body segment. Lengths in cm (None when the segment comes from a published table)."""

    name: str
    shape: str | None
    a_cm: float | None
    b_cm: float | None
    c_cm: float | None
    volume_cm3: float | None
    mass_kg: float
    stiffness_N_per_m: float
    damping_ratio: float
    damping_N_s_per_m: float
    source: str = "computed"          # "computed" | "override"

    @property
    def stiffness_kN_per_m(self) -> float:
        return self.stiffness_N_per_m / 1e3

    def to_dict(self) -> dict:
        return {
            "name": self.name, "shape": self.shape, "a_cm": self.a_cm, "b_cm": self.b_cm,
            "c_cm": self.c_cm, "volume_cm3": self.volume_cm3, "mass_kg": self.mass_kg,
            "stiffness_kN_per_m": self.stiffness_kN_per_m, "damping_ratio": self.damping_ratio,
            "damping_N_s_per_m": self.damping_N_s_per_m, "source": self.source,
        }


@dataclasses.dataclass(frozen=True)
class Spring:
    """Spring K_i with its dashpot C_i, between an upper and a lower mass."""

    name: str
    between: tuple[str, str]
    segments: tuple[str, ...]
    stiffness_N_per_m: float
    damping_N_s_per_m: float

    @property
    def stiffness_kN_per_m(self) -> float:
        return self.stiffness_N_per_m / 1e3

    @property
    def dashpot_name(self) -> str:
        return "C" + self.name[1:]

    def to_dict(self) -> dict:
        return {"name": self.name, "dashpot": self.dashpot_name, "between": list(self.between),
                "segments": list(self.segments), "stiffness_kN_per_m": self.stiffness_kN_per_m,
                "damping_N_s_per_m": self.damping_N_s_per_m}


@dataclasses.dataclass(frozen=True, eq=False)
class StateSpace:
    """Continuous-time ẋ = A x + B u, y = C x + D u (SI). u = platform acceleration (m/s²)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    input_name: str = "platform_acceleration_m_s2"
    output_names: tuple[str, ...] = ("H",)
    state_names: tuple[str, ...] = ()

    def frequency_response(self, freq_hz) -> np.ndarray:
        """C (jωI − A)⁻¹ B + D, shape (n_outputs, *freq.shape)."""
        f = np.asarray(freq_hz, dtype=float)
        s = 1j * TWO_PI * f.reshape(-1)
        n = self.A.shape[0]
        lhs = s[:, None, None] * np.eye(n) - self.A[None]
        x = np.linalg.solve(lhs, np.broadcast_to(self.B, (s.size,) + self.B.shape))
        h = self.C[None] @ x + self.D[None]
        return np.moveaxis(h[:, :, 0], 0, -1).reshape((self.C.shape[0],) + f.shape)


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class BodyModel:
    """The 15-segment vibratory model; feet on the platform, 13 free masses (SI)."""

    subject_id: str
    variant: int
    convention: str
    segments: tuple[Segment, ...]
    springs: tuple[Spring, ...]
    free_names: tuple[str, ...]
    total_mass_kg: float
    mass_kg: np.ndarray
    stiffness_N_per_m: np.ndarray
    damping_N_s_per_m: np.ndarray
    notes: tuple[str, ...]
    base_mass_kg: float = 0.0          # RF + LF, moving with the platform

    # -- lookup ---------------------------------------------------------------------------
    def segment(self, name: str) -> Segment:
        for s in self.segments:
            if s.name == name:
                return s
        raise KeyError(name)

    def spring(self, name: str) -> Spring:
        for k in self.springs:
            if k.name == name:
                return k
        raise KeyError(name)

    def _index(self, name: str) -> int | None:
        """Index among free masses, or None for a foot (moves with the platform)."""
        if name in BASE_NAMES:
            return None
        if name not in self.free_names:
            raise ValueError(f"unknown segment {name!r} (one of {' '.join(SEGMENT_NAMES)})")
        return self.free_names.index(name)

    # -- modal ------------------------------------------------------------------------------
    def _eig(self):
        w2, phi = scipy.linalg.eigh(self.stiffness_N_per_m, self.mass_kg)
        order = np.argsort(w2)
        return w2[order], phi[:, order]

    def natural_frequencies_hz(self) -> np.ndarray:
        """Undamped natural frequencies (Hz), ascending (13)."""
        w2, _ = self._eig()
        return np.sqrt(np.clip(w2, 0.0, None)) / TWO_PI

    def mode_shapes(self) -> np.ndarray:
        """(13, 13) mass-normalised mode shapes (φᵀMφ = I); column j ↔ natural_frequencies_hz[j].

        Rows follow ``free_names``; sign fixed so that the largest component is positive.
        """
        _, phi = self._eig()
        idx = np.argmax(np.abs(phi), axis=0)
        sign = np.sign(phi[idx, np.arange(phi.shape[1])])
        return phi * sign

    # -- frequency response -----------------------------------------------------------------
    def _relative_response(self, freq_hz) -> tuple[np.ndarray, np.ndarray]:
        """Absolute accelerations of the free masses per unit platform acceleration.

        Returns (T, w) with T of shape (*f.shape, 13). T = (K + jωC − ω²M)⁻¹ (K + jωC) 1.
        """
        f = np.asarray(freq_hz, dtype=float)
        w = TWO_PI * f.reshape(-1)
        M, K, C = self.mass_kg, self.stiffness_N_per_m, self.damping_N_s_per_m
        kc = K[None] + 1j * w[:, None, None] * C[None]
        Z = kc - (w * w)[:, None, None] * M[None]
        rhs = kc.sum(axis=2)[..., None]
        T = np.linalg.solve(Z, rhs)[..., 0]
        return T.reshape(f.shape + (len(self.free_names),)), w

    def frf_all(self, freq_hz) -> np.ndarray:
        """Transmissibility of all 13 free masses, shape (*f.shape, 13), columns = free_names."""
        return self._relative_response(freq_hz)[0]

    def transmissibility(self, freq_hz, to: str = "H") -> np.ndarray:
        """Complex absolute acceleration of segment ``to`` over platform acceleration."""
        i = self._index(to)
        f = np.asarray(freq_hz, dtype=float)
        if i is None:
            return np.ones(f.shape, dtype=complex)
        return self._relative_response(f)[0][..., i]

    def apparent_mass_kg(self, freq_hz) -> np.ndarray:
        """Force the platform exerts on the subject over platform acceleration (complex kg).

        F = Σ m_i ẍ_i over all 15 masses (feet move with the platform) → total mass as f → 0.
        """
        T, _ = self._relative_response(freq_hz)
        m = np.diag(self.mass_kg)
        return T @ m + self.base_mass_kg

    # -- time domain ------------------------------------------------------------------------
    def state_space(self, outputs: Sequence[str] = ("H",)) -> StateSpace:
        """States [z; ż] (relative displacement/velocity of the 13 free masses, m and m/s).

        Input: platform acceleration a_b (m/s²). Output ``<segment>``: absolute acceleration
        (m/s²); ``"force"``: force the platform exerts on the subject (N).
        """
        if isinstance(outputs, str):
            outputs = (outputs,)
        n = len(self.free_names)
        M, K, C = self.mass_kg, self.stiffness_N_per_m, self.damping_N_s_per_m
        Minv = np.diag(1.0 / np.diag(M))
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ C]])
        B = np.concatenate([np.zeros(n), -np.ones(n)])[:, None]
        acc_rows = np.hstack([-Minv @ K, -Minv @ C])   # absolute acceleration of free masses
        Crows, Drows = [], []
        for name in outputs:
            if name == "force":
                Crows.append(np.diag(M) @ acc_rows)
                Drows.append([self.base_mass_kg])
                continue
            i = self._index(name)
            if i is None:
                Crows.append(np.zeros(2 * n))
                Drows.append([1.0])
            else:
                Crows.append(acc_rows[i])
                Drows.append([0.0])
        states = tuple(f"z_{x}" for x in self.free_names) + tuple(f"v_{x}" for x in self.free_names)
        return StateSpace(A=_read_only(A), B=_read_only(B), C=_read_only(np.array(Crows)),
                          D=_read_only(np.array(Drows)), output_names=tuple(outputs),
                          state_names=states)

    def poles(self) -> np.ndarray:
        """Eigenvalues of the state matrix (rad/s), 26."""
        return np.linalg.eigvals(self.state_space().A)

    def decay_time_constants_s(self, outputs: Sequence[str] | None = None,
                               rtol: float = 1e-6) -> np.ndarray:
        """1/(−Re p) for each damped mode, longest first.

        A complex-conjugate pole pair is one mode (counted once); an overdamped mode gives two
        real poles, each counted (the heavily damped legs and lower torso do this).

        ``outputs`` (optional, e.g. ``("H",)``): keep only the modes that those outputs can see,
        i.e. whose residue |c v w b| / |p| is above ``rtol`` times the largest one. Without it, all
        modes are returned (the slowest is then often an antisymmetric arm mode that no
        vertical platform input excites).
        """
        p = self.poles() if outputs is None else None
        if outputs is not None:
            ss = self.state_space(outputs)
            lam, V = np.linalg.eig(ss.A)
            W = np.linalg.solve(V, ss.B)[:, 0]
            weight = np.max(np.abs((ss.C @ V) * W[None, :]), axis=0) / np.abs(lam)
            p = lam[weight > rtol * weight.max()]
        p = p[p.imag >= -1e-9 * np.maximum(1.0, np.abs(p))]   # one of each conjugate pair
        tau = 1.0 / (-p.real)
        return np.sort(tau)[::-1]

    # -- description ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "subject": self.subject_id,
            "variant": self.variant,
            "segments": [s.to_dict() for s in self.segments],
            "springs": [k.to_dict() for k in self.springs],
            "natural_frequencies_hz": [float(x) for x in self.natural_frequencies_hz()],
            "notes": list(self.notes),
        }


def _notes(variant: int, convention: str, s: Subject) -> list[str]:
    n = [
        f"convention: {convention} (variant {variant}); E = sqrt(E_b E_t) = "
        f"{E_SEGMENT_PA / 1e6:.4f} MPa (E_b 22.6 GPa, E_t 7.5 kPa); truncation 5 % (d = 0.95 c).",
        "Table 2.2 K3 row misprint ('S3 S4/(S3+S4)') corrected to UT,CT in series: "
        "K3 = S_UT S_CT/(S_UT + S_CT) (reproduces Table 3.6: 583.0 vs 584.2 kN/m).",
        "Table 2.1 volumes corrected: truncated ellipsoid V = pi a b (2d - 2d^3/(3c^2)) "
        "(printed 'a b c'); frustum V = pi h (a1^2 + a1 a2 + a2^2)/3 (printed formula is not a "
        "frustum's volume).",
        "Feet: Table 3.2/3.3 print L10/2 resp. L20/2 for the foot's a; foot breadth L30/2 used "
        "(Table 3.4/3.5 a = 4.674 cm).",
        "Feet RF, LF strapped to the platform (driven base): 13 free masses.",
    ]
    if convention == "table-3.4":
        n.append("Table 3.4 convention: upper torso c = L17/4 (not Table 3.2's L17/2) and feet "
                 "c = L29 (not L29/2), as printed in Table 3.4.")
    if variant == 2:
        n.append("Model 2: central torso stiffness at tissue modulus E_t = 7.5 kPa.")
    if variant == 3:
        n.append("Model 3: S_CT = S(complete torso ellipsoid at E) + S(central torso at E_t); "
                 "torso ellipsoid = waist section a = L14/2, b = L13/2, c = (1.5 L17 + L18)/2 "
                 "unless [model3] overrides (the thesis gives no dimensions).")
    if variant == 4:
        n.append("Model 4 (Table 3.3): upper-leg c = (L2-L17-L23)/2, not the printed /4 "
                 "(Table 3.5: 27.93 cm, 349.73 kN/m).")
    if s.segment_overrides:
        n.append("segment values from the subject file for: "
                 + " ".join(x for x in SEGMENT_NAMES if x in s.segment_overrides))
        if variant == 4 and all(x in s.segment_overrides for x in SEGMENT_NAMES):
            n.append("Model 4: every segment's mass and stiffness come from the subject file, "
                     "so Table 3.3's shapes do not apply: this model equals Model 1 of the file.")
    return n


def build_model(subject: Subject | str, variant: int = 3,
                convention: str = "table-3.2") -> BodyModel:
    """Build the vibratory model of ``subject`` (a :class:`Subject`, a shipped id or a path).

    variant: 1 (Nigam & Malik), 2 (central torso at E_t), 3 (backbone in parallel; default, the
    thesis' preferred model), 4 (mixed shapes of Table 3.3).
    convention: "table-3.2" (default) or "table-3.4" (UT c = L17/4, feet c = L29).
    """
    if not isinstance(subject, Subject):
        subject = load_subject(subject)
    if isinstance(variant, bool) or variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, got {convention!r}")
    s = subject
    src = s.source_path or "<subject>"
    notes = _notes(variant, convention, s)
    E, Et = E_SEGMENT_PA, E_TISSUE_PA

    # 1. geometry, volumes, computed mass and stiffness
    geo: dict[str, tuple] = {}
    vol_m3: dict[str, float] = {}
    if s.anthropometry_cm is not None:
        axes = (_mixed_axes_cm if variant == 4 else _ellipsoid_axes_cm)(s, convention)
        for name in SEGMENT_NAMES:
            shape, a, b, c = axes[name]
            if not all(math.isfinite(x) and x > 0 for x in (a, b, c)):
                raise SubjectError(src, f"anthropometry_cm ({name})",
                                   f"segment {name} would have semi-axes a={a:.4g} b={b:.4g} "
                                   f"c={c:.4g} cm; all must be positive")
            geo[name] = (shape, a, b, c)
            vol_m3[name] = geometry.volume_m3(shape, a / 100, b / 100, c / 100)
        total_v = sum(vol_m3.values())
    mass: dict[str, float] = {}
    stiff: dict[str, float] = {}
    source: dict[str, str] = {}
    for name in SEGMENT_NAMES:
        ov = s.segment_overrides.get(name, {})
        source[name] = "override" if ov else "computed"
        if "mass_kg" in ov:
            mass[name] = ov["mass_kg"]
        else:
            mass[name] = s.mass_kg * vol_m3[name] / total_v             # eq. 2.1
        if "stiffness_kN_per_m" in ov:
            stiff[name] = ov["stiffness_kN_per_m"] * 1e3
        else:
            shape, a, b, c = geo[name]
            stiff[name] = geometry.stiffness_N_per_m(shape, a / 100, b / 100, c / 100, E)

    # 2. Models 2 and 3: the central torso
    if variant in (2, 3):
        ct_tissue = stiff["CT"] * Et / E    # same geometry at E_t (S is proportional to E)
        if variant == 2:
            stiff["CT"] = ct_tissue
        else:
            if "torso_stiffness_kN_per_m" in s.model3:
                backbone = s.model3["torso_stiffness_kN_per_m"] * 1e3
                notes.append(f"Model 3 torso-ellipsoid stiffness from the subject file: "
                             f"{backbone / 1e3:.2f} kN/m.")
            elif s.anthropometry_cm is not None:
                a, b, c = torso_ellipsoid_cm(s)
                backbone = geometry.stiffness_N_per_m("ellipsoid", a / 100, b / 100, c / 100, E)
                notes.append(f"Model 3 torso ellipsoid a={a:.3f} b={b:.3f} c={c:.3f} cm -> "
                             f"{backbone / 1e3:.2f} kN/m at E.")
            else:
                raise SubjectError(src, "model3.torso_stiffness_kN_per_m",
                                   "missing: variant 3 needs the complete-torso stiffness or "
                                   "anthropometry to compute it")
            stiff["CT"] = backbone + ct_tissue
        source["CT"] = source["CT"] + f"+model{variant}"

    # 3. segment damping, eq. 2.5
    zeta = s.damping_ratio
    bseg = {n: 2.0 * zeta[n] * math.sqrt(stiff[n] * mass[n]) for n in SEGMENT_NAMES}

    segments = []
    for name in SEGMENT_NAMES:
        g = geo.get(name)
        has_geo = g is not None and "mass_kg" not in s.segment_overrides.get(name, {}) \
            and "stiffness_kN_per_m" not in s.segment_overrides.get(name, {})
        segments.append(Segment(
            name=name, shape=g[0] if has_geo else None,
            a_cm=g[1] if has_geo else None, b_cm=g[2] if has_geo else None,
            c_cm=g[3] if has_geo else None,
            volume_cm3=vol_m3[name] * 1e6 if has_geo else None,
            mass_kg=mass[name], stiffness_N_per_m=stiff[name], damping_ratio=zeta[name],
            damping_N_s_per_m=bseg[name], source=source[name]))

    # 4. springs and dashpots (Table 2.2)
    springs = []
    for kname, upper, lower, segs in SPRING_TABLE:
        springs.append(Spring(name=kname, between=(upper, lower), segments=segs,
                              stiffness_N_per_m=geometry.series(*(stiff[x] for x in segs)),
                              damping_N_s_per_m=geometry.series(*(bseg[x] for x in segs))))

    # 5. assemble M, K, C on the 13 free masses
    n = len(FREE_NAMES)
    idx = {x: i for i, x in enumerate(FREE_NAMES)}
    M = np.diag([mass[x] for x in FREE_NAMES])
    K = np.zeros((n, n))
    C = np.zeros((n, n))
    for sp in springs:
        for mat, val in ((K, sp.stiffness_N_per_m), (C, sp.damping_N_s_per_m)):
            i = idx.get(sp.between[0])
            j = idx.get(sp.between[1])
            if i is not None:
                mat[i, i] += val
            if j is not None:
                mat[j, j] += val
            if i is not None and j is not None:
                mat[i, j] -= val
                mat[j, i] -= val

    total = float(sum(mass.values()))
    if abs(total - s.mass_kg) > 0.01 * s.mass_kg:
        notes.append(f"segment masses sum to {total:.3f} kg, subject mass_kg is {s.mass_kg:g} kg; "
                     f"the model uses the segment masses.")
    return BodyModel(subject_id=s.id, variant=variant, convention=convention,
                     segments=tuple(segments), springs=tuple(springs), free_names=FREE_NAMES,
                     total_mass_kg=total, mass_kg=_read_only(M), stiffness_N_per_m=_read_only(K),
                     damping_N_s_per_m=_read_only(C), notes=tuple(notes),
                     base_mass_kg=mass["RF"] + mass["LF"])
