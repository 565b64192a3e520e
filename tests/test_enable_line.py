"""The drive-enable line (issue 13 item 4; docs/hardware.md, "Drive-enable line"): a modem-control
line of the exciter's serial port wired to the amplifier's inhibit input, a stop path independent
of the serial protocol. Through the real driver (daq.serial_exciter over pyserial's rfc2217://
transport, which carries RTS/DTR) against the simulated rig, whose amplifier honours the line
(sim_hardware/rfc2217_port.py), and its CAN stream read by the real acquisition."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from daq import DeviceTimeout
from daq.config import RigConfigError, load_rig_config
from daq.serial_exciter import SerialExciter
from sim_hardware import SimRig
from support.engine_harness import run_in_process, tiny_protocol
from support.sim_rigs import opened_sim_rigs

pytestmark = pytest.mark.timeout(90)
FS = 1000
REPO = Path(__file__).resolve().parents[1]
QUIET_M_S2 = 0.05             # feet amplitude of a platform at rest (noise), m/s²


def amplitude_at(x, f_hz):
    t = np.arange(x.size) / FS
    m = ~np.isnan(x)
    basis = np.column_stack([np.sin(2 * np.pi * f_hz * t), np.cos(2 * np.pi * f_hz * t),
                             np.ones_like(t)])[m]
    coef, *_ = np.linalg.lstsq(basis, x[m], rcond=None)
    return float(np.hypot(coef[0], coef[1]))


@pytest.fixture
def wired():
    """A simulated rig whose amplifier inhibit is wired to RTS, opened as a session does."""
    with opened_sim_rigs(speed=20, seed=5, enable_line="rts") as make:
        yield make


def _feet(r, n=500, f_hz=8.0) -> float:
    return amplitude_at(r.acquisition.read_block(n).feet_m_s2, f_hz)


def _line(sim) -> bool:
    return sim.truth()["modem_lines"]["rts"]


def _drive_on(r, v=0.5, f_hz=8.0):
    ex = r.exciter
    ex.set_watchdog(30.0)         # 1.5 s of wall time at --speed 20: no trip on a busy machine
    ex.set_frequency(f_hz)
    ex.set_amplitude(v)
    r.acquisition.start()
    r.acquisition.read_block(200)
    ex.output(True)
    for _ in range(3):            # ramp (2 V/s) and settle
        r.acquisition.read_block(500)
        ex.check()


def test_the_session_reaches_a_wired_rig_over_rfc2217_with_the_line_inhibited(wired):
    sim, r = wired()
    assert sim.announcement["serial_url"].startswith("rfc2217://127.0.0.1:")
    assert r.config.exciter.url == sim.announcement["serial_url"]
    assert r.config.exciter.enable_line == "rts" and r.exciter.enable_line == "rts"
    # opened, identified, limits/slew/watchdog set: the line is still not asserted
    assert _line(sim) is False and sim.truth()["drive_inhibited"] is True


def test_motion_never_starts_without_enable(wired):
    """The controller energised and ramped up by serial commands alone (OUTP ON without the
    driver's enable): the amplifier stays inhibited, the platform does not move. Through
    ExciterController.output(True) the line is asserted first, and the platform moves."""
    sim, r = wired()
    ex, acq = r.exciter, r.acquisition
    ex.set_watchdog(30.0)
    ex.set_frequency(8.0)
    ex.set_amplitude(0.5)
    acq.start()
    acq.read_block(200)
    ex.command("OUTP", True)                 # the bare serial command, bypassing output()
    for _ in range(3):
        acq.read_block(500)
        ex.check()
    assert ex.output_on() is True and ex.actual_amplitude() == pytest.approx(0.5)
    assert _feet(r) < QUIET_M_S2, "moved without the enable line"
    ex.output(True)                          # the driver's way: enable, then OUTP ON
    assert _line(sim) is True
    acq.read_block(300)
    assert _feet(r) > 20 * QUIET_M_S2


def test_the_line_stops_the_platform_when_the_serial_protocol_is_dead(wired):
    """The controller's firmware falls silent (serial_silence: no reply, no effect) with its
    watchdog off, so nothing in the serial protocol can stop the drive any more. The first
    request times out; the emergency stop's ABOR (ExciterController.abort) drops the line
    before it tries the dead protocol, and the amplifier output is zero at once."""
    sim, r = wired()
    ex, acq = r.exciter, r.acquisition
    _drive_on(r)
    ex.set_watchdog(0)                       # off: only the line can stop it now
    before = _feet(r)
    assert before > 20 * QUIET_M_S2
    sim.inject("serial_silence")
    with pytest.raises(DeviceTimeout):
        ex.check()
    assert _feet(r) > 0.9 * before           # the link's death alone stops nothing
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout):
        ex.abort()                           # ABOR, ABOR, OUTP OFF: all unanswered
    assert _line(sim) is False and sim.truth()["inhibit_onsets"] == 1
    # the controller itself still drives (it never heard ABOR): only the line stopped it
    assert sim.controller.energised and sim.controller.actual_v == pytest.approx(0.5)
    # the cut, in the feet node's samples (it came before the first ABOR was even sent)
    cut = sim.truth()["inhibit_sample"] - sim.nodes["feet"].start_sample
    assert cut >= 0
    # from the cut on the amplifier gives nothing; the platform and body ring down (their own
    # damped modes, about 0.3 s) and are then at rest, with the controller still "on"
    while acq.read_block(100).first_sample < cut + 400:
        pass
    b = acq.read_block(500)
    assert b.first_sample <= cut + 600
    assert amplitude_at(b.feet_m_s2, 8.0) < 0.05 * before, "the platform still moves"
    assert time.monotonic() - t0 < 30


def test_without_the_line_a_dead_protocol_leaves_the_platform_moving(wired):
    """The control experiment: the same rig with no line wired (enable_line none, the pty):
    the same dead protocol and the same ABOR attempts leave the platform moving."""
    sim, r = wired(enable_line="none")
    ex, acq = r.exciter, r.acquisition
    assert r.config.exciter.url == sim.announcement["serial_port"]
    _drive_on(r)
    ex.set_watchdog(0)
    sim.inject("serial_silence")
    with pytest.raises(DeviceTimeout):
        ex.abort()
    acq.read_block(500)
    assert _feet(r, 1000) > 20 * QUIET_M_S2


def test_ramp_down_keeps_the_line_until_the_controller_reports_the_output_off(wired):
    """A stop with a live protocol keeps its ramp (OUTP OFF at the slew rate, ABOR at 50 V/s):
    the line drops once OUTP? / STAT? report the output off, not before."""
    sim, r = wired()
    ex, acq = r.exciter, r.acquisition
    _drive_on(r)
    ex.output(False)                         # ramps at 2 V/s: 0.25 s for 0.5 V
    assert _line(sim) is True                # the ramp is not cut
    while ex.status().output_on:
        acq.read_block(50)
    assert _line(sim) is False
    _drive_on(r)                             # on again (a rest ends): asserted again
    assert _line(sim) is True
    ex.abort()
    assert _line(sim) is True                # ABOR acknowledged: its 50 V/s ramp runs
    while ex.output_on():
        acq.read_block(20)
    assert _line(sim) is False and sim.truth()["inhibit_onsets"] == 0   # never cut a live drive


def test_close_and_a_failed_output_on_drop_the_line(wired):
    sim, r = wired()
    _drive_on(r)
    assert _line(sim) is True
    r.close()                                # ABOR, then the port closes: the line drops
    assert _line(sim) is False
    sim2, r2 = wired()
    sim2.inject("estop")
    with pytest.raises(Exception) as ei:     # OUTP ON refused (202): the line drops again
        r2.exciter.output(True)
    assert getattr(ei.value, "code", None) == 202
    assert _line(sim2) is False


def test_a_dead_process_inhibits_the_amplifier(tmp_path):
    """kill -9 of the process that holds the line asserted: the kernel closes its connection
    (on a real port: closes the tty, HUPCL drops RTS), the line reads de-asserted, the
    amplifier is inhibited at once although the controller still drives."""
    sim = SimRig(speed=5, seed=5, enable_line="rts")
    ann = sim.start()
    try:
        holder = textwrap.dedent(f"""
            import sys, time
            from daq.serial_exciter import SerialExciter
            ex = SerialExciter({ann['serial_url']!r}, enable_line="rts")
            ex.set_watchdog(0); ex.set_frequency(8); ex.set_amplitude(0.5); ex.output(True)
            print("on", flush=True)
            time.sleep(60)
        """)
        p = subprocess.Popen([sys.executable, "-c", holder], stdout=subprocess.PIPE, text=True,
                             env=dict(os.environ, PYTHONPATH=str(REPO)))
        try:
            assert p.stdout.readline().strip() == "on"
            assert _line(sim) is True and not sim.truth()["drive_inhibited"]
            os.kill(p.pid, signal.SIGKILL)
            p.wait(10)
        finally:
            if p.poll() is None:
                p.kill()
        t0 = time.monotonic()
        while not sim.truth()["drive_inhibited"]:
            assert time.monotonic() - t0 < 5, "the line stayed asserted after the process died"
            time.sleep(0.01)
        assert sim.controller.energised     # the controller never heard a stop: the line did it
    finally:
        sim.stop()


@pytest.mark.parametrize("ending", ["completed", "fault", "ctrl_c", "exception"])
def test_every_ending_of_a_sweep_drops_the_line(tmp_path, ending):
    """The engine through the real drivers on a wired rig: the line is asserted only from the
    first "output on" (after every check), and whatever ends the sweep, it is down before the
    rig is closed."""
    seen: list[tuple[str, bool]] = []

    def hook(rec, engine, sim):
        kind = getattr(rec, "kind", type(rec).__name__)
        seen.append((kind, sim.truth()["modem_lines"]["rts"]))
        if type(rec).__name__ == "StepResult":
            if ending == "fault":
                sim.inject("serial_silence")
            elif ending == "ctrl_c":
                engine.interrupt()
            elif ending == "exception":
                raise ZeroDivisionError("a bug in a sink")

    def after(rig, sim):
        return {"line": sim.truth()["modem_lines"]["rts"],
                "inhibited": sim.truth()["drive_inhibited"]}

    kw = dict(speed=10.0, hook=hook, after_run=after, enable_line="rts")
    prot = tiny_protocol(tmp_path, freqs=(8.0, 12.0), measure_s=0.5, rest_after=5)
    if ending == "exception":
        with pytest.raises(ZeroDivisionError):
            run_in_process(tmp_path, prot, **kw)
        line_down = not seen[-1][1] if seen else None
        assert line_down, seen               # the last record (after the stop) saw it down
    else:
        out = run_in_process(tmp_path, prot, **kw)
        assert out.ended.status == ("completed" if ending == "completed" else "aborted")
        assert out.after == {"line": False, "inhibited": True}, out.after
    # the first record that sees the line up is the "output on" event: before it (session
    # start, controller set-up, checks) the amplifier was inhibited
    first_on = next(i for i, (k, on) in enumerate(seen) if on)
    assert seen[first_on][0] == "drive" and first_on > 0, seen[:first_on + 1]


EXAMPLE = (REPO / "daq" / "rig.example.toml").read_text(encoding="utf-8")


def _rig_file(tmp_path, enable: str) -> Path:
    """The shipped example rig file with its two enable_line lines replaced by ``enable``."""
    lines = [ln for ln in EXAMPLE.splitlines() if not ln.startswith("enable_")
             and not (ln.startswith(" ") and ln.strip().startswith("#"))]
    i = lines.index("[exciter]")
    p = tmp_path / "rig.toml"
    p.write_text("\n".join(lines[:i + 1] + enable.splitlines() + lines[i + 1:]) + "\n")
    return p


@pytest.mark.parametrize("extra, key, words", [
    ('enable_line = "cts"', "exciter.enable_line", "must be one of 'rts', 'dtr', 'none'"),
    ('enable_line = "rts"\nenable_polarity = "low"', "exciter.enable_polarity",
     "a closed port, a dead process or an unplugged cable"),
])
def test_rig_file_enable_line_fields_are_checked_in_one_line(tmp_path, extra, key, words):
    with pytest.raises(RigConfigError) as ei:
        load_rig_config(_rig_file(tmp_path, extra))
    msg = str(ei.value)
    assert "\n" not in msg and key in msg and words in msg, msg


def test_rig_file_enable_line_defaults_to_none_and_names_the_line(tmp_path):
    assert load_rig_config(_rig_file(tmp_path, "")).exciter.enable_line == "none"
    cfg = load_rig_config(_rig_file(tmp_path, 'enable_line = "dtr"\nenable_polarity = "high"')).exciter
    assert (cfg.enable_line, cfg.enable_polarity) == ("dtr", "high")


def test_a_pseudo_terminal_has_no_modem_lines_refused_at_open():
    """A port whose line cannot be set is refused when it opens (before anything moves), in one
    line naming the line and the port: here the simulated rig's pty (Linux ptys have no
    RTS/DTR), which is why the simulated rig serves the line over RFC 2217."""
    sim = SimRig(speed=5, enable_line="rts")
    ann = sim.start()
    try:
        with pytest.raises(DeviceTimeout) as ei:
            SerialExciter(ann["serial_port"], enable_line="rts")
        msg = str(ei.value)
        assert "\n" not in msg and "drive-enable line RTS" in msg
        assert "a pseudo-terminal has no modem lines" in msg, msg
    finally:
        sim.stop()


@pytest.mark.timeout(240)
def test_a_dead_serial_protocol_mid_sweep_stops_the_platform_sooner_by_the_line(tmp_path):
    """The engine through the real drivers: the controller's firmware falls silent right after
    step 1 (the drive on, moving to step 2). With the line the emergency stop's ABOR drops it
    first and the platform is quiet after the ring-down of its own modes; without it only the
    controller's watchdog (2 s after the last line it heard) stops it. Both times are the
    emergency stop's own measurement on the feet signal (its "abort" event)."""
    quiet = {}
    for line in ("rts", "none"):
        def hook(rec, engine, sim):
            if type(rec).__name__ == "StepResult" and "serial_silence" not in sim.active:
                sim.inject("serial_silence")

        out = run_in_process(tmp_path / line, tiny_protocol(tmp_path, freqs=(8.0, 12.0),
                                                              measure_s=0.5, rest_after=5),
                             speed=10.0, hook=hook, enable_line=line)
        assert out.ended.status == "aborted"
        (abort,) = [r for r in out.sink.records if getattr(r, "kind", "") == "abort"]
        assert abort.data["verified"] is False, abort.message       # the protocol is dead
        quiet[line] = abort.data["observed_off_s"]
        assert quiet[line] >= 0, abort.message                     # seen to stop
    print(f"the feet signal went quiet {quiet['rts']:.2f} s after the fault with the line, "
          f"{quiet['none']:.2f} s without")
    assert quiet["rts"] + 0.5 < quiet["none"], quiet
