"""Every fault of the rig, injected mid-measurement of step 2, ends with the drive off within
0.5 s of rig time, the cause recorded, and the recording intact with the completed step.
Real drivers over the pty and socketcand; the simulated rig in this process (exact injection
moment, truth); real HDF5Sink; the file is read back with sinks.reader."""
from __future__ import annotations

import numpy as np
import pytest

from protocols import records as R
from protocols.estimate import fit_amplitude
from sinks.reader import read_recording
from support.engine_harness import run_in_process, tiny_protocol

QUIET = 0.05 * 2.942      # m/s² peak: the platform counts as stopped below 5 % of the target
STEP2_HZ = 12.0

# fault name, parameters, whether the acquisition still delivers a valid feet signal after the
# fault (then the recording itself must show the platform stopping); after a stream fault the
# acquisition is latched and the controller's OUTP? = 0 (and the after-run query) is the proof
FAULTS = [
    ("garbled", {"rate": 1.0}, True),
    ("can_loss", {"rate": 0.3, "node": "all"}, False),
    ("node_stop", {"node": "feet"}, False),
    ("node_stop", {"node": "head"}, False),
    ("stuck", {"node": "feet"}, False),
    ("stuck", {"node": "head"}, False),
    ("clipping", {"node": "feet", "range_m_s2": 2.0}, False),
    ("sensor_fault", {"node": "head"}, False),
    ("estop", {}, True),
    ("overtravel", {}, True),
]


def inject_in_step2(name, params):
    state = {"done": False}

    def hook(r, eng, sim):
        if (not state["done"] and isinstance(r, R.RawBlock) and eng.phase == "measure"
                and len(eng.results) == 1):
            state["done"] = True
            state["t"] = sim.truth()["rig_time_s"]
            # the nodes' sample index of the injection (the recording's index)
            state["at_sample"] = sim.sample - sim.nodes["feet"].start_sample
            sim.inject(name, **params)
    return hook, state


def controller_state(rig, sim):
    for name in ("garbled", "serial_silence"):
        if name in sim.active:
            sim.clear(name)
    rig.exciter._discard_input()
    return {"output_on": rig.exciter.output_on(), "actual_v": rig.exciter.actual_amplitude()}


def check_recording(out, valid_feet: bool, at_sample: int | None = None):
    rec = read_recording(out.path, load_raw=True)
    assert rec.status == "aborted"
    assert len(rec.steps) == 1 and rec.steps["index"][0] == 0
    kinds = [e.kind for e in rec.events]
    assert "fault" in kinds and "abort" in kinds
    fault = next(e for e in rec.events if e.kind == "fault")
    abort = next(e for e in rec.events if e.kind == "abort")
    if valid_feet:
        # independent of the controller's word: the platform itself went quiet within 0.5 s
        # of rig time after the fault was detected (front = newest sample received then)
        idx = rec.sample_index()
        start = fault.data["front_sample"] + int(0.5 * rec.sample_rate_hz)
        after = rec.feet_m_s2[idx >= start]
        # at the level just before the fault (a step that lands at once reaches it later
        # than one that converged before its settle: the last 0.2 s before the fault was
        # injected; the rig may run up to its hold beyond that before the loop sees it)
        at = start - 500 if at_sample is None else at_sample
        before = rec.feet_m_s2[(idx >= at - 200) & (idx < at)]
        assert after.size > 50, "the recording holds raw data after the stop"
        assert fit_amplitude(before, rec.sample_rate_hz, STEP2_HZ) > 0.9 * 2.942
        assert fit_amplitude(after, rec.sample_rate_hz, STEP2_HZ) < QUIET
    return rec, fault, abort


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name,params,valid_feet", FAULTS,
                         ids=[f"{n}-{p.get('node', '')}" for n, p, _ in FAULTS])
def test_fault_aborts_with_drive_off(tmp_path, name, params, valid_feet):
    hook, state = inject_in_step2(name, params)
    out = run_in_process(tmp_path, tiny_protocol(tmp_path, measure_s=3.0), hook=hook, after_run=controller_state)
    assert state["done"]
    assert out.ended.status == "aborted" and out.ended.steps_completed == 1
    assert out.after == {"output_on": False, "actual_v": 0.0}
    rec, fault, abort = check_recording(out, valid_feet, state["at_sample"])
    if name == "garbled":       # every reply garbled: OUTP? unreadable, the platform is watched
        assert abort.data["verified"] is False and 0 < abort.data["observed_off_s"] <= 0.5
    else:
        assert abort.data["verified"] is True
        assert abort.data["drive_off_s"] <= 0.5
    assert rec.end is not None and rec.end.status == "aborted"


@pytest.mark.timeout(60)
def test_serial_silence_drive_stopped_by_controller_watchdog(tmp_path):
    """The host cannot command anything over a dead line: the engine says so loudly and the
    controller's watchdog (set before motion, fed by every block's STAT?) stops the drive."""
    hook, state = inject_in_step2("serial_silence", {})
    out = run_in_process(tmp_path, tiny_protocol(tmp_path, measure_s=3.0), hook=hook, speed=10.0,
                         after_run=controller_state)
    assert out.ended.status == "aborted" and "DeviceTimeout" in out.ended.reason
    assert out.after["output_on"] is False and out.after["actual_v"] == 0.0
    rec = read_recording(out.path)
    abort = next(e for e in rec.events if e.kind == "abort")
    assert abort.data["verified"] is False and "NOT VERIFIED" in abort.message
    watchdog_s = out.engine.opt.watchdog_s
    assert 0 <= abort.data["observed_off_s"] <= watchdog_s + 0.5
    assert len(rec.steps) == 1


