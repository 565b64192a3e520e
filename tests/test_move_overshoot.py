"""protocols.drive: the two rules of a move that keep the feet below target x (1 + tolerance)
while the old steady state rings on (benchmarks/bench_overshoot.py measures the outcome):

* the last ``glide_dip`` of every raise at 1/``final_slew_factor`` (3) of the 8-cycle slew: the
  ring of a ramp's end scales with its slew (~4 % of the level after an 8-cycle ramp near the
  body's resonance on the simulated rig), and at 1/2 that of the last part alone (~2 %) was the
  whole tolerance: the standard sweep passed the target by 2.4-4.7 % at 2-6.5 Hz, 8 of its 37
  steps; at 1/3 with the next rule, 1-2 steps by at most 0.4 %;
* a frequency change followed by a raise of more than ``switch_raise`` (15 %) made from at
  most ``switch_fraction`` (0.7) x the old drive: right after the change the old state rings
  with about the drive's shortfall at the new frequency, which a 10 % dip does not hold (a
  +24.7 % raise at 4 -> 4.5 Hz for in-50th-male, made at the full old drive under the former
  25 %, passed the target by 3.3-6 %).

Against the in-process fake rig (the predictor's own plant, so the move is the predicted one):
3.5 -> 4 Hz needs 20 % more drive there."""
from __future__ import annotations

import pytest

from protocols import records as R
from protocols.engine import EngineOptions
from test_level_landing import PROTOCOL, drive_at_change, plant_gain, run_on_fake, sent_drives

pytestmark = pytest.mark.timeout(120)


def test_a_raise_ends_slowly_and_a_20_percent_raise_changes_from_a_lowered_drive(tmp_path):
    opt = EngineOptions()
    assert opt.switch_raise <= 0.15
    assert 1.15 < plant_gain(4.0) / plant_gain(3.5) < 1.25                    # the premise
    prot, rig, sink, end = run_on_fake(tmp_path, PROTOCOL.replace(
        "values_hz = [5.0, 5.5, 6.0, 6.5, 7.0, 7.5, 8.0, 15.0]", "values_hz = [3.5, 4.0]"))
    assert end.status == "completed", end.reason
    first, second = sink.of(R.StepResult)
    assert all(abs(s.level_error_fraction) <= 0.01 for s in (first, second))
    freq, slew, volt, at_switch, raises = 0.0, prot.ramp_rate_v_per_s, 0.0, None, 0
    for cmd in rig.exciter.log:
        head, _, arg = cmd.partition(" ")
        if head == "FREQ":
            freq = float(arg)
            if freq == 4.0:
                at_switch = volt
        elif head == "VOLT:SLEW":
            slew = float(arg)
        elif head == "VOLT":
            v = float(arg)
            # a raise's last part (ending at a step's drive): at most 1/3 of the 8-cycle slew
            for s in (first, second):
                if v > volt and v == pytest.approx(s.drive_v_peak, rel=1e-9) and freq == s.frequency_hz:
                    slow = v * freq / (8.0 * 3.0)                  # 1/3 of the 8-cycle slew
                    assert slew <= slow * (1 + 1e-6), (cmd, slew, freq)
                    raises += 1
            volt = v
    assert raises >= 2
    # the change to 4 Hz was made at most at 0.7 x the 3.5 Hz drive (it needs 20 % more)
    assert at_switch is not None and 0 < at_switch <= opt.switch_fraction * first.drive_v_peak * (1 + 1e-9)


def test_a_change_at_a_high_frequency_is_made_from_a_deeper_dip(tmp_path):
    """Before a frequency change the drive dips so far that the 8-cycle ramp back lasts at least
    change_ring_s (a moderately damped mode near the new frequency rings after the change: +6.8-7.2
    % above the target at 25 -> 28 Hz for in-50th-male with the 10 % dip alone): at 25 Hz that
    is 25 % below the new drive, not 10 %, and the steps measure within 1 %."""
    opt = EngineOptions()
    dip = min(opt.change_dip_max, opt.change_ring_s * 25.0 / opt.ramp_cycles)
    assert dip > opt.glide_dip + 0.1                                        # the premise
    prot, rig, sink, end = run_on_fake(tmp_path, PROTOCOL.replace(
        "values_hz = [5.0, 5.5, 6.0, 6.5, 7.0, 7.5, 8.0, 15.0]", "values_hz = [14.0, 16.0, 18.0, 20.0, 25.0]"))
    assert end.status == "completed", end.reason
    *_, first, second = sink.of(R.StepResult)
    assert second.drive_v_peak < first.drive_v_peak * (1 + opt.switch_raise)   # no switch rule
    at_switch = drive_at_change(rig.exciter.log, 25.0)
    assert at_switch is not None
    assert at_switch == pytest.approx(second.drive_v_peak * (1 - dip), rel=0.02)
    assert all(abs(s.level_error_fraction) <= 0.01 for s in sink.of(R.StepResult))


def test_a_level_updates_raise_ends_slower_still(tmp_path):
    """An update from below (the plant needs 25 % more drive at 7.5 Hz than predicted: the
    early fit sees it and updates) goes at the 8-cycle slew to glide_dip below its drive, at
    1/final_slew_factor of it to finish_dip below, and the last finish_dip at
    1/(final_slew_factor x finish_slew_factor): the raise from below that a level update makes
    near a lightly damped mode rang past its end (in-50th-male, 3 Hz, +2.2-2.5 %). A move's
    own raise keeps its two parts."""
    from test_level_landing import run_with_a_surprise
    opt = EngineOptions()
    rig, sink, end = run_with_a_surprise(tmp_path, opt, surprise=1.25)
    assert end.status == "completed", end.reason
    step = [s for s in sink.of(R.StepResult) if s.frequency_hz == 7.5][0]
    assert step.level_updates == 1 and abs(step.level_error_fraction) <= 0.01
    sent = sent_drives(rig.exciter.log)        # (V, slew then, Hz) of each VOLT command
    last_raise = [i for i, (v, _s, f) in enumerate(sent) if f == 7.5 and v > 0]
    (v1, s1, _), (v2, s2, _), (v3, s3, _) = (sent[i] for i in last_raise[-3:])
    assert v2 == pytest.approx(v3 * (1 - opt.finish_dip))
    assert v1 == pytest.approx(v3 * (1 - opt.glide_dip))
    # each at the 8-cycle rate of its own end drive, slowed (the protocol's ramp rate 20 V/s
    # is not the limit here)
    rate = 7.5 / opt.ramp_cycles
    assert s1 == pytest.approx(v1 * rate)
    assert s2 == pytest.approx(v2 * rate / opt.final_slew_factor)
    assert s3 == pytest.approx(v3 * rate / (opt.final_slew_factor * opt.finish_slew_factor))
