"""Issue 12: each step lands on its level at once where the prediction is trusted, and the
safety rules hold on the way: a large frequency jump ramps by the 8-cycle slew rule and never
passes the target by more than the tolerance. Against the in-process fake rig (no transients,
so the physics of the prediction alone is tested) and the predictor on its own."""
from __future__ import annotations

import dataclasses
import math
import textwrap
import time

import numpy as np
import pytest

from protocols import records as R
from protocols.engine import EngineOptions, SweepEngine
from protocols.plan import make_plan
from protocols.platform_gain import UNKNOWN, PlatformGain, PlatformPrior
from protocols.spec import load_protocol
from support.engine_fakes import FakeRig, ListSink, default_t

pytestmark = pytest.mark.timeout(120)

G_N_PER_V, M_KG, K_N_PER_M, C_N_S_PER_M = 160.0, 50.0, 3.0e4, 300.0


def subject_mass(f):
    """A one-mode apparent mass (75 kg, 5 Hz, ζ 0.4) at the feet, kg (complex)."""
    f = np.asarray(f, dtype=float)
    r = f / 5.0
    return 75.0 * (1 + 0.8j * r) / (1 - r * r + 0.8j * r)


def plant_gain(f, mass=subject_mass):
    """V per m/s² peak of a sprung platform loaded by ``mass`` (the predictor's own form)."""
    w = 2 * math.pi * f
    return abs(M_KG - K_N_PER_M / w ** 2 - 1j * C_N_S_PER_M / w + complex(mass(f))) / G_N_PER_V


def test_predictor_learns_the_physical_form():
    pg = PlatformGain(subject_mass)
    assert pg.predict(10.0) == (None, UNKNOWN)
    pg.remember(20.0, plant_gain(20.0), 1.0)
    g, u = pg.predict(3.0)
    assert u == UNKNOWN                                        # one point: not trusted
    errors = []
    for f in (3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.5, 16.0):
        while pg.fitting():                                    # the engine reads blocks here
            time.sleep(0.01)
        g, u = pg.predict(f)
        errors.append((g / plant_gain(f) - 1, u))
        pg.remember(f, plant_gain(f), 1.0, predicted=g)
        pg.start_fit()
    late = errors[4:]                                          # the form is determined
    assert all(abs(e) < 0.002 for e, _ in late), errors
    assert all(u <= 0.02 for _, u in late[1:]), errors         # and trusted
    # a heavier person than the model: mu learns it
    heavy = PlatformGain(subject_mass)
    for f in (20.0, 3.0, 4.0, 5.0, 6.0, 7.0):
        heavy.remember(f, plant_gain(f, lambda x: 1.3 * subject_mass(x)), 1.0)
    heavy.start_fit()
    while heavy.fitting():
        time.sleep(0.01)
    g, _ = heavy.predict(8.0)
    assert g == pytest.approx(plant_gain(8.0, lambda x: 1.3 * subject_mass(x)), rel=0.01)


PROTOCOL = """
name = "jump"
description = "steps that land, then a large frequency jump"
level_tolerance = 0.02
ramp_rate_v_per_s = 20.0
max_drive_v_peak = 8.0
[level]
value = 0.3
unit = "g_peak"
[frequencies]
values_hz = [5.0, 5.5, 6.0, 6.5, 7.0, 7.5, 8.0, 15.0]
[settle]
cycles = 5
seconds = 0.5
[measure]
cycles = 5
seconds = 0.5
[rest]
after_steps = 20
duration_s = 1.0
[limits]
platform_m_s2_peak = 4.0
head_m_s2_peak = 12.0
head_feet_ratio_max = 5.0
abort_band_db = 1.0
"""


#: the fake rig's time advances only as blocks are read, so the engine may wait (wall time) for
#: the predictor's background fit as long as it takes: what a test asserts of a move must not
#: depend on the host's load (with the default 0.3 s, a busy host left step 5 of a sweep
#: without a calibration predicted from nothing, approached from 10 % of its drive)
FAKE_OPTIONS = EngineOptions(fit_wait_wall_s=30.0)


