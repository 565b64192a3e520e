"""The drive the loaded platform needs per feet acceleration (V per m/s² peak), predicted for a
new frequency before the drive moves there, with how far the prediction can be trusted.

Physics (electrodynamic exciter through a lever on a sprung platform, the subject standing on
it): the force per volt is a constant and the platform obeys ``M a = F - k x - c v - F_s`` with
``F_s = M_app(f) a``, the subject's apparent mass at the feet. So the drive per acceleration is

    |V / a|(f) = s |M - k / ω² - j c / ω + μ M_app(f / λ)|      (ω = 2π f)

with ``M_app`` the **predicting model's** apparent mass (``BodyModel.apparent_mass_kg``) and six
unknowns fitted to the converged steps: ``s`` (V/N), the platform's moving mass ``M`` (kg),
suspension stiffness ``k`` (N/m) and damping ``c`` (N s/m), and ``μ``, ``λ``: how much heavier
and how much stiffer (frequency scale) the person on the platform is than the model predicts.

**Prior, and the test of the calibration.** With the empty platform's calibration
(:class:`PlatformPrior`, the rig file's ``[platform]`` table) ``s``, ``M``, ``k``, ``c`` start
from it, and ``μ = λ = 1`` ± ``SIGMA_MU``, ``SIGMA_LN_LAMBDA`` (people differ from the model):
the form predicts from the very first point (the loop check). The calibration is held to its
stated relative uncertainty, never tighter than ``CALIBRATION_FLOOR`` (1 %: the amplifier's
compression changes the gain by up to ~0.5 % over the drive range, the drive's hold and the
nodes' anti-alias filter by up to 0.9 % at 50 Hz on the simulated rig, neither in the form),
only while the points agree with it: each fit also fits all points with that tight prior
(unweighted), and once its chi-square (points and the prior's pulls) passes the ``AGREE_P``
quantile (0.99) for as many degrees of freedom as points, the calibration is taken as at least
``PRIOR_FLOOR`` (10 %, fitted weakly: the points decide) for good (the force per volt 20 % off
claiming 1 % gives in-50th-male 10.2 after the probe: at the 0.999 quantile, 13.8, it passed and
2.5 Hz got +16 % on the level). So it is too once a point misses what the calibration held to
its claim predicted there by more than that prediction's u (``_test_claim``: k +20 % claiming
1 % leaves the chi-square at 0.0, μ taking it up, but the 2 Hz probe misses the 20 Hz point's
tight prediction by +55 %, u 41 %). A calibration 20 % off in all four that claims 1 % fails at
the loop check's point (20 Hz) already. And a point tests only what it sees: 20 Hz tests
``s (M + μ M_app)``, hardly ``k`` (``k/ω²`` is 2 kg of 67 there), so a prediction more than
``TESTED_OCTAVES`` from every point (the first step's 2 Hz from the loop check's 20 Hz) uses
the weak fit (its u then asks for the first step's probe; with k +20 % claiming 1 % the tight
one gave u 41 %, no probe, and 2 Hz +12 % on the level), and a trusted prediction's ``u`` is
at least its difference from the weak fit's (where the points alone say otherwise). A
calibration wrong in one parameter only, which ``μ`` absorbs at the points so far (offline:
M -20 %, k or c off 5-20 %, claiming 1 %, for in-50th-male), can still give one step a first
drive above the tolerance, as the weak prior alone does at the same steps: a lab's claim must
be honest, the damping's above all (near the mode ``c/ω`` is most of ``|V/a|``). Without a
calibration the form needs ``MIN_FREQUENCIES`` points and the
:class:`protocols.level.GainMemory` predicts before.

**The subject's own modes** (``modes``, :mod:`protocols.subject_fit`): where the predicting
model's modes are given, each fit first fits the subject's mode frequencies, damping and head
residues to the head/feet transmissibilities measured so far (complex, accurate to ~0.03 %),
and ``M_app`` is then the apparent mass those modes give; ``μ``, ``λ`` take up the rest.
Offline, in-50th-male on the us-50th-male model: 22 -> 33 of 37 steps within 0.8 %, 13 -> 29
land (its resonance at 6-10 Hz, missed by 2-6 % with the model's modes, within 0.8 %; with
the platform's constants held, below, 34 and 30). What is left: the subject's mass
distribution (each mode's force residue: in-50th-male's are 0.75-0.93 of the model's, mode by
mode, and that of its 27.45 Hz mode 17 degrees off in phase), which the head's T does not tell;
``μ`` takes it up locally (25 Hz +1.7 %, then 28 Hz +1.1 %).

**The loaded platform's pole** (:meth:`PlatformGain.remember_ring`): the loop check's probe
fits the free ringing its frequency change leaves (the loaded platform's mode: 2.37 Hz, 1.08
/s for us-50th-male on the simulated rig, 2.58 Hz, 1.26 /s for in-50th-male; in 5 sweeps the probe
was within 0.01-0.24 % in frequency and 0.1-1.9 % in decay of the plant's eigenvalue), and each fit then also fits
the form's own pole to it (the root of ``M_tot s² + c s + k`` with ``M_tot`` continued to the
complex frequency to first order: without that continuation the form's pole decays 10 % faster
than the plant's). Near the mode the drive per acceleration is a small difference of large
masses plus the damping's term, which the points away from it hardly tell. Offline
(bench_prediction, the probe's ringing 0.16 % / -1.3 % off as on the simulated rig),
in-50th-male on the us-50th-male model: 2.5 Hz +0.78 -> +0.02 %, 3 Hz +8.4 -> +0.05 %, u 46
-> 6.5 % and 41 -> 6.0 % (the decay's sd, ``RING_SD_DECAY`` 3 %, dominates: the probe's
decay was 1.3-1.9 % off in 2 of 4 sweeps, so 2.5 and 3 Hz still approach from ~4 % below);
mean u 6.3 -> 3.1 %, us-50th-male 2.0 -> 1.2 %; no replayed case gets a first drive above the
tolerance. Near the pole a miss of a prediction made from afar (the probe's, predicted from
the loop check's point) does not count among the realised misses that bound u (the pole
tests the form there itself); elsewhere it does.

**Fit** (in a background thread, :meth:`PlatformGain.start_fit`): least squares on ln |V/a|,
each point ± ``SIGMA_POINT`` and weighted toward the next step's frequency
(exp(-½ (octaves / ``LOCAL_OCTAVES``)²): where the form cannot follow a subject unlike the
model everywhere it follows it near the next prediction), plus the prior; the parameters'
covariance from the Jacobian. The platform's own constants ``s``, ``M``, ``k``, ``c`` are the
same at every frequency: from ``GLOBAL_MIN`` points on, the weak fit toward a frequency holds
them at a fit of all the points (unweighted), within its standard deviations (scaled up by
its chi-square per degree of freedom where above 1), so the few points near the next step
do not have to tell the platform from the subject (offline, in-50th-male: 33 -> 34 of 37
steps within 0.8 %, 29 -> 30 land; at 9 Hz, where the local fit's ``M`` and ``μ`` trade off,
u 3.3 -> 3.1 % and the miss +0.2 -> +0.6 %, which the glide below then lands). A prediction is
the nearest point's measured value times the
form's ratio between the two frequencies (the residual of a real plant, e.g. amplifier
compression and the drive's sample hold, varies slowly), and ``TREND`` (half) of the
residual's slope over the two nearest points extrapolated (offline, in-50th-male on the
us-50th-male model: 19 -> 22 of 37 steps within 0.8 %, in-subject-mj 15 -> 19; a full slope
overshoots the residual's waves). A point remembered again more than ``REFIT_CHANGE`` off
(the step runner remembers the settle's level first, the fit toward the next step starting
from it, and the measurement's after it: on the simulated rig they differ by up to 0.4 % at
3 and 5.5 Hz, which near the resonance moved the next prediction by up to 4x as much) is
fitted again at once (offline, settle levels 0.3 % off: in-50th-male 28 -> 30 of 37 land, as
with exact ones).

**Uncertainty** ``u`` (a fraction, meant to bound the miss: the step runner glides to the
prediction only when ``u`` is small and sizes its approach so that a miss within ``u`` never
passes the tolerance, :mod:`protocols.stepper`): ``COVERAGE`` standard deviations of the
predicted ratio, from (1) the fitted parameters' covariance (large near the loaded platform's
suspension mode, ~2.5 Hz on the simulated rig, where ``|M_tot - k/ω²|`` nearly cancels and the
ratio is sensitive to every parameter; large after a few points with a wrong calibration),
(2) the nearest point's own scatter ``SIGMA_POINT`` and (3) the model's local shape mismatch:
a further ``φ`` x (``LOCAL_MU``, ``LOCAL_LN_LAMBDA``) on μ, ln λ that no fit removes (large
where the model's apparent mass changes fast with frequency: the body's resonance near 6 Hz,
the lightly damped arm mode near 28 Hz). ``φ`` is learnt from the misses: ``PHI_GAIN`` x the
rms of the last ``PHI_LAST`` realised misses beyond what (1) and (2) explained over the rms of
the local sd predicted for them (pooled: a step where the model barely differs locally does
not blow it up; a miss whose predicted local sd is below the fit's own sd says nothing of the
shape and is not counted, e.g. the probe's predicted from the loop check; at least 1 until
``PHI_N`` misses are known within an octave: one small miss does not tell the predicted
subject from us-50th-male-table-3.4, which is missed by +3.2 % at 3 Hz after two small ones:
landing the predicted subject's 3 Hz would put that one 1 % over the tolerance). And ``u`` is
at least ``REALISED`` x the last miss within an octave grown as it grew over the one before
(plus the growth, or times the ratio up to 3: a subject's misses run in sequence and grow through the resonance,
1, 3, 8, 14 % at 5-6.5 Hz for in-subject-mj on the us-50th-male model), at least
``MIN_UNCERTAINTY``; without a calibration ``UNKNOWN`` beyond an octave from any point.

**Offline replay** (``benchmarks/bench_prediction.py``, the calibration claiming 1 % as the
simulated rig's does) against the simulated rig's plant: no replayed subject with a calibration
right or 20 % off gets a first drive above target x (1 + tolerance) at any step, with the
measured levels exact or ± 0.1 %. The predicted subject: 37/37 steps within 0.8 %, 35/37 land
(33/37 with the calibration held to 10 %); not 2.5 Hz: near the loaded platform's mode
``|V/a|`` is 28 kg x s with ``M_tot - k/ω²`` 15 kg of it, so 1 % in ``k`` alone is ~1.5 % on
the ratio to 2 Hz and ``λ`` (± 0.15, hardly seen by 2 and 20 Hz) more: the covariance alone
gives u 18 %, the model's shape term not yet learnt there (φ = 1) 16 % sd more, u 37 %; nor
3 Hz (u 5.6 %: one small miss nearby, above).
The heavy subject (x 1.3) 33/37. With the model's own modes (no ``modes``) a subject unlike
the model (in-50th-male on the us-50th-male model) had 22/37 within 0.8 % (misses of 2-6 %
through its resonance at 6-10 Hz, -10 % at its 27.45 Hz mode, the model's at 27.23 Hz
moved by the one frequency scale to ~30 Hz), 13/37 land; with its modes fitted to the
measured T 34/37 and 30/37 (in-subject-mj 21 -> 27 and 15 -> 18, us-50th-male-table-3.4
12 -> 21 and 8 -> 10). What still misses for in-50th-male: 2.5-3.5 Hz (the loaded
platform's mode, above; its 3 Hz +8 %: near the mode the drive is a small difference of
large masses, and the points then disagree with model and calibration together, chi-square
41 at 3.5 Hz, so the calibration is held weakly from there), 6 Hz (u 3.6 %, the fit's λ
through the resonance), 25 Hz (+1.7 %, the force residues above) and after it 28 Hz (+1.2 %)
and 31.5 Hz (within 0.2 %, but u ~45 %: the shape term's λ sensitivity next to the sharp
27.45 Hz mode, with φ learnt from the 25 and 28 Hz misses).
Units: Hz, V peak, m/s² peak, kg, N/m, N s/m.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import chi2 as chi2_dist

from protocols.level import GainMemory
from protocols.move_plan import PredictedPlant
from protocols.subject_fit import SubjectModes

UNKNOWN = 0.9             # the uncertainty of a prediction that rests on (almost) nothing
MIN_UNCERTAINTY = 0.003   # fit, noise and drift of a well-known plant, fraction
MIN_FREQUENCIES = 4       # distinct converged frequencies before the form is trusted (no prior)
SAME_FREQUENCY = 0.01     # a frequency measured before, at a smaller level (the loop check)
LOCAL_OCTAVES = 0.3       # a fit toward the next frequency weighs the points within ~this
SIGMA_POINT = 0.003       # a converged point's own scatter (noise, level within tolerance)
SIGMA_MU = 0.3            # prior: how much heavier or lighter than the model a person is
SIGMA_LN_LAMBDA = 0.15    # prior: how much stiffer (frequency scale, ln) a person is
CALIBRATION_FLOOR = 0.01  # a calibration's relative sd is taken as at least this while the
                          # points agree with it (the amplifier's compression, <= 0.5 % over
                          # the drive range, the drive's hold and anti-alias filter, <= 0.9 %
                          # up to 50 Hz, are not in the form) ...
PRIOR_FLOOR = 0.1         # ... and as at least this once they do not (fitted weakly)
TESTED_OCTAVES = 1.0      # ... and only for a prediction within this of a point
AGREE_P = 0.99            # the points agree with the calibration while the chi-square of
                          # its fit is below this quantile (``_agrees``)
LOCAL_MU = 0.05           # the model's shape mismatch near a frequency, at unit scale φ:
LOCAL_LN_LAMBDA = 0.03    # μ and ln λ not learnt by the fit (the subject is not the model)
COVERAGE = 2.0            # u is this many standard deviations of the prediction
REALISED = 2.0            # ... and at least this x the last miss nearby, grown as it grew
PHI_GAIN = 3.0            # φ: this x the rms of the last PHI_LAST misses over the rms of the
PHI_LAST = 3              # local sd predicted for them, within PHI_MIN..PHI_MAX (1 before
PHI_MIN, PHI_MAX = 0.02, 10.0   # any miss is known)
PHI_N = 2                 # φ < 1 only from at least this many misses nearby
SDL_FLOOR = 0.005         # a miss is counted in units of at least this local sd
GLOBAL_PLATFORM = True    # the weak fit toward a frequency holds s, M, k, c at the fit of all
GLOBAL_MIN = 6            # the points (from this many), within its sd
REFIT_CHANGE = 0.001      # a point remembered again this much off: the fit is made again
TREND = 0.5               # share of the residual's slope over the last two points extrapolated
RING_SD_HZ = 0.003        # the loaded platform's ringing (the probe's fit, remember_ring):
RING_SD_DECAY = 0.03      # relative sd of its frequency and decay rate (the simulated rig's
                          # probe: within 0.16 % and 1.3 % of the plant's pole)
RING_OCTAVES = 1.0        # the local mismatch is taken with the pole held within this of it

_NAMES = ("ln_s", "M", "k", "c", "mu", "ln_lambda")
_SCALE = np.array([0.1, 50.0, 3e4, 300.0, 0.2, 0.1])
_LOW = np.array([-np.inf, 0.0, 0.0, 0.0, 0.3, math.log(0.6)])
_HIGH = np.array([np.inf, 5e3, 1e7, 1e5, 4.0, math.log(1.6)])
_STARTS = ((50.0, 0.0, 0.0), (50.0, 3e4, 300.0), (200.0, 1e5, 1e3), (20.0, 1e4, 100.0))


@dataclass(frozen=True)
class PlatformPrior:
    """The empty platform's dynamics referred to the platform (the rig's exciter, lever and
    platform without a subject), from an empty-platform calibration (the rig file's
    ``[platform]`` table): what the physical form's ``M``, ``k``, ``c`` and ``1/s`` are before
    any step has been measured.

    moving_mass_kg: moving mass, kg; stiffness_N_per_m: suspension stiffness, N/m;
    damping_N_s_per_m: viscous damping, N s/m; force_per_volt_N: platform force per volt of
    drive in the amplifier's linear range, N/V; relative_uncertainty: one standard deviation of
    each, as a fraction of it.
    """

    moving_mass_kg: float
    stiffness_N_per_m: float
    damping_N_s_per_m: float
    force_per_volt_N: float
    relative_uncertainty: float = 0.05


@dataclass(frozen=True)
class _Fit:
    """A fit of the form: parameters ``q`` (see ``_NAMES``), their covariance, its points."""

    q: np.ndarray
    cov: np.ndarray
    points: dict
    tight: bool = False       # the calibration held to its stated uncertainty
    chi2: float = 0.0         # the fit's chi-square (points and prior pulls)
    mass: np.ndarray | None = None   # the apparent-mass table it used (None: the model's)


class PlatformGain:
    """Converged points (frequency Hz -> V per m/s² peak) and the prediction from them.
    ``platform``: the empty platform's calibration, when the rig file gives one. ``modes``:
    the predicting model's :class:`model.Modes` of the outputs ``("H", "force")``
    (``BodyModel.modes(("H", "force"))``): the subject's own modes are then fitted to the
    measured head/feet transmissibilities (:meth:`remember`'s ``transmissibility``,
    ``phase_deg``) and the form's ``M_app`` is the apparent mass they give
    (:mod:`protocols.subject_fit`); without it the model's ``apparent_mass_kg``."""

    def __init__(self, apparent_mass_kg: Callable[[float], complex] | None = None,
                 platform: PlatformPrior | None = None, modes=None):
        self.platform = platform
        self.heads: dict[float, complex] = {}    # Hz -> measured head/feet (complex)
        self._subject = None if modes is None else SubjectModes(modes)
        self.memory = GainMemory()
        self.errors: list[tuple[float, float]] = []   # (Hz, realised error: predicted/actual - 1)
        self._far: set[float] = set()   # Hz predicted last from beyond TESTED_OCTAVES of a point
        self._grid = self._mass = None
        if apparent_mass_kg is not None:          # tabulated once: 0.3 % apart in frequency
            self._grid = np.geomspace(0.1, 300.0, 2700)
            try:                                   # a vectorised model (BodyModel) at once
                mass = np.asarray(apparent_mass_kg(self._grid), dtype=complex)
            except (TypeError, ValueError):
                mass = None
            if mass is None or mass.shape != self._grid.shape:
                mass = np.array([complex(apparent_mass_kg(float(f))) for f in self._grid])
            self._mass = mass
            self._lg = np.log(self._grid)
        self.probes: dict[float, float] = {}   # probed frequency (Hz) -> its uncertainty
        self._spread: dict[float, tuple[float, float]] = {}   # Hz -> (local-mismatch sd,
        #                                    variance from the fit and the point) predicted there
        self._z: list[tuple[float, float, float]] = []   # (Hz, miss beyond the fit, that sd)
        self._claimed: dict[float, tuple[float, float]] = {}   # Hz -> (ln V per m/s², u) the
        #                                    calibration held to its claim predicted there
        self.last_source = "none"               # what the last prediction rested on
        # the calibration is held to its stated uncertainty while the points agree with it
        self.trusting = (platform is not None
                         and float(platform.relative_uncertainty) < PRIOR_FLOOR)
        self._priors = {True: self._prior(CALIBRATION_FLOOR), False: self._prior(PRIOR_FLOOR)}
        self._fit: _Fit | None = None            # the newest fit (tight while trusting)
        self._weak: _Fit | None = None           # ... and with the calibration held weakly
        self.last_trusted = False                # the last prediction held the calibration
        self._last_q: dict[bool, np.ndarray] = {}
        self._worker: threading.Thread | None = None
        self._lock = threading.Lock()
        self._running = self._redo = False       # a fit runs / is asked again meanwhile
        self._toward: float | None = None        # what the last fit asked for was toward
        self._heads_next: dict[float, complex] = {}   # ... and the T it was to fit
        self.chi2 = 0.0                          # of the last test of the calibration
        self.ring: tuple[float, float, float, float] | None = None   # the loaded platform's
        #                          pole: (Hz, decay 1/s, their sd), remember_ring

    def _prior(self, floor: float) -> tuple[np.ndarray, np.ndarray]:
        """Prior mean and standard deviation of the parameters (inf: not held), the
        calibration's relative sd taken as at least ``floor``."""
        inf = np.inf
        if self.platform is None:
            return (np.array([0.0, 50.0, 0.0, 0.0, 1.0, 0.0]),
                    np.array([inf, inf, inf, inf, SIGMA_MU, SIGMA_LN_LAMBDA]))
        p = self.platform
        r = max(float(p.relative_uncertainty), floor)
        return (np.array([-math.log(p.force_per_volt_N), p.moving_mass_kg, p.stiffness_N_per_m,
                          p.damping_N_s_per_m, 1.0, 0.0]),
                np.array([r, r * p.moving_mass_kg, r * p.stiffness_N_per_m,
                          r * p.damping_N_s_per_m, SIGMA_MU, SIGMA_LN_LAMBDA]))

    @property
    def points(self) -> dict[float, float]:
        return self.memory.points

    def __bool__(self) -> bool:
        return bool(self.memory)

    def _min_points(self) -> int:
        return 1 if self.platform is not None else MIN_FREQUENCIES

    def remember(self, frequency_hz: float, drive_v_peak: float, feet_m_s2_peak: float,
                 predicted: float | None = None, transmissibility: float | None = None,
                 phase_deg: float | None = None) -> None:
        """A converged step; with ``predicted`` (the V per m/s² predicted for it before), its
        realised prediction error is kept for the uncertainty of the next predictions;
        ``transmissibility``, ``phase_deg``: the step's measured head/feet |T| and arg T
        (degrees), for the fit of the subject's modes (``modes``). With a
        calibration, the first point starts the first fit itself (from the prior: ~10 ms), so
        the step after the loop check predicts from it (the step runner waits for a running
        fit before predicting)."""
        if not (feet_m_s2_peak > 0 and drive_v_peak > 0):
            return
        before = self.memory.points.get(float(frequency_hz))
        self.memory.remember(frequency_hz, drive_v_peak, feet_m_s2_peak)
        if transmissibility is not None and phase_deg is not None and transmissibility > 0:
            self.heads[float(frequency_hz)] = complex(transmissibility * np.exp(
                1j * np.radians(phase_deg)))
        self.probes.pop(float(frequency_hz), None)       # a converged step replaces a probe
        if (before is not None and self._fit is not None
                and abs(drive_v_peak / feet_m_s2_peak / before - 1.0) > REFIT_CHANGE):
            # the settle's level, measured better: fit again (to the transmissibilities the last
            # fit had: one step's T more so early moves the modes it cannot see yet, offline)
            self.start_fit(self._toward, self._heads_next)
        if self._fit is None and self.platform is not None:   # the first point (the loop check)
            self.start_fit(frequency_hz)
        self._test_claim(float(frequency_hz), drive_v_peak / feet_m_s2_peak)
        if predicted is not None and predicted > 0:
            actual = drive_v_peak / feet_m_s2_peak
            self._realised(float(frequency_hz), predicted / actual - 1.0)

    def _realised(self, f: float, e: float) -> None:
        """A realised miss ``e`` (predicted / actual - 1) at ``f`` Hz: kept for u, and in units
        of the local mismatch sd predicted there (beyond what the fit and the point explain)
        for φ."""
        self.errors.append((f, e))
        spread = self._spread.get(f)
        if spread is not None:
            sdl, var = spread
            if sdl * sdl >= var:      # else the fit's own uncertainty swamps the shape's
                excess = math.sqrt(max(0.0, math.log1p(e) ** 2 - var))
                self._z.append((f, excess, max(sdl, SDL_FLOOR)))

    def remember_probe(self, frequency_hz: float, drive_v_peak: float, feet_m_s2_peak: float,
                       uncertainty: float, predicted: float | None = None) -> None:
        """A probe: the gain measured at a small drive at a frequency still to come, with its
        uncertainty (a fraction: transient left and noise). A step there predicts from it
        (:meth:`predict`, at least ``SAME_FREQUENCY``: the amplifier's gain changes a little
        with level); ``predicted`` (the physical form's prediction for it before) is a
        realised error of the form like a step's."""
        if not (feet_m_s2_peak > 0 and drive_v_peak > 0):
            return
        self.memory.remember(frequency_hz, drive_v_peak, feet_m_s2_peak)
        self.probes[float(frequency_hz)] = max(SAME_FREQUENCY, float(uncertainty))
        self._test_claim(float(frequency_hz), drive_v_peak / feet_m_s2_peak)
        if predicted is not None and predicted > 0:
            self._realised(float(frequency_hz), predicted / (drive_v_peak / feet_m_s2_peak) - 1.0)

    def remember_ring(self, frequency_hz: float, decay_per_s: float) -> None:
        """The loaded platform's free ringing, as the loop check's probe fitted it beside its
        level (``estimate.fit_with_ring``: the ringing its frequency change left): frequency
        (Hz) and decay rate (1/s) of the pole of ``M a = F - k x - c v - F_s`` with the subject
        on it. Each fit then also fits the form's own pole to it (``_pole``, each ±
        ``RING_SD_HZ``, ``RING_SD_DECAY``): near the mode the drive per acceleration is a small
        difference of large masses plus the damping's term, which the points away from it hardly
        tell (in-50th-male, mode at 2.58 Hz: at 2.5 Hz ``|M_tot - k/ω²|`` is 7 % of ``M_tot``,
        ``c/ω`` 16 %); the pole gives ``k`` and ``c`` per loaded mass at once."""
        if not (frequency_hz > 0 and decay_per_s > 0):
            return
        self.ring = (float(frequency_hz), float(decay_per_s),
                     RING_SD_HZ * float(frequency_hz), RING_SD_DECAY * float(decay_per_s))
        if self._fit is not None:
            self.start_fit(self._toward, self._heads_next)

    def _loaded_mass(self, q: np.ndarray, mass: np.ndarray | None, f: float,
                     decay: float) -> complex:
        """``M + μ M_app`` (kg) at the complex frequency ``s = -decay + j 2π f`` (decay 1/s):
        the tabulated ``M_app`` (on the jω axis) continued to first order, ``M_app(s) ≈
        M_app(jω) + (s - jω) dM_app/d(jω) = M_app(jω) + j decay dM_app/dω``. On the simulated
        rig (in-50th-male) the pole of the form with ``M_app(jω)`` alone decays at 1.39 /s,
        the plant's at 1.263 /s; continued, 1.266 /s (frequency within 0.05 %)."""
        e = 1e-3
        m = self._mapp(np.array([f * (1 - e), f, f * (1 + e)]), q[5], mass)
        dm_dw = (m[2] - m[0]) / (2 * e * 2 * np.pi * f)
        return complex(q[1] + q[4] * (m[1] + 1j * decay * dm_dw))

    def _pole(self, q: np.ndarray, mass: np.ndarray | None) -> tuple[float, float]:
        """(Hz, decay 1/s) of the form's pole near the remembered ringing: the root with a
        positive imaginary part of ``M_tot s² + c s + k`` (``M_tot`` at the ringing)."""
        f, decay = self.ring[0], self.ring[1]
        mt = self._loaded_mass(q, mass, f, decay)
        root = np.sqrt(complex(q[3] * q[3] - 4.0 * mt * q[2]))
        s = (-q[3] + root) / (2 * mt)
        if s.imag < 0:
            s = (-q[3] - root) / (2 * mt)
        return float(s.imag / (2 * np.pi)), float(-s.real)

    def _pinned(self, q: np.ndarray, mass: np.ndarray | None, pole: tuple[float, float]) -> np.ndarray:
        """``q`` with ``k`` and ``c`` such that the form's pole is ``pole`` (Hz, decay 1/s):
        ``k + c s = -M_tot s²`` is two real equations, linear in ``k`` and ``c``."""
        f, decay = pole
        s = complex(-decay, 2 * np.pi * f)
        rhs = -self._loaded_mass(q, mass, f, decay) * s * s
        c = rhs.imag / s.imag
        out = q.copy()
        out[2], out[3] = rhs.real - c * s.real, c
        return out

    # ------------------------------------------------------------------ fitting in the background
    def start_fit(self, toward_hz: float | None = None,
                  heads: dict[float, complex] | None = None) -> None:
        """Fit the physical form to the points known now in a background thread (the engine
        keeps reading blocks and polling the controller, whose watchdog must hear from it,
        meanwhile). :meth:`predict` uses the newest finished fit; the nearest point's own
        value always comes from the points as they are then. ``toward_hz``: the frequency to be
        predicted next (the next step): the points near it weigh more (``LOCAL_OCTAVES``), so
        a subject unlike the model is fitted where it matters. ``heads``: the measured
        transmissibilities to fit the subject's modes to (default: all known now). Asked while
        a fit runs, the worker fits again once it ends, to the points then."""
        if self._mass is None or len(self.memory.points) < self._min_points():
            return
        with self._lock:
            self._toward = toward_hz
            self._heads_next = dict(self.heads) if heads is None else heads
            if self._running:         # once it ends the worker fits again, to the points then
                self._redo = True
                return
            self._running = True
        self._worker = threading.Thread(target=self._work, daemon=True, name="platform-gain-fit")
        self._worker.start()

    def _work(self) -> None:
        """The background fit, again as long as it was asked again meanwhile."""
        while True:
            self._fit_now(dict(self.memory.points), self._toward, self._heads_next)
            with self._lock:
                if not self._redo:
                    self._running = False
                    return
                self._redo = False

    def fitting(self) -> bool:
        """True while a background fit runs (wait for it, reading blocks, before predicting)."""
        return self._worker is not None and self._worker.is_alive()

    def wait_fit(self, timeout_wall_s: float) -> None:
        """Wait up to ``timeout_wall_s`` of wall time for a running background fit."""
        if self._worker is not None:
            self._worker.join(timeout_wall_s)

    def _fit_now(self, points: dict[float, float], toward_hz: float | None = None,
                 heads: dict[float, complex] | None = None) -> None:
        mass = None
        if self._subject is not None and heads:
            mass = self._subject.response(self._grid, self._subject.fit(heads))[1]
        held = None             # the platform's constants are those of all the points
        if GLOBAL_PLATFORM and toward_hz is not None and len(points) >= GLOBAL_MIN:
            g = self._fitted_to(points, None, False, remember=False, mass=mass)
            spread = max(1.0, math.sqrt(g.chi2 / max(1, len(points) - 6)))
            held = (g.q[:4], spread * np.sqrt(np.diag(g.cov)[:4]) + 1e-3)
        weak = self._fitted_to(points, toward_hz, False, mass=mass, held_platform=held)
        fit = weak
        if self.trusting:
            tight = self._fitted_to(points, toward_hz, True, mass=mass)
            if self._agrees(points, mass):
                fit = tight
        self._weak = weak                   # (predict() may run meanwhile: each is whole)
        self._fit = fit
        if not fit.tight:
            self.trusting = False           # for good: the points disagree with it

    def _agrees(self, points: dict[float, float], mass: np.ndarray | None = None) -> bool:
        """Whether the points agree with the calibration held to its stated uncertainty: the
        chi-square of the form fitted to all of them (unweighted, each ``SIGMA_POINT``) with
        that prior (its pull on each held parameter included) below the ``AGREE_P`` quantile
        for as many degrees of freedom as points."""
        fit = self._fitted_to(points, None, True, remember=False, mass=mass)
        self.chi2 = fit.chi2
        return fit.chi2 <= chi2_dist.ppf(AGREE_P, len(points) + (2 if self.ring else 0))

    def predicted_plant(self, toward_hz: float | None = None):
        """The newest fit as a time-domain plant (:class:`protocols.move_plan.PredictedPlant`:
        the form's platform and the subject's modal apparent mass, the fit's μ and λ on it), or
        None where there is no fit or no modes (``modes`` not given). ``toward_hz``: the
        frequency to come (within TESTED_OCTAVES of a point the fit holding the calibration,
        else the weak one, as :meth:`predict` takes them)."""
        fit = self._fit
        if toward_hz is not None and self.memory.points:
            near = min(self.memory.points, key=lambda x: abs(math.log(x / toward_hz)))
            if abs(math.log2(toward_hz / near)) > TESTED_OCTAVES:
                fit = self._weak
        if fit is None or self._subject is None:
            return None
        d, poles, residues = self._subject.mass_terms()
        return PredictedPlant(fit.q, d, poles, residues)

    # ------------------------------------------------------------------ prediction
    def predict(self, frequency_hz: float) -> tuple[float | None, float]:
        """(V per m/s² peak or None when nothing is known, uncertainty as a fraction)."""
        f = float(frequency_hz)
        pts = self.memory.points
        if not pts:
            return None, UNKNOWN
        near = min(pts, key=lambda x: abs(math.log(x / f)))
        distance_oct = abs(math.log2(f / near))
        if distance_oct < 0.01 and near in self.probes:  # probed here (a smaller level)
            self.last_source = "probe"
            return pts[near], self.probes[near]
        if distance_oct < 0.01 and not self.errors:    # measured here before (the loop check)
            self.last_source = "probe"
            return pts[near], SAME_FREQUENCY
        if distance_oct > TESTED_OCTAVES:
            self._far.add(f)
        else:
            self._far.discard(f)
        # the calibration held to its stated uncertainty only within TESTED_OCTAVES of a point
        # (one far away tests little of it: 20 Hz tests s (M + μ M_app), not k)
        fit = self._fit if distance_oct <= TESTED_OCTAVES else self._weak
        if self._mass is not None and fit is None and self.platform is not None:
            q0, sd0 = self._priors[False]
            fit = _Fit(q0, np.diag(sd0 ** 2), {})
        self.last_trusted = fit is not None and fit.tight
        if self._mass is None or fit is None or len(pts) < self._min_points():
            self.last_source = "memory"
            return self.memory.predict(f), UNKNOWN
        self.last_source = "physical"
        tight = self._fit
        if tight is not None and tight.tight and fit is not tight:
            # what the calibration held to its claim predicts here too: the point to come
            # tests it (_test_claim), though a prediction this far does not rest on it
            self._claimed[f] = self._predicted_with(tight, f, near)
        ln_g, u = self._predicted_with(fit, f, near)
        if fit.tight:
            self._claimed[f] = (ln_g, u)
        if distance_oct > 1.0 and self.platform is None:   # no prior: nothing holds the form
            u = max(u, UNKNOWN)
        return math.exp(ln_g), min(u, UNKNOWN)

    def _predicted_with(self, fit: _Fit, f: float, near: float) -> tuple[float, float]:
        """(ln V per m/s², u) predicted at ``f`` from the point at ``near`` with ``fit``; a fit
        holding the calibration to its claim: u at least its difference from the weak fit's
        prediction (where the points alone say otherwise)."""
        ln_g = self._ln_predict(fit, f, near)
        u = self._uncertainty(fit, f, near)
        if fit.tight and self._weak is not None:
            u = max(u, abs(ln_g - self._ln_predict(self._weak, f, near)))
        return ln_g, u

    def _test_claim(self, f: float, actual: float) -> None:
        """A point measured at ``f`` (V per m/s²) against what the calibration held to its
        claim predicted there: a miss beyond that prediction's u and the calibration is held
        weakly from now on (k +20 % claiming 1 %: the 2 Hz probe misses the 20 Hz point's
        prediction by +55 %, u 41 %, the chi-square of the fit with μ free does not show it)."""
        claimed = self._claimed.pop(f, None)
        if claimed is None or not self.trusting:
            return
        ln_g, u = claimed
        if abs(ln_g - math.log(actual)) > u:
            self.trusting = False
            if self._weak is not None:
                self._fit = self._weak

    def _ln_predict(self, fit: _Fit, f: float, near: float) -> float:
        """ln of the V per m/s² predicted at ``f`` with ``fit``: the point at ``near`` times the
        form's ratio, and the residual's trend."""
        lz = np.log(self._shape(fit.q, np.array([f, near]), fit.mass))
        return (math.log(self.memory.points[near]) + lz[0] - lz[1]
                + self._trend(fit.q, f, near, fit.mass))

    def _trend(self, q: np.ndarray, f: float, near: float, mass: np.ndarray | None) -> float:
        """The form's residual (ln of measured / form) over the two points nearest ``f``,
        its slope over ln f extrapolated from ``near`` to ``f`` by ``TREND`` (a subject unlike
        the model leaves a residual that runs on smoothly from step to step)."""
        pts = self.memory.points
        if TREND <= 0 or len(pts) < 2:
            return 0.0
        f1, f2 = sorted(pts, key=lambda x: abs(math.log(x / f)))[:2]
        if abs(math.log(f1 / f2)) < 1e-6:
            return 0.0
        r = np.log([pts[f1], pts[f2]]) - np.log(self._shape(q, np.array([f1, f2]), mass))
        return TREND * float(r[0] - r[1]) / math.log(f1 / f2) * math.log(f / near)

    def _uncertainty(self, fit: _Fit, f: float, near: float) -> float:
        """u (fraction): COVERAGE x the standard deviation of the ratio of the form between
        ``f`` and ``near`` over the parameters' covariance, with the model's local shape
        mismatch added to μ, λ; at least the realised misses nearby, MIN_UNCERTAINTY."""
        q = fit.q
        fr = np.array([f, near])
        grad = np.empty(6)
        for j in range(6):
            h = 1e-4 * _SCALE[j]
            dq = np.zeros(6)
            dq[j] = h
            lp = np.log(self._shape(q + dq, fr, fit.mass))
            lm = np.log(self._shape(q - dq, fr, fit.mass))
            grad[j] = ((lp[0] - lp[1]) - (lm[0] - lm[1])) / (2 * h)
        var_fit = max(0.0, float(grad @ fit.cov @ grad)) + SIGMA_POINT ** 2   # + the point's own
        pinned = self._near_ring(f)
        local = self._pinned_gradient(fit, fr) if pinned else grad[4:6]
        sdl = math.hypot(local[0] * LOCAL_MU, local[1] * LOCAL_LN_LAMBDA)
        self._spread[f] = (sdl, var_fit)
        recent = [(x, d) for fz, x, d in self._z[-PHI_LAST:] if abs(math.log2(f / fz)) <= 1.0]
        if not recent:
            phi = 1.0
        else:               # pooled: the steps where the mismatch shows most weigh most
            phi = PHI_GAIN * math.sqrt(sum(x * x for x, _ in recent)
                                       / sum(d * d for _, d in recent))
            if len(recent) < PHI_N:       # one small miss is no evidence of a small mismatch
                phi = max(phi, 1.0)
        phi = min(PHI_MAX, max(PHI_MIN, phi))
        u = COVERAGE * math.sqrt(var_fit + (phi * sdl) ** 2)
        # (a miss of a prediction made from afar, the probe's from the loop check's point, is
        # the form's over a distance, not the subject's local one: not in this sequence
        # near a measured pole, which tests the form there itself; elsewhere it is: without
        # the pole, in-50th-male with the calibration 20 % off then got a first drive above
        # the tolerance, offline)
        recent = [abs(e) for fe, e in self.errors[-2:]
                  if abs(math.log2(f / fe)) <= 1.0 and not (pinned and fe in self._far)]
        if recent:                       # the last miss, and by as much more as it grew
            last, before = recent[-1], recent[0]
            grown = max(last + max(0.0, last - before),
                        last * min(3.0, last / max(before, SDL_FLOOR)))
            u = max(u, REALISED * grown)
        return max(u, MIN_UNCERTAINTY)

    def _near_ring(self, f: float) -> bool:
        """Whether ``f`` Hz is within RING_OCTAVES of the remembered ringing (its pole)."""
        return self.ring is not None and abs(math.log2(f / self.ring[0])) <= RING_OCTAVES

    def _pinned_gradient(self, fit: _Fit, fr: np.ndarray) -> np.ndarray:
        """d(ln of the form's ratio between ``fr[0]`` and ``fr[1]``)/d(μ, ln λ) with the pole
        held where the fit has it (``k``, ``c`` following: ``_pinned``): near the remembered
        ringing a subject's local mismatch in μ or λ moves ``M_tot - k/ω²`` there, but the
        measured pole has fixed that difference at the mode."""
        q, mass = fit.q, fit.mass
        pole = self._pole(q, mass)
        out = np.empty(2)
        for i, j in enumerate((4, 5)):
            h = 1e-4 * _SCALE[j]
            dq = np.zeros(6)
            dq[j] = h
            lp = np.log(self._shape(self._pinned(q + dq, mass, pole), fr, mass))
            lm = np.log(self._shape(self._pinned(q - dq, mass, pole), fr, mass))
            out[i] = ((lp[0] - lp[1]) - (lm[0] - lm[1])) / (2 * h)
        return out

    def _mapp(self, f: np.ndarray, ln_lambda: float, mass: np.ndarray | None) -> np.ndarray:
        mass = self._mass if mass is None else mass
        x = np.log(f) - ln_lambda
        return np.interp(x, self._lg, mass.real) + 1j * np.interp(x, self._lg, mass.imag)

    def _shape(self, q: np.ndarray, f, mass: np.ndarray | None = None) -> np.ndarray:
        """|V/a| of the form with parameters ``q`` at frequencies ``f`` (array), V per m/s²,
        with the apparent-mass table ``mass`` (None: the model's)."""
        f = np.atleast_1d(np.asarray(f, float))
        w = 2 * np.pi * f
        z = np.abs(q[1] - q[2] / w ** 2 - 1j * q[3] / w + q[4] * self._mapp(f, q[5], mass))
        return np.maximum(z, 1e-9) * math.exp(q[0])

    def _fitted_to(self, points: dict[float, float], toward_hz: float | None = None,
                   tight: bool = False, remember: bool = True,
                   mass: np.ndarray | None = None, held_platform=None) -> _Fit:
        """Least squares on ln |V/a| over ``points`` (each SIGMA_POINT, weighted toward
        ``toward_hz``) and the prior (``tight``: the calibration held to its stated
        uncertainty, else weakly); the covariance from the Jacobian."""
        fs = np.array(sorted(points))
        lg = np.log([points[f] for f in fs])
        w = (np.ones_like(fs) if toward_hz is None else
             np.exp(-0.5 * (np.log2(fs / toward_hz) / LOCAL_OCTAVES) ** 2) + 1e-3)
        sw = np.sqrt(w) / SIGMA_POINT
        q0, sd0 = self._priors[tight]
        if held_platform is not None:
            q0, sd0 = q0.copy(), sd0.copy()
            q0[:4], sd0[:4] = held_platform
        held = np.isfinite(sd0)

        ring = self.ring

        def residual(q: np.ndarray) -> np.ndarray:
            r = np.log(self._shape(q, fs, mass)) - lg
            parts = [sw * r, (q[held] - q0[held]) / sd0[held]]
            if ring is not None:         # the form's pole at the ringing the probe fitted
                pf, pd = self._pole(q, mass)
                parts.append(np.array([(pf - ring[0]) / ring[2], (pd - ring[1]) / ring[3]]))
            return np.concatenate(parts)

        def start(mkc) -> np.ndarray:
            q = np.array([0.0, *mkc, 1.0, 0.0]) if self.platform is None else q0.copy()
            q[0] = 0.0
            q[0] = float(np.mean(lg - np.log(self._shape(q, fs, mass))))
            return q

        last = self._last_q.get(tight)
        if last is not None:
            starts = [np.clip(last, _LOW, _HIGH)]
        elif self.platform is not None:
            starts = [q0.copy()]
        else:
            starts = [start(x) for x in _STARTS]
        best = None
        for s0 in starts:
            sol = least_squares(residual, s0, bounds=(_LOW, _HIGH), x_scale=_SCALE, xtol=1e-6, ftol=1e-6)
            if best is None or sol.cost < best.cost:
                best = sol
        q = best.x
        if remember:
            self._last_q[tight] = q
        jac = best.jac
        cov = np.linalg.pinv(jac.T @ jac)
        return _Fit(q, cov, points, tight, 2.0 * float(best.cost), mass)
