"""Every fault of the simulated rig, observed on its wire by the independent client (pyserial,
python-can, cantools). The rig runs in-process for the test API (inject/clear) except where the
command line is the point (`--fault`, the watchdog with the host silent)."""
from __future__ import annotations

import time

import numpy as np
import pytest

from daq import exciter_protocol as P
from lab.simrig import SimRigProcess
from sim_hardware import SimRig
from support.rigtime import wait_rig
from test_sim_client import Exciter, Nodes, sine_fit

S = P.Status
FS = 1000
SPEED = 20


@pytest.fixture
def rig():
    r = SimRig(speed=SPEED, seed=11)
    r.start()
    yield r
    r.stop()


@pytest.fixture
def wire(rig):
    ex, nodes = Exciter(rig.announcement["serial_port"]), Nodes(rig.announcement)
    yield ex, nodes
    nodes.close()
    ex.close()


def drive_on(ex: Exciter, freq_hz: float = 10.0, volts: float = 1.0, wdog_s: float = 0,
             wait: bool = True) -> None:
    """Output on at ``freq_hz``, ramping to ``volts`` V peak at 20 V/s; with ``wait``, until the
    controller reports the ramp at ``volts``."""
    for line in (f"SYST:WDOG {wdog_s}", f"FREQ {freq_hz}", "VOLT:SLEW 20", f"VOLT {volts}", "OUTP ON"):
        ex.ok(line)
    if not wait:
        return
    deadline = time.monotonic() + 10
    while float(ex.ask("VOLT:ACT?")) != volts:
        assert time.monotonic() < deadline
        time.sleep(0.005)


def amplitude(x: np.ndarray, f: float) -> float:
    m = int(round(int(x.size * f / FS) * FS / f))
    return abs(sine_fit(x[:m], f, FS))


@pytest.mark.timeout(60)
def test_watchdog_turns_output_off_when_host_falls_silent():
    """`wbv sim-rig` in its own process; the host stops talking; the stream shows the drive gone
    within the watchdog time of rig time (counted on the nodes' sample clock)."""
    speed = 5                                  # 1 s of watchdog = 0.2 s of wall time
    with SimRigProcess(["--speed", speed]) as proc:
        ex, nodes = Exciter(proc.announcement["serial_port"]), Nodes(proc.announcement)
        try:
            drive_on(ex, 10.0, 1.0, wdog_s=1.0)
            nodes.start()                                   # last serial command was just before
            r = nodes.read(3500, timeout_s=20)
            feet = r["feet"]["a"]
            before = amplitude(feet[:300], 10.0)            # 0.0-0.3 s
            after = amplitude(feet[2000:3500], 10.0)        # 2.0-3.5 s
            assert before > 1.0 and after < 0.05 * before, (before, after)
            stat = int(ex.ask("STAT?"))
            assert stat & (S.WATCHDOG | S.TRIPPED) == S.WATCHDOG | S.TRIPPED
            assert stat & S.OUTPUT_ON == 0 and ex.ask("OUTP?") == "0"
            assert ex.ask("SYST:ERR?") == '201,"Watchdog expired"'
            assert ex.ask("OUTP ON") == 'ERR 205,"Output tripped; send *CLS"'
            ex.ok("*CLS")
            assert int(ex.ask("STAT?")) & S.TRIPPED == 0
            ex.ok("OUTP ON")
            ex.ok("ABOR")
        finally:
            nodes.close()
            ex.close()


