"""Engine logic against an in-process fake rig (tests/support/engine_fakes.py): deterministic,
fast. The real drivers and the simulated rig are exercised in test_safety_faults.py and
test_sweep_cli.py; these tests pin the engine's own decisions."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from protocols import records as R
from protocols.engine import EngineOptions, Operator, SweepEngine
from protocols.safety import OperatorAbort
from protocols.estimate import fit_amplitude
from protocols.level import GainMemory, LevelController
from protocols.plan import make_plan
from protocols.spec import load_protocol
from support.engine_fakes import FakeRig, ListSink, default_t

pytestmark = pytest.mark.timeout(60)


def make_engine(rig=None, protocol="quick", predict=default_t, options=EngineOptions(), **kw):
    p = load_protocol(protocol) if isinstance(protocol, str) else protocol
    plan = make_plan(p)
    rig = rig or FakeRig()
    sink = ListSink()
    st = R.SessionStarted("s1", p.name, "2026-01-01T00:00:00+00:00", "0", 1000.0, "", "", "", {},
                          tuple(s.to_dict() for s in plan))
    eng = SweepEngine(rig, plan, [sink], protocol=p, predict=predict, started=st,
                      options=options, **kw)
    return eng, rig, sink


def test_completes_quick_with_level_and_transmissibility():
    eng, rig, sink = make_engine()
    end = eng.run()
    assert end.status == "completed" and end.steps_completed == 5
    steps = sink.of(R.StepResult)
    assert [s.frequency_hz for s in steps] == [4.0, 6.0, 10.0, 18.0, 30.0]
    for s in steps:
        assert abs(s.level_error_fraction) <= 0.02
        assert s.level_updates <= 3
        t = default_t(s.frequency_hz)
        assert abs(s.transmissibility / abs(t) - 1) < 0.01
        assert abs(s.phase_deg - math.degrees(np.angle(t))) < 1.0
    assert np.median([s.level_updates for s in steps]) <= 2
    assert sink.closed == 1 and isinstance(sink.records[-1], R.SessionEnded)
    assert not rig.exciter.on and rig.exciter.actual == 0.0


def test_rest_taken_where_plan_says_with_drive_off():
    eng, rig, sink = make_engine()
    eng.run()
    rests = [e for e in sink.of(R.Event) if e.kind == "rest"]
    assert rests and rests[0].data["duration_s"] == 3.0
    # the rest lies between step 3 and step 4, and the drive is off during it
    steps = sink.of(R.StepResult)
    t_rest = rests[0].rig_time_s
    assert steps[2].rig_time_s <= t_rest < steps[3].rig_time_s
    blocks = [b for b in sink.of(R.RawBlock) if t_rest + 0.1 < b.rig_time_s < t_rest + 2.9]
    assert blocks and all(b.drive_v_peak == 0 for b in blocks)
    assert max(np.max(np.abs(b.feet_m_s2)) for b in blocks) < 0.1   # only noise


def test_heartbeat_during_rest_keeps_watchdog_happy():
    p = load_protocol("quick")
    p = dataclasses.replace(p, rest=dataclasses.replace(p.rest, duration_s=12.0))
    eng, rig, sink = make_engine(protocol=p)
    assert eng.run().status == "completed"       # the fake trips after 2 s without a command


def test_pause_resume_at_step_boundary_reconverges():
    eng, rig, sink = make_engine()
    n_steps = []

    def hook(r):
        done = len(sink.of(R.StepResult))
        if done == 1 and not n_steps:
            eng.request_pause()
            n_steps.append(r.t)
        paused = [e for e in sink.of(R.Event) if e.kind == "pause"]
        if paused and eng.pause.is_set() and r.t > paused[0].rig_time_s + 5.0:
            assert not rig.exciter.on           # paused with the drive off, heartbeat kept
            eng.resume()
    rig.hooks.append(hook)
    assert eng.run().status == "completed"
    kinds = [e.kind for e in sink.of(R.Event)]
    assert "pause" in kinds and "resume" in kinds
    ev = {e.kind: e for e in sink.of(R.Event) if e.kind in ("pause", "resume")}
    steps = sink.of(R.StepResult)
    assert steps[1].rig_time_s <= ev["pause"].rig_time_s < ev["resume"].rig_time_s < steps[2].rig_time_s
    assert ev["resume"].rig_time_s - ev["pause"].rig_time_s >= 5.0
    # after the pause the step started from a ramp (output on again), not a stale drive
    drive_events = [e for e in sink.of(R.Event) if e.kind == "drive" and
                    ev["resume"].rig_time_s <= e.rig_time_s < steps[2].rig_time_s]
    assert any("output on" in e.message for e in drive_events)
    assert abs(steps[2].level_error_fraction) <= 0.02


@pytest.mark.parametrize("fault", ["estop", "serial_dead", "overlevel", "exception", "interrupt"])
def test_fault_mid_step_stops_drive(fault):
    eng, rig, sink = make_engine()

    def hook(r):
        if len(sink.of(R.StepResult)) == 2 and r.exciter.on and not getattr(r, "_done", False):
            r._done = True
            if fault == "estop":
                r.exciter.estop = True
                r.exciter._off_pending = True
                r.exciter.target = 0.0
            elif fault == "serial_dead":
                r.exciter.dead = True
            elif fault == "overlevel":
                r.gain = lambda f: 0.05            # the rig suddenly 7x more efficient
            elif fault == "exception":
                raise RuntimeError("bug in a sink")
            elif fault == "interrupt":
                raise KeyboardInterrupt
    rig.hooks.append(hook)
    if fault == "exception":
        with pytest.raises(RuntimeError):
            eng.run()
    else:
        end = eng.run()
        assert end.status == "aborted"
    end = sink.of(R.SessionEnded)[-1]
    assert sink.closed == 1
    # the fault is injected once two steps are recorded; the next step moves on as soon as
    # the last one's window has ended on the rig's clock, so that one is recorded before the
    # fault whose effect shows at the next drive change (overlevel: the fake's gain takes
    # effect there, after step 3 was measured): every recorded step is complete
    steps = sink.of(R.StepResult)
    assert len(steps) == (3 if fault == "overlevel" else 2)
    if fault != "exception":
        assert end.steps_completed == len(steps)
    assert all(s.last_sample - s.first_sample + 1 == round(s.measure_s * 1000.0) for s in steps)
    ab = [e for e in sink.of(R.Event) if e.kind == "abort"]
    assert ab
    if fault == "serial_dead":
        assert not ab[0].data["verified"] and "NOT VERIFIED" in ab[0].message
    else:
        assert ab[0].data["verified"] and ab[0].data["drive_off_s"] <= 0.5
        assert not rig.exciter.on
    if fault == "interrupt":
        assert eng.interrupted and "Ctrl-C" in end.reason
    if fault == "exception":
        assert end.status == "failed"


def test_swapped_channels_refused_by_loop_check():
    rig = FakeRig()
    rig.swap = True
    eng, rig, sink = make_engine(rig=rig)
    end = eng.run()
    assert end.status == "aborted" and "swapped" in end.reason
    assert not sink.of(R.StepResult) and not rig.exciter.on


def test_dead_head_sensor_refused_by_loop_check():
    rig = FakeRig()
    rig.head_scale = 0.0
    eng, rig, sink = make_engine(rig=rig)
    end = eng.run()
    assert end.status == "aborted" and "head sensor" in end.reason


def test_unreachable_level_is_drive_saturation_fault():
    rig = FakeRig(gain=lambda f: 3.5)               # 0.3 g would need 10 V > max drive 8 V
    eng, rig, sink = make_engine(rig=rig)
    end = eng.run()
    assert end.status == "aborted" and ("saturation" in end.reason or "implausibly" in end.reason
                                        or "max drive" in end.reason)
    assert not rig.exciter.on


def test_operator_confirms_after_rest():
    class Op(Operator):
        interactive = True
        polls = 0

        def prompt(self, m):
            self.prompted = m

        def confirmed(self):
            self.polls += 1
            return self.polls > 20                  # 20 blocks = 1 s of rig time
    op = Op()
    eng, rig, sink = make_engine(operator=op)
    assert eng.run().status == "completed"
    assert op.polls == 21 and "Enter" in op.prompted


def test_level_controller_bounds_and_gain_memory():
    c = LevelController(3.0, 0.02, 8.0)
    assert c.update(1.0, 1.0) == 2.0                # ×3 bounded to ×2
    assert c.update(1.0, 1.0, max_ratio=8.0) == 3.0
    assert c.update(1.0, float("nan")) == 1.0       # a bad fit never raises the drive
    assert c.update(1.0, 12.0) == 0.5               # ÷4 bounded to ÷2
    assert abs(c.update(1.0, 2.9) - 3.0 / 2.9) < 1e-12
    g = GainMemory()
    g.remember(10.0, 1.0, 2.0)
    g.remember(20.0, 2.0, 2.0)
    assert abs(g.predict(14.142) - 0.7071) < 1e-3   # log-log interpolation


def test_fit_amplitude_whole_cycles_with_gaps():
    fs, f = 1000.0, 7.3
    t = np.arange(2000) / fs
    x = 2.5 * np.cos(2 * np.pi * f * t + 0.3) + 0.4
    x[100:140] = np.nan
    assert abs(fit_amplitude(x, fs, f) - 2.5) < 1e-9


@pytest.mark.parametrize("what", ["level_band", "ratio", "head_limit", "saturated", "stop"])
def test_motion_conditions_abort_mid_measurement(what):
    """Each safety condition trips on its own cause during the measurement of step 2."""
    p = load_protocol("quick")
    if what in ("head_limit", "ratio"):
        head = 6.0 if what == "head_limit" else 25.0
        p = dataclasses.replace(p, limits=dataclasses.replace(p.limits, head_m_s2_peak=head))
    eng, rig, sink = make_engine(protocol=p)
    state = {}

    def hook(r):
        if state or len(sink.of(R.StepResult)) != 1 or eng.phase != "measure":
            return
        state["t"] = r.t
        if what == "level_band":
            g = r.gain
            r.gain = lambda f: g(f) * 1.25          # feet -1.9 dB: outside the 1 dB band
        elif what == "ratio":
            r.head_scale = 4.0                      # |T| 1.46 x 4: ratio beyond 5 at 6 Hz
        elif what == "head_limit":
            r.head_scale = 1.5                      # head beyond 6 m/s² peak
        elif what == "saturated":
            st = r.exciter.status
            r.exciter.status = lambda: dataclasses.replace(st(), saturated=True)
        elif what == "stop":
            eng.request_stop("operator pressed stop")
    rig.hooks.append(hook)
    end = eng.run()
    assert state and end.status == "aborted" and end.steps_completed == 1
    want = {"level_band": "abort band", "ratio": "head/feet ratio", "head_limit": "head acceleration",
            "saturated": "saturated", "stop": "operator pressed stop"}[what]
    assert want in end.reason
    fault = next(e for e in sink.of(R.Event) if e.kind == "fault")
    assert fault.rig_time_s - state["t"] <= 1.2          # seen within about a second
    assert not rig.exciter.on and rig.exciter.actual == 0.0


def test_operator_gone_at_rest_aborts_with_drive_off():
    class Gone(Operator):
        interactive = True

        def confirmed(self):
            raise OperatorAbort("stdin closed while waiting for the operator (use --yes)")
    eng, rig, sink = make_engine(operator=Gone())
    end = eng.run()
    assert end.status == "aborted" and "stdin closed" in end.reason and end.steps_completed == 3
    assert not rig.exciter.on and sink.closed == 1


def test_fakes_and_daq_conform_to_what_the_engine_needs():
    """The engine is written against protocols.interfaces; the fake rig conforms (no fallbacks
    in the engine for it), and so do daq's classes, member by member."""
    import inspect

    from daq.acquisition import Acquisition
    from daq.exciter import ExciterController
    from daq.rig import Rig
    from protocols.interfaces import EngineAcquisition, EngineExciter, EngineRig

    rig = FakeRig()
    assert isinstance(rig, EngineRig)
    assert isinstance(rig.exciter, EngineExciter) and isinstance(rig.acquisition, EngineAcquisition)
    assert rig.config.limits.max_drive_v_peak == 10.0
    for proto, cls in ((EngineExciter, ExciterController), (EngineAcquisition, Acquisition)):
        for name, member in vars(proto).items():
            if callable(member) and not name.startswith("_"):
                impl = getattr(cls, name)
                assert list(inspect.signature(impl).parameters)[:len(inspect.signature(member).parameters)] \
                    == list(inspect.signature(member).parameters), (cls, name)
    assert {"exciter", "acquisition", "config"} <= set(Rig.__dataclass_fields__)


