"""The device side of a socketcand daemon on 127.0.0.1, so any process reaches the simulated CAN
bus with python-can's shipped ``socketcand`` interface (``can.Bus(interface="socketcand",
channel="can0", host="127.0.0.1", port=N)``).

Protocol (as socketcand speaks it and python-can's client expects it): on connect the server
sends ``< hi >``; the client sends ``< open can0 >`` → ``< ok >``, ``< rawmode >`` → ``< ok >``;
then the server sends every bus frame as ``< frame ID SECONDS.MICROS DATAHEX >`` and the client
transmits with ``< send ID DLC B0 B1 ... >`` (hex). Frames carry the rig time of their first
sample as timestamp.

Frames are written exactly as the socketcand daemon writes them: ``< frame 181 12.345678
0102030405060708 >`` (id: 3 hex digits for a standard frame; the data bytes as contiguous hex),
one record after the other with nothing between them, so python-can's client (which discards
any bytes before a ``<`` as "Bad data") never sees a byte it does not expect. A record may be
split across the client's 1024-byte reads; the client keeps the tail for the next read (and
logs "Got incomplete message", which wbvlab does not pass on: nothing is lost). Output to a
client that does not keep up is queued up to ``max_pending_bytes`` and beyond that dropped
(counted), as a CAN controller's full receive FIFO drops frames.
"""
from __future__ import annotations

import select
import socket
import sys
import threading
import time
import traceback
from typing import Callable

import numpy as np
from sim_hardware.loopback import listen_on_loopback

GRACE_AFTER_RAWMODE_S = 0.2   # python-can's handshake reads "< ok >" with one recv(256): no
                              # frames until then, or until the client sends its first message


_HEX = np.frombuffer(b"0123456789ABCDEF", dtype=np.uint8)
_POW10 = 10 ** np.arange(18, dtype=np.int64)


