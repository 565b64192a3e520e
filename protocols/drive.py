"""The engine's hold on the rig during a session: the block loop and the drive commands.

:class:`Drive` owns the rig-time clock (``samples``: the acquisition's sample counter of the
blocks read so far), the phase, and what was last commanded (frequency, drive, output). Every
block read passes through :meth:`Drive.tick`, in this order: handed to the sinks as a RawBlock
(a block that shows a fault is part of the recording), added to the exposure meter, the plan's
motion and dose bounds on the rig's 'now' (``protocols.bounds``), answered by a controller poll (``STAT?``, the controller watchdog's heartbeat, raising ``DeviceFault`` on a
trip), the Block's clipping flag, then every safety condition (``protocols.safety``). Waits are
loops of ticks measured in rig time (:meth:`Drive.run_for`), so the heartbeat and the checks
never stop while the engine waits.

A measurement window (:class:`MeasureWindow`, ``Drive.window``) keeps its samples as blocks are
read, also while the drive already moves on (its samples were acquired before the command).

Drive changes (:meth:`Drive.set_drive`, :meth:`Drive.move_to`, :meth:`Drive.ramp_out`) wait
for the controller's ramp to end and then catch up with the rig's 'now'
(:meth:`Drive.catch_up`), so no fit ever sees samples from before the command.
Units: V peak, V/s, Hz, s of rig time, m/s².
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from daq.acquisition import Block
from daq.exciter import ExciterStatus
from protocols import records as R
from protocols.bounds import MotionBound
from protocols.emitter import Emitter
from protocols.exposure import ExposureMeter
from protocols.interfaces import EngineRig, Phase
from protocols.options import EngineOptions
from protocols.safety import BlockContext, Condition, OperatorAbort, SafetyFault


class StopRequest:
    """A stop asked from outside the block loop (an operator, a signal handler, another thread):
    the loop raises :class:`OperatorAbort` at its next block. Setting it only sets a flag, so it
    is safe in a signal handler: a plain attribute, no lock (a handler that takes a lock the
    interrupted main thread holds, e.g. a ``threading.Event``'s inside a nested second signal,
    deadlocks the process)."""

    def __init__(self) -> None:
        self._set = False
        self.reason = "operator stop"
        self.interrupted = False          # Ctrl-C rather than an operator's stop

    def request(self, why: str, *, interrupt: bool = False) -> None:
        self.reason = why
        self.interrupted = self.interrupted or interrupt
        self._set = True

    def is_set(self) -> bool:
        return self._set


class MeasureWindow:
    """Samples ``first`` (inclusive) to ``end`` (exclusive, may grow) of the stream, kept as
    :meth:`Drive.tick` reads them while it is the drive's ``window`` (feet, head m/s²)."""

    def __init__(self, first: int, end: int, fs: float):
        self.first, self.end, self.fs = int(first), int(end), float(fs)
        self._feet: list[np.ndarray] = []
        self._head: list[np.ndarray] = []
        self.n = 0                        # samples kept so far (from ``first`` on, contiguous)
        self.on_complete: Callable[[], None] | None = None   # called once, as it completes

    def add(self, first_sample: int, feet: np.ndarray, head: np.ndarray) -> None:
        lo = max(0, self.first + self.n - first_sample)
        hi = min(len(feet), self.end - first_sample)
        if hi > lo:
            self._feet.append(np.asarray(feet[lo:hi], float))
            self._head.append(np.asarray(head[lo:hi], float))
            self.n += hi - lo
        if self.complete and self.on_complete is not None:
            done, self.on_complete = self.on_complete, None
            done()

    @property
    def complete(self) -> bool:
        return self.first + self.n >= self.end

    @property
    def seconds(self) -> float:
        """The window's length as set (read or not), s."""
        return (self.end - self.first) / self.fs

    def feet(self) -> np.ndarray:
        return np.concatenate(self._feet) if self._feet else np.zeros(0)

    def head(self) -> np.ndarray:
        return np.concatenate(self._head) if self._head else np.zeros(0)