def test_a_recording_that_fails_while_moving_on_records_the_step_nowhere():
    """The recording fails (a full disk: RecordingFault) while the engine moves on to the next
    step, before the one just measured is recorded: that step is then in no sink, the console
    included (it showed a completed step the file did not hold: tests/test_disk_full.py, 4
    steps printed, 3 in the file), the session ends as a fault with the drive off, and every
    step before it reached every sink."""
    from protocols import records as R

    class FullDisk:
        """Raises once on the first raw block at the third step's frequency (the move on from
        the second, before the second is recorded), then drops everything (as the HDF5 sink
        does once its file cannot be written)."""

        def __init__(self, frequency_hz):
            self.f, self.steps, self.failed = frequency_hz, 0, False

        def handle(self, r):
            if self.failed:
                return
            if isinstance(r, R.StepResult):
                self.steps += 1
            elif isinstance(r, R.RawBlock) and r.frequency_hz == self.f:
                self.failed = True
                raise R.RecordingFault("cannot write the recording (No space left on device)")

        def close(self):
            pass

    p = load_protocol("quick")
    plan = make_plan(p)
    assert plan[2].rest_before_s == 0          # step 3 follows step 2 at once: a move on
    rig, disk, shown = FakeRig(), FullDisk(plan[2].frequency_hz), ListSink()
    st = R.SessionStarted("s1", p.name, "2026-01-01T00:00:00+00:00", "0", 1000.0, "", "", "", {},
                          tuple(s.to_dict() for s in plan))
    end = SweepEngine(rig, plan, [disk, shown], protocol=p, predict=default_t, started=st).run()
    assert disk.failed
    assert end.status == "aborted" and "RecordingFault" in end.reason, end.reason
    assert len(shown.of(R.StepResult)) == disk.steps == 1
    assert not rig.exciter.on and rig.exciter.actual == 0.0