def run_on_fake(tmp_path, protocol_text: str):
    """The engine on the fake rig (the predictor's own plant, no transients) with the one-mode
    subject as its loading: (protocol, rig, sink, SessionEnded)."""
    path = tmp_path / "protocol.toml"
    path.write_text(textwrap.dedent(protocol_text))
    prot = load_protocol(path)
    plan = make_plan(prot)
    rig = FakeRig(gain=plant_gain, t=default_t, noise=0.005)
    sink = ListSink()
    st = R.SessionStarted("s1", prot.name, "2026-01-01T00:00:00+00:00", "0", 1000.0, "", "", "",
                          {}, tuple(s.to_dict() for s in plan))
    eng = SweepEngine(rig, plan, [sink], protocol=prot, predict=default_t, started=st,
                      options=FAKE_OPTIONS, loading=subject_mass)
    return prot, rig, sink, eng.run()


def sent_drives(log, slew_v_per_s: float | None = None) -> list[tuple[float, float | None, float]]:
    """(V peak, slew V/s in effect, Hz in effect) of every VOLT command in the fake controller's
    command ``log``; ``slew_v_per_s``: the slew before any VOLT:SLEW."""
    freq, slew, sent = 0.0, slew_v_per_s, []
    for cmd in log:
        head, _, arg = cmd.partition(" ")
        if head == "FREQ":
            freq = float(arg)
        elif head == "VOLT:SLEW":
            slew = float(arg)
        elif head == "VOLT":
            sent.append((float(arg), slew, freq))
    return sent


def assert_slew_rule(log, prot) -> int:
    """Every drive change of the fake controller's command ``log`` was sent with a slew within
    max(v, v_before) x f / 8 (the 8-cycle rule at the frequency then); the number of changes."""
    volt, changes = 0.0, 0
    for v, slew, freq in sent_drives(log, prot.ramp_rate_v_per_s):
        if freq > 0 and v != volt:
            assert slew <= max(v, volt) * freq / 8.0 * (1 + 1e-6) + 0.01, (v, slew, freq)
            changes += 1
        volt = v
    return changes


def watch_fake(rig: FakeRig) -> tuple[list[tuple[float, str, float]], list[float]]:
    """Record, as the fake rig runs, the rig time (s) of every FREQ and VOLT command sent to its
    controller ((s, "FREQ" or "VOLT", value)) and of every ramp's end (s: the drive's 10-sample
    update cell that starts at its target)."""
    ex = rig.exciter
    sent: list[tuple[float, str, float]] = []
    ramp_ends: list[float] = []
    set_frequency, set_amplitude, advance = ex.set_frequency, ex.set_amplitude, ex.advance

    def logged_frequency(hz):
        sent.append((rig.t, "FREQ", float(hz)))
        set_frequency(hz)

    def logged_amplitude(v):
        sent.append((rig.t, "VOLT", float(v)))
        set_amplitude(v)

    def watched_advance(dt):
        was = ex.actual
        advance(dt)
        if ex.on and was != ex.actual and ex.actual == ex.target:
            ramp_ends.append(rig.t)                 # the cell starting now is at the target
    ex.set_frequency, ex.set_amplitude, ex.advance = logged_frequency, logged_amplitude, watched_advance
    return sent, ramp_ends


def drive_at_change(log, frequency_hz: float) -> float | None:
    """The drive (V peak) in effect when the fake controller's command ``log`` last changed to
    ``frequency_hz`` (the loop check may have run there before the step), None if it never did."""
    volt, at = 0.0, None
    for cmd in log:
        head, _, arg = cmd.partition(" ")
        if head == "VOLT":
            volt = float(arg)
        elif head == "FREQ" and float(arg) == frequency_hz:
            at = volt
    return at