def change_drive_v(opt: EngineOptions, old_hz: float, new_hz: float, old_v: float, new_v: float,
                   need: float | None = None, from_level: bool = True) -> float:
    """The drive (V peak, at most ``old_v``) at which a change from ``old_hz`` at ``old_v`` V
    peak to ``new_hz`` (then raised to ``new_v``; ``need``: what the level needs there, default
    ``new_v``) is made (:meth:`Drive.move_to`, and the motion floor of
    ``benchmarks/bench_sweep.py``); ``from_level``: the drive is at a step's level, not the
    loop check's small one. The reasons are in the code."""
    # the change rings the modes near the new frequency (the old state is not the new
    # one): a moderately damped one near 27 Hz (in-50th-male, ~0.1 s decay) rang +6.8-7.2 %
    # above the target ~0.3 s after 25 -> 28 Hz made at 0.9x the new drive. A change at a
    # lower drive rings less in proportion, and the 8-cycle ramp back up from it lasts at
    # least change_ring_s for such a ring to decay: at high frequencies the dip is deeper
    # (a 30 % dip at 28 Hz costs ~0.1 s of motion), at most change_dip_max
    ring_dip = min(opt.change_dip_max, opt.change_ring_s * new_hz / opt.ramp_cycles)
    dip = max(opt.glide_dip, ring_dip) if new_hz != old_hz else 0.0
    # a large raise after the change: the old steady state (at the target) rings on at the
    # new frequency, whose own level at the old drive is lower and of another phase; near a
    # lightly damped mode (the loaded platform's, ~2.5 Hz on the simulated rig) the sum
    # passed the target by 15 % at 2.5 -> 3 Hz (in-50th-male on the us-50th-male model); so
    # the change is made at most at switch_fraction of the old drive
    low = new_v * (1.0 - dip)
    # (by what the new frequency needs, not by new_v: a move below the prediction, capped by
    # its uncertainty or from below, rings the same way: +8.5 % at 2.5 -> 3 Hz)
    if dip > 0 and max(new_v, need or 0.0) > old_v * (1.0 + opt.switch_raise):
        low = min(low, old_v * opt.switch_fraction)
    # a jump in frequency (beyond jump_ratio either way, not the small steps of a stepped
    # sweep): the old steady state's displacement rings on at the loaded platform's own
    # mode whatever the new drive (2 -> 20 Hz: the 18.6 mm of 0.3 g at 2 Hz rang at ~2.4 Hz,
    # ~4 m/s² peak on the new level: 6-6.9 m/s², the platform limit 4 passed), so the drive
    # goes to zero first and the new frequency's ramps in from zero
    # (from a step's level: the loop check's small drive leaves little to ring, and the
    # first step's probe glides from it)
    ratio = max(new_hz / old_hz, old_hz / new_hz) if old_hz > 0 else 1.0
    if ratio > opt.jump_ratio and from_level:
        low = 0.0
    return min(low, old_v)


def slew_v_per_s(ramp_rate_v_per_s: float, ramp_cycles: float, f_hz: float, top_v: float,
                 slow: float = 1.0) -> float:
    """The slew of a drive change (V/s) at ``f_hz`` Hz whose larger end is ``top_v`` V peak:
    the protocol's ramp rate, but a full-scale change over at least ``ramp_cycles`` x ``slow``
    cycles (``Drive._slew_for``; ``move_plan`` predicts moves with it)."""
    slew = ramp_rate_v_per_s
    if f_hz > 0:
        # the end of a raise at 1 / final_slew_factor of the 8-cycle rate (the ringing at
        # a ramp's end scales with its slew relative to that rate); where the protocol's
        # ramp rate is already that slow (high frequencies) it is not slowed further
        slew = min(slew, top_v * f_hz / (ramp_cycles * slow))
    return max(slew, 0.01)


