"""The rig's physics as seen on its wire: `wbv sim-rig` in its own process, driven and read by the
independent client (pyserial, python-can, cantools only). Amplitudes m/s² peak, drive V peak."""
from __future__ import annotations

import time

import numpy as np
import pytest

from lab.simrig import SimRigProcess
from sim_hardware import SimRig
from test_sim_client import Exciter, Nodes, sine_fit

SPEED = 40
FS = 1000
SETTLE_S = 8.0          # rig seconds discarded after a change (longest H/force decay τ ≈ 1.6 s)
MEASURE_S = 4.0
G = 9.80665


def truth_of(subject):
    """The true responses of a rig with this subject (test API; the rig is not started)."""
    return SimRig(subject=subject).truth()


def ramp_to(ex: Exciter, volts: float) -> None:
    volts = round(volts, 6)
    ex.ok(f"VOLT {volts:.6f}")
    ex.ok("OUTP ON")
    deadline = time.monotonic() + 20
    while abs(float(ex.ask("VOLT:ACT?")) - volts) > 1e-9:
        assert time.monotonic() < deadline, "ramp never finished"
        time.sleep(0.005)


def measure(ex: Exciter, nodes: Nodes, freq_hz: float) -> tuple[complex, complex, dict]:
    """Complex amplitudes (feet, head) at freq_hz from the last MEASURE_S of a settled stream,
    over whole cycles; the settling is counted on the nodes' sample clock (rig time)."""
    n = int((SETTLE_S + MEASURE_S) * FS)
    nodes.start()
    r = nodes.read(n, timeout_s=30)
    nodes.stop()
    cycles = int(MEASURE_S * freq_hz)
    m = int(round(cycles * FS / freq_hz))
    feet, head = r["feet"]["a"][-m:], r["head"]["a"][-m:]
    assert not np.isnan(feet).any() and not np.isnan(head).any(), "frames lost"
    return sine_fit(feet, freq_hz, FS), sine_fit(head, freq_hz, FS), r


@pytest.mark.timeout(120)
def test_independent_client_head_over_feet_matches_model_transmissibility():
    """At 40 dB SNR the head/feet ratio from raw samples is the subject's model T within 2 %."""
    truth = truth_of(None)
    with SimRigProcess(["--speed", SPEED, "--seed", 5]) as proc:
        ann = proc.announcement
        assert ann["identity"].startswith("wbvlab,")
        ex, nodes = Exciter(ann["serial_port"]), Nodes(ann)
        try:
            assert ex.ask("*IDN?") == ann["identity"]
            ex.ok("SYST:WDOG 60")
            ex.ok("VOLT:SLEW 10")
            for f in (3.5, 8.0, 16.0, 40.0):
                volts = 0.3 * G / abs(truth["response_per_volt"](f)[0, 0])   # ≈ 0.3 g at the feet
                ex.ok(f"FREQ {f}")
                ramp_to(ex, volts)
                feet, head, r = measure(ex, nodes, f)
                assert r["feet"]["frames"] > 0 and r["head"]["frames"] > 0
                t_model = complex(truth["transmissibility"](f))
                ratio = head / feet
                assert abs(ratio / t_model - 1) < 0.02, (f, ratio, t_model)
                assert abs(abs(feet) / (0.3 * G) - 1) < 0.02, (f, abs(feet))
            assert int(ex.ask("STAT?")) & 64 == 0       # no trip along the way
        finally:
            ex.ask("ABOR")
            nodes.close()
            ex.close()
    assert proc.returncode == 0                          # SIGTERM → clean exit 0


@pytest.mark.timeout(120)
def test_feet_acceleration_at_fixed_volts_follows_frequency_and_apparent_mass():
    """0.5 V: feet acceleration varies strongly with frequency, and the heavier subject (larger
    apparent mass) gets less of it; both as the truth (model + rig parameters) predicts."""
    volts, freqs = 0.5, (2.5, 5.5, 20.0)
    subjects = ("us-50th-male", "in-subject-mj")      # 74.9 kg and 54.0 kg
    got = {}
    procs = [SimRigProcess(["--speed", SPEED, "--subject", s]) for s in subjects]
    try:
        for p in procs:
            p.start()
        for s, p in zip(subjects, procs):
            ann = p.announcement
            ex, nodes = Exciter(ann["serial_port"]), Nodes(ann)
            try:
                ex.ok("SYST:WDOG 60")
                ex.ok("VOLT:SLEW 10")
                for f in freqs:
                    ex.ok(f"FREQ {f}")
                    ramp_to(ex, volts)
                    got[s, f] = abs(measure(ex, nodes, f)[0])
            finally:
                ex.ask("ABOR")
                nodes.close()
                ex.close()
    finally:
        for p in procs:
            p.stop()
    for s in subjects:
        tr = truth_of(s)
        for f in freqs:
            predicted = volts * abs(tr["response_per_volt"](f)[0, 0])
            assert abs(got[s, f] / predicted - 1) < 0.02, (s, f, got[s, f], predicted)
        # uneven frequency response: platform+subject resonance near 2.5 Hz, apparent-mass peak near 5 Hz
        assert got[s, 2.5] > 3 * got[s, 5.5]
    heavy, light = subjects
    assert got[heavy, 5.5] < 0.8 * got[light, 5.5]   # 189 kg vs 101 kg apparent mass at 5.5 Hz
    assert abs(truth_of(heavy)["apparent_mass_kg"](5.5)) > 1.5 * abs(truth_of(light)["apparent_mass_kg"](5.5))


def test_plant_discretisation_is_scipy_signals():
    """The rig's plant builds its anti-alias filter and first-order-hold discretisation without
    importing scipy.signal (its start-up): they equal scipy.signal's butter/tf2ss and
    cont2discrete(method="foh")."""
    import scipy.signal
    from sim_hardware.plant import butter_lowpass_ss, discretise_foh
    for order in (1, 2, 3, 4, 6):
        wc = 2 * np.pi * 0.4 * 1000
        for want, got in zip(scipy.signal.tf2ss(*scipy.signal.butter(order, wc, analog=True)),
                             butter_lowpass_ss(order, wc)):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=0)
    rng = np.random.default_rng(3)
    A = rng.normal(size=(7, 7)) - 4 * np.eye(7)
    B, C, D = rng.normal(size=(7, 1)), rng.normal(size=(3, 7)), rng.normal(size=(3, 1))
    want = scipy.signal.cont2discrete((A, B, C, D), 1e-3, method="foh")[:4]
    for w, g in zip(want, discretise_foh(A, B, C, D, 1e-3)):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-15)
