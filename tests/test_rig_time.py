"""The time policy (daq.timing): on the simulated rig the drivers wait on the rig's clock and the
rig never runs ahead of its consumer; on real hardware (a rig file without ``sim_clock``) a
controller that stops answering is a fault within its wall-clock timeout. Also: socketcand
framing as the daemon's, python-can's log lines kept off the console. Real transports (pty,
socketcand on 127.0.0.1), real drivers."""
from __future__ import annotations

import logging
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from daq import DeviceTimeout, RigConfig, load_rig_config, open_rig, policy_for
from daq.logs import LibraryLog
from sim_hardware import SimRig
from sim_hardware.socketcand import format_frames

pytestmark = pytest.mark.timeout(120)
REPO = Path(__file__).resolve().parents[1]


def rig_toml(tmp_path: Path, ann: dict, timeout_s: float = 0.5, sim_clock: bool = False) -> Path:
    """A rig file naming a separately started simulated rig, as a lab would write one."""
    can = ann["can"]
    lines = [f'name = "sim rig by hand"',
             *([f'sim_clock = "127.0.0.1:{ann["clock"]["port"]}"'] if sim_clock else []),
             "[exciter]", f'url = "{ann["serial_port"]}"', f"timeout_s = {timeout_s}",
             "[can]", f'interface = "{can["interface"]}"', f'channel = "{can["channel"]}"',
             f'host = "{can["host"]}"', f'port = {can["port"]}']
    for role, node in ann["nodes"].items():
        lines += [f"[nodes.{role}]", f'message = "{node["message"]}"', f'node_id = {node["node_id"]}',
                  f'sample_rate_hz = {node["sample_rate_hz"]}']
    lim = ann["limits"]
    lines += ["[limits]", *(f"{k} = {v}" for k, v in lim.items())]
    p = tmp_path / "rig.toml"
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return p


@pytest.fixture
def sim():
    made = []

    def make(**kw):
        s = SimRig(seed=1, **kw)
        made.append(s)
        return s, s.start()

    yield make
    for s in made:
        s.stop()


# ------------------------------------------------------------------ wire format and logs

def test_socketcand_records_are_the_daemons_with_nothing_between():
    ts = np.array([0.003, 9.9999996, 10.0, 123.45])
    data = bytes(range(32))
    text = format_frames(np.array([0x181, 0x182, 0x181, 0x182]), ts, data).decode("ascii")
    assert re.fullmatch(r"(< frame 18[12] \d+\.\d{6} [0-9A-F]{16} >)+", text)
    assert text.startswith("< frame 181 0.003000 0001020304050607 >< frame 182 10.000000 ")


def test_python_can_reads_the_simulated_bus_without_a_warning(sim, caplog):
    """At full speed (frames straddle python-can's 1024-byte reads constantly) its client logs no
    'Bad data' or other warning (the benign 'incomplete message' one is dropped at its logger)."""
    import can
    s, ann = sim(speed="max")
    caplog.set_level(logging.WARNING, logger="can")
    cfg = RigConfig.from_announcement(ann)
    rig = open_rig(cfg, time=policy_for(cfg.sim_clock))
    try:
        rig.acquisition.start()
        for _ in range(60):
            blk = rig.acquisition.read_block(100)
        assert blk.lost_samples == 0
    finally:
        rig.close()
    assert s.truth()["frames_sent"]["feet"] >= 2000
    assert [r.getMessage() for r in caplog.records if r.name.startswith("can")] == []
    assert isinstance(can.Message, type)


def test_library_log_lines_are_collected_once_and_not_printed(capfd):
    log = LibraryLog().install()
    try:
        lib = logging.getLogger("can.wbvlab_test")      # a python-can logger (under "can")
        for _ in range(3):
            lib.warning("Bad data: No opening < found => discarding entire buffer '%s'", "  ")
        lib.info("an info line")                                            # below WARNING
        logging.getLogger("can.interfaces.socketcand.socketcand").warning(
            "Got incomplete message => waiting for more data")             # benign: dropped
        lines = log.drain()
        assert lines == ["can.wbvlab_test: Bad data: No opening < found => discarding entire buffer '  '"]
        assert log.drain() == []
        assert list(log.repeats().values()) == [3]
    finally:
        log.uninstall()
    err = capfd.readouterr().err
    assert "Bad data" not in err and "incomplete" not in err


