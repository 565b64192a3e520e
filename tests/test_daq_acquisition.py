"""Acquisition over python-can's in-process `virtual` bus, fed by fake nodes that encode their
frames with cantools from the DBC: exact gap counts, NaN placement, alignment, wraparound,
duplicates/reordering and every fault type."""
import threading
import time
import uuid

import numpy as np
import pytest

from daq import Acquisition, DaqError, DeviceTimeout, NodeConfig, SensorClipping, SensorFault, StreamLost
from daq.testing import FakeAccelNodes

pytestmark = pytest.mark.timeout(30)
LSB = 0.001


def signal(role, frames):
    """Deterministic, never-stuck test signal of a node (m/s², shape (len(frames), 3))."""
    k = (3 * np.asarray(frames)[:, None] + np.arange(3)).astype(float)
    return (3.0 if role == "feet" else 2.0) * np.sin(0.0123 * k + (0 if role == "feet" else 1.0)) + 0.01 * np.sin(k)


@pytest.fixture
def rig():
    kw = {"interface": "virtual", "channel": f"t-{uuid.uuid4().hex}"}
    nodes = {"feet": NodeConfig("FEET_ACCEL", 1), "head": NodeConfig("HEAD_ACCEL", 2, sensitivity_correction=1.02)}
    made = []

    def make(**acq_kw):
        fake = FakeAccelNodes(kw)
        acq = Acquisition(kw, None, nodes, 1000, **acq_kw)
        made.append((fake, acq))
        return fake, acq

    yield make
    for fake, acq in made:
        acq.close()
        fake.close()


def send_both(fake, frames, chunk=20, **flags):
    """Send the same frame indices for both nodes, interleaved in chunks as real nodes would."""
    frames = list(frames)
    for i in range(0, len(frames), chunk):
        for role in ("feet", "head"):
            part = frames[i:i + chunk]
            fake.send(role, part, signal(role, part), **flags)


