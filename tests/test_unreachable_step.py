"""A step that cannot reach its level: the protocol's ``on_unreachable_step`` says whether the
sweep stops (a fault, the default) or skips the step (ramp down, an Event ``skip`` with the
reason, on with the next step). Through the engine on the fake rig both ways, for the drive
ceiling and for a step's own motion bound, and once on the simulated rig (real drivers) with a
drive ceiling too low for the resonance."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from protocols import records as R
from protocols.spec import ProtocolFileError, load_protocol, parse_protocol
from sinks.reader import read_recording
from support.engine_fakes import FakeRig, default_gain
from support.engine_harness import run_in_process, tiny_protocol
from test_engine_unit import make_engine

pytestmark = pytest.mark.timeout(120)

QUICK_CEILING_V = load_protocol("quick").max_drive_v_peak


def weak_at_10_hz(f: float) -> float:
    """V per m/s² peak: at 10 Hz the level needs 3.0 x 2.94 = 8.8 V, above the 8 V ceiling."""
    return 3.0 if abs(f - 10.0) < 0.01 else default_gain(f)


def quick(on_unreachable: str | None):
    p = load_protocol("quick")
    return p if on_unreachable is None else dataclasses.replace(p, on_unreachable_step=on_unreachable)


def _events(sink, kind):
    return [e for e in sink.of(R.Event) if e.kind == kind]


# ---------------------------------------------------------------------------- the field
def test_field_defaults_to_stop_and_reads_skip():
    assert load_protocol("standard").on_unreachable_step == "stop"
    assert load_protocol("quick").on_unreachable_step == "stop"
    text = load_protocol("quick").source_text
    skip = parse_protocol(text.replace("max_drive_v_peak = 8.0",
                                       'max_drive_v_peak = 8.0\non_unreachable_step = "skip"'))
    assert skip.on_unreachable_step == "skip"


@pytest.mark.parametrize("value, reason", [('"jump"', "must be \"stop\" or \"skip\", got 'jump'"),
                                           ("1", "must be a string")])
def test_field_refuses_anything_else_in_one_line(value, reason):
    text = load_protocol("quick").source_text.replace(
        "max_drive_v_peak = 8.0", f"max_drive_v_peak = 8.0\non_unreachable_step = {value}")
    with pytest.raises(ProtocolFileError) as exc:
        parse_protocol(text, "p.toml")
    msg = str(exc.value)
    assert msg.startswith("p.toml: on_unreachable_step: ") and reason in msg and "\n" not in msg


# ---------------------------------------------------------------------------- the engine, fake rig
def test_stop_by_default_a_step_beyond_the_ceiling_ends_the_sweep():
    eng, rig, sink = make_engine(rig=FakeRig(gain=weak_at_10_hz), protocol=quick(None))
    end = eng.run()
    assert end.status == "aborted" and eng.fault_kind == "drive_max"
    assert "drive saturation" in end.reason and "10 Hz" in end.reason
    assert [s.frequency_hz for s in sink.of(R.StepResult)] == [4.0, 6.0]
    assert not _events(sink, "skip")
    assert not rig.exciter.on and rig.exciter.actual == 0.0


def test_skip_a_step_beyond_the_ceiling_ramps_down_and_goes_on():
    eng, rig, sink = make_engine(rig=FakeRig(gain=weak_at_10_hz), protocol=quick("skip"))
    end = eng.run()
    assert end.status == "completed", end.reason
    assert "4 steps completed, 1 skipped (steps 3" in end.reason
    steps = sink.of(R.StepResult)
    assert [s.frequency_hz for s in steps] == [4.0, 6.0, 18.0, 30.0]
    assert all(abs(s.level_error_fraction) <= 0.02 for s in steps)
    (skip,) = _events(sink, "skip")
    assert skip.data["index"] == 2 and skip.data["frequency_hz"] == 10.0
    assert skip.data["fault"] == "drive_max" and "drive saturation" in skip.message
    assert not _events(sink, "fault")
    # the ceiling was never passed; after the skip the drive ramped down to off (verified)
    # before the next step ramped in from 0
    blocks = sink.of(R.RawBlock)
    assert max(b.drive_v_peak for b in blocks) <= QUICK_CEILING_V + 1e-9
    later = [r for r in sink.records[sink.records.index(skip):]
             if isinstance(r, R.Event) and r.kind in ("drive", "step")]
    assert later[0].kind == "drive" and "drive off" in later[0].message
    assert later[1].kind == "step" and later[1].data["frequency_hz"] == 18.0
    assert not rig.exciter.on and rig.exciter.actual == 0.0
    # the motion stays within the session's bound
    assert eng.bound.motion_s <= eng.bound.session_bound_s


@pytest.mark.parametrize("on_unreachable", ["stop", "skip"])
def test_a_step_past_its_own_motion_bound_stops_or_is_skipped(on_unreachable):
    eng, rig, sink = make_engine(protocol=quick(on_unreachable))
    # step 2 (6 Hz) may move 0.5 s in all (allowance -3 s: x1.5 + 5 s); it needs ~2 s
    eng.bound.windows[2] = -3.0
    end = eng.run()
    if on_unreachable == "stop":
        assert end.status == "aborted" and eng.fault_kind == "motion_bound"
        assert "step 2 (6 Hz) moved" in end.reason
        assert [s.frequency_hz for s in sink.of(R.StepResult)] == [4.0]
    else:
        assert end.status == "completed", end.reason
        (skip,) = _events(sink, "skip")
        assert skip.data["fault"] == "motion_bound" and "step 2 (6 Hz) moved" in skip.message
        assert [s.frequency_hz for s in sink.of(R.StepResult)] == [4.0, 10.0, 18.0, 30.0]
    assert not rig.exciter.on and rig.exciter.actual == 0.0


# ---------------------------------------------------------------------------- the simulated rig
def test_simulated_rig_skips_the_steps_the_drive_ceiling_cannot_reach(tmp_path):
    """A 2 V ceiling: 5 Hz (the body's resonance loads the platform) needs about 3.9 V on the
    simulated rig, 12 and 25 Hz about 0.9 and 1.1 V. Skipped through the real drivers, the
    recording keeps the two measured steps and the skip event; the drive never passed 2 V."""
    path = tiny_protocol(tmp_path)
    path.write_text(path.read_text().replace(
        "max_drive_v_peak = 8.0", 'max_drive_v_peak = 2.0\non_unreachable_step = "skip"'))
    out = run_in_process(tmp_path, path, speed=50.0)
    assert out.ended.status == "completed", out.ended.reason
    rec = read_recording(out.path)
    assert [float(f) for f in rec.steps["frequency_hz"]] == [12.0, 25.0]
    assert np.all(np.abs(rec.steps["level_error_fraction"]) <= 0.02)
    skips = [e for e in rec.events if e.kind == "skip"]
    assert len(skips) == 1 and skips[0].data["frequency_hz"] == 5.0
    assert skips[0].data["fault"] in ("drive_max", "level_loop")
    blocks = out.sink.of(R.RawBlock)
    drive = np.array([b.drive_v_peak for b in blocks])
    assert np.nanmax(drive) <= 2.0 + 1e-9
    feet = np.concatenate([b.feet_m_s2 for b in blocks])
    assert np.nanmax(np.abs(feet)) < 0.3 * 9.80665 * 1.12 + 0.1     # never above the band's top
    assert out.after == {} and math.isfinite(out.ended.rig_time_s)
