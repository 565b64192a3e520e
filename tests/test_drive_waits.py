"""protocols.drive: the waits of the block loop end where they are due, not a block later.

A wait for the end of a ramp that a settle (or a fit) follows polls the controller at the ramp's
predicted end and every ``poll_after_s`` after it; the catch-up reads up to the rig's 'now' and
no further; ``run_for`` and ``collect`` read exactly the time asked. Each of these once ended
on whole blocks (0.1 s), and the part block beyond was motion that was neither ramp, settle nor
measurement. Against the in-process fake rig (rig time advances only as blocks are read; its
drive is updated every 10 samples)."""
from __future__ import annotations

import pytest

from protocols.engine import EngineOptions
from protocols.interfaces import Phase
from support.engine_fakes import FakeRig
from test_engine_unit import make_engine

pytestmark = pytest.mark.timeout(60)


def prepared_drive(options=EngineOptions()):
    eng, rig, _sink = make_engine(FakeRig(noise=0.001), options=options)
    eng._prepare()                       # controller set up, acquisition started (no motion)
    eng.drive.run_for(0.1, Phase.IDLE)   # the drive off, as before a loop check
    return eng.drive, rig


def test_a_ramp_before_a_settle_ends_within_the_poll_of_its_predicted_end():
    d, rig = prepared_drive()
    d.output_on(20.0, 1.0)
    d.run_for(0.3, Phase.SETTLE)
    opt = d.opt
    for v in (0.74, 0.5, 0.53):          # down, down, a small raise: one ramp each (the raise
        before = d.drive                 # within glide_dip: only its slow last part)
        cycles = opt.ramp_cycles * (opt.final_slew_factor if v > before else 1.0)
        slew = min(d.ramp_rate, max(v, before) * d.freq / cycles)
        start = d.samples
        d.set_drive(v)
        ramp = abs(v - before) / slew * d.fs
        took = d.samples - start
        assert not rig.exciter.status().ramping
        assert abs(rig.exciter.actual - v) < 1e-9
        # ended at its end: at most a poll (and the fake's 10-sample drive update) later, not
        # on the next whole block (a ramp of 0.13-0.26 s once took 0.2-0.3 s)
        assert ramp <= took <= ramp + opt.poll_after_s * d.fs + 10 + 1, (v, ramp, took)


def test_run_for_and_collect_read_the_time_asked_not_whole_blocks():
    d, _rig = prepared_drive()
    start = d.samples
    d.run_for(0.234, Phase.IDLE)
    assert d.samples - start == 234
    feet, head, first = d.collect(0.371, Phase.IDLE)
    assert len(feet) == len(head) == 371 and first == start + 234
    assert d.samples == start + 234 + 371


def test_catch_up_reads_to_the_rigs_now_and_no_further():
    d, rig = prepared_drive()
    d.run_for(0.2, Phase.IDLE)
    now = d.samples + 234                 # the rig's 'now': 0.234 s beyond the reads
    rig.acquisition.newest_sample = lambda: now - 1
    d.catch_up()
    assert d.samples == now               # (whole blocks once: 0.3 s)


def test_the_lowering_before_a_frequency_change_ends_within_the_poll_of_its_end():
    """move_to lowers the drive before a frequency change (``change_drive_v``) and sends the
    change as that ramp ends: at most a poll (and the fake's 10-sample update) after its
    predicted end, not on the next whole block (a 0.03 s lowering at 12.5 -> 14 Hz once cost
    0.1 s of motion at the old frequency; blocks of 0.25 s here, so a wait that ends on a
    block shows)."""
    d, rig = prepared_drive(EngineOptions(block_s=0.25))
    d.output_on(12.5, 1.0)
    d.run_for(0.3, Phase.SETTLE)
    d.moved_at_level = d.target = 1.0     # at a step's level
    sent: list[tuple[int, str]] = []
    freq = rig.exciter.set_frequency

    def logged(hz):
        sent.append((d.front(), f"FREQ {hz}"))
        freq(hz)
    rig.exciter.set_frequency = logged
    start = d.samples
    d.move_to(14.0, 1.0)
    (at, cmd), = sent
    assert cmd == "FREQ 14.0"
    from protocols.drive import change_drive_v
    low = change_drive_v(d.opt, 12.5, 14.0, 1.0, 1.0)
    assert low < 1.0
    slew = min(d.ramp_rate, 1.0 * 12.5 / d.opt.ramp_cycles)
    ramp = (1.0 - low) / slew * d.fs
    assert ramp <= at - start <= ramp + d.opt.poll_after_s * d.fs + 10 + 1, (ramp, at - start)
    assert d.moved_at == at                # the settle counts from the change


def test_a_measurement_windows_last_block_ends_at_its_end():
    """The measurement window is read up to its end on the rig's clock and the next step's
    move starts then, not up to a block (0.1 s of motion at the old level) later."""
    from protocols import records as R
    eng, rig, sink = make_engine(FakeRig(noise=0.001))
    starts: list[int] = []
    volt = rig.exciter.set_amplitude

    def logged(v):
        starts.append(eng.drive.front())
        volt(v)
    rig.exciter.set_amplitude = logged
    end = eng.run()
    assert end.status == "completed", end.reason
    steps = sink.of(R.StepResult)
    assert len(steps) >= 2
    for s in steps[:-1]:
        # the window ends at last_sample + 1; the next command (the move's lowering, or the
        # ramp-out before a rest) goes within the fake's 10-sample update of it
        w_end = s.last_sample + 1
        later = [a for a in starts if a >= w_end]
        assert later and min(later) - w_end <= 12, (s.frequency_hz, later[:1], w_end)