@pytest.mark.timeout(60)
def test_fault_before_motion_refuses_to_move(tmp_path):
    """E-stop pressed before the sweep starts: *CLS is refused, nothing moves, no step."""
    from sim_hardware import make_fault
    out = run_in_process(tmp_path, tiny_protocol(tmp_path, measure_s=3.0), faults=[make_fault("estop")])
    assert out.ended.status == "aborted" and "E-stop" in out.ended.reason
    assert not out.sink.of(R.StepResult)
    assert all(b.drive_v_peak == 0 for b in out.sink.of(R.RawBlock))


@pytest.mark.timeout(60)
def test_swapped_channels_refused_before_the_sweep(tmp_path):
    """Feet and head nodes swapped in the rig configuration: the loop check's small drive shows
    head/feet inverted against the prediction; no step runs, the drive is off."""
    out = run_in_process(tmp_path, tiny_protocol(tmp_path), swap_nodes=True,
                         after_run=controller_state)
    assert out.ended.status == "aborted" and "swapped" in out.ended.reason
    assert not out.sink.of(R.StepResult)
    assert out.after == {"output_on": False, "actual_v": 0.0}
    drives = [b.drive_v_peak for b in out.sink.of(R.RawBlock)]
    assert max(drives) <= 0.5                      # only the loop check's small drive


@pytest.mark.timeout(60)
def test_head_limit_through_the_rig(tmp_path):
    """A head limit below what 0.3 g at 5 Hz gives (|T| about 3.2): the level loop refuses to
    raise the drive to a level whose head acceleration (measured ratio x target) exceeds the
    limit, so the head never reaches it."""
    prot = tiny_protocol(tmp_path)
    prot.write_text(prot.read_text().replace("head_m_s2_peak = 12.0", "head_m_s2_peak = 6.0"))
    out = run_in_process(tmp_path, prot, after_run=controller_state)
    assert out.ended.status == "aborted" and "head acceleration" in out.ended.reason
    assert out.after == {"output_on": False, "actual_v": 0.0}
    rec = read_recording(out.path, load_raw=True)
    assert "would reach" in out.ended.reason
    assert np.nanmax(np.abs(rec.head_m_s2)) < 6.0


@pytest.mark.timeout(90)
def test_a_blocked_sink_stops_the_platform_within_the_watchdog_time(tmp_path):
    """A sink that blocks for 2 s of wall time (8 s of rig time at --speed 4, a low speed so that
    a busy host keeps up) in the middle of step 2's measurement, on the simulated rig through the
    real drivers with real-hardware (wall-clock) timing: nothing feeds the controller's watchdog while the loop is stuck, so the
    controller stops the platform within the watchdog time; when the loop comes back, it lags
    the rig beyond the watchdog time and faults before it polls (kind loop_lag)."""
    import time as _time
    state: dict = {}

    def hook(r, eng, sim):
        if (not state and isinstance(r, R.RawBlock) and eng.phase == "measure"
                and len(eng.results) == 1):
            state["front"] = eng.drive.front()        # the rig's 'now' when the loop stalls
            _time.sleep(2.0)
    out = run_in_process(tmp_path, tiny_protocol(tmp_path, measure_s=3.0), hook=hook, speed=4.0,
                         after_run=lambda rig, sim: {"watchdog": rig.exciter.status().watchdog},
                         sim_clock=False)
    assert state and out.ended.status == "aborted" and out.ended.steps_completed == 1
    assert out.after["watchdog"] is True                # the controller's own watchdog tripped
    fault = next(e for e in out.sink.of(R.Event) if e.kind == "fault")
    assert fault.data["fault"] == "loop_lag" and "lags the rig by" in fault.message
    # the recording shows the platform quiet from the stall + the watchdog time (+ its
    # 50 V/s ramp-down and one block) on, although the loop was stuck far longer
    watchdog_s = out.engine.opt.watchdog_s
    rec = read_recording(out.path, load_raw=True)
    idx = rec.sample_index()
    quiet_from = state["front"] + int((watchdog_s + 0.5) * rec.sample_rate_hz)
    after = rec.feet_m_s2[(idx >= quiet_from) & (idx < quiet_from + 2000)]
    assert after.size > 500, "the recording holds the stalled stretch"
    assert fit_amplitude(after, rec.sample_rate_hz, STEP2_HZ) < QUIET


@pytest.mark.timeout(90)
def test_a_blocked_sink_on_the_simulated_rigs_clock_holds_the_rig(tmp_path):
    """The same stall with the simulated rig paced by its consumer (as ``wbv sweep`` runs it):
    the rig's clock waits for the loop, so nothing moves while it is stuck, no fault, and the
    sweep's motion stays within what its plan allows."""
    import time as _time
    state: dict = {}

    def hook(r, eng, sim):
        if (not state and isinstance(r, R.RawBlock) and eng.phase == "measure"
                and len(eng.results) == 1):
            state["rig_s"] = sim.truth()["rig_time_s"]
            _time.sleep(2.0)
            state["rig_after_s"] = sim.truth()["rig_time_s"]
    out = run_in_process(tmp_path, tiny_protocol(tmp_path, measure_s=3.0), hook=hook, speed=10.0,
                         sim_clock=True)
    assert state and out.ended.status == "completed", out.ended.reason
    assert state["rig_after_s"] - state["rig_s"] < 0.5        # 20 s at speed 10 unheld
    assert out.engine.bound.motion_s <= out.engine.bound.session_allowance_s
