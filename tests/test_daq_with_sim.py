"""The driver layer against the simulated rig, through its real transports (pty + socketcand on
127.0.0.1), opened exactly as a session would: RigConfig.from_announcement(rig.start()) + open_rig."""
import numpy as np
import pytest

from daq import DeviceFault, DeviceTimeout, ProtocolError, SensorClipping, SensorFault, StreamLost

pytest.importorskip("sim_hardware")
from support.sim_rigs import opened_sim_rigs  # noqa: E402
pytestmark = pytest.mark.timeout(60)
FS = 1000


@pytest.fixture
def rig():
    with opened_sim_rigs(speed=20, seed=3) as make:
        yield make


def amplitude_at(x, f_hz):
    t = np.arange(x.size) / FS
    m = ~np.isnan(x)
    basis = np.column_stack([np.sin(2 * np.pi * f_hz * t), np.cos(2 * np.pi * f_hz * t), np.ones_like(t)])[m]
    coef, *_ = np.linalg.lstsq(basis, x[m], rcond=None)
    return float(np.hypot(coef[0], coef[1]))


def test_identify_round_trips_and_aligned_blocks_of_both_nodes(rig):
    sim, r = rig()
    ex, acq = r.exciter, r.acquisition
    assert r.identity == ex.identify() == sim.announcement["identity"]
    assert ex.limit() == pytest.approx(r.config.limits.max_drive_v_peak)      # applied at open
    ex.set_frequency(8.0)
    ex.set_amplitude(0.5)
    assert ex.frequency() == 8.0 and ex.amplitude() == 0.5
    assert ex.output_on() is False
    ex.set_watchdog(30.0)                    # 1.5 s of wall time at --speed 20: no trip on a busy machine
    acq.start()
    quiet = acq.read_block(1000)
    assert quiet.first_sample == 0 and quiet.feet_m_s2.shape == quiet.head_m_s2.shape == (1000,)
    ex.output(True)
    for _ in range(3):                       # ramp (2 V/s) and settle, talking to the watchdog
        acq.read_block(1000)
        ex.check()
    b = acq.read_block(1000)
    assert b.first_sample == 4000 and b.lost_samples == 0 and not b.clipping
    assert ex.actual_amplitude() == pytest.approx(0.5)
    feet, head = amplitude_at(b.feet_m_s2, 8.0), amplitude_at(b.head_m_s2, 8.0)
    assert feet > 20 * amplitude_at(quiet.feet_m_s2, 8.0) and head > 0.2 * feet
    assert acq.counters["feet"]["lost_frames"] == acq.counters["head"]["lost_frames"] == 0
    ex.abort()                               # ramps down at 50 V/s, then output off
    # wait 0.1 s of rig time after the ABOR on the sample clock (0.5 V at 50 V/s takes 10 ms);
    # blocks already buffered may predate the ABOR, so reading a fixed count is not enough
    at_abort = acq.newest_sample()
    while acq.read_block(50).first_sample < at_abort + 100:
        pass
    assert ex.output_on() is False and ex.actual_amplitude() == 0.0


def test_node_stop_is_stream_lost_within_one_second_of_rig_time(rig):
    sim, r = rig()
    acq = r.acquisition
    acq.start()
    acq.read_block(500)
    at_stop = acq.newest_sample()            # rig time (samples) when the node stops, about
    sim.inject("node_stop", node="head")
    with pytest.raises(StreamLost) as ei:
        for _ in range(20):
            acq.read_block(100)
    assert ei.value.node == "head"
    feet_newest = 3 * acq.counters["feet"]["frames"] - 1
    assert feet_newest - at_stop < 1.0 * FS   # raised within 1 s of rig time of the stop


def test_estop_is_device_fault_and_output_refused(rig):
    sim, r = rig()
    ex = r.exciter
    ex.set_amplitude(0.2)
    ex.output(True)
    sim.inject("estop")
    with pytest.raises(DeviceFault) as ei:
        ex.check()
    assert ei.value.status.estop and not ei.value.status.output_on
    with pytest.raises(Exception) as ei:
        ex.output(True)
    assert getattr(ei.value, "code", None) in (202, 205)


def test_serial_silence_and_garbled_replies_are_typed(rig):
    sim, r = rig()
    sim.inject("garbled", rate=1.0)
    with pytest.raises(ProtocolError):
        r.exciter.frequency()
    sim.clear("garbled")
    assert r.exciter.frequency() > 0
    sim.inject("serial_silence")
    with pytest.raises(DeviceTimeout):
        r.exciter.frequency()


def test_watchdog_turns_the_output_off_when_the_host_falls_silent(rig):
    sim, r = rig()
    ex, acq = r.exciter, r.acquisition
    ex.set_watchdog(0.3)
    ex.set_amplitude(0.2)
    ex.output(True)
    acq.start()
    acq.read_block(2000)                     # 2 s of rig time without a word to the controller
    st = ex.status()
    assert st.watchdog and st.tripped and not st.output_on
    with pytest.raises(DeviceFault, match="watchdog"):
        ex.check()


@pytest.mark.parametrize("fault, exc, reason", [("stuck", SensorFault, "stuck"),
                                                ("sensor_fault", SensorFault, "sensor_fault"),
                                                ("clipping", SensorClipping, "")])
def test_sensor_faults_are_typed_within_one_second(rig, fault, exc, reason):
    sim, r = rig()
    acq = r.acquisition
    acq.start()
    acq.read_block(300)
    sim.inject(fault, node="head", **({"range_m_s2": 0.001} if fault == "clipping" else {}))
    with pytest.raises(exc) as ei:
        for _ in range(10):
            acq.read_block(100)
    assert ei.value.node == "head" and reason in str(ei.value)


def test_can_loss_is_counted_exactly_as_nan(rig):
    sim, r = rig()
    acq = r.acquisition
    acq.start()
    sim.inject("can_loss", rate=0.05, node="all")
    blocks = [acq.read_block(1000) for _ in range(3)]
    nan_feet = sum(int(np.isnan(b.feet_m_s2).sum()) for b in blocks)
    nan_head = sum(int(np.isnan(b.head_m_s2).sum()) for b in blocks)
    c = acq.counters
    assert nan_feet == c["feet"]["lost_samples"] > 0 and nan_head == c["head"]["lost_samples"] > 0
    assert sum(b.lost_samples for b in blocks) == nan_feet + nan_head
    assert abs(c["feet"]["lost_frames"] / 1000 - 0.05) < 0.03