def test_the_engine_takes_the_predicting_models_transmissibility_loading_and_modes():
    """protocols.engine.model_predictions: what the session (and the tests' harness) give the
    engine of the predicting model: its head/feet transmissibility, its apparent mass and its
    modes (head and feet force), with which the drive is predicted from the subject's own
    modes fitted to the measured transmissibilities."""
    from model import build_model, load_subject, resolve_subject
    from protocols.engine import model_predictions
    from protocols.platform_gain import UNKNOWN
    body = build_model(load_subject(resolve_subject("us-50th-male")))
    kw = model_predictions(body)
    assert set(kw) == {"predict", "loading", "modes"}
    assert kw["predict"](6.0) == pytest.approx(complex(body.transmissibility(6.0, to="H")))
    assert kw["loading"](6.0) == pytest.approx(complex(body.apparent_mass_kg(6.0)))
    modes = kw["modes"]
    assert modes.residues.shape[0] == 2 and modes.poles_rad_s.size == modes.residues.shape[1]
    eng, _rig, _sink = make_engine(**kw)
    assert eng.steps.gains.predict(6.0) == (None, UNKNOWN)     # nothing measured yet


def test_a_session_on_the_rigs_clock_waits_for_the_predictors_fit():
    """protocols.engine.session_options: on a rig whose clock waits for the host (the simulated
    rig's clock service) the watchdog is the rig file's 2 s and the engine waits for the
    predictor's background fit to finish (no rig time passes meanwhile), so a sweep's figures
    do not depend on the host's load; on hardware it spares 0.3 s of wall time, and without
    the rig's clock the watchdog grows with the speed (the heartbeat's wall-clock jitter)."""
    from protocols.engine import session_options
    held = session_options(float("inf"), True)
    assert held.watchdog_s == 2.0 and held.fit_wait_wall_s >= 10.0 and held.speed == 1000.0
    hardware = session_options(1.0, False)
    assert hardware.fit_wait_wall_s == EngineOptions().fit_wait_wall_s <= 0.5
    assert hardware.watchdog_s == 2.0 and hardware.speed == 1.0
    assert session_options(50.0, False).watchdog_s == 25.0