@pytest.mark.timeout(60)
def test_cli_fault_estop_at_time_and_can_loss():
    t_estop = 6.0                              # rig s; at 4x the client has 1.5 s wall to get going
    with SimRigProcess(["--speed", 4, "--fault", f"estop@{t_estop:g}", "--fault", "can_loss:rate=0.05"]) as proc:
        ex, nodes = Exciter(proc.announcement["serial_port"]), Nodes(proc.announcement)
        try:
            drive_on(ex, 20.0, 1.0)
            assert int(ex.ask("STAT?")) & S.ESTOP == 0
            nodes.start()
            r = nodes.read(8000, timeout_s=20)["feet"]
            t_frame = r["t"]                          # rig time of each frame (NaN if lost)
            k = np.nanargmin(np.abs(t_frame - t_estop))   # the frame at the E-stop's rig time
            assert abs(t_frame[k] - t_estop) < 0.01 and k > 300
            a = r["a"]
            i3 = 3 * k
            pre = a[max(0, i3 - 600):i3 - 100]
            post = a[i3 + 900:i3 + 1400]
            pre, post = pre[~np.isnan(pre)], post[~np.isnan(post)]
            assert np.std(pre) > 1.0 and np.std(post) < 0.2 * np.std(pre)
            stat = int(ex.ask("STAT?"))
            assert stat & (S.ESTOP | S.TRIPPED) == S.ESTOP | S.TRIPPED and stat & S.OUTPUT_ON == 0
            assert ex.ask("OUTP ON") == 'ERR 202,"E-stop pressed"'
            lost = 1 - r["got"].mean()
            assert 0.03 < lost < 0.07, lost
        finally:
            nodes.close()
            ex.close()


@pytest.mark.timeout(30)
def test_estop_cuts_at_once_refuses_and_needs_release_and_cls(rig, wire):
    ex, nodes = wire
    drive_on(ex, 10.0, 2.0)
    rig.inject("estop")
    assert float(ex.ask("VOLT:ACT?")) == 0.0                 # no ramp: cut at once
    stat = int(ex.ask("STAT?"))
    assert stat & (S.ESTOP | S.TRIPPED) == S.ESTOP | S.TRIPPED and stat & S.OUTPUT_ON == 0
    assert ex.ask("OUTP ON") == 'ERR 202,"E-stop pressed"'
    assert ex.ask("*CLS") == 'ERR 202,"E-stop pressed"'
    assert ex.ask("SYST:ERR?") == '202,"E-stop pressed"'       # the press itself
    rig.clear("estop")
    stat = int(ex.ask("STAT?"))
    assert stat & S.ESTOP == 0 and stat & S.TRIPPED
    assert ex.ask("OUTP ON") == 'ERR 205,"Output tripped; send *CLS"'
    ex.ok("*CLS")
    ex.ok("OUTP ON")
    ex.ok("ABOR")


@pytest.mark.timeout(30)
def test_overtravel_from_physics_trips_and_latches(rig, wire):
    ex, nodes = wire
    f, volts = 2.5, 1.5
    disp = volts * abs(rig.truth()["response_per_volt"](f)[2, 0])
    assert disp > rig.params.max_displacement_m_peak          # this drive would exceed travel
    # not waiting for VOLT:ACT? to read 1.5 V: at speed 20 on a busy host the trip can come
    # between two polls, after which it reads 0 for good (a flake seen at load 3.7)
    drive_on(ex, f, volts, wait=False)
    deadline = time.monotonic() + 10
    while not int(ex.ask("STAT?")) & S.OVERTRAVEL:
        assert time.monotonic() < deadline, "no over-travel trip"
        time.sleep(0.005)
    assert ex.ask("SYST:ERR?") == '203,"Over-travel"'
    wait_rig(rig, 0.2)                                        # 1.5 V at 50 V/s = 30 ms
    assert ex.ask("OUTP?") == "0" and float(ex.ask("VOLT:ACT?")) == 0.0
    assert ex.ask("OUTP ON") == 'ERR 205,"Output tripped; send *CLS"'


@pytest.mark.timeout(30)
def test_overtravel_injected(rig, wire):
    ex, _ = wire
    drive_on(ex, 20.0, 0.5)
    rig.inject("overtravel")
    wait_rig(rig, 0.1)
    assert int(ex.ask("STAT?")) & (S.OVERTRAVEL | S.TRIPPED) == S.OVERTRAVEL | S.TRIPPED
    rig.clear("overtravel")
    wait_rig(rig, 0.1)
    assert ex.ask("OUTP?") == "0"
    ex.ok("*CLS")
    ex.ok("OUTP ON")
    ex.ok("ABOR")


