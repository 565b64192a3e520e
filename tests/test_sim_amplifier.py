"""The amplifier's static nonlinearity seen on the wire: a little harmonic distortion, saturation
with its status bit and error, all as sim_hardware.params says. Amplitudes m/s² peak, V peak."""
from __future__ import annotations

import time

import pytest

from daq import exciter_protocol as P
from sim_hardware import SimRig
from test_sim_client import Exciter, Nodes, sine_fit

FS = 1000


@pytest.fixture(scope="module")
def setup():
    rig = SimRig(speed=20, seed=21)
    ann = rig.start()
    ex, nodes = Exciter(ann["serial_port"]), Nodes(ann)
    ex.ok("SYST:WDOG 0")
    ex.ok("VOLT:SLEW 20")
    yield rig, ex, nodes
    ex.ask("ABOR")
    nodes.close()
    ex.close()
    rig.stop()


def settled_feet(ex, nodes, f, volts):
    ex.ok(f"FREQ {f}")
    ex.ok(f"VOLT {volts}")
    ex.ok("OUTP ON")
    while float(ex.ask("VOLT:ACT?")) != volts:
        time.sleep(0.005)
    nodes.start()
    r = nodes.read(6000, timeout_s=20)
    nodes.stop()
    return r["feet"]["a"][2000:6000]           # 2 s settled, 4 s = whole cycles of f and 2f


@pytest.mark.timeout(60)
def test_second_harmonic_is_the_amplifiers_and_small(setup):
    rig, ex, nodes = setup
    p, tr = rig.params, rig.truth()
    f, volts = 20.0, 6.0
    feet = settled_feet(ex, nodes, f, volts)
    h1, h2 = abs(sine_fit(feet, f, FS)), abs(sine_fit(feet, 2 * f, FS))
    vs = p.amp_saturation_v
    fund_v = volts * (1 - 3 * p.amp_h3 * volts ** 2 / (4 * vs ** 2))     # cubic term compresses
    assert h1 == pytest.approx(fund_v * abs(tr["response_per_volt"](f)[0, 0]), rel=0.01)
    h2_pred = p.amp_h2 * volts ** 2 / (2 * vs) * abs(tr["response_per_volt"](2 * f)[0, 0])
    assert h2 == pytest.approx(h2_pred, rel=0.05)
    drive_h2_percent = 100 * p.amp_h2 * volts / (2 * vs)
    assert 0.3 < drive_h2_percent < 1.0                     # "a little" distortion


@pytest.mark.timeout(60)
def test_saturation_clips_the_drive_and_says_so(setup):
    rig, ex, nodes = setup
    tr = rig.truth()
    ex.ok("*CLS")
    f, volts = 40.0, 9.5
    feet = settled_feet(ex, nodes, f, volts)
    stat = int(ex.ask("STAT?"))
    assert stat & P.Status.SATURATED and not stat & P.Status.TRIPPED   # a warning, not a trip
    assert ex.ask("SYST:ERR?") == '204,"Amplifier saturated"'
    linear = volts * abs(tr["response_per_volt"](f)[0, 0])
    got = abs(sine_fit(feet, f, FS))
    assert got < 0.95 * linear                              # the fundamental is clipped
    ex.ok("VOLT 2")
    while float(ex.ask("VOLT:ACT?")) != 2.0:
        time.sleep(0.005)
    assert not int(ex.ask("STAT?")) & P.Status.SATURATED    # "now", not latched
    ex.ok("ABOR")
