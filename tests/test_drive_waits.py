"""protocols.drive: the waits of the block loop end where they are due, not a block later.

A wait for the end of a ramp that a settle (or a fit) follows polls the controller at the ramp's
predicted end and every ``poll_after_s`` after it; the catch-up reads up to the rig's 'now' and
no further; ``run_for`` and ``collect`` read exactly the time asked. Each of these once ended
on whole blocks (0.1 s), and the part block beyond was motion that was neither ramp, settle nor
measurement. Against the in-process fake rig (rig time advances only as blocks are read; its
drive is updated every 10 samples)."""
from __future__ import annotations

import pytest

from protocols.interfaces import Phase
from support.engine_fakes import FakeRig
from test_engine_unit import make_engine

pytestmark = pytest.mark.timeout(60)


def prepared_drive():
    eng, rig, _sink = make_engine(FakeRig(noise=0.001))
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
