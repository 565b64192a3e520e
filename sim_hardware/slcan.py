"""The device side of an slcan (LAWICEL ASCII) USB-CAN adapter on a pseudo-terminal, so a client
can use python-can's shipped ``slcan`` interface: ``can.Bus(interface="slcan",
channel=<pty>, bitrate=1000000, sleep_after_open=0)``.

What python-can's client sends (``can/interfaces/slcan.py``): ``C\\r`` (close), ``S8\\r`` (1 Mbit/s)
and an empty ``\\r`` (no data bitrate) when a bitrate is given, ``O\\r`` (open) or ``L\\r`` (listen
only); frames ``tIIIL<hex>\\r``; ``V\\r`` / ``N\\r`` for version and serial number; ``C\\r`` again
on shutdown. The adapter answers commands with ``\\r`` (``\\a`` for a command it refuses),
transmitted frames with ``z\\r``, and forwards bus frames as ``tIIIL<hex>\\r`` while open.

python-can's slcan client reads one byte per call: ≈ 6 k frames/s here, about 4-5× real time
for two 1 kHz nodes (docs/sim-rig.md); output the client does not take is queued up to
``max_pending_bytes`` and dropped beyond (counted), as an adapter's buffer overflows.
"""
from __future__ import annotations

import os
import select
import sys
import threading
import traceback
import tty
from typing import Callable

import numpy as np

from sim_hardware.socketcand import hex_bytes, hex_digits

_BITRATE_CMDS = {f"S{i}" for i in range(10)}


def format_slcan(can_ids, payloads: bytes, dlc: int = 8) -> bytes:
    """``tIIIL<hex>\\r`` records of standard frames (vectorised)."""
    n = len(payloads) // dlc
    ids = np.broadcast_to(np.asarray(can_ids, dtype=np.int64), (n,))
    out = np.empty((n, 1 + 3 + 1 + 2 * dlc + 1), dtype=np.uint8)
    out[:, 0] = ord("t")
    out[:, 1:4] = hex_digits(ids, 3)
    out[:, 4] = ord("0") + dlc
    out[:, 5:5 + 2 * dlc] = hex_bytes(np.frombuffer(payloads, dtype=np.uint8).reshape(n, dlc))
    out[:, -1] = ord("\r")
    return out.tobytes()


class SlcanDevice:
    """An slcan adapter on a pty; ``on_frame(can_id, data)`` receives frames the host sends."""

    def __init__(self, on_frame: Callable[[int, bytes], None], max_pending_bytes: int = 1 << 20):
        self.on_frame = on_frame
        self.max_pending = max_pending_bytes
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        os.set_blocking(self.master, False)
        self.is_open = False
        self.dropped_bytes = 0
        self._out = bytearray()
        self._in = bytearray()
        self._lock = threading.Lock()
        self._wake_r, self._wake_w = os.pipe()
        self._running = False
        self._thread = threading.Thread(target=self._run, name="sim-slcan", daemon=True)

    def bus_kwargs(self) -> dict:
        return {"interface": "slcan", "channel": self.path, "bitrate": 1000000,
                "sleep_after_open": 0}

    def start(self) -> None:
        self._running = True
        self._thread.start()

    def stop(self) -> None:
        self._running = False
        os.write(self._wake_w, b"x")
        if self._thread.is_alive():
            self._thread.join(2.0)
        for fd in (self.master, self.slave, self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass

    # -- output -------------------------------------------------------------------------------
    def send_frames(self, can_ids, timestamps_s, payloads: bytes, dlc: int = 8) -> None:
        """Forward bus frames to the host while the channel is open (timestamps unused)."""
        if self.is_open and len(payloads):
            self._queue(format_slcan(can_ids, payloads, dlc), count_drop=True)

    def _queue(self, data: bytes, count_drop: bool = False) -> None:
        with self._lock:
            if count_drop and len(self._out) + len(data) > self.max_pending:
                self.dropped_bytes += len(data)
                return
            self._out += data
            self._flush()

    def _flush(self) -> None:
        while self._out:
            try:
                n = os.write(self.master, self._out)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._out.clear()
                return
            del self._out[:n]

    # -- the thread ---------------------------------------------------------------------------
    def _run(self) -> None:
        while self._running:
            with self._lock:
                want_write = bool(self._out)
            r, w, _ = select.select([self.master, self._wake_r], [self.master] if want_write else [],
                                    [], 0.05)
            if self._wake_r in r:
                os.read(self._wake_r, 64)
            if w:
                with self._lock:
                    self._flush()
            if self.master in r:
                try:
                    data = os.read(self.master, 4096)
                except (BlockingIOError, OSError):
                    continue
                self._in += data
                while True:
                    i = self._in.find(b"\r")
                    if i < 0:
                        if len(self._in) > 256:
                            self._in.clear()
                        break
                    line = bytes(self._in[:i]).decode("ascii", errors="replace")
                    del self._in[:i + 1]
                    try:
                        self._command(line)
                    except Exception:  # noqa: BLE001 - a bad line must not kill the adapter
                        traceback.print_exc(file=sys.stderr)
                        self._queue(b"\a")

    def _command(self, line: str) -> None:
        if line in ("O", "L"):
            self.is_open = True
            self._queue(b"\r")
        elif line == "C":
            self.is_open = False
            self._queue(b"\r")
        elif line in _BITRATE_CMDS or line == "":
            self._queue(b"\r")
        elif line == "V":
            self._queue(b"V1013\r")
        elif line == "N":
            self._queue(b"NSIM0\r")
        elif line[:1] == "t" and len(line) >= 5 and self.is_open:
            can_id, dlc = int(line[1:4], 16), int(line[4])
            data = bytes.fromhex(line[5:5 + 2 * dlc])
            if len(data) != dlc:
                raise ValueError(f"bad frame {line!r}")
            self._queue(b"z\r")
            self.on_frame(can_id, data)
        else:
            self._queue(b"\a")