@pytest.mark.timeout(30)
def test_serial_silence_then_watchdog_trips(rig, wire):
    ex, nodes = wire
    drive_on(ex, 10.0, 1.0)
    ex.ok("SYST:WDOG 0.5")
    rig.inject("serial_silence")
    ex.ser.timeout = 0.3
    with pytest.raises(TimeoutError):
        ex.ask("STAT?")
    wait_rig(rig, 0.6)
    nodes.start()
    after = amplitude(nodes.read(600, timeout_s=10)["feet"]["a"][100:], 10.0)
    assert after < 0.1, after                       # drive off, platform rung down at 10 Hz
    rig.clear("serial_silence")
    ex.ser.timeout = 2.0
    assert int(ex.ask("STAT?")) & (S.WATCHDOG | S.TRIPPED) == S.WATCHDOG | S.TRIPPED


@pytest.mark.timeout(30)
def test_garbled_replies_are_one_line_of_non_protocol_bytes(rig, wire):
    ex, _ = wire
    rig.inject("garbled")
    for _ in range(5):
        ex.ser.write(b"*IDN?\n")
        line = ex.ser.readline()
        assert line.endswith(b"\n") and line.count(b"\n") == 1
        with pytest.raises(UnicodeDecodeError):
            line[:-1].decode("ascii")
    ex.ser.write(b"FREQ 33\n")
    ex.ser.readline()
    rig.clear("garbled")
    assert ex.ask("FREQ?") == "33.000000"            # commands were still executed


@pytest.mark.timeout(30)
def test_node_stop_head_silences_head_only(rig, wire):
    ex, nodes = wire
    nodes.start()
    nodes.read(300, timeout_s=10)
    rig.inject("node_stop", node="head")
    t_stop = rig.rig_time_s
    r = nodes.read(3000, timeout_s=3000 / FS / SPEED + 1.0)
    assert r["feet"]["got"][150:].all()                     # feet go on (first 100 read before)
    head_t = r["head"]["t"][r["head"]["got"]]
    # the head may fall silent before any of its frames of this read arrive (none at all)
    assert head_t.size < 1000 and (head_t.size == 0 or np.nanmax(head_t) < t_stop + 0.1)
    rig.clear("node_stop")


@pytest.mark.timeout(30)
def test_stuck_clipping_and_sensor_fault_bits(rig, wire):
    ex, nodes = wire
    drive_on(ex, 10.0, 0.8)
    rig.inject("stuck", node="feet")
    nodes.start()
    r = nodes.read(600, timeout_s=10)
    feet, head = r["feet"]["a"], r["head"]["a"]
    assert np.ptp(feet) == 0.0 and np.ptp(head) > 0.5       # frozen; head alive
    assert not r["feet"]["clip"].any() and not r["feet"]["fault"].any()
    nodes.stop()
    rig.clear("stuck")
    rig.inject("clipping", node="feet", range_m_s2=1.0)
    nodes.start()
    r = nodes.read(600, timeout_s=10)["feet"]
    assert r["clip"].mean() > 0.2 and np.nanmax(np.abs(r["a"])) == pytest.approx(1.0)
    nodes.stop()
    rig.clear("clipping")
    rig.inject("sensor_fault", node="head")
    nodes.start()
    r = nodes.read(300, timeout_s=10)
    assert r["head"]["fault"].all() and not r["feet"]["fault"].any()
    status = [m for m in r["_others"] if m.arbitration_id == 0x702]
    st = nodes.db.decode_message(0x702, status[0].data, decode_choices=False)
    assert (st["state"], st["error"]) == (2, 3)              # FAULT, sensor fault
    ex.ok("ABOR")