# ------------------------------------------------------------------ the two settings

def test_real_hardware_rig_file_controller_that_stops_answering_faults_within_its_timeout(sim, tmp_path):
    """A rig file without sim_clock is real hardware: wall-clock timeouts, as tight as configured."""
    s, ann = sim(speed=1)
    cfg = load_rig_config(rig_toml(tmp_path, ann, timeout_s=0.3))
    assert cfg.sim_clock == ""
    rig = open_rig(cfg, time=policy_for(cfg.sim_clock))
    try:
        assert not rig.time.simulated
        rig.exciter.check()
        s.inject("serial_silence")
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeout, match=r"no reply to 'STAT\?' within 0.3 s$"):
            rig.exciter.check()
        took = time.monotonic() - t0
        assert 0.3 <= took < 0.8
    finally:
        s.clear("serial_silence")
        rig.close()


def test_simulated_rig_controller_that_stops_answering_times_out_in_rig_time(sim, tmp_path):
    """A rig file naming the simulated rig's clock: the same silence is a timeout after 0.3 s of
    *rig* time (at 20x: about 15 ms of wall time), measured on the rig's clock."""
    s, ann = sim(speed=20)
    cfg = load_rig_config(rig_toml(tmp_path, ann, timeout_s=0.3, sim_clock=True))
    assert cfg.sim_clock == f"127.0.0.1:{ann['clock']['port']}"
    rig = open_rig(cfg, time=policy_for(cfg.sim_clock, 20))
    try:
        assert rig.time.simulated
        rig.exciter.check()
        s.inject("serial_silence")
        r0 = s.rig_time_s
        with pytest.raises(DeviceTimeout, match=r"within 0.3 s of rig time"):
            rig.exciter.check()
        assert s.rig_time_s - r0 >= 0.3
    finally:
        s.clear("serial_silence")
        rig.close()


def test_a_stalled_simulation_is_slow_not_a_fault(sim):
    """The whole simulation stops for 0.4 s of wall time (the 'stall' fault) while the host waits
    for a reply and for frames: at 50x that is 20 s of rig time on the wall clock, but no rig
    time passes, so neither the serial reply timeout (0.5 s) nor the stream timeout trips."""
    s, ann = sim(speed=50)
    cfg = RigConfig.from_announcement(ann)
    rig = open_rig(cfg, time=policy_for(cfg.sim_clock, 50))
    try:
        acq, ex = rig.acquisition, rig.exciter
        acq.start()
        acq.read_block(100)
        for _ in range(3):
            s.inject("stall", wall_s=0.4)
            t0 = time.monotonic()
            ex.check()                                       # answered after the stall
            for _ in range(5):
                blk = acq.read_block(100)
            assert time.monotonic() - t0 >= 0.3
            assert blk.lost_samples == 0
        assert acq.counters["feet"]["lost_frames"] == 0
    finally:
        rig.close()


def test_speed_max_runs_only_as_far_as_the_consumer_reads(sim):
    """--speed max: paced by back-pressure. The rig's clock stays within the hold (what was read
    plus the lead) while the consumer reads, and stops while it does not."""
    from daq.timing import LEAD_S
    s, ann = sim(speed="max")
    cfg = RigConfig.from_announcement(ann)
    rig = open_rig(cfg, time=policy_for(cfg.sim_clock))
    try:
        acq = rig.acquisition
        acq.start()
        t0 = time.monotonic()
        for _ in range(100):
            blk = acq.read_block(100)                        # 10 s of rig time
        wall = time.monotonic() - t0
        read_s = (blk.first_sample + 100) / 1000
        # the rig's 'now' as the engine sees it (the clock's as of the last block asked for,
        # or what has arrived, whichever is later)
        ahead = (acq.newest_sample() + 1) / 1000 - read_s
        assert 0 <= ahead <= 0.1 + LEAD_S + 0.03
        # the consumer looks away: the rig may still run up to its hold (a rig thread that
        # lagged the hold on a busy host catches up: +0.195 s seen at load ~3), never beyond,
        # and then it stops
        before = s.rig_time_s
        time.sleep(0.3)
        caught_up = s.rig_time_s
        assert caught_up - before <= 0.1 + LEAD_S + 0.03
        time.sleep(0.3)
        assert s.rig_time_s - caught_up < 0.05
        assert read_s / wall > 5                              # and it is fast when read
    finally:
        rig.close()