def test_large_frequency_jump_lands_with_slew_rule_and_no_overshoot(tmp_path):
    prot, rig, sink, end = run_on_fake(tmp_path, PROTOCOL)
    assert end.status == "completed", end.reason
    steps = sink.of(R.StepResult)
    target, tol = prot.level_m_s2_peak, prot.level_tolerance
    assert all(abs(s.level_error_fraction) <= 0.01 for s in steps)
    jump = steps[-1]
    need_before, need_after = plant_gain(8.0) * target, plant_gain(15.0) * target
    assert abs(need_after / need_before - 1) > 0.3               # a large change of drive too
    assert jump.frequency_hz == 15.0 and jump.level_updates == 0  # landed at once
    assert sum(s.level_updates == 0 for s in steps) >= 2
    # the 8-cycle rule: every drive change was sent with slew <= max(v, v_before) * f / 8
    assert assert_slew_rule(rig.exciter.log, prot) >= len(steps)
    # never above target + tolerance on the way (the fake has no transients: peaks are levels)
    peak = max(np.max(np.abs(b.feet_m_s2)) for b in sink.of(R.RawBlock))
    assert peak <= target * (1 + tol) + 4 * 0.005
    assert peak <= prot.limits.platform_m_s2_peak
    # the motion spent on level control is counted per step, and adds up
    assert all(s.level_control_s >= 0 for s in steps)
    total = sum(s.settle_s + s.measure_s + s.level_control_s for s in steps)
    assert total <= end.exposure.motion_s + 1e-6


