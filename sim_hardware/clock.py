"""The simulated rig's clock service on 127.0.0.1: a host reads the rig's clock (``NOW?``) and
tells the rig how far it has consumed the nodes' data (``HOLD``), so that on the simulated rig
the drivers measure their waits in rig time and the rig never runs ahead of its consumer (the
wire format is :mod:`daq.timing`'s; the driver side is :class:`daq.timing.SimulatedRigTime`).

Each client's last ``HOLD`` counts until it sends another or disconnects; the rig obeys the
lowest hold of its clients (:meth:`ClockService.hold`).
"""
from __future__ import annotations

import select
import socket
import threading
from typing import Callable

from daq import timing as T
from sim_hardware.loopback import listen_on_loopback


class ClockService:
    """``now()`` -> (rig_sample, stream_sample, sample_rate_hz); ``on_change()`` is called when
    the effective hold changes (to wake the rig's clock)."""

    def __init__(self, now: Callable[[], tuple[int, int, float]], on_change: Callable[[], None]):
        self.now = now
        self.on_change = on_change
        self._listen, self.port = listen_on_loopback(8)
        self._holds: dict[socket.socket, int] = {}
        self._bufs: dict[socket.socket, bytes] = {}
        self._wake_r, self._wake_w = socket.socketpair()
        self._running = False
        self._thread = threading.Thread(target=self._run, name="sim-clock", daemon=True)

    def address(self) -> dict:
        return {"host": "127.0.0.1", "port": self.port}

    def hold(self) -> int | None:
        """The lowest rig sample a client holds the rig at, or None."""
        holds = list(self._holds.values())
        return min(holds) if holds else None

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
        for s in list(self._bufs):
            s.close()
        self._bufs.clear()
        self._holds.clear()
        for s in (self._listen, self._wake_r, self._wake_w):
            s.close()

    def _run(self) -> None:
        while self._running:
            try:
                r, _, _ = select.select([self._listen, self._wake_r, *self._bufs], [], [], 0.5)
            except (OSError, ValueError):
                if not self._running:
                    return
                continue
            for s in r:
                if s is self._wake_r:
                    continue
                if s is self._listen:
                    try:
                        c, _ = self._listen.accept()
                    except OSError:
                        continue
                    c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    self._bufs[c] = b""
                    continue
                self._read(s)

    def _drop(self, s: socket.socket) -> None:
        self._bufs.pop(s, None)
        had = self._holds.pop(s, None) is not None
        s.close()
        if had:
            self.on_change()

    def _read(self, s: socket.socket) -> None:
        try:
            data = s.recv(4096)
        except OSError:
            data = b""
        if not data:
            self._drop(s)
            return
        buf = self._bufs[s] + data
        *lines, self._bufs[s] = buf.split(b"\n")
        changed = False
        for raw in lines:
            try:
                kind, n = T.parse_request(raw.decode("ascii", "replace"))
            except ValueError:
                continue                      # not ours: ignored, as a device ignores noise
            if kind == T.HOLD:
                changed = changed or self._holds.get(s, -1) != n
                if n < 0:
                    self._holds.pop(s, None)
                else:
                    self._holds[s] = n
            else:
                try:
                    s.sendall((T.format_now(*self.now()) + "\n").encode("ascii"))
                except OSError:
                    self._drop(s)
                    return
        if changed:
            self.on_change()