class Drive:
    """Block loop and drive commands of one session (see the module doc).

    ``conditions`` are checked on every block of :meth:`tick`; ``exposure`` meters every block;
    ``bound`` counts the motion on the rig's 'now' against the plan (``protocols.bounds``);
    ``ramp_rate_v_per_s`` is the protocol's slew.
    """

    def __init__(self, rig: EngineRig, emitter: Emitter, conditions: Sequence[Condition],
                 exposure: ExposureMeter, bound: MotionBound, options: EngineOptions,
                 stop: StopRequest, ramp_rate_v_per_s: float):
        self.ex, self.acq = rig.exciter, rig.acquisition
        self.emitter, self.conditions, self.exposure = emitter, list(conditions), exposure
        self.bound = bound
        self.opt, self.stop = options, stop
        self.ramp_rate = float(ramp_rate_v_per_s)
        self.fs = float(self.acq.sample_rate_hz)
        self.n_block = max(1, int(round(options.block_s * self.fs)))
        self.samples = 0                  # samples read so far (the engine's rig clock)
        self.phase = Phase.IDLE
        self.freq = 0.0                   # frequency last commanded, Hz
        self.drive = 0.0                  # drive target last commanded, V peak
        self.high_v_peak = 0.0            # the most the drive may be at: during a ramp (or one
                                          # that a fault interrupted) the larger of its two ends
        self.target = 0.0                 # feet target of the current step, m/s² peak (0: none)
        self.moved_at_level = 0.0         # the feet target the last move_to went to (0: none,
                                          # e.g. the loop check's probe), m/s² peak
        self.moved_at = 0                 # rig sample at which the last move_to (or output_on)
                                          # began at its new frequency: the frequency change
                                          # (after any lowering before it), where the step's
                                          # settle counts from
        self.output_is_on = False
        self.slew = self.ramp_rate        # slew last sent to the controller, V/s
        self.window: MeasureWindow | None = None   # a measurement window still being read

    @property
    def rig_time_s(self) -> float:
        return self.samples / self.fs

    # ------------------------------------------------------------------ blocks
    def tick(self, n_samples: int | None = None) -> tuple[Block, ExciterStatus]:
        """Read one block (``n_samples``, at most ``block_s``: a wait that ends within a block
        reads only up to its end, so the next command is not a block late), record it, meter
        it, check the plan's bounds, poll the controller (heartbeat), check safety.
        Raises OperatorAbort when a stop was requested, SafetyFault / DaqError on a fault."""
        if self.stop.is_set():
            raise OperatorAbort(self.stop.reason)
        n = self.n_block if n_samples is None else max(1, min(self.n_block, int(n_samples)))
        # 1 s without any frame is a lost stream: wall time on hardware, rig time on the
        # simulated rig (the rig's time policy, daq.timing)
        blk = self.acq.read_block(n, timeout_s=1.0)
        self.samples = blk.first_sample + len(blk.feet_m_s2)
        on = self.output_is_on
        self.emitter.emit(R.RawBlock(blk.first_sample, self.fs, np.asarray(blk.feet_m_s2, float),
                                     np.asarray(blk.head_m_s2, float), self.drive if on else 0.0,
                                     self.freq if on else 0.0, int(blk.lost_samples)))
        self.exposure.add(blk.feet_m_s2, motion=on and self.drive > 0)
        if self.window is not None:
            self.window.add(blk.first_sample, blk.feet_m_s2, blk.head_m_s2)
        # the plan's bounds on the rig's 'now', before the poll: a loop that lags beyond the
        # watchdog's time must not feed the controller's watchdog
        self.bound.observe(self.front(), self.samples, on)
        self.bound.check_dose()
        st = self.ex.check()
        if blk.clipping:
            raise SafetyFault("a sensor reports clipping (samples at the sensor's range)", "clipping")
        ctx = BlockContext(blk.feet_m_s2, blk.head_m_s2, self.fs, blk.first_sample, self.freq,
                           self.drive, self.target, self.phase, st, int(blk.lost_samples))
        for c in self.conditions:
            c.check(ctx)
        return blk, st

    def run_for(self, seconds: float, phase: Phase) -> None:
        """Tick for ``seconds`` of rig time in ``phase``."""
        self.set_phase(phase)
        end = self.samples + self._count(seconds)
        while True:
            self.tick(end - self.samples)
            if self.samples >= end:
                return

    def collect(self, seconds: float, phase: Phase) -> tuple[np.ndarray, np.ndarray, int]:
        """Tick for ``seconds`` of rig time in ``phase``, keeping the samples:
        (feet m/s², head m/s², index of their first sample)."""
        self.set_phase(phase)
        start = self.samples
        feet: list[np.ndarray] = []
        head: list[np.ndarray] = []
        first = -1
        end = start + self._count(seconds)
        while True:
            blk, _st = self.tick(end - self.samples)
            first = blk.first_sample if first < 0 else first
            feet.append(blk.feet_m_s2)
            head.append(blk.head_m_s2)
            if self.samples >= end:
                return np.concatenate(feet), np.concatenate(head), first

    def _count(self, seconds: float) -> int:
        """``seconds`` of rig time as a whole number of samples (at least one)."""
        return max(1, int(round(seconds * self.fs)))

    def wait_until(self, done: Callable[[ExciterStatus], bool], phase: Phase, max_s: float,
                   expected_at: int | None = None) -> None:
        """Tick until ``done(status)``; a SafetyFault (kind ``timeout``) after ``max_s`` s.
        ``expected_at``: the rig sample (``front`` count) by which it is expected (a ramp's
        end): the block read just before it ends there, and after it blocks of
        ``poll_after_s`` are read, so the controller is polled then rather than up to a whole
        block later (on the simulated rig the waits for a ramp's end cost 0.05 s on average,
        5 s of motion over the standard sweep's 94 ramps, before this)."""
        self.set_phase(phase)
        start = self.samples
        late = max(1, int(round(self.opt.poll_after_s * self.fs)))
        while True:
            n = None
            if expected_at is not None:
                left = expected_at - self.front()
                n = left if left > 0 else late
            _blk, st = self.tick(n)
            if done(st):
                return
            elapsed = (self.samples - start) / self.fs
            if elapsed > max_s:
                raise SafetyFault(f"timed out after {elapsed:.2f} s waiting in phase {phase}",
                                  "timeout")

    def set_phase(self, phase: Phase) -> None:
        """Enter ``phase``; a change resets every condition's history."""
        if phase != self.phase:
            for c in self.conditions:
                c.reset()
        self.phase = phase

    def front(self) -> int:
        """Sample count the acquisition has received (the rig's 'now'); the blocks read may lag
        it (transport buffering, a busy host)."""
        return int(self.acq.newest_sample()) + 1

    def catch_up(self) -> None:
        """Read (and check, and record) the backlog up to the rig's 'now', so that the next
        samples read were acquired after the command just sent."""
        target = self.front()
        while self.samples < target:
            self.tick(target - self.samples)      # up to 'now', not a part block beyond it

    def tail_block(self, drive_known_off: bool = True) -> float | None:
        """After a fault: read one short block (no checks, no heartbeat), record it; its feet
        rms about its mean (m/s²), None when the stream is gone. ``drive_known_off``: the
        controller confirmed the drive off (recorded as 0 V); while it does not answer, the drive
        is unknown and recorded as NaN (not 0 V: the platform may still move)."""
        try:
            blk = self.acq.read_block(max(1, self.n_block // 2), timeout_s=0.2)
        except Exception:  # noqa: BLE001 - the stream may be the fault
            return None
        self.samples = blk.first_sample + len(blk.feet_m_s2)
        self.emitter.emit_safe(R.RawBlock(blk.first_sample, self.fs,
                                          np.asarray(blk.feet_m_s2, float),
                                          np.asarray(blk.head_m_s2, float),
                                          0.0 if drive_known_off else math.nan,
                                          0.0 if drive_known_off else self.freq,
                                          int(blk.lost_samples)))
        x = np.asarray(blk.feet_m_s2, float)
        x = x[np.isfinite(x)]
        return float(np.sqrt(np.mean((x - x.mean()) ** 2))) if x.size else 0.0

    # ------------------------------------------------------------------ drive
    def send_initial_slew(self) -> None:
        """The protocol's ramp rate, sent before motion."""
        self.ex.set_slew(self.ramp_rate)
        self.slew = self.ramp_rate

    def set_drive(self, v: float, phase: Phase = Phase.RAMP, catch_up: bool = True,
                  finish: bool = False, final_slew_factor: float | None = None) -> None:
        """Set the target drive (V peak) and wait, ticking, until the controller's ramp ends
        (at most the slew's time plus ``ramp_timeout_s``), then catch up (``catch_up`` False:
        the caller sends its next command first and catches up after it). ``finish``: a raise
        ends its last ``finish_dip`` slower still (a level update's, ``LevelLoop.update``)."""
        v = float(v)
        final = self.opt.final_slew_factor if final_slew_factor is None else final_slew_factor
        now = max(self.drive, self.high_v_peak)
        if v > now:
            # a raise ends slowly: the platform's response lags a ramp's envelope, and where a
            # ramp stops the level rings past its end by about the slew x the mode's time
            # constant (near the body's resonance on the simulated rig ~4 % of the level after
            # an 8-cycle ramp, whatever its size). So a large raise goes at the slew to
            # glide_dip below v, and the last part at 1 / final_slew_factor of it (3): the ringing
            # of the first stays below v, that of the last (~4 % / 3) within the tolerance with
            # what is left of the first's and of a frequency change's (at 1 / 2 the last part's
            # own ~2 % was the whole tolerance: the feet passed the target by 2.4-4.7 % at
            # 2-6.5 Hz on the standard sweep, 8 of its 37 steps; at 1 / 3, with switch_raise
            # 0.15, 1-2 steps passed it, by at most 0.4 %: benchmarks/bench_overshoot.py)
            low = v * (1.0 - self.opt.glide_dip)
            if low > now:
                self._ramp(low, phase, catch_up=False)
            # a level update's raise (finish) ends its last finish_dip at 1 / finish_slew_factor
            # of that (1/9 of the 8-cycle rate): an update from below near the loaded
            # platform's mode, sent while the move's ringing still decays (the settle's fits
            # see the level through it, Settle.windows), passed the target by 2.2-2.5 % after
            # its end (in-50th-male at 3 Hz, the update after an approach 22 % low, 3 of 3
            # seeds); so 0 of 4 sweeps passed it, for ~0.5 s more motion a sweep
            near = v * (1.0 - self.opt.finish_dip) if finish else v
            if near > max(self.drive, self.high_v_peak) and near < v:
                self._ramp(near, phase, catch_up=False, slow=final)
            self._ramp(v, phase, catch_up, slow=final
                       * (self.opt.finish_slew_factor if finish else 1.0))
        else:
            self._ramp(v, phase, catch_up)

    def _ramp(self, v: float, phase: Phase, catch_up: bool, slow: float = 1.0,
              prompt: bool = False) -> None:
        """One ramp to ``v`` V peak at the slew of :meth:`_slew_for` (see :meth:`set_drive`);
        ``prompt``: its end is polled for at once (as where ``catch_up``) though no catch-up
        follows (the drive's lowering before a frequency change, :meth:`move_to`)."""
        slew = self._slew_for(v, slow)
        ramp_s = max(abs(v - self.drive), abs(v - self.high_v_peak)) / slew
        self.set_phase(phase)
        self.ex.set_amplitude(v)
        self.high_v_peak = max(self.high_v_peak, v)     # until the ramp has ended
        self.drive = v
        # the ramp ends ramp_s after the rig's 'now' as the command went (at the earliest:
        # the rig may be ahead of what the acquisition has received). Polled for at once only
        # where a wait (a settle, a fit) follows, not a next command: after a frequency change
        # the old steady state rings on (e.g. ~27 Hz, damping ratio ~0.06, 0.1 s decay, on
        # the simulated rig), and a raise's slow last part sent at once after its first part
        # let it add to the level: +6.3 % at 25 -> 28 Hz, against +2.6 % with the whole-block
        # polls (which leave the ring up to a block to decay between the two)
        expected = (self.front() + int(math.ceil(ramp_s * self.fs)) if catch_up or prompt
                    else None)
        self.wait_until(lambda st: not st.ramping, phase, ramp_s + self.opt.ramp_timeout_s,
                        expected_at=expected)
        self.high_v_peak = v
        if catch_up:
            self.catch_up()

    def _slew_for(self, v: float, slow: float = 1.0) -> float:
        """Slew for a change to ``v`` (V/s): the protocol's ramp rate, but a full-scale change
        takes at least ``ramp_cycles`` cycles of the frequency (a change by a fraction x of
        the drive, x * ramp_cycles). A change faster than that rings the rig's and the body's
        lightly damped modes near the drive frequency: on the simulated rig a probe-to-target
        step at 2 Hz in 0.8 s overshot the level by 35 %. Sent only when it changes."""
        slew = slew_v_per_s(self.ramp_rate, self.opt.ramp_cycles, self.freq,
                            max(v, self.drive, self.high_v_peak), slow)
        if abs(slew - self.slew) > 1e-6 * slew:
            self.ex.set_slew(slew)
            self.slew = slew
        return slew

    def output_on(self, frequency_hz: float, v: float) -> None:
        """Output on at ``frequency_hz`` from 0 V, then ramp to ``v`` V peak."""
        self.ex.set_frequency(frequency_hz)
        self.freq = frequency_hz
        self.moved_at_level = self.target
        self.ex.set_amplitude(0.0)
        self.drive = self.high_v_peak = 0.0
        self.ex.output(True)
        self.moved_at = self.front()
        self.output_is_on = True
        self.emitter.event("drive", f"output on at {frequency_hz:g} Hz", frequency_hz=frequency_hz)
        self.set_drive(v)

    def move_to(self, frequency_hz: float, v: float, need: float | None = None,
                shape=None) -> None:
        """Go to a new frequency and drive without ever exceeding the predicted level: lower the
        drive before a frequency change to ``glide_dip`` below the new drive, more at high
        frequencies (``change_ring_s``: the ramp back lasts that long, see the code; the change is
        sent once the controller reports the ramp down ended), raise it after (sent right
        after the change: the controller takes them in order). The change itself is
        phase-continuous, but the old steady state is not the new one: the lightly damped
        modes ring (on the simulated rig up to 6.5 % above the level at once, near the body's
        modes and the loaded platform's), so the level is reached from below. One catch-up at
        the end: the samples read before it are the previous settings', so none is taken for
        the new step's. Where the new frequency needs more than ``switch_raise`` more drive
        (``need``, V peak: the prediction of what the level needs there, default ``v``) the
        change is made at most at ``switch_fraction`` x the old drive (the old state's ringing,
        see the code); a change by more than ``jump_ratio`` in frequency from a step's level is
        made at zero drive."""
        self.set_phase(Phase.RAMP)
        if not self.output_is_on:
            self.output_on(frequency_hz, v)
            return
        low = change_drive_v(self.opt, self.freq, frequency_hz, self.drive, v, need,
                             from_level=self.moved_at_level > 0)
        if shape is not None:         # a shape whose way was predicted (protocols.move_plan)
            low = min(shape.change_v, self.drive)
        if low < self.drive:
            # the change is sent as the lowering ends (polled for at once: a whole block's
            # poll cost ~0.07 s of motion at the old frequency a step, measuring nothing)
            self._ramp(low, Phase.RAMP, catch_up=False, prompt=True)
        self.ex.set_frequency(frequency_hz)
        # the rig's 'now' as the change went (exact on the simulated rig: its clock is read
        # after a command; on hardware the newest sample received)
        self.moved_at = self.front()
        self.freq = frequency_hz
        self.moved_at_level = self.target
        if shape is not None and shape.hold_s > 0:    # the change's ringing decays first
            self.set_phase(Phase.RAMP)
            end = self.moved_at + self._count(shape.hold_s)     # rig time from the change
            while self.front() < end:
                self.tick(max(1, end - self.samples))
        if v > self.drive:
            self.set_drive(v, final_slew_factor=None if shape is None else shape.final)
        else:
            self.catch_up()

    def ramp_out(self) -> None:
        """Ramp the drive to 0 at the slew rate, output off, verified (a SafetyFault if not)."""
        if not self.output_is_on:
            return
        self.set_drive(0.0)
        self.ex.output(False)
        self.output_is_on = False
        self.wait_until(lambda st: not st.output_on, Phase.IDLE, 1.0)
        if self.ex.output_on():
            raise SafetyFault("output still on after OUTP OFF", "output_on")
        self.emitter.event("drive", "drive off (ramped out)")
