"""Issue 12's drive prediction replayed offline (no sweep): how often the drive predicted for a
new step lands within the landing window, and whether its uncertainty is honest.

For each rig subject on the us-50th-male model (the predicting model), the true converged
V per m/s² peak at the standard protocol's 37 frequencies is computed from the simulated rig's
own plant (``SimRig.truth()["response_per_volt"]``: exciter, lever, platform, the rig subject,
the nodes' anti-alias filter and the drive's first-order hold) with its amplifier's
compression at the drive the step needs (fundamental of g(v) = v + h2 v²/Vs - h3 v³/Vs²:
v - 0.75 h3 v³/Vs², solved for the 0.3 g target). The rig's truth is used here only to make
the plant's answers; the predictor never sees it.

The points are fed to ``PlatformGain`` as the step runner feeds them (protocols/stepper.py):
the loop check's point first (0.5 V peak, at ``safety.loop_check_frequency``, 20 Hz here, then
the first step's probe at a quarter of the level where its prediction is not within the
tolerance (as LoopCheck._probe_first_step); with
``--loop-check first`` at the first step's frequency, that step then left out), then per
step: wait for the fit, predict, remember the converged point (with the prediction when it
came from the physical form), start the fit toward the next step. Per step (``-v``) it prints
the prediction error (predicted / true - 1), u, and what the step runner does with them
(``EngineOptions``: it glides where u <= glide_uncertainty x tolerance or u <=
approach_uncertainty to need x min(1, (1 + tol) / (1 + u)), else approaches from below at
need x (1 - u)): ``land`` = the drive it sets gives a level within land_fraction x the
tolerance (0.8 %) with no update; ``OVER`` = above target x (1 + tolerance) (a safety defect:
the prediction was over-confident). Cases: each subject with the platform's calibration
right (claiming 1 %, as the simulated rig's does) and off by 20 % (M +20 %, k -20 %, c +20 %,
force per volt -20 %, still claiming 1 %: the dangerous one, which the first points must
catch), and without a calibration; the source of a prediction is marked ``*`` where it held
the calibration to its claim (the points agreed with it so far); ``--noise``: each measured level off by a relative
normal error of that sd (the simulated rig's own is ~0.02 %); ``--settle-error``: the
settle's level (remembered first) off the measurement's by that sd. The predictor is given the
predicting model's modes (``BodyModel.modes(("H", "force"))``, as the session gives them) and
each step's measured head/feet transmissibility (the rig subject's, complex), ``MODAL``.

The first step's probe also gives the predictor the loaded platform's ringing (its pole, as
``LoopCheck`` does through the step runner): the rig plant's own eigenvalue off by
``--ring-error`` (default +0.16 % in frequency, -1.3 % in decay: the simulated rig's probe of
in-50th-male; ``none``: no ringing).

Run: python benchmarks/bench_prediction.py [--verbose] [--loop-check rule|first] [--noise 0.001]
     [--settle-error 0.003] [--subject LABEL] [--ring-error F,D|none]
One summary line per case: the share of steps predicted within 0.8 % / 1 %, the share that
lands under the step runner's policy, the steps that missed by more than u (honesty) and
those whose first drive passed target x (1 + tolerance), the mean u, the median miss, the
steps predicted with the calibration held to its claim (and the last of them), and
the fit times (first fit from the loop check's point / median / max, ms; with the load).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import model  # noqa: E402
from protocols.options import EngineOptions  # noqa: E402
from protocols.platform_gain import PlatformGain, PlatformPrior  # noqa: E402
from protocols.plan import make_plan  # noqa: E402
from protocols.safety import loop_check_frequency  # noqa: E402
from protocols.spec import load_protocol  # noqa: E402
from sim_hardware.params import RigParams  # noqa: E402
from sim_hardware.rig import SimRig  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
PREDICTING = "us-50th-male"
LOOP_CHECK_V_PEAK = 0.5          # the loop check's second drive (2 x probe_drive_v_peak)
OPT = EngineOptions()            # the step runner's glide_uncertainty, approach_uncertainty,
LAND_FRACTION = OPT.land_fraction   # land_fraction
PROBE_FRACTION = 0.25            # the first step's probe: about a quarter of the level
MODAL = True                     # the predictor fits the subject's modes to the measured T
OFF = (1.2, 0.8, 1.2, 0.8)       # a calibration off by 20 %: M, k, c, force per volt


def rig_subjects():
    """(label, subject) of the rig subjects replayed."""
    us = model.load_subject(model.resolve_subject(PREDICTING))
    heavy = dataclasses.replace(us, id="us-50th-male-x1.3", mass_kg=us.mass_kg * 1.3)
    return [("us-50th-male", us), ("in-50th-male", "in-50th-male"),
            ("in-subject-mj", "in-subject-mj"), ("heavy x1.3 (97 kg)", heavy),
            ("us-50th-male-table-3.4", "us-50th-male-table-3.4")]


class TruePlant:
    """The simulated rig's converged V per m/s² peak for a rig subject (SI)."""

    def __init__(self, subject):
        rig = SimRig(subject=subject)
        truth = rig.truth()
        self.per_volt = truth["response_per_volt"]       # (3, n): feet m/s² per V, linear range
        p = rig.params
        self.c3 = p.amp_h3 / p.amp_saturation_v ** 2

        ev = np.linalg.eigvals(rig.plant.A)      # the loaded platform's pole (the probe rings it)
        low = ev[(ev.imag > 0) & (np.abs(ev) < 2 * np.pi * 5.0)]
        p = low[np.argmin(np.abs(low))] if low.size else None
        self.ring = None if p is None else (float(p.imag / (2 * np.pi)), float(-p.real))

    def head_per_feet(self, f_hz: float) -> complex:
        """The rig subject's head/feet transmissibility (complex) at ``f_hz``."""
        r = self.per_volt(np.array([f_hz]))
        return complex(r[1, 0] / r[0, 0])

    def feet_per_volt(self, f_hz: float) -> float:
        return float(abs(self.per_volt(np.array([f_hz]))[0, 0]))

    def feet_at(self, f_hz: float, v_peak: float) -> float:
        """Feet m/s² peak at a drive of ``v_peak`` (the amplifier's fundamental)."""
        return self.feet_per_volt(f_hz) * (v_peak - 0.75 * self.c3 * v_peak ** 3)

    def drive_for(self, f_hz: float, feet_m_s2_peak: float) -> float:
        """The drive (V peak) that gives ``feet_m_s2_peak`` at ``f_hz``."""
        h = self.feet_per_volt(f_hz)
        v = feet_m_s2_peak / h
        for _ in range(30):                     # v (1 - 0.75 c3 v²) = feet / h
            v = feet_m_s2_peak / h / (1.0 - 0.75 * self.c3 * v * v)
        return v