def test_large_frequency_jump_on_the_simulated_rig_keeps_the_slew_rule_and_the_limits(
        tmp_path, monkeypatch):
    """Through the real drivers on the simulated rig (transients, the loaded platform's mode):
    5 and 6 Hz (the body's resonance, ~3.9 and ~2.9 V), then 40 Hz (~1.2 V): every drive change the
    controller was sent keeps the 8-cycle slew rule at the frequency it was sent at, the feet
    never pass target x (1 + tolerance) by more than the sensors' noise, the head stays within
    its limit, and every step's level over its measurement is within 1 %."""
    from daq.exciter import ExciterController
    from sinks.reader import read_recording
    from support.engine_harness import run_in_process, tiny_protocol

    sent: list[tuple[str, float]] = []
    for name in ("set_frequency", "set_amplitude", "set_slew"):
        original = getattr(ExciterController, name)

        def logged(self, value, _original=original, _name=name):
            sent.append((_name, float(value)))
            return _original(self, value)
        monkeypatch.setattr(ExciterController, name, logged)
    path = tiny_protocol(tmp_path, freqs=(5.0, 6.0, 40.0), rest_after=10)
    out = run_in_process(tmp_path, path, speed=50.0)
    assert out.ended.status == "completed", out.ended.reason
    # the simulated rig's announced empty-platform calibration reached the prediction
    assert out.engine.steps.gains.platform == PlatformPrior(53.0, 32000.0, 300.0, 160.0, 0.01)
    prot = load_protocol(path)
    target, tol = prot.level_m_s2_peak, prot.level_tolerance
    freq, slew, volt, changes = 0.0, prot.ramp_rate_v_per_s, 0.0, 0
    for name, value in sent:
        if name == "set_frequency":
            freq = value
        elif name == "set_slew":
            slew = value
        elif value != volt:
            if freq > 0:
                assert slew <= max(value, volt) * freq / 8.0 * (1 + 1e-6) + 0.01, (value, slew, freq)
            changes += 1
            volt = value
    assert changes >= 3
    rec = read_recording(out.path, load_raw=True)
    assert list(rec.steps["frequency_hz"]) == [5.0, 6.0, 40.0]
    assert np.all(np.abs(rec.steps["level_error_fraction"]) <= 0.01)
    # the level on the way (sine fits over 2 cycles, every cycle, at the frequency sent then)
    from protocols.estimate import fit_amplitude
    fs, levels = rec.sample_rate_hz, []
    f_col, feet = rec.frequency_hz, rec.feet_m_s2
    k = 0
    while k < len(feet):
        f = float(f_col[k])
        n = int(round(2 * fs / f)) if f > 0 else int(fs // 10)
        if f > 0 and k + n <= len(feet) and np.all(f_col[k:k + n] == f):
            levels.append(fit_amplitude(feet[k:k + n], fs, f))
        k += max(1, n // 2)
    assert len(levels) > 100
    assert max(levels) <= target * (1 + tol) * 1.005, max(levels)     # fit noise 0.5 %
    assert np.nanmax(np.abs(rec.head_m_s2)) <= prot.limits.head_m_s2_peak


FIRST_STEP_PROTOCOL = PROTOCOL.replace("values_hz = [5.0, 5.5, 6.0, 6.5, 7.0, 7.5, 8.0, 15.0]",
                                       "values_hz = [2.0, 2.5, 20.0]")


def test_first_step_rests_on_a_probe_at_its_own_frequency(tmp_path):
    """The loop check runs where a channel swap shows (20 Hz here: the only plan frequency in
    3-20 Hz); the first step's 2 Hz is a decade away, near the loaded platform's mode, so
    the gain is probed there at a small drive before the first step, which then lands on its
    level with no update; the probe stays below half the target and every drive change keeps
    the 8-cycle rule."""
    prot, rig, sink, end = run_on_fake(tmp_path, FIRST_STEP_PROTOCOL)
    assert end.status == "completed", end.reason
    checks = [e for e in sink.of(R.Event) if e.kind == "loop_check"]
    assert [e.data.get("frequency_hz") for e in checks][-1] == 2.0, [e.message for e in checks]
    probe = checks[-1].data
    assert probe["feet_m_s2_peak"] <= 0.5 * prot.level_m_s2_peak * 1.05
    assert probe["feet_m_s2_peak"] == pytest.approx(probe["drive_v_peak"] / plant_gain(2.0), rel=0.02)
    first = sink.of(R.StepResult)[0]
    assert first.frequency_hz == 2.0 and first.level_updates == 0
    assert abs(first.level_error_fraction) <= 0.01
    assert assert_slew_rule(rig.exciter.log, prot) >= 3


def test_a_large_raise_after_a_frequency_change_is_made_from_a_lowered_drive(tmp_path):
    """2 Hz -> 5 Hz needs twice the drive (the body's resonance loads the platform): the
    frequency change is made from a lowered drive (the old steady state rings on at the new
    frequency), here, a jump beyond ``jump_ratio``, from zero (the switch rule alone, at most
    switch_fraction of the old drive, is tested at 3.5 -> 4 Hz in test_move_overshoot.py),
    then the drive rises to the new level by the slew rule."""
    opt = EngineOptions()
    prot, rig, sink, end = run_on_fake(tmp_path, PROTOCOL.replace(
        "values_hz = [5.0, 5.5, 6.0, 6.5, 7.0, 7.5, 8.0, 15.0]", "values_hz = [2.0, 5.0]"))
    assert end.status == "completed", end.reason
    first, second = sink.of(R.StepResult)
    assert second.drive_v_peak > first.drive_v_peak * (1 + opt.switch_raise)   # the premise
    at_switch = drive_at_change(rig.exciter.log, 5.0)
    assert 5.0 / 2.0 > opt.jump_ratio and at_switch == 0.0
    assert assert_slew_rule(rig.exciter.log, prot) >= 3
    assert all(abs(s.level_error_fraction) <= 0.01 for s in (first, second))


def run_with_a_surprise(tmp_path, options: EngineOptions, surprise: float = 1.015,
                        rig: FakeRig | None = None):
    """The jump protocol's first seven steps on the fake rig, whose plant needs 1.5 % more
    drive at 7.5 Hz (``surprise``) than the predictor's own form there (a local shape the
    model misses): (rig, sink, SessionEnded)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / "protocol.toml"
    path.write_text(textwrap.dedent(PROTOCOL).replace(
        "values_hz = [5.0, 5.5, 6.0, 6.5, 7.0, 7.5, 8.0, 15.0]",
        "values_hz = [5.0, 5.5, 6.0, 6.5, 7.0, 7.5]").replace(
        "[settle]\ncycles = 5\nseconds = 0.5", "[settle]\ncycles = 15\nseconds = 2.0"))
    prot = load_protocol(path)
    plan = make_plan(prot)
    rig = rig or FakeRig(t=default_t, noise=0.002)
    rig.gain = lambda f: plant_gain(f) * (surprise if abs(f - 7.5) < 1e-9 else 1.0)
    sink = ListSink()
    st = R.SessionStarted("s1", prot.name, "2026-01-01T00:00:00+00:00", "0", 1000.0, "", "", "",
                          {}, tuple(s.to_dict() for s in plan))
    eng = SweepEngine(rig, plan, [sink], protocol=prot, predict=default_t, started=st,
                      options=dataclasses.replace(options, fit_wait_wall_s=FAKE_OPTIONS.fit_wait_wall_s),
                      loading=subject_mass)
    return rig, sink, eng.run()


def test_a_small_miss_is_updated_inside_the_settle_that_follows_the_move(tmp_path):
    """A miss beyond the landing window but short of a gross one (-1.5 %): the early fit of
    the settle sees it, and its halves agree (no transient), so it is updated at once, inside
    the settle the step needs anyway, not after the whole settle; the step still measures
    within 1 %, and costs less motion than updating after the settle (early_margin so large
    that only a gross miss is updated early: the behaviour before)."""
    _rig, sink, end = run_with_a_surprise(tmp_path / "early", EngineOptions())
    _rig2, sink2, end2 = run_with_a_surprise(tmp_path / "late", EngineOptions(early_margin=10.0))
    assert end.status == end2.status == "completed", (end.reason, end2.reason)
    step = [s for s in sink.of(R.StepResult) if s.frequency_hz == 7.5][0]
    late = [s for s in sink2.of(R.StepResult) if s.frequency_hz == 7.5][0]
    assert step.level_updates == late.level_updates == 1
    assert abs(step.level_error_fraction) <= 0.01 and abs(late.level_error_fraction) <= 0.01
    said = [e.message for e in sink.of(R.Event) if e.kind == "level"]
    said2 = [e.message for e in sink2.of(R.Event) if e.kind == "level"]
    assert any("early in the settle" in m for m in said), said
    assert not any("early in the settle" in m for m in said2), said2
    # the update inside the settle saves at least half of what the settle had left after the
    # early fit (the fake has no transients: the rest is the resettle's own fit)
    settle = step.settle_s
    early_s = max(3 / 7.5, 0.15) + max(4 / 7.5, 0.2)
    assert settle == pytest.approx(2.0) and settle - early_s > 1.0
    assert late.level_control_s - step.level_control_s >= 0.5 * (settle - early_s) - 0.1
    assert end.exposure.motion_s < end2.exposure.motion_s


def test_a_prediction_as_uncertain_as_the_limit_check_allows_moves_lower_not_refused(
        tmp_path, monkeypatch):
    """A prediction of uncertainty u ~ 0.5 (the loaded platform's mode with a subject unlike the
    model): the glide's drive need x (1 + tol) / (1 + u) would be refused by the limit check
    before the move, which takes the gain's low end as g (1 - u) ("platform (feet) acceleration
    would reach 4 m/s² peak ... not moving there": a false fault, seen with in-50th-male at
    3.5 Hz). The move goes lower instead, within the limit, and the step is updated to its
    level; the session completes."""
    real = PlatformGain.predict

    def uncertain_at_7_hz(self, f):
        g, u = real(self, f)
        return (g, 0.5) if abs(f - 7.0) < 1e-9 and g is not None else (g, u)

    monkeypatch.setattr(PlatformGain, "predict", uncertain_at_7_hz)
    _rig, sink, end = run_with_a_surprise(tmp_path, EngineOptions())
    assert end.status == "completed", end.reason
    step = [s for s in sink.of(R.StepResult) if s.frequency_hz == 7.0][0]
    assert step.level_updates >= 1 and abs(step.level_error_fraction) <= 0.01
    limit = 4.0
    peak = max(np.max(np.abs(b.feet_m_s2)) for b in sink.of(R.RawBlock))
    assert peak < limit


def test_the_early_level_near_a_ringing_mode_is_fitted_with_the_ringing():
    """After a large move near the loaded platform's mode its free ringing (here 2.40 Hz,
    decaying at 1.2 /s, at first half the level) is still in the settle's early window (3 + 4
    cycles of 2.5 Hz): the plain fit over the window's last 4 cycles misses the level by more
    than the landing window, and its halves drift (so the step runner looks again); the level
    fitted with the ringing beside it is the sine's own within 0.2 %. Without ringing the
    plain fit is kept (the ringing fit explains nothing more)."""
    from types import SimpleNamespace

    from protocols.settle import Settle
    fs, f, level = 1000.0, 2.5, 2.0
    t = np.arange(int(round(7 / f * fs))) / fs
    rng = np.random.default_rng(3)
    sine = level * np.sin(2 * math.pi * f * t + 0.3)
    ring = 0.5 * level * np.exp(-1.2 * t) * np.sin(2 * math.pi * 2.40 * t + 1.1)
    feet = sine + ring + 0.005 * level * rng.standard_normal(t.size)
    settle = Settle(SimpleNamespace(fs=fs), EngineOptions(), None)
    fit_s = 4 / f
    plain = settle.fit_end(feet, f, fit_s)
    assert abs(plain / level - 1) > 0.008                         # beyond the landing window
    assert settle._drift(feet, f, fit_s) > EngineOptions().ring_drift
    assert settle._without_ringing(feet, f, plain) == pytest.approx(level, rel=2e-3)
    quiet = sine + 0.005 * level * rng.standard_normal(t.size)
    plain_q = settle.fit_end(quiet, f, fit_s)
    assert settle._without_ringing(quiet, f, plain_q) == plain_q


def test_a_jump_from_a_low_frequency_with_the_drive_on_keeps_the_platform_limit(tmp_path):
    """2 -> 20 Hz with the drive on (a plan without the standard protocol's small steps): at 2
    Hz the platform moves 18.6 mm peak at 0.3 g, and after a phase-continuous change that
    displacement rings on at the loaded platform's own mode (~2.4 Hz: ~4 m/s² peak) on top of
    the new 0.3 g: the platform limit (4 m/s² peak) was passed (6.88 m/s², a safety stop).
    A change by more than ``jump_ratio`` in frequency is made with the drive ramped to zero
    first (the old state then has nothing left to ring with), and the new frequency's drive
    ramps in from zero: the session completes, the feet stay far below the limit, and both
    steps measure within 1 %."""
    from support.engine_harness import run_in_process, tiny_protocol
    from sinks.reader import read_recording
    opt = EngineOptions()
    assert 20.0 / 2.0 > opt.jump_ratio
    out = run_in_process(tmp_path, tiny_protocol(tmp_path, freqs=(2.0, 20.0), rest_after=5),
                         speed=float("inf"))
    assert out.ended.status == "completed", out.ended.reason
    steps = out.sink.of(R.StepResult)
    assert [s.frequency_hz for s in steps] == [2.0, 20.0]
    assert all(abs(s.level_error_fraction) <= 0.01 for s in steps)
    rec = read_recording(out.path, load_raw=True)
    target = steps[0].target_m_s2_peak
    feet = np.asarray(rec.feet_m_s2, float)
    # raw samples (noise and harmonics in them): far below the limit, 4 m/s² (6.06 before)
    assert np.nanmax(np.abs(feet)) <= 0.85 * 4.0
    assert 1.1 * target < 0.85 * 4.0


def test_the_settle_after_a_small_update_keeps_its_short_settle_where_a_mode_rings():
    """After an update within SMALL_UPDATE x the tolerance one level fit follows without the
    level loop's short settle, but not where the step's early window drifted (a lightly damped
    mode still rings: in-50th-male at 2.5 Hz then landed within the window and measured +1.21
    %), and not before any early window was seen; a larger update keeps it always."""
    from types import SimpleNamespace

    from protocols.settle import SMALL_UPDATE, Settle
    opt = EngineOptions()
    settle = Settle(SimpleNamespace(fs=1000.0), opt, None)
    step = SimpleNamespace(frequency_hz=10.0, tolerance=0.02, settle_s=1.0)
    fit = max(opt.level_fit_cycles / 10.0, opt.level_fit_s)
    short = max(opt.level_settle_cycles / 10.0, opt.level_settle_s)
    small = 0.5 * SMALL_UPDATE * 0.02
    assert settle.ringing                                  # nothing seen yet: the cautious one
    assert settle.resettle_s(step, small) == pytest.approx(short + fit)
    settle.ringing = False
    assert settle.resettle_s(step, small) == pytest.approx(fit)
    assert settle.resettle_s(step, 2 * SMALL_UPDATE * 0.02) >= short + fit - 1e-12
    settle.ringing = True
    assert settle.resettle_s(step, small) == pytest.approx(short + fit)


LONG_SETTLE_PROTOCOL = PROTOCOL.replace("[settle]\ncycles = 5\nseconds = 0.5",
                                        "[settle]\ncycles = 10\nseconds = 1.0")


def test_a_glides_settle_counts_from_its_frequency_change_with_the_raise_inside_it(tmp_path):
    """The settle a glide needs (the plan's, for a sine switched on at once) counts from the
    frequency change: the raise after it is inside it, so the measurement starts the step's
    settle after the change, not after the raise's end; but never before the level loop's
    short settle and one level fit have passed after the raise's end (so the fit that decides
    the landing sees no ramp), and the level over the measurement stays within 1 %. On the
    fake rig (no transients): the command times and the drive's ramp ends as the rig ran."""
    path = tmp_path / "protocol.toml"
    assert LONG_SETTLE_PROTOCOL != PROTOCOL
    path.write_text(textwrap.dedent(LONG_SETTLE_PROTOCOL))
    prot = load_protocol(path)
    plan = make_plan(prot)
    rig = FakeRig(gain=plant_gain, t=default_t, noise=0.005)
    sent, ramp_ends = watch_fake(rig)
    sink = ListSink()
    st = R.SessionStarted("s1", prot.name, "2026-01-01T00:00:00+00:00", "0", 1000.0, "", "", "",
                          {}, tuple(s.to_dict() for s in plan))
    end = SweepEngine(rig, plan, [sink], protocol=prot, predict=default_t, started=st,
                      options=FAKE_OPTIONS, loading=subject_mass).run()
    assert end.status == "completed", end.reason
    opt, fs = EngineOptions(), 1000.0
    inside = 0
    for s in sink.of(R.StepResult)[1:]:
        if s.level_updates:
            continue
        f, start = s.frequency_hz, s.first_sample / fs
        changed = max(t for t, what, hz in sent if what == "FREQ" and hz == f and t <= start)
        raised = max(t for t in ramp_ends if t <= start)
        assert raised >= changed                      # the raise followed the change
        short = max(opt.level_settle_cycles / f, opt.level_settle_s)
        fit = max(opt.level_fit_cycles / f, opt.level_fit_s)
        least = min(s.settle_s, short + fit)
        assert start - changed >= s.settle_s - 1e-3, (f, start - changed, s.settle_s)
        assert start - raised >= least - 0.011, (f, start - raised, least)
        # and no longer than that (a block's reading more at most)
        assert start - changed <= max(s.settle_s, raised - changed + least) + 0.11
        assert abs(s.level_error_fraction) <= 0.01
        inside += start - raised < s.settle_s - 0.05
    assert inside >= 3                                # the raise was inside the settle


def test_an_updates_own_settle_counts_from_its_start_with_its_ramp_inside_it(tmp_path):
    """A gross miss early in the settle (the plant needs 25 % more drive at 7.5 Hz than
    predicted): the update's own settle (``Settle.resettle_s``, the fraction of the step's
    settle that a change of 25 % needs) counts from the update's start, its ramp inside it, as
    a glide's counts from its frequency change; never shorter than the short settle and a fit
    after the ramp's end. Command times and ramp ends on the fake rig, as it ran."""
    rig = FakeRig(t=default_t, noise=0.002)
    commands, ramp_ends = watch_fake(rig)
    _rig, sink, end = run_with_a_surprise(tmp_path, EngineOptions(), surprise=1.25, rig=rig)
    assert end.status == "completed", end.reason
    step = [s for s in sink.of(R.StepResult) if s.frequency_hz == 7.5][0]
    began = [e.rig_time_s for e in sink.of(R.Event) if e.kind == "step"
             and e.data.get("frequency_hz") == 7.5][0]
    said = [e for e in sink.of(R.Event) if e.kind == "level" and e.rig_time_s >= began]
    assert step.level_updates == 1 and "early in the settle" in said[0].message
    start, opt, f = step.first_sample / 1000.0, EngineOptions(), 7.5
    update_at = said[0].rig_time_s
    # the update's first command
    sent = min(t for t, what, _v in commands if what == "VOLT" and t >= update_at - 1e-9)
    ended = max(t for t in ramp_ends if t <= start)
    assert sent < ended < start
    short = max(opt.level_settle_cycles / f, opt.level_settle_s)
    fit = max(opt.level_fit_cycles / f, opt.level_fit_s)
    own = math.log(100 * 0.25) / math.log(100) * step.settle_s     # resettle_s of a 25 % raise
    ramp = ended - sent
    assert start - ended >= short + fit - 0.011
    assert start - sent <= max(own, ramp + short + fit) + 0.11, (start - sent, own, ramp)
    assert start - sent < ramp + own - 0.2                          # not own after the ramp
    assert abs(step.level_error_fraction) <= 0.01


def test_a_known_ringing_mode_is_fitted_beside_the_level_over_few_cycles():
    """estimate.fit_with_known_ring: with the ringing mode's frequency and decay known (the
    loop check's probe measures the loaded platform's), 3 cycles right after a move give the
    level within 0.3 %, where a plain sine fit over them is off by more than 2 %; and a
    settle near that mode waits and fits that much less (Settle.windows), the level loop's
    windows beyond RING_BAND x its frequency."""
    from types import SimpleNamespace

    from protocols.estimate import fit_amplitude, fit_with_known_ring
    from protocols.settle import RING_BAND, Settle
    fs, f, level = 1000.0, 2.5, 2.942
    ring_hz, decay = 2.37, 1.08
    rng = np.random.default_rng(3)
    t = np.arange(int(round(3 / f * fs))) / fs
    x = (level * np.sin(2 * np.pi * f * t + 0.4)
         + 0.6 * np.exp(-decay * t) * np.sin(2 * np.pi * ring_hz * t + 2.1)
         + 0.02 + rng.normal(0, 0.02, t.size))
    assert fit_with_known_ring(x, fs, f, ring_hz, decay) == pytest.approx(level, rel=0.003)
    assert abs(fit_amplitude(x, fs, f) / level - 1) > 0.02
    assert math.isnan(fit_with_known_ring(x[:10], fs, f, ring_hz, decay))
    opt = EngineOptions()
    settle = Settle(SimpleNamespace(fs=fs), opt, None)
    plain = settle.windows(f)
    assert plain == pytest.approx((opt.level_settle_cycles / f, opt.level_fit_cycles / f))
    settle.ring = (ring_hz, decay)
    assert settle.windows(f) == pytest.approx((max(opt.ring_settle_cycles / f, opt.level_settle_s),
                                               max(opt.ring_fit_cycles / f, opt.level_fit_s)))
    assert sum(settle.windows(f)) < 0.6 * sum(plain)
    far = RING_BAND * ring_hz * 1.01
    assert settle.windows(far) == pytest.approx((max(opt.level_settle_cycles / far, opt.level_settle_s),
                                                 max(opt.level_fit_cycles / far, opt.level_fit_s)))
    assert settle.fit_end(x, f, 3 / f) == pytest.approx(level, rel=0.003)
    # a lightly damped ringing at the drive's own frequency cannot be told from the level
    # over a few cycles: the level loop's windows and plain fits there
    settle.ring = (8.0, 0.5)
    assert settle.windows(8.0) == pytest.approx((max(opt.level_settle_cycles / 8.0, opt.level_settle_s),
                                                 max(opt.level_fit_cycles / 8.0, opt.level_fit_s)))
    assert settle.windows(10.0)[1] == pytest.approx(max(opt.ring_fit_cycles / 10.0, opt.level_fit_s))