# ------------------------------------------------------------------ through `wbv sweep`

def test_sweep_through_a_stalling_simulation_completes(tmp_path):
    """The README's command with a simulated rig that stalls 0.3 s of wall time every 4 s of rig
    time (at 50x: 15 s of rig time each on the wall clock) completes with no library log line."""
    out = subprocess.run(
        [sys.executable, "-m", "wbvcli", "sweep", "--subject", "us-50th-male", "--protocol", "quick",
         "--speed", "50", "--yes", "--no-view", "--out", str(tmp_path),
         "--sim-fault", "stall@2:wall_s=0.3,every_s=4"],
        cwd=REPO, capture_output=True, text=True, timeout=110,
        env={**__import__("os").environ, "WBVLAB_HOME": str(tmp_path / "home")})
    assert out.returncode == 0, out.stdout[-1500:] + out.stderr[-1500:]
    assert "5/5 steps" in out.stdout
    assert out.stderr.strip() == ""
    assert "Bad data" not in out.stdout and "WARNING" not in out.stdout


def rig_on_its_clock(sim, speed="max"):
    """(the SimRig, the drivers opened on its announcement, on its clock)."""
    s, ann = sim(speed=speed)
    cfg = RigConfig.from_announcement(ann)
    return s, open_rig(cfg, time=policy_for(cfg.sim_clock))


def test_rig_now_after_a_command_is_asked_afresh(sim):
    """The rig's 'now' comes with each block's hold (one packet, read when needed), but after a
    command went to the rig it is asked afresh: the engine's catch-up after a command must see
    the rig's clock as of that command, never a value from before it."""
    s, rig = rig_on_its_clock(sim)
    try:
        acq = rig.acquisition
        acq.start()
        acq.read_block(100)
        time.sleep(0.3)                          # the rig runs on to its hold meanwhile
        rig.exciter.check()                      # a command
        feet = s.nodes["feet"]
        at_command = s.sample - feet.start_sample
        assert rig.time.now_sample() >= at_command
        blk = acq.read_block(100)                # the next block's 'now' (prefetched with its
        now = rig.time.now_sample()              # hold) is within that block's hold
        assert blk.first_sample + 100 - 1 <= acq.newest_sample()
        assert 0 <= now <= blk.first_sample + 100 + 300
    finally:
        rig.close()


def test_consumer_receives_without_a_thread_on_the_rig_clock(sim):
    """On the rig's clock (back-pressure bounds the backlog) the acquisition receives in the
    consumer's own calls; on wall time (hardware) a receive thread queues frames between them.
    Both deliver the same complete stream."""
    import threading
    from daq.timing import WallTime
    s, ann = sim(speed="max")
    cfg = RigConfig.from_announcement(ann)
    for policy in (policy_for(cfg.sim_clock), WallTime()):
        rig = open_rig(cfg, time=policy)
        try:
            readers = [t for t in threading.enumerate() if t.name == "daq-can-reader"]
            assert len(readers) == (0 if policy.consumer_paces else 1)
            acq = rig.acquisition
            acq.start()
            for _ in range(10):
                blk = acq.read_block(100)
            assert blk.lost_samples == 0 and np.all(np.isfinite(blk.feet_m_s2))
        finally:
            rig.close()