CLAIM = 0.01                     # what the simulated rig's calibration claims (sim_hardware.rig)


def platform_prior(params: RigParams, off=(1.0, 1.0, 1.0, 1.0), rel=CLAIM) -> PlatformPrior:
    return PlatformPrior(params.moving_mass_kg * off[0], params.stiffness_N_per_m * off[1],
                         params.damping_N_s_per_m * off[2], params.force_per_volt_N * off[3], rel)


def replay(plant: TruePlant, mass, freqs, target, tol, loop_hz, prior, noise=0.0, seed=0,
           modes=None, settle_error=0.0, ring_error=None):
    """Per step (f, predicted, true, u, source), and the fit times (ms), as the step runner
    feeds the predictor; ``noise``: relative sd of each measured feet level (seeded);
    ``settle_error``: relative sd of the settle's level (remembered first, the fit toward the
    next step starts from it) against the measurement's (remembered after it)."""
    rng = np.random.default_rng(seed)

    def measured(a: float) -> float:
        return a * (1.0 + noise * rng.standard_normal())

    pg = PlatformGain(mass, platform=prior, modes=modes)
    t0 = time.perf_counter()           # with a calibration the first point starts a fit
    pg.remember(loop_hz, LOOP_CHECK_V_PEAK, measured(plant.feet_at(loop_hz, LOOP_CHECK_V_PEAK)))
    pg.wait_fit(30.0)
    rows, fit_ms = [], [(time.perf_counter() - t0) * 1e3]
    f1 = freqs[0]
    g, u = pg.predict(f1)
    if f1 != loop_hz and not (g is not None and u <= tol):
        v = PROBE_FRACTION * target * (g if g is not None else 1.0)   # the first step's probe
        pg.remember_probe(f1, v, measured(plant.feet_at(f1, v)), max(0.002, 2 * noise),
                          predicted=g if pg.last_source == "physical" else None)
        if ring_error is not None and plant.ring is not None:   # the ringing the probe fitted
            pg.remember_ring(plant.ring[0] * (1 + ring_error[0]), plant.ring[1] * (1 + ring_error[1]))
    for i, f in enumerate(freqs):
        pg.wait_fit(30.0)
        g, u = pg.predict(f)
        source = pg.last_source
        v = plant.drive_for(f, target)
        true = v / target
        if g is None:
            g = float("nan")
        rows.append((f, g, true, u, source + ("*" if pg.last_trusted else "")))
        a = measured(target)
        pg.remember(f, v, a * (1.0 + settle_error * rng.standard_normal()))
        t0 = time.perf_counter()
        pg.start_fit(freqs[i + 1] if i + 1 < len(freqs) else None)
        pg.wait_fit(30.0)
        fit_ms.append((time.perf_counter() - t0) * 1e3)
        t = plant.head_per_feet(f)
        pg.remember(f, v, a, predicted=g if source == "physical" else None,
                    transmissibility=abs(t), phase_deg=float(np.degrees(np.angle(t))))
    return rows, fit_ms