def _digits(values: np.ndarray, width: int) -> np.ndarray:
    """(n, width) ASCII decimal digits of non-negative integers, zero-padded."""
    p = _POW10[width - 1::-1] if width > 0 else _POW10[:0]
    return ((values[:, None] // p[None, :]) % 10 + 48).astype(np.uint8)


def hex_digits(values: np.ndarray, width: int) -> np.ndarray:
    """(n, width) upper-case ASCII hex digits of non-negative integers, zero-padded."""
    shifts = 4 * np.arange(width - 1, -1, -1)
    return _HEX[(np.asarray(values, dtype=np.int64)[:, None] >> shifts[None, :]) & 15]


def hex_bytes(data: np.ndarray) -> np.ndarray:
    """(n, 2·dlc) ASCII hex of (n, dlc) uint8 payloads."""
    out = np.empty((data.shape[0], 2 * data.shape[1]), dtype=np.uint8)
    out[:, 0::2] = _HEX[data >> 4]
    out[:, 1::2] = _HEX[data & 15]
    return out


def format_frames(can_id, timestamps_s: np.ndarray, payloads: bytes, dlc: int = 8) -> bytes:
    """socketcand ``< frame ID SECONDS.MICROS DATAHEX >`` records for consecutive ``dlc``-byte
    payloads (``can_id`` one id or one per frame), back to back with nothing between them, as
    the socketcand daemon writes them (built with numpy, no loop per frame)."""
    us = np.rint(np.atleast_1d(np.asarray(timestamps_s, dtype=float)) * 1e6).astype(np.int64)
    n = us.size
    ids = np.broadcast_to(np.asarray(can_id, dtype=np.int64), (n,))
    hexd = hex_bytes(np.frombuffer(payloads, dtype=np.uint8).reshape(n, dlc))
    idd = hex_digits(ids, 3)
    secs, micros = us // 1_000_000, us % 1_000_000
    width = np.maximum(1, np.floor(np.log10(np.maximum(secs, 1))).astype(np.int64) + 1)
    head = np.frombuffer(b"< frame ", dtype=np.uint8)
    tail = np.frombuffer(b" >", dtype=np.uint8)
    pieces = []
    for w in np.unique(width).tolist():          # one group per number of second digits
        rows = np.nonzero(width == w)[0]
        blk = np.empty((rows.size, len(head) + 4 + w + 1 + 6 + 1 + 2 * dlc + 2), dtype=np.uint8)
        p = len(head)
        blk[:, :p] = head
        blk[:, p:p + 3] = idd[rows]
        blk[:, p + 3] = ord(" ")
        p += 4
        blk[:, p:p + w] = _digits(secs[rows], w)
        p += w
        blk[:, p] = ord(".")
        blk[:, p + 1:p + 7] = _digits(micros[rows], 6)
        blk[:, p + 7] = ord(" ")
        p += 8
        blk[:, p:p + 2 * dlc] = hexd[rows]
        blk[:, p + 2 * dlc:] = tail
        pieces.append((rows, blk))
    if len(pieces) == 1:
        return pieces[0][1].tobytes()
    out: list[bytes] = [b""] * n                 # rare: a batch across 9 -> 10 s, 99 -> 100 s ...
    for rows, blk in pieces:
        for r, rec in zip(rows.tolist(), blk):
            out[r] = rec.tobytes()
    return b"".join(out)


class _Client:
    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.inbuf = ""
        self.out = bytearray()
        self.raw = False
        self.opened = False
        self.ready_at = 0.0
        self.dropped_bytes = 0


class SocketcandServer:
    """A one-bus socketcand server. ``on_frame(can_id, data)`` receives frames clients send."""

    def __init__(self, on_frame: Callable[[int, bytes], None], channel: str = "can0",
                 max_pending_bytes: int = 1 << 20):
        self.channel = channel
        self.on_frame = on_frame
        self.max_pending = max_pending_bytes
        self._listen, self.port = listen_on_loopback(8)
        self._listen.setblocking(False)
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._wake_r, self._wake_w = socket.socketpair()
        self._running = False
        self._thread = threading.Thread(target=self._run, name="sim-socketcand", daemon=True)
        self.dropped_bytes = 0

    def send_frames(self, can_ids, timestamps_s: np.ndarray, payloads: bytes, dlc: int = 8) -> None:
        """Put frames on the bus (in the order given; timestamps = rig time, s)."""
        if len(payloads):
            self.broadcast(format_frames(can_ids, timestamps_s, payloads, dlc))

    def bus_kwargs(self) -> dict:
        return {"interface": "socketcand", "channel": self.channel, "host": "127.0.0.1",
                "port": self.port}

    def start(self) -> None:
        self._running = True
        self._thread.start()

    def stop(self) -> None:
        self._running = False
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        if self._thread.is_alive():
            self._thread.join(2.0)
        with self._lock:
            for c in self._clients:
                c.sock.close()
            self._clients.clear()
        self._listen.close()
        self._wake_r.close()
        self._wake_w.close()

    # -- output -------------------------------------------------------------------------------
    def broadcast(self, records: bytes) -> None:
        """Queue bus frames (formatted records) to every client in raw mode and try to send."""
        if not records:
            return
        now = time.monotonic()
        with self._lock:
            for c in self._clients:
                if not c.raw:
                    continue
                if len(c.out) + len(records) > self.max_pending:
                    c.dropped_bytes += len(records)
                    self.dropped_bytes += len(records)
                    continue
                c.out += records
                if now >= c.ready_at:
                    self._flush(c)

    def _flush(self, c: _Client) -> None:
        try:
            n = c.sock.send(c.out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            c.out.clear()
            return
        del c.out[:n]

    # -- the thread ---------------------------------------------------------------------------
    def _run(self) -> None:
        while self._running:
            with self._lock:
                socks = [c.sock for c in self._clients]
                wsocks = [c.sock for c in self._clients if c.out and time.monotonic() >= c.ready_at]
            try:
                r, w, _ = select.select([self._listen, self._wake_r] + socks, wsocks, [], 0.05)
            except (OSError, ValueError):
                if not self._running:
                    return
                continue
            if self._wake_r in r:
                try:
                    self._wake_r.recv(64)
                except OSError:
                    pass
            if self._listen in r:
                self._accept()
            with self._lock:
                by_sock = {c.sock: c for c in self._clients}
                for s in w:
                    c = by_sock.get(s)
                    if c is not None:
                        self._flush(c)
                for c in list(self._clients):
                    if c.out and c.raw and time.monotonic() >= c.ready_at and c.sock not in w:
                        self._flush(c)
            for s in r:
                c = by_sock.get(s)
                if c is not None:
                    self._read(c)

    def _accept(self) -> None:
        try:
            sock, _ = self._listen.accept()
        except (BlockingIOError, OSError):
            return
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.sendall(b"< hi >")
        sock.setblocking(False)
        with self._lock:
            self._clients.append(_Client(sock))

    def _drop(self, c: _Client) -> None:
        with self._lock:
            if c in self._clients:
                self._clients.remove(c)
        c.sock.close()

    def _read(self, c: _Client) -> None:
        try:
            data = c.sock.recv(4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop(c)
            return
        c.inbuf += data.decode("ascii", errors="replace")
        while True:
            start = c.inbuf.find("<")
            end = c.inbuf.find(">", start + 1)
            if start < 0 or end < 0:
                if start < 0:
                    c.inbuf = ""
                break
            msg = c.inbuf[start + 1:end].split()
            c.inbuf = c.inbuf[end + 1:]
            try:
                self._handle(c, msg)
            except Exception:  # noqa: BLE001 - one bad message must not kill the bus
                traceback.print_exc(file=sys.stderr)
                self._reply(c, "< error internal >")

    def _reply(self, c: _Client, text: str) -> None:
        with self._lock:
            try:
                c.sock.send(text.encode("ascii"))
            except OSError:
                pass

    def _handle(self, c: _Client, words: list[str]) -> None:
        if not words:
            return
        cmd = words[0]
        if c.raw and c.ready_at:      # the client speaks again: it has read "< ok >" alone
            with self._lock:
                c.ready_at = 0.0
        if cmd == "open":
            if len(words) == 2 and words[1] == self.channel:
                c.opened = True
                self._reply(c, "< ok >")
            else:
                self._reply(c, "< error could not open bus >")
        elif cmd == "rawmode" and c.opened:
            self._reply(c, "< ok >")
            with self._lock:
                c.ready_at = time.monotonic() + GRACE_AFTER_RAWMODE_S
                c.raw = True
            return
        elif cmd == "echo":
            self._reply(c, "< echo >")
        elif cmd == "send" and c.raw and len(words) >= 3:
            try:
                can_id = int(words[1], 16)
                dlc = int(words[2], 16)
                data = bytes(int(b, 16) for b in words[3:3 + dlc])
            except ValueError:
                self._reply(c, "< error bad frame >")
                return
            if len(data) == dlc:
                self.on_frame(can_id, data)
        else:
            self._reply(c, "< error unknown command >")
