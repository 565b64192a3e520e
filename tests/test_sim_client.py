"""An independent client of the simulated rig for the sim tests: only pyserial, python-can,
cantools and docs/hardware.md (no daq driver). Units: Hz, V peak, m/s², s.
"""
from __future__ import annotations

import logging
import time

import can
import cantools
import numpy as np
import serial

logging.getLogger("can.interfaces.socketcand").setLevel(logging.ERROR)


class Exciter:
    """Line-at-a-time SCPI client: every line gets exactly one reply line."""

    def __init__(self, port: str, timeout_s: float = 2.0):
        self.ser = serial.Serial(port, 115200, timeout=timeout_s)

    def ask(self, line: str) -> str:
        self.ser.reset_input_buffer()
        self.ser.write(line.encode("ascii") + b"\n")
        reply = self.ser.readline()
        if not reply.endswith(b"\n"):
            raise TimeoutError(f"no reply to {line!r} (got {reply!r})")
        return reply[:-1].decode("ascii")

    def ok(self, line: str) -> None:
        r = self.ask(line)
        if r != "OK":
            raise AssertionError(f"{line!r} -> {r!r}")

    def close(self) -> None:
        self.ser.close()


class Nodes:
    """Reads FEET_ACCEL / HEAD_ACCEL through python-can + cantools; sample index from seq."""

    def __init__(self, ann: dict):
        self.db = cantools.database.load_file(ann["dbc"])
        self.bus = can.Bus(**ann["can"])
        self.ids = {n: self.db.get_message_by_name(v["message"]).frame_id
                    for n, v in ann["nodes"].items()}
        self.by_id = {i: n for n, i in self.ids.items()}
        self.cmd = self.db.get_message_by_name("NODE_CMD")

    def send_cmd(self, node: int, command: int, rate: int = 0) -> None:
        data = self.cmd.encode({"node": node, "command": command, "sample_rate_hz": rate})
        self.bus.send(can.Message(arbitration_id=self.cmd.frame_id, data=data, is_extended_id=False))

    def drain(self) -> None:
        while self.bus.recv(0.0) is not None:
            pass

    def start(self) -> None:
        self.drain()
        self.send_cmd(255, 1)

    def stop(self, timeout_s: float = 5.0) -> None:
        """STOP both nodes and read until both answered with STATUS idle (older frames dropped)."""
        self.send_cmd(255, 2)
        status = {self.db.get_message_by_name(m).frame_id for m in ("FEET_STATUS", "HEAD_STATUS")}
        seen = set()
        deadline = time.monotonic() + timeout_s
        while seen != status and time.monotonic() < deadline:
            msg = self.bus.recv(0.2)
            if msg is not None and msg.arbitration_id in status:
                if self.db.decode_message(msg.arbitration_id, msg.data, decode_choices=False)["state"] == 0:
                    seen.add(msg.arbitration_id)

    def read(self, n_samples: int, timeout_s: float = 10.0, keep_msgs: bool = False):
        """Collect until both nodes have n_samples samples (from their sample 0 on).

        Returns {node: {"a": m/s² per sample (NaN where frames lost), "got"/"clip"/"fault"/"t":
        per frame (received, clipping bit, sensor_fault bit, timestamp s), "frames": count}}.
        ``timeout_s`` is wall time; a node that stops leaves its tail NaN.
        """
        nf = -(-n_samples // 3)
        out = {n: {"a": np.full(nf * 3, np.nan), "got": np.zeros(nf, bool), "clip": np.zeros(nf, bool),
                   "fault": np.zeros(nf, bool), "t": np.full(nf, np.nan), "last": -1, "frames": 0,
                   "wrap": 0, "prev": -1}
               for n in self.ids}
        others = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(o["last"] >= nf - 1 for o in out.values()):
                break
            msg = self.bus.recv(0.5)
            if msg is None:
                continue
            node = self.by_id.get(msg.arbitration_id)
            if node is None:
                others.append(msg)
                continue
            d = self.db.decode_message(msg.arbitration_id, msg.data)
            o = out[node]
            seq = int(d["seq"])
            if o["prev"] >= 0 and seq < o["prev"]:
                o["wrap"] += 4096
            o["prev"] = seq
            j = o["wrap"] + seq
            o["frames"] += 1
            if j >= nf:
                o["last"] = max(o["last"], j)
                continue
            o["a"][3 * j:3 * j + 3] = [d["a0"], d["a1"], d["a2"]]
            o["got"][j] = True
            o["t"][j] = msg.timestamp          # socketcand timestamp: rig time of a0
            o["clip"][j] = bool(d["clipping"])
            o["fault"][j] = bool(d["sensor_fault"])
            o["last"] = max(o["last"], j)
        for o in out.values():
            o["a"] = o["a"][:n_samples]
        out["_others"] = others
        return out

    def close(self) -> None:
        self.bus.shutdown()


def sine_fit(x: np.ndarray, freq_hz: float, fs_hz: float) -> complex:
    """Three-parameter least-squares sine fit (IEEE 1057) → complex amplitude (peak, phase of
    cos reference), over the samples given (use whole cycles)."""
    t = np.arange(x.size) / fs_hz
    w = 2 * np.pi * freq_hz
    X = np.stack([np.cos(w * t), np.sin(w * t), np.ones_like(t)], axis=1)
    a, b, _ = np.linalg.lstsq(X, x, rcond=None)[0]
    return complex(a, -b)


# -- tests of the client's own pieces and of the sim's pure parts (no transport) ---------------
import subprocess  # noqa: E402
import sys  # noqa: E402

import pytest  # noqa: E402


def test_sine_fit_recovers_a_known_phasor_over_whole_cycles():
    fs, f = 1000.0, 7.0
    t = np.arange(2000) / fs
    x = 1.7 * np.cos(2 * np.pi * f * t + 0.4) + 0.3 + 0.01 * np.sin(2 * np.pi * 0.2 * t)
    z = sine_fit(x, f, fs)
    assert abs(abs(z) - 1.7) < 2e-3
    assert abs(np.angle(z) - 0.4) < 2e-3


def test_fault_spec_parsing_and_refusals():
    from sim_hardware import FAULTS, FaultSpecError, parse_fault

    s = parse_fault("can_loss@12.5:rate=0.02,node=head")
    assert (s.name, s.at_s, s.params) == ("can_loss", 12.5, {"rate": 0.02, "node": "head"})
    assert parse_fault("estop").at_s == 0.0
    assert parse_fault("clipping:node=head").params == {"node": "head", "range_m_s2": 1.0}
    assert set(FAULTS) >= {"serial_silence", "garbled", "can_loss", "node_stop", "stuck",
                           "clipping", "estop", "overtravel"}
    for bad, word in (("nope", "unknown fault"), ("estop@x", "seconds"), ("can_loss:rate=2", "rate"),
                      ("stuck:node=knee", "node"), ("estop:foo=1", "unknown parameter"),
                      ("can_loss:rate", "PARAM=VALUE"), ("estop@-1", ">= 0")):
        with pytest.raises(FaultSpecError) as ei:
            parse_fault(bad)
        assert word in str(ei.value) and "\n" not in str(ei.value)


@pytest.mark.timeout(60)
def test_cli_bad_input_is_one_line_exit_2_and_no_announcement():
    cases = (["--fault", "bogus@3"], ["--subject", "/nonexistent/subject.toml"], ["--speed", "-1"],
             ["--fault", "can_loss:rate=7"])
    procs = [subprocess.Popen([sys.executable, "-m", "wbvcli", "sim-rig", *a], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for a in cases]
    for args, p in zip(cases, procs):
        out, err = p.communicate(timeout=50)
        assert p.returncode == 2, (args, err)
        assert out == ""
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("wbv: error: "), err
