"""protocols.loop_check: the first step's probe fits the ringing its frequency change leaves
(the loaded platform's mode), so its level is known in about 2 s rather than after the ringing
has decayed (7.5 s of plain fits at 2 Hz); the ringing's frequency and damping come with it."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from protocols import records as R
from protocols.options import EngineOptions
from protocols.estimate import fit_amplitude
from protocols.estimate import fit_with_ring

pytestmark = pytest.mark.timeout(180)

FS = 1000.0


def probe_signal(seconds: float, level=0.735, ring=0.4, ring_hz=2.37, decay=1.07, noise=0.021,
                 f=2.0, seed=0):
    """The feet just after the probe's change to ``f`` Hz on the simulated rig (us-50th-male):
    its level, the loaded platform's free ringing, the sensors' noise (m/s²)."""
    t = np.arange(int(seconds * FS)) / FS
    rng = np.random.default_rng(seed)
    return (level * np.cos(2 * math.pi * f * t + 0.7)
            + ring * np.exp(-decay * t) * np.cos(2 * math.pi * ring_hz * t + 2.0)
            + rng.normal(0.0, noise, t.size))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fit_with_ring_finds_the_level_the_plain_fit_misses(seed):
    x = probe_signal(2.0, seed=seed)
    fit = fit_with_ring(x, FS, 2.0)
    assert abs(fit.amplitude) == pytest.approx(0.735, rel=0.003)
    assert fit.ring_hz == pytest.approx(2.37, rel=0.02)
    assert fit.ring_decay_per_s == pytest.approx(1.07, rel=0.15)
    assert fit.ring_damping_ratio == pytest.approx(1.07 / (2 * math.pi * 2.37), rel=0.15)
    assert fit.residual_rms < 1.1 * 0.021                        # what is left is the noise
    assert abs(fit_amplitude(x, FS, 2.0) / 0.735 - 1) > 0.01     # the plain fit: > 1 % off


def test_fit_with_ring_of_a_clean_sine_is_the_sine_and_lost_samples_are_left_out():
    x = probe_signal(1.5, ring=0.0, seed=3)
    x[200:260] = np.nan
    fit = fit_with_ring(x, FS, 2.0)
    assert abs(fit.amplitude) == pytest.approx(0.735, rel=0.003)
    with pytest.raises(ValueError):
        fit_with_ring(np.full(100, np.nan), FS, 2.0)


def test_the_probe_on_the_simulated_rig_is_short_and_right(tmp_path):
    """Through the real drivers: the loop check at 5 Hz, then the probe at the first step's
    2 Hz with the drive on; the probe's fit (with the ringing: the loaded platform's mode,
    2-3 Hz, lightly damped) ends within 5 s of the loop check (3.3-4.2 s seen, the longer on
    a busy host; its move and the plain fits took 8.7 s), and the gain it measured (V per
    m/s² peak) is the first step's, as measured over its measurement window at four times the
    level, within 1 %."""
    from support.engine_harness import run_in_process, tiny_protocol

    path = tiny_protocol(tmp_path, freqs=(2.0, 5.0), rest_after=10)
    out = run_in_process(tmp_path, path, speed=50.0)
    assert out.ended.status == "completed", out.ended.reason
    checks = [e for e in out.sink.of(R.Event) if e.kind == "loop_check"]
    assert len(checks) == 2 and checks[1].data["frequency_hz"] == 2.0
    probe = checks[1].data
    assert 2.0 < probe["ring_frequency_hz"] < 3.2
    assert 0.02 < probe["ring_damping_ratio"] < 0.2
    assert probe["uncertainty"] <= 0.01
    assert checks[1].rig_time_s - checks[0].rig_time_s <= 5.0
    # the ringing it fitted (the loaded platform's mode) is the one the settles near it fit
    # beside the level (Settle.windows): at 2 and 5 Hz, within 2.5 x its frequency
    settle = out.engine.steps.settle
    assert settle.ring == pytest.approx((probe["ring_frequency_hz"], probe["ring_decay_per_s"]))
    opt = EngineOptions()
    assert settle.windows(5.0) == pytest.approx((max(opt.ring_settle_cycles / 5.0, opt.level_settle_s),
                                                 max(opt.ring_fit_cycles / 5.0, opt.level_fit_s)))
    first = out.sink.of(R.StepResult)[0]
    assert first.frequency_hz == 2.0 and abs(first.level_error_fraction) <= 0.01
    assert (probe["drive_v_peak"] / probe["feet_m_s2_peak"]
            == pytest.approx(first.drive_v_peak / first.feet_m_s2_peak, rel=0.01))
    # the overshoot measurement (benchmarks/bench_overshoot.py) on this recording: a row per
    # step, and its worst over each step's way and window is at least the level the step's
    # window measured (less the band's noise)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_overshoot import worst_per_step
    rows = worst_per_step(out.path)
    steps = out.sink.of(R.StepResult)
    assert [r[0] for r in rows] == [s.frequency_hz for s in steps]
    for (_f, worst, t, tol), s in zip(rows, steps):
        assert math.isfinite(worst) and tol == 0.02
        assert worst >= s.level_error_fraction - 0.005



def test_a_first_step_not_predicted_within_its_tolerance_is_probed(tmp_path):
    """The first step is probed wherever its prediction after the loop check is not within its
    tolerance, not only where it rests on almost nothing: with the in-50th-male model the loop
    check runs at 6 Hz, and the first step's 2 Hz was predicted with u ~57 % from it (within
    approach_uncertainty), approached from below and updated (~9 s of motion at full level on
    the standard sweep); probed, it lands, and the probe's ringing is known to the settles."""
    from support.engine_harness import run_in_process, tiny_protocol

    path = tiny_protocol(tmp_path, freqs=(2.0, 6.0), rest_after=10)
    out = run_in_process(tmp_path, path, speed=50.0, subject="in-50th-male")
    assert out.ended.status == "completed", out.ended.reason
    checks = [e for e in out.sink.of(R.Event) if e.kind == "loop_check"]
    assert checks[0].data["frequency_hz"] == 6.0
    assert len(checks) == 2 and checks[1].data["frequency_hz"] == 2.0      # the probe
    first = out.sink.of(R.StepResult)[0]
    assert first.frequency_hz == 2.0 and first.level_updates == 0
    assert abs(first.level_error_fraction) <= 0.01
    assert out.engine.steps.settle.ring is not None
