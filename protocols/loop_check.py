"""The loop check before any motion of a sweep, and the probe at the first step's frequency.

:class:`LoopCheck` drives one plan frequency (``safety.loop_check_frequency``: where a swap of
the feet and head channels shows) at two small drives after measuring the noise with the drive
off, and refuses the rig unless ``safety.evaluate_loop_check`` passes; the gain it measured is
the first point of the platform's gain (``platform_gain.PlatformGain``). Where the first step's
frequency is another and the prediction there rests on almost nothing, the gain is probed there
too (:meth:`LoopCheck._probe_first_step`). :func:`loop_check_allowance_s` is the motion all of
it may take, for the plan's motion bound (``protocols.bounds``).

The probe's frequency change (from the loop check's, with the drive on) leaves the old steady
state ringing at the rig's lightly damped modes: at the first step's 2 Hz on the simulated rig
the loaded platform's mode rings at ~2.37 Hz, decaying at ~1.1 /s (damping ratio ~0.07), at
first larger than the probe's own level. Windows of a plain sine fit disagree until it has
decayed (three 2 s windows after a 1.5 s settle: 7.5 s of motion). ``estimate.fit_with_ring`` fits
that ringing with the level (a sine at the drive frequency, a constant and one exponentially
decaying sine whose frequency and decay are fitted), so the probe's level is known once two
fits over a growing window agree (about 2 s), the ringing's frequency and damping with it.
Units: Hz, m/s² peak, V peak, s of rig time.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from protocols.drive import Drive
from protocols.emitter import Emitter
from protocols.estimate import RingFit, fit_amplitude, fit_last_cycles, fit_with_ring
from protocols.interfaces import Phase
from protocols.level import LevelLoop, gain_low
from protocols.options import EngineOptions
from protocols.plan import Step
from protocols.platform_gain import PlatformGain
from protocols.safety import LoopCheckResult, SafetyFault, evaluate_loop_check, loop_check_frequency


def loop_check_allowance_s(plan: Sequence[Step], first: int, predict: Callable[[float], complex],
                           options: EngineOptions) -> float:
    """The loop check's motion (s of rig time) as :meth:`LoopCheck.run` runs it: two ramps
    (0 -> p and p -> 2p over at least ``ramp_cycles`` cycles: 1.5 x 8 cycles), each followed
    by a settle and a fit, and one ramp timeout; where the first step's frequency is another,
    the probe there (:meth:`LoopCheck._probe_first_step`: a glide of at most ``ramp_cycles``
    cycles, the level loop's settle, up to ``fit_max_windows`` fits, a ramp timeout)."""
    f = loop_check_frequency([s.frequency_hz for s in plan[first:]], predict)
    fit_s = max(options.probe_fit_s, 5.0 / f)
    settle_s = max(options.level_settle_cycles / f, options.level_settle_s)
    total = 1.5 * options.ramp_cycles / f + 2 * (settle_s + fit_s) + options.ramp_timeout_s
    f1 = plan[first].frequency_hz
    if f1 != f:
        total += (options.ramp_cycles / f1 + max(options.level_settle_cycles / f1, options.level_settle_s)
                  + max(1, options.fit_max_windows) * max(options.level_fit_cycles / f1,
                                                          options.level_fit_s)
                  + options.ramp_timeout_s)
    return total


class LoopCheck:
    """The loop check of one session on ``drive`` (see the module doc): ``level`` (its noise
    and last fits are set here), ``gains`` (the points measured here are remembered),
    ``plan`` from index ``first``, ``predict(f) -> complex`` the predicted head/feet
    transmissibility, ``max_drive_v_peak`` the session's drive ceiling (V peak)."""

    def __init__(self, drive: Drive, level: LevelLoop, gains: PlatformGain, emitter: Emitter,
                 plan: Sequence[Step], first: int, predict: Callable[[float], complex],
                 options: EngineOptions, max_drive_v_peak: float):
        self.drive, self.level, self.gains, self.emitter = drive, level, gains, emitter
        self.plan, self.first, self.predict, self.opt = tuple(plan), int(first), predict, options
        self.max_drive_v_peak = float(max_drive_v_peak)
        self._noise_rms = 0.0             # feet rms with the drive off, m/s² (run sets it)
        self.ring: RingFit | None = None  # the ringing the probe's frequency change left
                                          # (the loaded platform's mode), where it was fitted

    def run(self) -> None:
        """Small drive at one frequency: noise, then two drives; see safety.evaluate_loop_check.
        Then the probe at the first step's frequency where it is needed. The drive stays on."""
        d = self.drive
        f = loop_check_frequency([s.frequency_hz for s in self.plan[self.first:]], self.predict)
        fit_s = max(self.opt.probe_fit_s, 5.0 / f)
        d.freq = f
        feet, _h, _ = d.collect(fit_s, Phase.IDLE)
        noise = fit_amplitude(feet, d.fs, f)
        good = feet[np.isfinite(feet)]
        self._noise_rms = float(np.std(good)) if good.size else 0.0   # m/s², drive off
        self.level.noise_m_s2_peak = noise
        p1 = min(self.opt.probe_drive_v_peak, 0.1 * self.max_drive_v_peak)
        amps = []
        for v in (p1, 2 * p1):
            if d.output_is_on:
                d.set_drive(v, Phase.RAMP)
            else:
                d.output_on(f, v)
            d.run_for(max(self.opt.level_settle_cycles / f, self.opt.level_settle_s), Phase.RAMP)
            fe, he, first = d.collect(fit_s, Phase.RAMP)
            pf, ph = fit_last_cycles(fe, d.fs, f, first), fit_last_cycles(he, d.fs, f, first)
            amps.append((pf, ph))
            self._check_probe_level(abs(pf))
        (f1, h1), (f2, h2) = amps
        res = LoopCheckResult(f, (p1, 2 * p1), (abs(f1), abs(f2)), (abs(h1), abs(h2)),
                              2 * p1 / max(abs(f2), 1e-12), (abs(f2) / max(abs(f1), 1e-12)) / 2.0,
                              h2 / f2 if abs(f2) > 0 else complex(math.nan),
                              complex(self.predict(f)), noise)
        evaluate_loop_check(res)
        self.gains.remember(f, 2 * p1, abs(f2))
        self.emitter.event("loop_check", f"loop check passed at {f:g} Hz: {abs(f2):.3g} m/s² "
                           f"peak at {2 * p1:g} V, head/feet {abs(res.transmissibility):.2f} "
                           f"(predicted {abs(res.predicted_transmissibility):.2f})", **res.to_dict())
        self._probe_first_step(f, 2 * p1)

    def _probe_first_step(self, f_check: float, v_check: float) -> None:
        """Where the first step's frequency ``f1`` is not the loop check's (that one is chosen
        where a swap of the feet and head channels shows, ``safety.loop_check_frequency``),
        and the prediction there is not within the step's tolerance (the step would approach
        from below and update: with the loop check at 6 Hz, in-50th-male's model, the first
        step's 2 Hz had u 57 %, and its approach and update cost ~9 s of motion at full level,
        the probe ~3.5 s at a quarter of it), the gain is measured there too, at a small drive,
        so the first step rests on a
        measurement at its own frequency rather than on an extrapolation a decade away (near
        the loaded platform's own mode the drive it needs changes 2.5x between 2 and 2.5 Hz on
        the simulated rig): a glide from the loop check's drive ``v_check`` (V peak) to at most
        that drive and never beyond half the target by the prediction at its low end, the level
        loop's settle, fits until two windows agree; the head and platform limits checked
        before it moves. The drive stays on: the first step ramps from here."""
        step = self.plan[self.first]
        f1, target = step.frequency_hz, step.level_m_s2_peak
        if f1 == f_check:
            return
        g, u = self.gains.predict(f1)
        source = self.gains.last_source
        if g is not None and u <= step.tolerance:
            return                  # a prediction within the tolerance there already (the
                                    # platform's calibration and the loop check): the step
                                    # glides straight to it
        low = None if g is None else gain_low(g, u)                # V per m/s², its low end
        v = v_check if low is None else min(v_check, 0.5 * target * low)
        self.level.check_new_frequency(f1, v, low, abs(complex(self.predict(f1))))
        self.drive.move_to(f1, v)
        a, fit_spread, ring = self._fit_probe(f1)
        self.ring = ring
        self._check_probe_level(a)
        spread = max(fit_spread, 2.0 * self.level.noise_m_s2_peak / max(a, 1e-12))
        self.gains.remember_probe(f1, v, a, spread,
                                  predicted=g if source == "physical" else None)
        extra = {} if ring is None else {
            "ring_frequency_hz": ring.ring_hz, "ring_decay_per_s": ring.ring_decay_per_s,
            "ring_damping_ratio": ring.ring_damping_ratio, "ring_m_s2_peak": ring.ring_m_s2_peak}
        self.emitter.event("loop_check", f"probe at the first step's {f1:g} Hz: {a:.3g} m/s² peak "
                           f"at {v:.3g} V", frequency_hz=f1, drive_v_peak=v, feet_m_s2_peak=a,
                           uncertainty=spread, **extra)

    def _fit_probe(self, f: float) -> tuple[float, float, RingFit | None]:
        """The probe's level at ``f`` Hz right after its frequency change (m/s² peak), the
        relative spread of its last two fits, and the ringing fitted with it: fits of the level
        with the ringing (``estimate.fit_with_ring``) over the samples since the move, first after
        ``probe_ring_first_cycles`` cycles (at least ``probe_ring_first_s``), then every cycle
        (at least ``probe_ring_step_s``) more, until two agree within ``probe_ring_agree`` and
        what the fit leaves is the sensors' noise (rms at most 1.5 x that of the loop check's
        drive-off window, plus 0.5 % of the level). Where that does not happen within the time
        the plain fits take (``LevelLoop.fit_settled``: its settle and ``fit_max_windows``
        windows), those follow (ringing None). The head's level over the same samples is kept
        for the level loop's limit checks, as ``fit_settled`` keeps it."""
        d, opt, lv = self.drive, self.opt, self.level
        budget = (max(opt.level_settle_cycles / f, opt.level_settle_s)
                  + max(1, opt.fit_max_windows) * max(opt.level_fit_cycles / f, opt.level_fit_s))
        first_s = max(opt.probe_ring_first_cycles / f, opt.probe_ring_first_s)
        step_s = max(1.0 / f, opt.probe_ring_step_s)
        feet, head, _ = d.collect(first_s, Phase.LEVEL)
        last: RingFit | None = None
        while True:
            fit = fit_with_ring(feet, d.fs, f)
            a = abs(fit.amplitude)
            clean = fit.residual_rms <= 1.5 * self._noise_rms + 0.005 * a
            if last is not None and clean and a > 0:
                spread = abs(a / abs(last.amplitude) - 1.0)
                if spread <= opt.probe_ring_agree:
                    lv.last_feet_m_s2_peak = a
                    lv.last_head_m_s2_peak = abs(fit_with_ring(head, d.fs, f).amplitude)
                    return a, spread, fit
            last = fit
            if len(feet) / d.fs + step_s > budget + 1e-9:
                break
            more_f, more_h, _ = d.collect(step_s, Phase.LEVEL)
            feet, head = np.concatenate((feet, more_f)), np.concatenate((head, more_h))
        a, spread = lv.fit_settled(f)
        return a, spread, None

    def _check_probe_level(self, a: float) -> None:
        target = self.plan[self.first].level_m_s2_peak
        if a > 0.75 * target:
            raise SafetyFault(f"loop check: the probe drive already gives {a:.3g} m/s² peak "
                              f"(target {target:.3g}): the rig's gain is implausibly high", "loop_check")
