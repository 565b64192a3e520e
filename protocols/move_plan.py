"""The feet's way through a move between two steps, predicted before it is made, and the
cheapest of a few move shapes whose predicted way stays within the tolerance.

Near the loaded platform's lightly damped mode (2.4-2.6 Hz on the simulated rig, decaying at
~1.1-1.3 /s) the old step's steady state, switched to the new frequency, rings at the mode,
and the raise after the change rings it again; the two add or cancel by their phases. With
every prediction exact (``benchmarks/bench_moves.py``) the engine's fixed move rules passed
the target by up to 6 % there (us-50th-male, 2 -> 2.5 Hz) and 2.6-3.4 % at 2.5-4 Hz. Which
shape stays within depends on the move (at 3 -> 3.5 Hz a change at the old drive held 1 s
before the raise: +0.4 %, the switch from 0.7 x the old drive: +3.2 %; at 2.5 -> 3 Hz the
first +11.8 %, the switch from 0.4 x the new drive +0.9 %), so each shape's way is predicted.

**The predicted plant** (:class:`PredictedPlant`): the drive prediction's physical form
(``protocols.platform_gain``: ``V = s (M a + c v + k x + μ F_s)``, ``F_s`` the subject's force
from its apparent mass ``M_app(s / λ)``) as a state space: the platform's displacement and
velocity, and one complex state per pole of the subject's apparent mass (its modes as
``protocols.subject_fit.SubjectModes.mass_terms`` gives them: ``M(s) = D + Σ R_k / (s -
p_k)``); input the drive (V), output the feet acceleration (m/s²). Started in the steady state
of the old step, stepped exactly for a first-order-hold input at ``SIM_FS``, under the
controller's slew-limited phase-continuous sine.

**The shapes** (:func:`candidates`): the drive lowered at the old frequency to a change drive
(the engine's rule, ``drive.change_drive_v``, or less: a fraction of the new drive), the
frequency changed, the drive held there (0 to 1 s: the ring decays before the raise), then
raised as ``Drive.set_drive`` raises (its last ``glide_dip`` at ``1 / final`` of the
8-cycle rate, 3 or 6; the first step's raise from its probe, at the same frequency: 3, 6 or 9). Their cost: the lowering (motion at the old frequency) and what the
hold, the raise and the settle's level fits take beyond the step's settle (the settle counts
from the change, ``protocols.settle.Settle.run``).

**The way**: the envelope of the predicted feet, as ``benchmarks/bench_overshoot.py`` takes
the measured one (|Hilbert| of the feet band-passed to 0.6 x the lower and 1.6 x the higher
frequency, 4th-order Butterworth forward and back), from the change to the settle's end,
over the level the new drive gives in the model: how far the way rings above the step's own
level. A shape is taken where that stays within the allowance the step runner gives
(``StepRunner._move_shape``: the tolerance less ``RING_MARGIN`` over the glide's aim, and
over the target from the settle's first level fit on), with the raise as planned and up
to ``LATE_S`` late.
Units: Hz, V peak, m/s², s, kg, N/m, N s/m.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.signal import butter, hilbert, sosfiltfilt

SIM_FS = 250.0           # the predicted plant's sample rate, Hz (its moves are below ~7 Hz)
BLOCK = 50               # samples per block product
LEAD_S = 2.0             # the old step's steady state simulated before the move (filter lead)
PLAN_WALL_S = 0.3        # wall time the shapes are tried for at most (then the least ringing)
MODEL_AGREE = 0.03       # the predicted plant is used where its gain at the old step is within
                         # this of the one measured there (fraction)
AFTER_RAISE_S = 1.0      # the way is predicted to the settle's end, at least this after the raise
LATE_S = (0.0, 0.1, 0.2)   # the raise after the change predicted as planned and this late (s)
RING_MARGIN = 0.005      # the predicted way stays this far within the tolerance (the
                         # predicted plant's own error: ~0.3-0.5 % offline)


def _foh(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: complex, dt: float):
    """(Ad, Bd, Dd) of ``x' = a x + b u, y = c x + d u`` for a first-order-hold input over
    ``dt`` s (``scipy.signal.cont2discrete(..., "foh")``; a zero-order hold delays the drive by
    half a sample against the acceleration's direct part: 11 % on |a/V| at 6 Hz, 400 Hz)."""
    n = a.shape[0]
    em = np.zeros((n + 2, n + 2), complex)
    em[:n, :n] = a * dt
    em[:n, n] = b * dt
    em[n, n + 1] = 1.0
    ms = scipy.linalg.expm(em)
    ad, m12, m13 = ms[:n, :n], ms[:n, n], ms[:n, n + 1]
    return ad, m12 - m13 + ad @ m13, d + c @ m13


class PredictedPlant:
    """Feet acceleration per drive of the physical form with the subject's modal apparent
    mass (see the module doc). ``q``: the form's parameters (``ln s``, ``M`` kg, ``k`` N/m,
    ``c`` N s/m, ``μ``, ``ln λ``); ``feedthrough_kg``, ``poles_rad_s``, ``residues``: the
    apparent mass's modal terms (the predicting model's, or fitted to the subject)."""

    def __init__(self, q, feedthrough_kg: float, poles_rad_s, residues):
        ln_s, mass, k, c, mu, ln_lam = (float(x) for x in q)
        lam = math.exp(ln_lam)
        p = lam * np.asarray(poles_rad_s, complex)
        r = mu * lam * np.asarray(residues, complex)
        m = mass + mu * float(feedthrough_kg)
        n = 2 + p.size
        kx = np.zeros(n, complex)
        kx[0], kx[1], kx[2:] = -k / m, -c / m, -r / m          # a = kx . state + ki V
        ki = math.exp(-ln_s) / m
        a = np.zeros((n, n), complex)
        a[0, 1] = 1.0
        a[1] = kx
        a[2:] = kx[None, :]
        a[2:, 2:] += np.diag(p)
        b = np.zeros(n, complex)
        b[1:] = ki
        self.A, self.B, self.C, self.D = a, b, kx, ki
        dt = 1.0 / SIM_FS
        ad, bd, ki = _foh(a, b, kx, ki, dt)
        powers = [np.eye(n, dtype=complex)]
        for _ in range(BLOCK):
            powers.append(ad @ powers[-1])
        self._o = np.stack([kx @ powers[j] for j in range(BLOCK)])          # (BLOCK, n)
        h = [kx @ powers[j] @ bd for j in range(BLOCK)]
        t = np.zeros((BLOCK, BLOCK), complex)
        for i in range(BLOCK):
            t[i, i] = ki
            for j in range(i):
                t[i, j] = h[i - 1 - j]
        self._t = t
        self._phi = powers[BLOCK]
        self._gam = np.stack([powers[BLOCK - 1 - j] @ bd for j in range(BLOCK)], axis=1)

    def response(self, f_hz: float) -> complex:
        """Feet m/s² per V at ``f_hz`` (complex, steady state)."""
        s = 2j * math.pi * f_hz
        return complex(self.C @ np.linalg.solve(s * np.eye(self.A.shape[0]) - self.A, self.B)
                       + self.D)

    def steady_state(self, f_hz: float, v: float) -> np.ndarray:
        """The state at phase 0 of ``v sin(2π f t)`` in steady state."""
        n = self.A.shape[0]
        w = 2 * math.pi * f_hz
        xp = np.linalg.solve(1j * w * np.eye(n) - self.A, self.B) * v
        xm = np.linalg.solve(-1j * w * np.eye(n) - self.A, self.B) * v
        return (xp - xm) / 2j

    def run(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Feet m/s² for the drive samples ``u`` (V, at SIM_FS) from the state ``x0``."""
        pad = (-len(u)) % BLOCK
        u = np.concatenate([u, np.zeros(pad)])
        x, out = x0.astype(complex), []
        for i in range(0, len(u), BLOCK):
            ub = u[i:i + BLOCK]
            out.append((self._o @ x + self._t @ ub).real)
            x = self._phi @ x + self._gam @ ub
        return np.concatenate(out)[:len(u) - pad]


@dataclass(frozen=True)
class Shape:
    """One move shape: the change drive (V peak), the hold after the change (s), the last
    part's slow factor; its motion beyond the settle (s) and its predicted ring above the new
    level (fraction)."""

    change_v: float
    hold_s: float
    final: float
    cost_s: float = 0.0
    ring: float = math.nan


def drive_samples(f0: float, v0: float, f1: float, v1: float, shape: Shape, slew_for,
                  glide_dip: float, tail_s: float, fs: float = SIM_FS,
                  lead_s: float = LEAD_S) -> tuple[np.ndarray, float, float]:
    """(drive samples at ``fs`` Hz: ``lead_s`` of the old step's sine from phase 0, then the
    move; the change's time s; the raise's end s) for ``shape``, as the controller makes
    them (a slew-limited, phase-continuous sine); ``slew_for(f, top, slow)``: the engine's
    slew (V/s)."""
    parts, t, phase = [], 0.0, 0.0
    amp = v0

    def seg(seconds, f, goal, rate):
        nonlocal amp, phase, t
        n = int(round(seconds * fs))
        if n <= 0:
            return
        k = np.arange(1, n + 1)
        a = np.clip(amp + np.sign(goal - amp) * rate / fs * k, min(amp, goal), max(amp, goal))
        p = phase + 2 * math.pi * f / fs * k
        parts.append(a * np.sin(p))
        amp, phase, t = float(a[-1]), float(p[-1]), t + n / fs

    seg(lead_s, f0, v0, 1.0)
    if shape.change_v < v0:
        r = slew_for(f0, v0, 1.0)
        seg((v0 - shape.change_v) / r, f0, shape.change_v, r)
    change = t
    seg(shape.hold_s, f1, amp, 1.0)
    if v1 > amp:
        near = v1 * (1.0 - glide_dip)
        if near > amp:
            r = slew_for(f1, v1, 1.0)
            seg((near - amp) / r, f1, near, r)
        r = slew_for(f1, v1, shape.final)
        seg((v1 - amp) / r, f1, v1, r)
    end = t
    seg(tail_s, f1, v1, 1.0)
    return np.concatenate(parts), change, end


def predicted_ring(plant: PredictedPlant, f0: float, v0: float, f1: float, v1: float,
                   shape: Shape, slew_for, glide_dip: float, settle_s: float,
                   windows_s: float = 0.0) -> tuple[float, float, float]:
    """(the predicted way's worst over the new level - 1 from the change to the settle's end
    (at least ``AFTER_RAISE_S`` after the raise); the same from the end of the settle's first
    level fit on (the raise's end plus ``windows_s``: a level update may raise the level to
    the target from there, over what is left of the ringing); the raise's end after the
    change, s) of ``shape``."""
    u, change, end = drive_samples(f0, v0, f1, v1, shape, slew_for, glide_dip,
                                   settle_s + AFTER_RAISE_S + windows_s + 3.0)
    feet = plant.run(plant.steady_state(f0, v0), u)
    sos = butter(4, [0.6 * min(f0, f1), min(1.6 * max(f0, f1), 0.45 * SIM_FS)], btype="band",
                 fs=SIM_FS, output="sos")
    env = np.abs(hilbert(sosfiltfilt(sos, feet)))
    level = v1 * abs(plant.response(f1))
    a = int(round(change * SIM_FS))       # to the settle's end, or where the raise and the
    b = a + int(round(max(settle_s, end - change + AFTER_RAISE_S) * SIM_FS))   # fits after it end
    late = min(b - 1, int(round((end + windows_s) * SIM_FS)))
    return (float(env[a:b].max()) / level - 1.0, float(env[late:b].max()) / level - 1.0,
            end - change)


def candidates(rule_v: float, v0: float, v1: float,
               same_frequency: bool = False) -> list[tuple[float, float, float]]:
    """(change drive V, hold s, final slow factor) to try: the engine's change drive and
    lower ones, a change at the old drive where the new one is higher, holds 0-1 s; at the
    same frequency (the first step's raise from its probe) the raise alone, its last part
    at 1/3, 1/6 or 1/9 of the 8-cycle rate."""
    if same_frequency:
        return [(v0, 0.0, fin) for fin in (3.0, 6.0, 9.0)]
    changes = {rule_v}
    if v1 > v0:
        changes.add(min(v0, 0.9 * v1))
    for x in (0.6, 0.4, 0.25):
        if x * v1 < rule_v:
            changes.add(x * v1)
    return [(c, h, fin) for c in sorted(changes, reverse=True)
            for h in (0.0, 0.5, 1.0) for fin in (3.0, 6.0)]


def shape_times(f0: float, v0: float, f1: float, v1: float, shape: Shape, slew_for,
                glide_dip: float) -> tuple[float, float]:
    """(the lowering at the old frequency s, the hold and raise after the change s) of
    ``shape``, as :func:`drive_samples` makes them."""
    lower = (v0 - shape.change_v) / slew_for(f0, v0, 1.0) if shape.change_v < v0 else 0.0
    after, amp = shape.hold_s, min(shape.change_v, v0)
    if v1 > amp:
        near = v1 * (1.0 - glide_dip)
        if near > amp:
            after += (near - amp) / slew_for(f1, v1, 1.0)
            amp = near
        after += (v1 - amp) / slew_for(f1, v1, shape.final)
    return lower, after


def choose(plant: PredictedPlant, f0: float, v0: float, f1: float, v1: float, rule_v: float,
           slew_for, glide_dip: float, settle_s: float, windows_s: float,
           allowance: float, late_allowance: float | None = None) -> Shape:
    """The cheapest shape of :func:`candidates` whose predicted ring stays within
    ``allowance`` (a fraction of the new level) and, from the settle's first level fit on
    (where an update may bring the level to the target), within ``late_allowance`` (default
    ``allowance``), its cost and ring filled in; where none does, the one that rings least.
    Simulated in the order of their cost (ties: the engine's rule first), up to the first
    within, for at most ``PLAN_WALL_S`` of wall time (about 10 ms a shape here)."""
    late_allowance = allowance if late_allowance is None else late_allowance
    shapes = []
    for c, h, fin in candidates(rule_v, v0, v1, same_frequency=f0 == f1):
        shape = Shape(c, h, fin)
        lower, after = shape_times(f0, v0, f1, v1, shape, slew_for, glide_dip)
        cost = lower + max(0.0, after + windows_s - settle_s)
        rule = abs(c - rule_v) <= 1e-12 and h == 0.0 and fin == 3.0
        shapes.append((round(cost, 3), not rule, h, -fin, shape))
    shapes.sort(key=lambda x: x[:4])
    best = None
    started = time.perf_counter()
    for cost, _r, _h, _f, shape in shapes:
        if best is not None and time.perf_counter() - started > PLAN_WALL_S:
            break                     # the engine does not read blocks meanwhile
        # the interference of the change's ringing and the raise's depends on when the raise
        # starts: a hold of 0.7 s where 0.5 s was planned took us-50th-male's 3.5 -> 4 Hz from
        # +1.4 % to +4.8 % offline; so the worst over the raise starting up to LATE_S later
        rings = [predicted_ring(plant, f0, v0, f1, v1,
                                Shape(shape.change_v, shape.hold_s + late, shape.final),
                                slew_for, glide_dip, settle_s, windows_s)[:2] for late in LATE_S]
        ring, ring_late = max(r[0] for r in rings), max(r[1] for r in rings)
        done = Shape(shape.change_v, shape.hold_s, shape.final, cost, ring)
        if ring <= allowance and ring_late <= late_allowance:
            return done
        if best is None or ring < best.ring:
            best = done
    return best