def outcome(g, true, u, tol):
    """(level the step runner's first drive gives as a fraction of the target, glides): it
    glides to g x min(1, (1 + tol) / (1 + u)) where u <= glide_uncertainty x tol or
    u <= approach_uncertainty, else approaches from below at g x (1 - u)."""
    glide = u <= OPT.glide_uncertainty * tol or u <= OPT.approach_uncertainty
    v = g * (min(1.0, (1.0 + tol) / (1.0 + u)) if glide else (1.0 - u))
    return v / true, glide


def summarise(label, rows, fit_ms, tol, verbose=False, show=True):
    errs, lands, dishonest, over, us = [], 0, 0, 0, []
    for f, g, true, u, source in rows:
        e = g / true - 1.0
        level, trusted = outcome(g, true, u, tol)
        landed = trusted and abs(level - 1.0) <= LAND_FRACTION * tol
        lands += landed
        dishonest += abs(e) > u
        over += level > 1.0 + tol
        errs.append(e)
        us.append(u)
        if verbose:
            print(f"  {f:5.1f} Hz  err {e * 100:+7.2f} %  u {u * 100:5.1f} %  {source:8s} "
                  f"level {100 * (level - 1):+6.1f} %{'  land' if landed else ''}"
                  f"{'  >u' if abs(e) > u else ''}{'  OVER' if level > 1 + tol else ''}")
    a = np.abs(errs)
    n = len(a)
    held = [r[0] for r in rows if r[4].endswith("*")]
    stats = dict(within08=float(np.mean(a <= 0.008)), within1=float(np.mean(a <= 0.01)),
                 lands=lands / n, dishonest=dishonest, over=over, mean_u=float(np.mean(us)),
                 errors=errs, u=us, first_fit_ms=fit_ms[0], max_fit_ms=max(fit_ms))
    if not show:
        return stats
    print(f"{label:46s} within 0.8 %: {np.sum(a <= 0.008)}/{n} ({np.mean(a <= 0.008):4.0%})  "
          f"1 %: {np.mean(a <= 0.01):4.0%}  lands: {lands}/{n} ({lands / n:4.0%})  "
          f"|err|>u: {dishonest}  over tol: {over}  mean u {np.mean(us) * 100:4.1f} %  "
          f"median |err| {np.median(a) * 100:.2f} %  calibration held to its claim: "
          f"{len(held)} steps{f' (to {max(held):g} Hz)' if held else ''}  "
          f"fit first/median/max {fit_ms[0]:.0f}/{np.median(fit_ms):.0f}/{max(fit_ms):.0f} ms")
    return stats


