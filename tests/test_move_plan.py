"""protocols.move_plan: a move near the loaded platform's mode is made in the shape whose
predicted way stays within the tolerance, predicted on the drive prediction's own plant.

The simulated rig's plant (``SimRig.plant``) is the truth here: the predicted plant built with
the rig's own platform and subject must reproduce it, and a shape chosen on it must keep the
true way within target x (1 + tolerance) even when its raise starts late."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

from protocols import records as R
from protocols.drive import change_drive_v, slew_v_per_s
from protocols.move_plan import (LATE_S, RING_MARGIN, Shape, choose,
                                 predicted_ring)
from protocols.options import EngineOptions

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_moves import RigPlant, move as true_move, own_plant      # noqa: E402

pytestmark = pytest.mark.timeout(180)

OPT = EngineOptions()
RAMP = 2.0                           # the standard protocol's ramp rate, V/s
TARGET = 0.3 * 9.80665


def slew_for(f, top, slow):
    return slew_v_per_s(RAMP, OPT.ramp_cycles, f, top, slow)


def test_the_predicted_plant_with_the_rigs_own_parameters_is_the_rigs_plant():
    plant, true = own_plant("in-50th-male"), RigPlant("in-50th-male")
    for f in (2.0, 2.5, 3.0, 5.0, 10.0):
        assert abs(plant.response(f)) == pytest.approx(TARGET / true.need(f, TARGET), rel=2e-3)
    # and the way of a move: the engine's rule at 3 -> 3.5 Hz, exact drives (+3.2 % on the
    # rig's plant, benchmarks/bench_moves.py)
    v0, v1 = true.need(3.0, TARGET), true.need(3.5, TARGET)
    rule = change_drive_v(OPT, 3.0, 3.5, v0, v1)
    ring, _late, _end = predicted_ring(plant, 3.0, v0, 3.5, v1, Shape(rule, 0.0, OPT.final_slew_factor),
                             slew_for, OPT.glide_dip, 2.86)
    worst, _, low = true_move(true, OPT, RAMP, 3.0, 3.5, v0, v1, 2.86, 1.0, TARGET)
    assert low == pytest.approx(rule)
    assert worst > 0.02                                  # the premise: the rule passes it
    assert ring == pytest.approx(worst, abs=0.003)


def test_far_from_the_mode_the_engines_rule_is_kept():
    """8 -> 9 Hz (in-50th-male): the rule's way rings < 0.5 % (bench_moves): it is the shape."""
    plant, true = own_plant("in-50th-male"), RigPlant("in-50th-male")
    v0, v1 = true.need(8.0, TARGET), true.need(9.0, TARGET)
    rule = change_drive_v(OPT, 8.0, 9.0, v0, v1)
    best = choose(plant, 8.0, v0, 9.0, v1, rule, slew_for, OPT.glide_dip, 1.11, 0.35,
                  0.02 - RING_MARGIN)
    assert (best.change_v, best.hold_s, best.final) == (rule, 0.0, OPT.final_slew_factor)
    assert best.ring <= 0.02 - RING_MARGIN


@pytest.mark.parametrize("subject,f0,f1,settle_s", [
    ("us-50th-male", 2.0, 2.5, 4.0), ("us-50th-male", 3.0, 3.5, 2.86),
    ("in-50th-male", 2.5, 3.0, 3.33), ("in-50th-male", 3.0, 3.5, 2.86),
    ("in-50th-male", 3.5, 4.0, 2.5)])
def test_near_the_mode_a_shape_within_the_tolerance_is_chosen_and_holds_on_the_rig(
        subject, f0, f1, settle_s):
    """The moves the engine's rule makes above target x 1.02 with exact drives (bench_moves:
    +6.0, +3.4, +2.6, +3.2, +2.8 %): the chosen shape's predicted way is within the tolerance
    less RING_MARGIN, and its way on the rig's own plant within the tolerance, with the raise
    as planned and up to 0.2 s late."""
    plant, true = own_plant(subject), RigPlant(subject)
    v0, v1 = true.need(f0, TARGET), true.need(f1, TARGET)
    rule = change_drive_v(OPT, f0, f1, v0, v1)
    windows = 0.5 / f1 + 2.0 / f1
    rule_worst = true_move(true, OPT, RAMP, f0, f1, v0, v1, settle_s, windows, TARGET)[0]
    assert rule_worst > 0.02                                           # the premise
    best = choose(plant, f0, v0, f1, v1, rule, slew_for, OPT.glide_dip, settle_s, windows,
                  0.02 - RING_MARGIN)
    assert best.ring <= 0.02 - RING_MARGIN
    for late in LATE_S:
        worst = true_move(true, OPT, RAMP, f0, f1, v0, v1, settle_s, windows, TARGET,
                          change_v=best.change_v, hold_s=best.hold_s + late, final=best.final)[0]
        assert worst <= 0.02, (best, late, worst)


