"""Step execution of the sweep engine: one planned step (and, before the first, the loop check).

The **loop check** (:meth:`StepRunner.loop_check`) is :class:`protocols.loop_check.LoopCheck`:
two small drives at one plan frequency, and where needed a probe at the first step's.

A **step** (:meth:`StepRunner.run_step`) *lands on its level*: the drive the new frequency
needs is predicted (``platform_gain.PlatformGain``: the rig's empty-platform calibration, the
converged steps and the predicting model's apparent mass, with an uncertainty ``u``). Where
``u`` is within the tolerance the drive glides straight to the prediction, and up to
``approach_uncertainty`` to the highest drive a miss within ``u`` cannot carry past the
tolerance (``drive.Drive.move_to``: phase-continuous frequency change, the drive lowered before
it or raised after it; a large change ramps over at least ``ramp_cycles`` cycles). The level
check runs *inside* the settle time the step needs anyway (:class:`protocols.settle.Settle`): a
fit after a short wait catches a miss at once (beyond the landing window and the move's
transient, measured as the drift between the halves of that fit) and updates it inside the
settle; the fit over the end of the settle decides: within ``land_fraction`` x the
tolerance, the measurement starts at once (no update). Only a miss costs updates
(``level.LevelLoop.update``) and a new settle. A prediction
that rests on almost nothing (``platform_gain.UNKNOWN``) approaches from below (prediction x
(1 - u)) and fits before the settle. Before any change the predicted feet and head levels are
checked against the limits; a step whose level needs more than the drive ceiling is refused
before it moves (``SafetyFault`` ``drive_max``).
Then the measurement (longer, up to ``measure_max_s``, while a target uncertainty is not met);
where the next step follows at once, its move starts as soon as the window has ended on the
rig's clock, the window's last samples read during it (:meth:`_measure_and_record`); the
estimate over whole cycles (``estimate.estimate_step``), a StepResult (with the motion the step
spent on level control and ramps, ``level_control_s``) and an ExposureSummary.
Units: Hz, m/s² peak, V peak, s of rig time.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from protocols import records as R
from protocols.drive import Drive, MeasureWindow, change_drive_v, slew_v_per_s
from protocols.emitter import Emitter
from protocols.estimate import StepEstimate, whole_cycles
from protocols.exposure import ExposureMeter
from protocols.interfaces import Phase
from protocols.level import LevelController, LevelLoop, gain_low
from protocols.loop_check import LoopCheck
from protocols.move_plan import MODEL_AGREE, RING_MARGIN, choose
from protocols.options import EngineOptions
from protocols.plan import Step
from protocols.platform_gain import PlatformGain, PlatformPrior
from protocols.safety import SafetyFault, UnreachableStep
from protocols.settle import RING_BAND, Settle

#: ``estimate(feet, head, fs, f, first_sample=...) -> StepEstimate`` (``estimate.estimate_step``)
Estimator = Callable[..., StepEstimate]

LIMIT_MARGIN = 0.95   # a move's drive keeps its worst-case feet level this far below the limit


@dataclass
class Move:
    """A step's move as planned: the prediction (``g`` V per m/s² peak, uncertainty ``u``,
    what it rests on), the drive it needs (``need``) and the drive moved to (``v``, V peak),
    gliding or approaching from below; ``change``: the relative drive change it made."""

    index: int
    g: float
    u: float
    source: str
    need: float
    v: float
    glide: bool
    change: float = 0.0


class StepRunner:
    """Runs the loop check and the plan's steps on ``drive`` (see the module doc)."""

    def __init__(self, drive: Drive, level: LevelLoop, emitter: Emitter, exposure: ExposureMeter,
                 plan: Sequence[Step], first: int, predict: Callable[[float], complex],
                 estimate: Estimator, options: EngineOptions, max_drive_v_peak: float,
                 loading: Callable[[float], complex] | None = None,
                 platform: PlatformPrior | None = None, modes: Any = None,
                 may_premove: Callable[[], bool] = lambda: True,
                 on_move: Callable[[Step], None] = lambda step: None):
        self.drive, self.level, self.emitter, self.exposure = drive, level, emitter, exposure
        self.plan, self.first, self.predict = tuple(plan), int(first), predict
        self.estimate_fn, self.opt = estimate, options
        self.max_drive_v_peak = float(max_drive_v_peak)
        self.gains = PlatformGain(loading, platform=platform, modes=modes)
        self.settle = Settle(drive, options, level.limits)
        self.results: list[R.StepResult] = []
        self._motion_mark = 0.0           # motion time (s) at the end of the last step's window
        self.may_premove = may_premove    # False: a pause or stop is asked (do not move on)
        self._premoved: Move | None = None   # the next step's move, made as this one ended
        self.on_move = on_move            # called as that move begins (its motion-bound window)
        self.moving_to = -1               # plan index of the step moved to so (else -1)

    # ------------------------------------------------------------------ loop check
    def loop_check(self) -> None:
        """Before the first step: :class:`protocols.loop_check.LoopCheck` (the rig's loop
        check and, where needed, the probe at the first step's frequency)."""
        check = LoopCheck(self.drive, self.level, self.gains, self.emitter, self.plan,
                          self.first, self.predict, self.opt, self.max_drive_v_peak)
        check.run()
        # the probe's ringing (the loaded platform's mode) is fitted beside the level in the
        # settles near it (Settle.windows), and is the pole the drive prediction's form has
        if self.settle.use_ring(check.ring):
            self.gains.remember_ring(check.ring.ring_hz, check.ring.ring_decay_per_s)
        self._motion_mark = self.exposure.motion_s

    # ------------------------------------------------------------------ a step
    def run_step(self, step: Step) -> R.StepResult:
        d, opt = self.drive, self.opt
        f, target, tol = step.frequency_hz, step.level_m_s2_peak, step.tolerance
        land = LevelController(target, opt.land_fraction * tol, self.max_drive_v_peak)
        mv, self._premoved = self._premoved, None
        self.moving_to = -1
        if mv is not None and not (mv.index == step.index and d.output_is_on and d.freq == f
                                   and d.drive == mv.v):
            mv = None                  # moved there while the last step ended, and still there
        if mv is None:
            mv = self._plan_move(step)
            self._emit_step(step, mv)
            self._check_move(step, mv)
            self._move(step, mv)
        else:
            self._emit_step(step, mv)
        g, u, source, change = mv.g, mv.u, mv.source, mv.change
        updates = 0
        if not mv.glide:
            # from below: one update from a level fit at this frequency (up to x50: it rests on
            # a measurement here, unless that level is below 1 % of the target or 5x the noise
            # of the loop check: then the drive only doubles); the settle's own level check
            # then confirms it, so an accurate update costs no second fit
            a, _spread = self.level.fit_settled(f)
            if not land.within(a):
                before = d.drive
                self.level.update(land, a, 50.0)
                change = abs(d.drive - before) / max(d.drive, before, 1e-12)
                updates = 1
        settle_s, early = step.settle_s, True
        # a glide's settle counts from its frequency change (the raise after it is inside it:
        # Settle.run); an approach's from here, after its fit and update
        began = d.moved_at if mv.glide and updates == 0 else d.samples
        elapsed = max(0.0, (d.samples - began) / d.fs)
        while True:
            a, early_miss = self.settle.run(step, land, check_early=early, seconds=settle_s,
                                            change=change, elapsed=elapsed)
            if not early_miss and land.within(a):
                break
            if updates >= opt.max_level_updates:
                raise UnreachableStep(f"level did not converge at {f:g} Hz after {updates} "
                                      f"updates (feet {a:.3g} m/s² peak, target {target:.3g})",
                                      "level_loop")
            self.emitter.event("level", f"level {land.error(a):+.1%} off the target "
                               f"{'early in' if early_miss else 'at the end of'} the settle: updating")
            # a miss: one update from that fit, then the settle (and its level check) again;
            # after a small update only as long as its own transient needs (Settle.resettle_s). A
            # miss early in the settle that followed the move: a linear plant's transients
            # add, so the settle needs what the move's still needs (the settle less the rig
            # time since it began, the update's ramp included: the move's transient decays
            # meanwhile) or what the update's own needs, whichever is longer
            before, sent = d.drive, d.samples
            self.level.update(land, a)
            updates += 1
            change = abs(d.drive - before) / max(d.drive, before, 1e-12)
            after = self.settle.resettle_s(step, d.drive / before - 1.0)
            # (the update's own settle counts from its start, its ramp inside it, as a
            # glide's counts from its frequency change)
            if early_miss and settle_s >= step.settle_s:
                settle_s = max(step.settle_s - (sent - began) / d.fs, after)
            else:
                settle_s = step.settle_s if early_miss else after
            early = settle_s >= step.settle_s
            began, elapsed = sent, (d.samples - sent) / d.fs
        self.gains.remember(f, d.drive, a)           # landed: fit meanwhile (while measuring)
        later = self.plan[step.index + 1:]
        self.gains.start_fit(later[0].frequency_hz if later else None)
        return self._measure_and_record(step, g if source == "physical" else None, updates)

    def _measure_and_record(self, step: Step, predicted: float | None,
                            updates: int) -> R.StepResult:
        """Measure (``_measure``), and where the next step follows at once (no rest before it,
        no pause or stop asked: ``may_premove``) move to it as soon as the measurement window
        has ended on the rig's clock, before the engine has read its last samples: on the
        simulated rig at ``--speed max`` the rig runs up to ``daq.timing.LEAD_S`` (0.3 s)
        ahead of the samples read, and each step boundary cost that much motion at the old
        level, measuring nothing. The window's last samples (acquired before the move's first
        command) are read during the move (``Drive.window``) and the step is recorded then.
        ``predicted``: the physical form's V per m/s² for this step (its realised error is
        remembered, from the samples read when the next step is predicted)."""
        d, f = self.drive, step.frequency_hz
        drive_v = d.drive
        w = self._measure(step)
        est = self._estimate(w.feet(), w.head(), f, w.first)
        self.gains.remember(f, drive_v, est.feet_m_s2_peak, predicted=predicted,
                            transmissibility=est.transmissibility, phase_deg=est.phase_deg)
        motion_end = self.exposure.motion_s + max(0, w.end - d.samples) / d.fs
        control_s = max(0.0, motion_end - self._motion_mark - step.settle_s - w.seconds)
        self._motion_mark = motion_end
        nxt = self._premove_target(step, est)
        try:
            if nxt is not None:
                # the next step's motion-bound window begins once this one's samples are all
                # read (the motion up to then is this step's, as it was before the move)
                self.moving_to = nxt[0].index
                if w.complete:
                    self.on_move(nxt[0])
                else:
                    w.on_complete = lambda: self.on_move(nxt[0])
                self._move(*nxt)
                self._premoved = nxt[1]
            while not w.complete:                     # no move: the window's last samples
                d.tick()
        except UnreachableStep as exc:
            self._record_quietly(step, w, drive_v, updates, control_s, motion_end)
            if nxt is not None and w.complete:        # the next step's own bound: that one
                exc.step_index = nxt[0].index         # is unreachable, not this one
            raise
        except R.RecordingFault:
            # the recording cannot be written: the step is not recorded anywhere else either
            # (the console would show a completed step the file does not hold)
            raise
        except BaseException:
            self._record_quietly(step, w, drive_v, updates, control_s, motion_end)
            raise
        finally:
            d.window = None
        est = self._estimate(w.feet(), w.head(), f, w.first)
        return self._step_result(step, est, updates, step.settle_s, w.seconds, w.first, w.n,
                                 control_s, drive_v, w.end, motion_end)

    def _record_quietly(self, step: Step, w: MeasureWindow, drive_v: float, updates: int,
                        control_s: float, exposure_s: float) -> None:
        """A fault while moving on to the next step: the step is recorded when its window had
        been read to its end (else it is not complete: its samples are in the recording's raw
        data, and no estimate over part of a window is passed off as the step's), never
        hiding the fault. Not after a ``RecordingFault``: the recording holds no step after
        it, and the step shown as completed on the console would not be in the file (seen on a
        full disk, tests/test_disk_full.py: 4 steps printed, 3 in the file)."""
        if not w.complete:
            return
        try:
            est = self._estimate(w.feet(), w.head(), step.frequency_hz, w.first)
            self._step_result(step, est, updates, step.settle_s, w.n / self.drive.fs, w.first,
                              w.n, control_s, drive_v, w.first + w.n, exposure_s)
        except Exception:  # noqa: BLE001 - the fault being raised is what matters
            pass

    def _premove_target(self, step: Step, est: StepEstimate) -> tuple[Step, Move] | None:
        """(next step, its move) when the next step follows at once and its move is allowed
        now (a refusal is left to the step itself, after this one is recorded), else None."""
        k = step.index + 1
        if k >= len(self.plan) or self.plan[k].rest_before_s > 0 or not self.may_premove():
            return None
        nxt = self.plan[k]
        t = est.transmissibility / max(abs(complex(self.predict(step.frequency_hz))), 1e-12)
        try:
            mv = self._plan_move(nxt, (step.frequency_hz, t))
            self._check_move(nxt, mv, (step.frequency_hz, t))
        except (UnreachableStep, SafetyFault):
            return None
        return nxt, mv

    def _plan_move(self, step: Step, measured: tuple[float, float] | None = None) -> Move:
        """The drive ``step`` is moved to: predicted (V per m/s² and its uncertainty), glide or
        approach (see the module doc); UnreachableStep where a trusted prediction needs more
        than the drive ceiling."""
        opt = self.opt
        f, target, tol = step.frequency_hz, step.level_m_s2_peak, step.tolerance
        self.gains.wait_fit(opt.fit_wait_wall_s)
        g, u = self.gains.predict(f)                  # V per m/s² peak, its uncertainty
        source = self.gains.last_source
        if g is None:                                 # nothing converged yet: from the probe
            g = self.opt.probe_drive_v_peak / target
        need = target * g
        trusted = u <= opt.glide_uncertainty * tol
        if trusted and need > self.max_drive_v_peak * (1 + 1e-9):
            raise UnreachableStep(f"drive saturation: {need:.2f} V peak would be needed at "
                                  f"{f:g} Hz (max drive {self.max_drive_v_peak:g} V)", "drive_max")
        # trusted, or an honest uncertainty up to approach_uncertainty: glide to the highest
        # drive that cannot pass target x (1 + tolerance) for a miss within u (the prediction
        # itself where u is within the tolerance; the settle's level check then updates a
        # miss); a prediction that rests on (almost) nothing: from below
        glide = trusted or u <= opt.approach_uncertainty
        top = need * min(1.0, (1.0 + tol) / (1.0 + u))
        v = min(top if glide else need * (1.0 - u), self.max_drive_v_peak)
        # and where the level the step is meant to reach is well within the limits, never more
        # than the limit check before the move lets through with margin (_check_move,
        # ``measured`` as there): that check takes the gain's low end as g (1 - u), more
        # cautious than the glide's g / (1 + u), so a glide with u near 0.5 was refused (a
        # false fault: in-50th-male at 3.5 Hz, "platform (feet) acceleration would reach
        # 4 m/s² peak", u 0.5); below it the step lands low and its level check updates it.
        # A target that itself comes near a limit is left to the check to refuse (a head that
        # would pass its limit at the target is refused before it moves, not approached)
        lim = self.level.limits
        feet_max = LIMIT_MARGIN * min(lim.platform_m_s2_peak, lim.head_m_s2_peak
                                      / max(self._head_per_feet(f, measured), 1e-12))
        if target * (1.0 + tol) <= feet_max:
            v = min(v, feet_max * gain_low(g, u))
        return Move(step.index, g, u, source, need, v, glide)

    def _emit_step(self, step: Step, mv: Move) -> None:
        self.emitter.event("step", f"step {step.index + 1}/{len(self.plan)}: {step.frequency_hz:g} Hz",
                           index=step.index, frequency_hz=step.frequency_hz,
                           predicted_drive_v_peak=mv.need, prediction_uncertainty=mv.u)

    def _check_move(self, step: Step, mv: Move,
                    measured: tuple[float, float] | None = None) -> None:
        """Before moving: the feet and head levels the move can give within the limits
        (SafetyFault); ``measured``: (Hz, measured / predicted |T|) of a step not yet in
        ``results`` (the one ending now)."""
        f = step.frequency_hz
        self.level.check_new_frequency(f, mv.v, gain_low(mv.g, mv.u),
                                       self._head_per_feet(f, measured))

    def _move(self, step: Step, mv: Move) -> None:
        d = self.drive
        d.target = step.level_m_s2_peak
        before = d.drive if d.output_is_on else 0.0
        shape = self._move_shape(step, mv)
        d.move_to(step.frequency_hz, mv.v, mv.need, shape=shape)
        mv.change = abs(d.drive - before) / max(d.drive, before, 1e-12)

    def _move_shape(self, step: Step, mv: Move):
        """The move's shape where its way can be predicted (``protocols.move_plan``): with the
        drive on (at a step's level, or the first step's probe: its raise), the loaded
        platform's ringing known (the probe's pole) and both frequencies within RING_BAND of
        it, no jump, and the predicted plant agreeing with what is known: its gain at the old
        step within MODEL_AGREE of the one measured there, at the new one within that and the
        prediction's u of the prediction (one sweep's plant, 3.5 -> 4 Hz, predicted a ring of
        +12 % where the rig's was ~1 %); else None (the rules of ``Drive.move_to``). The
        cheapest shape whose predicted way stays RING_MARGIN within the tolerance
        (``move_plan.choose``); a glide uncertain beyond twice the tolerance is aimed lower
        by the shape's ring (``mv.v``). Its ``move`` event gives the allowance over the aim
        (``ring_allowance``) and the one the shape was chosen by (``way_allowance``: for the
        first step's raise from its probe also less the probe's u; where no shape is within
        it, the least ringing one is taken)."""
        d, opt = self.drive, self.opt
        ring = self.gains.ring
        f0, f1 = d.freq, step.frequency_hz
        if (ring is None or not d.output_is_on or (f0 == f1 and mv.v <= d.drive)
                or max(f0, f1) > RING_BAND * ring[0]
                or max(f0 / f1, f1 / f0) > opt.jump_ratio or mv.need <= 0):
            return None
        plant = self.gains.predicted_plant(f1)
        here = self.gains.points.get(f0)          # V per m/s² measured at the old frequency
        if plant is None or here is None or abs(abs(plant.response(f0)) * here - 1.0) > MODEL_AGREE:
            return None                           # the plant does not know where it starts
        there = abs(plant.response(f1)) * mv.need / step.level_m_s2_peak
        if abs(there - 1.0) > MODEL_AGREE + mv.u:
            return None                           # nor where it goes (the prediction's u apart)
        rule_v = change_drive_v(opt, f0, f1, d.drive, mv.v, mv.need)
        # on the way up to the level the glide aims at (the prediction capped by its u), and
        # from the settle's first fit on, where an update may bring it to the target
        tol = step.tolerance - RING_MARGIN
        t0 = time.perf_counter()
        windows = sum(self.settle.windows(f1))

        def slew_for(f, top, slow):
            return slew_v_per_s(d.ramp_rate, opt.ramp_cycles, f, top, slow)
        # the first step's raise from its probe (the same frequency): its way also with the
        # probe's miss (u ~0.5-1 %) on it: the level after it passed the target by up to 0.07 %
        # on the standard protocol's first steps (in-50th-male), its ring +1.4 % predicted
        way = (1.0 + tol) * mv.need / (mv.v * (1.0 + (mv.u if f0 == f1 else 0.0))) - 1.0
        try:
            best = choose(plant, f0, d.drive, f1, mv.v, rule_v, slew_for, opt.glide_dip,
                          step.settle_s, windows, way, tol)
            # a glide whose prediction is uncertain beyond twice the tolerance (it lands low and is
            # updated, or it is missed by up to u): its aim leaves room for the predicted ring
            # too, so a miss within u plus the ring stays within (in-50th-male at 3 Hz, u 5.8 %,
            # was missed by +5.6 % and its way, predicted at +4.5 % above the aim, reached
            # +4.8 % over the target)
            if mv.u > 2.0 * step.tolerance and best.ring > 0:
                v = mv.need * (1.0 + tol) / ((1.0 + mv.u) * (1.0 + best.ring))
                if v < mv.v:
                    mv.v = v
                    rule_v = change_drive_v(opt, f0, f1, d.drive, mv.v, mv.need)
                    way = (1.0 + tol) * mv.need / mv.v - 1.0
                    best = choose(plant, f0, d.drive, f1, mv.v, rule_v, slew_for,
                                  opt.glide_dip, step.settle_s, windows, way, tol)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            return None                           # a plant the numerics cannot step: the rules
        self.emitter.event("move", f"move {f0:g} -> {f1:g} Hz: changed at {best.change_v:.3g} V, "
                           f"held {best.hold_s:g} s, predicted ring {100 * best.ring:+.2f} %",
                           frequency_hz=f1, change_v_peak=best.change_v, hold_s=best.hold_s,
                           final_slew_factor=best.final, predicted_ring=best.ring,
                           ring_allowance=(1.0 + tol) * mv.need / mv.v - 1.0,
                           way_allowance=way, plan_wall_s=time.perf_counter() - t0)
        return best

    def skipped(self) -> None:
        """A step was skipped (the engine ramped the drive down): the next step's level
        control counts from here."""
        self._motion_mark = self.exposure.motion_s
        self._premoved = None
        self.moving_to = -1

    def _head_per_feet(self, f: float, measured: tuple[float, float] | None) -> float:
        """The head/feet ratio the limit checks before a move at ``f`` assume: the model's
        |T| times :meth:`_head_margin`."""
        return abs(complex(self.predict(f))) * self._head_margin(f, measured)

    def _head_margin(self, f: float, measured: tuple[float, float] | None = None) -> float:
        """How much more the head moved than predicted at the nearest measured step (measured /
        predicted |T|, at least 1): the predicted head level at ``f`` is scaled by it.
        ``measured``: (Hz, ratio) of a step measured but not yet in ``results``."""
        done = [(r.frequency_hz, r.transmissibility / r.predicted_transmissibility)
                for r in self.results if r.predicted_transmissibility > 0
                and math.isfinite(r.transmissibility)]
        if measured is not None and math.isfinite(measured[1]):
            done.append(measured)
        if not done:
            return 1.0
        _f, ratio = min(done, key=lambda x: abs(math.log(x[0] / f)))
        return max(1.0, ratio)

    def _measure(self, step: Step) -> MeasureWindow:
        """The measurement window, read until its end has passed on the rig's clock (the
        acquisition's 'now', ``Drive.front``), not necessarily read to its end: ``Drive.window``
        keeps its samples as they are read (:meth:`_measure_and_record`). At least
        ``Step.measure_min_s`` (whole cycles); with a target uncertainty longer (in
        ``uncertainty_check_s``, at least a cycle, up to ``measure_max_s``) while the estimate
        over the samples read, scaled to the window's length (a fit's uncertainty falls as
        1/sqrt(samples)), misses it."""
        d, f = self.drive, step.frequency_hz
        d.set_phase(Phase.MEASURE)
        w = MeasureWindow(d.samples, d.samples + int(round(step.measure_min_s * d.fs)), d.fs)
        d.window = w
        self._read_window(w, f)
        while step.target_uncertainty is not None and w.seconds < step.measure_max_s - 1e-9:
            est = self._estimate(w.feet(), w.head(), f, w.first)
            scaled = est.u_transmissibility * math.sqrt(w.n / max(w.end - w.first, 1))
            if not scaled > step.target_uncertainty * est.transmissibility:
                break
            more = min(self.opt.uncertainty_check_s, step.measure_max_s - w.seconds)
            w.end += int(round(max(more, 1.0 / f) * d.fs))
            self._read_window(w, f)
        return w

    def _read_window(self, w: MeasureWindow, f: float) -> None:
        """Read blocks until the window is read to its end, or its end is past the rig's 'now'
        and at least half of it (and a whole cycle of ``f``) has been read. The block read
        while the rig's 'now' is short of the window's end ends there (as ``Drive.wait_until``
        reads up to a ramp's end), so the next step's move starts as the window ends, not up
        to a block later (at the motion of the old level, measuring nothing: ~0.05 s a step)."""
        d = self.drive
        while not w.complete and (d.front() < w.end or 2 * w.n < w.end - w.first
                                  or whole_cycles(w.n, d.fs, f) == 0):
            left = w.end - d.front()
            d.tick(left if left > 0 else None)

    def _estimate(self, feet: np.ndarray, head: np.ndarray, f: float, first: int) -> StepEstimate:
        """Whole cycles of the window (from its start) through the estimator. The window holds
        at least one cycle (``Step.measure_min_s`` is whole cycles, at least one)."""
        n = whole_cycles(len(feet), self.drive.fs, f)
        return self.estimate_fn(feet[:n], head[:n], self.drive.fs, f, first_sample=first)

    def _step_result(self, step: Step, est: StepEstimate, updates: int, settle_s: float,
                     measure_s: float, first: int, n: int, control_s: float, drive_v: float,
                     end_sample: int, exposure_s: float) -> R.StepResult:
        d = self.drive
        t = complex(self.predict(step.frequency_hz))
        err = est.feet_m_s2_peak / step.level_m_s2_peak - 1.0
        res = R.StepResult(
            index=step.index, frequency_hz=step.frequency_hz, target_m_s2_peak=step.level_m_s2_peak,
            feet_m_s2_peak=est.feet_m_s2_peak, head_m_s2_peak=est.head_m_s2_peak,
            transmissibility=est.transmissibility, phase_deg=est.phase_deg,
            u_transmissibility=est.u_transmissibility, u_phase_deg=est.u_phase_deg,
            predicted_transmissibility=abs(t), predicted_phase_deg=math.degrees(np.angle(t)),
            drive_v_peak=drive_v, level_updates=updates, level_error_fraction=err,
            settle_s=settle_s, measure_s=measure_s, level_control_s=control_s, snr_db=est.snr_db,
            snr_feet_db=est.snr_feet_db, thd_feet=est.thd_feet, thd_head=est.thd_head,
            first_sample=first, last_sample=first + n - 1, rig_time_s=end_sample / d.fs,
            exposure_s=exposure_s)
        self.results.append(res)
        if abs(err) > step.tolerance:
            self.emitter.event("warning", f"step {step.index}: feet level {err:+.1%} off the "
                               "target over the measurement window (beyond the tolerance)")
        lo, hi = step.predicted_p05, step.predicted_p95
        if lo is not None and hi is not None and not lo <= est.transmissibility <= hi:
            self.emitter.event("outside_band", f"step {step.index + 1}: |T| "
                               f"{est.transmissibility:.3f} outside the model's 5-95 % band "
                               f"{lo:.3f}-{hi:.3f} (information)", transmissibility=est.transmissibility,
                               p05=lo, p95=hi)
        self.emitter.emit(res)
        self.emitter.emit(self.exposure.summary())
        return res