def standard_case():
    """(frequencies Hz, target m/s² peak, tolerance, predicting model's apparent mass)."""
    prot = load_protocol(ROOT / "protocols" / "standard.toml")
    freqs = [s.frequency_hz for s in make_plan(prot)]
    predicting = model.build_model(model.load_subject(model.resolve_subject(PREDICTING)))
    return freqs, prot.level_m_s2_peak, prot.level_tolerance, predicting


def run_case(subject, prior: PlatformPrior | None, loop_check: str = "rule", noise: float = 0.0,
             settle_error: float = 0.0, ring_error=None):
    """Replay one rig subject on the standard protocol, the loop check where the step runner
    makes it (``"rule"``: ``safety.loop_check_frequency``, then the first step's probe) or at
    the first step's frequency (``"first"``: that step is then left out of the figures):
    ``noise``: relative sd of each measured level; ``settle_error``: of the settle's level
    against it. (rows, fit times ms), see :func:`summarise`."""
    freqs, target, tol, predicting = standard_case()
    loop_hz = freqs[0] if loop_check == "first" else loop_check_frequency(
        freqs, lambda f: complex(predicting.transmissibility(f, to="H")))
    rows, fit_ms = replay(TruePlant(subject), predicting.apparent_mass_kg, freqs, target, tol,
                          loop_hz, prior, noise, settle_error=settle_error, ring_error=ring_error,
                          modes=predicting.modes(("H", "force")) if MODAL else None)
    if loop_hz == freqs[0]:           # the first step is where the loop check measured
        rows = rows[1:]
    return rows, fit_ms


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--verbose", "-v", action="store_true", help="print every step")
    ap.add_argument("--loop-check", choices=("rule", "first"), default="rule",
                    help="the loop check where the step runner makes it "
                         "(safety.loop_check_frequency, then a probe at the first step's "
                         "frequency where its prediction is not trusted; default) or at the "
                         "first step's frequency")
    ap.add_argument("--subject", action="append", help="only these rig subjects (labels)")
    ap.add_argument("--noise", type=float, default=0.0,
                    help="relative sd of each measured feet level (e.g. 0.001; default 0)")
    ap.add_argument("--settle-error", type=float, default=0.0,
                    help="relative sd of the settle's level against the measurement's "
                         "(remembered first, e.g. 0.003 as on the simulated rig; default 0)")
    ap.add_argument("--ring-error", default="0.0016,-0.013",
                    help="relative error of the ringing the first step's probe fits (frequency, "
                         "decay rate; default 0.0016,-0.013 as the simulated rig's probe of "
                         "in-50th-male) or 'none': no ringing remembered")
    args = ap.parse_args(argv)
    ring = None if args.ring_error == "none" else tuple(float(x) for x in args.ring_error.split(","))
    freqs, target, tol, predicting = standard_case()
    loop_hz = freqs[0] if args.loop_check == "first" else loop_check_frequency(
        freqs, lambda f: complex(predicting.transmissibility(f, to="H")))
    params = RigParams()
    print(f"predicting model {PREDICTING}; {len(freqs)} steps {freqs[0]:g}-{freqs[-1]:g} Hz, "
          f"tolerance ±{tol:.0%}, landing window ±{LAND_FRACTION * tol:.1%}; loop check at "
          f"{loop_hz:g} Hz{'' if loop_hz == freqs[0] else f' (and a probe at {freqs[0]:g} Hz)'}; "
          f"measured levels ± {args.noise:.2%} (sd); "
          f"uptime load {os.getloadavg()[0]:.1f}")
    for label, subject in rig_subjects():
        if args.subject and label not in args.subject:
            continue
        for case, prior in (("calibration right", platform_prior(params)),
                            ("calibration off 20 %", platform_prior(params, OFF)),
                            ("no calibration", None)):
            rows, fit_ms = run_case(subject, prior, args.loop_check, args.noise,
                                    args.settle_error, ring)
            summarise(f"rig {label}, {case}:", rows, fit_ms, tol, args.verbose)
    return 0


if __name__ == "__main__":
    sys.exit(main())