def expected(role, n_samples, lost_frames=()):
    frames = np.arange((n_samples + 2) // 3)
    v = signal(role, frames).reshape(-1)[:n_samples].copy()
    v = np.round(v / LSB) * LSB
    for f in lost_frames:
        v[3 * f:3 * f + 3] = np.nan
    return v[:n_samples]


def test_start_sends_stop_rate_start_to_all_nodes(rig):
    fake, acq = rig()
    acq.start()
    assert [(c["node"], c["command"], c["sample_rate_hz"]) for c in fake.commands] == [
        (255, 2, 0), (255, 3, 1000), (255, 1, 1000)]


def test_aligned_blocks_with_exact_gaps_nan_placement_and_wraparound(rig):
    fake, acq = rig()
    acq.start()
    n_frames = 4500                           # past the 12-bit wrap at 4096
    lost = {"feet": {0, 7, 8, 9, 1000, 4095, 4096, 4400}, "head": {3, 2000, 4097}}
    for i in range(0, n_frames, 50):
        for role in ("feet", "head"):
            keep = [f for f in range(i, min(i + 50, n_frames)) if f not in lost[role]]
            fake.send(role, keep, signal(role, keep))
    n_total = 3 * n_frames - 1               # leave the last sample: a block never outruns data
    blocks = [acq.read_block(1000, timeout_s=2) for _ in range(n_total // 1000)]
    blocks.append(acq.read_block(n_total % 1000, timeout_s=2))
    assert [b.first_sample for b in blocks] == list(range(0, n_total, 1000))
    feet = np.concatenate([b.feet_m_s2 for b in blocks])
    head = np.concatenate([b.head_m_s2 for b in blocks])
    ef, eh = expected("feet", n_total, lost["feet"]), expected("head", n_total, lost["head"]) * 1.02
    np.testing.assert_array_equal(np.isnan(feet), np.isnan(ef))
    np.testing.assert_array_equal(np.isnan(head), np.isnan(eh))
    np.testing.assert_allclose(feet[~np.isnan(ef)], ef[~np.isnan(ef)], atol=1e-9)
    np.testing.assert_allclose(head[~np.isnan(eh)], eh[~np.isnan(eh)], atol=1e-9)   # correction applied
    c = acq.counters
    assert c["feet"]["lost_frames"] == 8 and c["feet"]["lost_samples"] == 24
    assert c["head"]["lost_frames"] == 3 and c["head"]["lost_samples"] == 9
    assert c["feet"]["frames"] == n_frames - 8 and c["head"]["frames"] == n_frames - 3
    assert sum(b.lost_samples for b in blocks) == 33
    assert blocks[0].lost_by_node == {"feet": 12, "head": 3}
    assert blocks[4].rig_time_s == 4.0 and not any(b.clipping for b in blocks)


def test_duplicates_reordering_and_late_frames(rig):
    fake, acq = rig()
    acq.start()
    order = list(range(10)) + [5, 11, 10] + list(range(12, 40))   # 5 duplicated, 10/11 swapped
    send_both(fake, order, chunk=100)
    b = acq.read_block(90)
    assert not np.isnan(b.feet_m_s2).any() and b.lost_samples == 0
    np.testing.assert_allclose(b.feet_m_s2, expected("feet", 90), atol=1e-9)
    assert acq.counters["feet"]["duplicate_frames"] == 1
    # frame 45 lost, delivered as NaN; when it turns up later it is counted late, not placed
    send_both(fake, [f for f in range(40, 80) if f != 45], chunk=100)
    b = acq.read_block(90)
    assert np.isnan(b.feet_m_s2[45:48]).all() and b.lost_by_node == {"feet": 3, "head": 3}
    fake.send("feet", [45], signal("feet", [45]))
    send_both(fake, range(80, 100))
    b = acq.read_block(120)                   # needs frame 99, sent after the late 45
    assert b.lost_samples == 0
    c = acq.counters["feet"]
    assert (c["late_frames"], c["lost_frames"], c["duplicate_frames"]) == (1, 1, 1), c


def test_a_node_that_stops_is_stream_lost_within_the_rig_time_limit(rig):
    fake, acq = rig(stream_timeout_s=0.25)
    acq.start()
    send_both(fake, range(100))
    fake.send("feet", range(100, 300), signal("feet", range(100, 300)))   # head stops at sample 300
    t0 = time.monotonic()
    with pytest.raises(StreamLost) as ei:
        acq.read_block(1000)
    assert ei.value.node == "head" and "rig time" in str(ei.value)
    assert time.monotonic() - t0 < 0.5
    with pytest.raises(StreamLost):          # latched
        acq.read_block(10)
    acq.start()                              # a new start clears it
    send_both(fake, range(10))
    assert acq.read_block(30).lost_samples == 0


def test_both_nodes_silent_is_stream_lost_after_the_wall_timeout(rig):
    fake, acq = rig()
    acq.start()
    send_both(fake, range(50))
    t0 = time.monotonic()
    with pytest.raises(StreamLost) as ei:
        acq.read_block(1000, timeout_s=0.2)
    assert ei.value.node == "feet+head" and 0.15 < time.monotonic() - t0 < 1.0


def test_sensor_fault_bit(rig):
    fake, acq = rig()
    acq.start()
    fake.send("feet", range(20), signal("feet", range(20)))
    fake.send("head", range(20), signal("head", range(20)), sensor_fault=1)
    with pytest.raises(SensorFault) as ei:
        acq.read_block(30)
    assert ei.value.node == "head" and "sensor_fault" in ei.value.reason


def test_stuck_sensor(rig):
    fake, acq = rig(stuck_samples=200)
    acq.start()
    send_both(fake, range(30))
    fake.send("feet", range(30, 100), np.full((70, 3), 0.123))   # 210 identical samples
    fake.send("head", range(30, 100), signal("head", range(30, 100)))
    with pytest.raises(SensorFault) as ei:
        acq.read_block(290)
    assert ei.value.node == "feet" and "stuck" in ei.value.reason


def test_short_constant_run_is_not_stuck(rig):
    fake, acq = rig(stuck_samples=200)
    acq.start()
    vals = {}
    for role in ("feet", "head"):
        vals[role] = signal(role, range(100))
        vals[role][10:76] = 0.5               # 198 identical samples: one short of stuck
    for i in range(0, 100, 20):
        for role in ("feet", "head"):
            fake.send(role, range(i, i + 20), vals[role][i:i + 20])
    assert acq.read_block(299).lost_samples == 0


def test_clipping_raises_or_flags(rig):
    fake, acq = rig()
    acq.start()
    fake.send("feet", range(20), signal("feet", range(20)), clipping=1)
    fake.send("head", range(20), signal("head", range(20)))
    with pytest.raises(SensorClipping) as ei:
        acq.read_block(30)
    assert ei.value.node == "feet"
    fake2, acq2 = rig(on_clipping="flag")
    acq2.start()
    fake2.send("feet", range(20), signal("feet", range(20)))
    fake2.send("head", range(20), signal("head", range(20)))
    fake2.send("head", [20], signal("head", [20]), clipping=1)
    fake2.send("feet", range(20, 40), signal("feet", range(20, 40)))
    fake2.send("head", range(21, 40), signal("head", range(21, 40)))
    assert acq2.read_block(60).clipping is False
    assert acq2.read_block(60).clipping is True


def test_node_status_fault_while_streaming(rig):
    fake, acq = rig()
    acq.start()
    fake.status("head", 2, 3)
    for role in ("feet", "head"):
        fake.send(role, range(20), signal(role, range(20)))
    with pytest.raises(SensorFault) as ei:
        acq.read_block(30)
    assert ei.value.node == "head" and "FAULT" in ei.value.reason


def test_start_errors_are_typed(rig):
    fake, acq = rig(command_timeout_s=0.2)
    fake.rates = (500,)
    with pytest.raises(DaqError, match="sample rate 1000 Hz not supported"):
        acq.start()
    fake.rates = (1000,)
    fake.fault_on_start = True
    with pytest.raises(SensorFault):
        acq.start()
    fake.silent = True
    with pytest.raises(DeviceTimeout, match="no STATUS answer"):
        acq.start()
    with pytest.raises(DaqError, match="before start"):
        acq.read_block(10)


def test_bus_failure_is_stream_lost(rig):
    fake, acq = rig()
    acq.start()
    acq._bus.shutdown()                      # the adapter goes away under the reader
    with pytest.raises(StreamLost) as ei:
        acq.read_block(10, timeout_s=1)
    assert "receive failed" in str(ei.value)


@pytest.mark.timeout(60)
def test_receive_path_keeps_up_with_20x_real_time(rig):
    """2 nodes at 1 kHz = 667 frames/s; 10 s of rig time (6668 frames) must be taken in at
    >= 20x real time including decoding and block delivery."""
    fake, acq = rig()
    acq.start()
    n = 3334
    payloads = {r: [fake.encode(r, f, s) for f, s in zip(range(n), signal(r, range(n)))] for r in ("feet", "head")}

    def feed():
        for i in range(0, n, 50):
            for r in ("feet", "head"):
                fake.send_raw(r, payloads[r][i:i + 50])

    t0 = time.perf_counter()
    th = threading.Thread(target=feed)
    th.start()
    got = sum(acq.read_block(1000, timeout_s=2).lost_samples == 0 for _ in range(10))
    wall = time.perf_counter() - t0
    th.join()
    speed = 10.0 / wall
    print(f"acquisition: 10 s of rig time in {wall:.3f} s wall = {speed:.0f}x real time")
    assert got == 10 and acq.counters["feet"]["lost_frames"] == 0
    assert speed >= 20