def test_the_drive_makes_a_shape_as_planned(tmp_path, monkeypatch):
    """Drive.move_to with a shape (the fake rig, the shape forced): the frequency change is sent
    at the shape's change drive, the raise after ``hold_s`` of rig time from the change (not
    sooner, and within a block), its last part at 1/``final`` of the 8-cycle rate."""
    from protocols.stepper import StepRunner
    from test_level_landing import PROTOCOL, run_on_fake, sent_drives, watch_fake
    import test_level_landing as tl

    shape = Shape(change_v=0.0, hold_s=0.6, final=6.0)
    chosen = {}

    def forced(self, step, mv):
        if step.frequency_hz != 4.0:
            return None
        s = Shape(0.8 * self.drive.drive, shape.hold_s, shape.final)
        chosen["shape"], chosen["old"] = s, self.drive.drive
        return s
    monkeypatch.setattr(StepRunner, "_move_shape", forced)
    watched = {}
    real_fake = tl.FakeRig

    def watching(*a, **k):
        rig = real_fake(*a, **k)
        watched["sent"], watched["ends"] = watch_fake(rig)
        return rig
    monkeypatch.setattr(tl, "FakeRig", watching)
    prot, rig, sink, end = run_on_fake(tmp_path, PROTOCOL.replace(
        "values_hz = [5.0, 5.5, 6.0, 6.5, 7.0, 7.5, 8.0, 15.0]", "values_hz = [3.5, 4.0]"))
    assert end.status == "completed", end.reason
    first, second = sink.of(R.StepResult)
    s = chosen["shape"]
    sent = watched["sent"]
    i = max(k for k, (_t, what, x) in enumerate(sent) if what == "FREQ" and x == 4.0)  # the
    # last: the loop check ran at 4 Hz first
    t_change = sent[i][0]
    before = [x for _t, what, x in sent[:i] if what == "VOLT"]
    assert before[-1] == pytest.approx(s.change_v)                   # lowered to it, then changed
    after = [(t, x) for t, what, x in sent[i + 1:] if what == "VOLT"]
    assert after, "no raise after the change"
    assert s.hold_s - 1e-9 <= after[0][0] - t_change <= s.hold_s + 0.1 + 1e-9
    slews = {round(v, 9): slew for v, slew, f in sent_drives(rig.exciter.log, prot.ramp_rate_v_per_s)
             if f == 4.0}
    top = second.drive_v_peak
    assert slews[round(top, 9)] <= top * 4.0 / (8.0 * s.final) * (1 + 1e-6)
    assert abs(second.level_error_fraction) <= 0.01


def near_the_mode_protocol(tmp_path) -> Path:
    """The standard protocol with only its steps 2-4.5 Hz and no rest."""
    import re
    text = (Path(__file__).resolve().parents[1] / "protocols" / "standard.toml").read_text()
    text = re.sub(r"values_hz = \[[^\]]*\]", "values_hz = [2.0, 2.5, 3.0, 3.5, 4.0, 4.5]", text)
    text = re.sub(r"after_steps = \d+", "after_steps = 20", text)
    path = tmp_path / "near.toml"
    path.write_text(text)
    return path


def test_through_the_mode_on_the_simulated_rig_the_moves_stay_within_the_tolerance(tmp_path):
    """Through the real drivers (in-50th-male on the us-50th-male model, the standard
    protocol's steps 2-4.5 Hz): every move there was planned (a ``move`` event: the pole the
    probe fitted, the subject's fitted modes), its predicted way within its allowance, and
    the feet's way (benchmarks/bench_overshoot.py) within target x 1.02 at every step. With
    exact drives the engine's rules passed it at 2.5 -> 3, 3 -> 3.5 and 3.5 -> 4 Hz (the test
    above); on this short sweep, where the predictions are still uncertain and the steps are
    approached from below, the rules' own moves stayed within as well (worst +1.15 %, seed 0):
    this guards that the planned moves, made on the sweep's own fitted plant, do too."""
    from support.engine_harness import run_in_process
    from bench_overshoot import worst_per_step

    path = near_the_mode_protocol(tmp_path)
    out = run_in_process(tmp_path, path, speed=50.0, sim_subject="in-50th-male")
    assert out.ended.status == "completed", out.ended.reason
    moves = [e for e in out.sink.of(R.Event) if e.kind == "move"]
    assert [m.data["frequency_hz"] for m in moves] == [2.0, 2.5, 3.0, 3.5, 4.0, 4.5]
    for m in moves:
        assert m.data["predicted_ring"] <= m.data["ring_allowance"], m.message
    steps = out.sink.of(R.StepResult)
    assert all(abs(s.level_error_fraction) <= 0.01 for s in steps)
    for f, worst, _t, tol in worst_per_step(out.path):
        assert worst <= tol, (f, worst)


def test_the_probes_ringing_pins_the_prediction_near_the_loaded_platforms_mode():
    """PlatformGain.remember_ring (replayed as bench_prediction does, in-50th-male on the
    us-50th-male model): with the ringing the probe fits (0.16 % / -1.3 % off the plant's
    pole) the 2.5 and 3 Hz drives are predicted within 0.5 % and u below 10 % (without it
    u > 35 % there, 3 Hz +8 %); no step's first drive passes the tolerance either way."""
    from bench_prediction import platform_prior, run_case, outcome
    from sim_hardware.params import RigParams

    tol = 0.02
    for ring, check in (((0.0016, -0.013), True), (None, False)):
        rows, _ms = run_case("in-50th-male", platform_prior(RigParams()), ring_error=ring)
        by_f = {f: (g / true - 1.0, u) for f, g, true, u, _src in rows}
        for f, g, true, u, _src in rows:
            assert outcome(g, true, u, tol)[0] <= 1.0 + tol, (ring, f)
        if check:
            for f in (2.5, 3.0):
                err, u = by_f[f]
                assert abs(err) <= 0.005 and u <= 0.10, (f, err, u)
        else:
            assert by_f[2.5][1] > 0.35 and by_f[3.0][1] > 0.35
