"""The accelerometer nodes on the CAN bus (python-can socketcand client + cantools only): NODE_CMD
answers, one sample clock for both nodes, seq wrap-around, idle STATUS, unsupported rate."""
from __future__ import annotations

import time

import numpy as np
import pytest

from sim_hardware import SimRig
from test_sim_client import Nodes

FS = 1000


@pytest.fixture(scope="module")
def nodes():
    rig = SimRig(speed=40, seed=2)
    n = Nodes(rig.start())
    yield rig, n
    n.close()
    rig.stop()


def statuses(nodes: Nodes, wall_s: float) -> list[dict]:
    out, deadline = [], time.monotonic() + wall_s
    while time.monotonic() < deadline:
        m = nodes.bus.recv(0.05)
        if m is not None and m.arbitration_id in (0x701, 0x702):
            d = nodes.db.decode_message(m.arbitration_id, m.data, decode_choices=False)
            out.append({"id": m.arbitration_id, **d})
    return out


@pytest.mark.timeout(60)
def test_one_sample_clock_for_both_nodes_across_seq_wrap(nodes):
    rig, n = nodes
    n.start()
    r = n.read(13500, timeout_s=30)            # 4500 frames: seq wraps at 4096
    n.stop()
    for node in ("feet", "head"):
        o = r[node]
        assert o["got"].all() and not np.isnan(o["a"]).any()
        # frame j carries samples 3j..3j+2: its timestamp is start + 3j/fs (rig time)
        t = o["t"]
        assert np.allclose(np.diff(t), 3 / FS, atol=2e-6)
    assert r["feet"]["t"][0] == r["head"]["t"][0]           # both restarted at the same sample
    assert r["feet"]["wrap"] == r["head"]["wrap"] == 4096       # seq went 4095 → 0 once


@pytest.mark.timeout(60)
def test_node_commands_are_answered_and_idle_nodes_report(nodes):
    rig, n = nodes
    n.drain()
    n.send_cmd(1, 1)                                        # START feet only
    st = statuses(n, 0.3)
    assert {(s["id"], s["state"]) for s in st if s["id"] == 0x701} >= {(0x701, 1)}
    assert all(s["state"] == 0 for s in st if s["id"] == 0x702)    # head idle (periodic)
    n.send_cmd(1, 2)
    n.send_cmd(255, 3, 500)                                 # unsupported rate → error 2
    st = statuses(n, 0.3)
    errs = {s["id"]: s["error"] for s in st if s["error"]}
    assert errs == {0x701: 2, 0x702: 2}
    n.send_cmd(255, 3, FS)
    n.send_cmd(2, 9)                                        # unknown command → error 1
    st = statuses(n, 0.3)
    assert any(s["id"] == 0x702 and s["error"] == 1 for s in st)
    assert any(s["id"] == 0x701 and s["sample_rate_hz"] == FS and s["error"] == 0 for s in st)
    # idle: a STATUS once per second of rig time (40x: about 20 in half a wall second)
    n.drain()
    t0 = rig.rig_time_s
    st = statuses(n, 0.5)
    t1 = rig.rig_time_s
    per_node = sum(1 for s in st if s["id"] == 0x701)
    assert abs(per_node - (t1 - t0)) <= 3 and per_node >= 5, (per_node, t1 - t0)


@pytest.mark.timeout(60)
def test_slcan_transport_streams_both_nodes_to_python_can_slcan():
    """The same nodes behind an slcan adapter on a pty (python-can's `slcan` interface)."""
    from test_sim_client import Exciter, sine_fit

    rig = SimRig(speed=2, seed=4, can_transport="slcan")
    ann = rig.start()
    assert ann["can"]["interface"] == "slcan" and ann["can"]["channel"].startswith("/dev/")
    ex, n = Exciter(ann["serial_port"]), Nodes(ann)
    try:
        for line in ("SYST:WDOG 0", "VOLT:SLEW 20", "FREQ 8", "VOLT 0.5", "OUTP ON"):
            ex.ok(line)
        while float(ex.ask("VOLT:ACT?")) != 0.5:
            time.sleep(0.01)
        n.start()
        r = n.read(4000, timeout_s=20)
        n.stop()
        assert r["feet"]["got"].all() and r["head"]["got"].all()
        feet = r["feet"]["a"][2000:4000]
        predicted = 0.5 * abs(rig.truth()["response_per_volt"](8.0)[0, 0])
        assert abs(sine_fit(feet, 8.0, FS)) == pytest.approx(predicted, rel=0.03)
        assert rig.truth()["can_dropped_bytes"] == 0
    finally:
        ex.ask("ABOR")
        n.close()
        ex.close()
        rig.stop()
