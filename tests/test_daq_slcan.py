"""Acquisition over python-can's `slcan` interface through a real pseudo-terminal: a small
slcan (Lawicel ASCII) device on the far side answers NODE_CMD and streams both nodes, as a
USB-CAN adapter would. Proves the driverless transport docs/hardware.md describes."""
import os
import select
import threading
import time
import tty

import numpy as np
import pytest

from daq import Acquisition, NodeConfig
from daq import frames as F

pytestmark = pytest.mark.timeout(60)


class SlcanNodes:
    """Feet + head nodes behind an slcan adapter on a pty; on START streams ``n_frames`` each."""

    def __init__(self, n_frames):
        self.db = F.load_dbc()
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.n_frames = n_frames
        self.stream_bytes = self._encode_stream()
        self.host_lines: list[bytes] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _frame(self, fid, data):
        return b"t%03X%d%s\r" % (fid, len(data), bytes(data).hex().upper().encode())

    def _status(self, state):
        out = b""
        for name in ("FEET_STATUS", "HEAD_STATUS"):
            m = self.db.get_message_by_name(name)
            out += self._frame(m.frame_id, m.encode({"state": state, "error": 0, "sample_rate_hz": 1000}))
        return out

    def _encode_stream(self):
        feet, head = (self.db.get_message_by_name(n) for n in ("FEET_ACCEL", "HEAD_ACCEL"))
        out = []
        for j in range(self.n_frames):
            for msg, amp in ((feet, 3.0), (head, 1.0)):
                k = 3 * j + np.arange(3)
                a = amp * np.sin(0.01 * k) + 0.002 * (k % 7)
                out.append(self._frame(msg.frame_id, msg.encode({"seq": j % 4096, "clipping": 0, "sensor_fault": 0,
                                                                 "reserved": 0, "a0": a[0], "a1": a[1], "a2": a[2]})))
        return b"".join(out)

    def _stream(self):
        data = self.stream_bytes
        for i in range(0, len(data), 4096):
            os.write(self.master, data[i:i + 4096])

    def _run(self):
        cmd = self.db.get_message_by_name("NODE_CMD")
        buf = b""
        while not self.stop.is_set():
            r, _, _ = select.select([self.master], [], [], 0.02)
            if not r:
                continue
            try:
                buf += os.read(self.master, 1024)
            except OSError:
                return
            while b"\r" in buf:
                line, buf = buf.split(b"\r", 1)
                self.host_lines.append(line)
                if line[:1] == b"t" and int(line[1:4], 16) == cmd.frame_id:
                    c = cmd.decode(bytes.fromhex(line[5:].decode()), decode_choices=False)["command"]
                    os.write(self.master, self._status(F.STATE_STREAMING if c == F.CMD_START else F.STATE_IDLE))
                    if c == F.CMD_START:
                        self._stream()

    def close(self):
        self.stop.set()
        self.thread.join(2)
        os.close(self.master)
        os.close(self.slave)


def test_acquisition_over_slcan_on_a_pty():
    n_frames = 2000                                    # 6 s of rig time at 1 kHz
    dev = SlcanNodes(n_frames)
    nodes = {"feet": NodeConfig("FEET_ACCEL", 1), "head": NodeConfig("HEAD_ACCEL", 2)}
    acq = Acquisition({"interface": "slcan", "channel": dev.path, "bitrate": 1000000, "sleep_after_open": 0},
                      None, nodes, 1000)
    try:
        t0 = time.perf_counter()
        acq.start()
        blocks = [acq.read_block(1000, timeout_s=2) for _ in range(5)]
        wall = time.perf_counter() - t0
        first_frame = next(i for i, ln in enumerate(dev.host_lines) if ln[:1] == b"t")
        assert {b"S8", b"O"} <= set(dev.host_lines[:first_frame])   # 1 Mbit/s, open, before any frame
        assert [b.first_sample for b in blocks] == [0, 1000, 2000, 3000, 4000]
        assert sum(b.lost_samples for b in blocks) == 0
        feet = np.concatenate([b.feet_m_s2 for b in blocks])
        k = np.arange(feet.size)
        np.testing.assert_allclose(feet, np.round((3 * np.sin(0.01 * k) + 0.002 * (k % 7)) * 1000) / 1000, atol=1e-9)
        print(f"slcan over a pty: 5 s of rig time in {wall:.2f} s ({5 / wall:.1f}x real time)")
    finally:
        acq.close()
        dev.close()
