"""The exciter controller's serial port as an RFC 2217 device server on 127.0.0.1: the same
bytes as the pseudo-terminal (:mod:`sim_hardware.serial_device`), plus the port's modem-control
lines, which a pseudo-terminal cannot carry (Linux ptys have no RTS/DTR: ``TIOCMSET`` fails).

It is what a network serial server (ser2net, a Moxa NPort, ...) is to a real port: a client
opens ``rfc2217://127.0.0.1:PORT`` with pyserial and gets the controller's serial line; its
``port.rts`` / ``port.dtr`` settings arrive as RFC 2217 ``SET-CONTROL`` commands and set the
lines of this port (:class:`ModemLines`), which the simulated rig wires to its amplifier's
inhibit input (docs/hardware.md, "Drive-enable line"). Data is bridged to the controller's
pseudo-terminal, so the firmware's handling (faults such as ``serial_silence`` included) is
exactly the pty's. One client at a time; a client that disconnects (closed port, dead process:
the kernel closes its socket) leaves both lines de-asserted, as a closed real port (HUPCL) or an
unplugged cable does. Telnet/RFC 2217 negotiation is pyserial's own server side
(:class:`serial.rfc2217.PortManager`).
"""
from __future__ import annotations

import os
import select
import socket
import threading
import tty
from typing import Callable

from serial import rfc2217
from sim_hardware.loopback import listen_on_loopback
from sim_hardware.stop_pipe import StopPipe


class ModemLines:
    """The port state :class:`serial.rfc2217.PortManager` drives: line settings are accepted
    (the bytes are a pty's, at any rate), RTS/DTR changes are reported to ``on_change(rts,
    dtr)``. CTS/DSR/RI/CD are not wired (read as off)."""

    cts = dsr = ri = cd = False

    def __init__(self, on_change: Callable[[bool, bool], None], purge: Callable[[], None]):
        self._on_change = on_change
        self._purge = purge
        self.baudrate, self.bytesize, self.parity, self.stopbits = 115200, 8, "N", 1
        self.xonxoff = self.rtscts = self.break_condition = False
        self._rts = self._dtr = False

    @property
    def rts(self) -> bool:
        return self._rts

    @rts.setter
    def rts(self, on: bool) -> None:
        self._rts = bool(on)
        self._on_change(self._rts, self._dtr)

    @property
    def dtr(self) -> bool:
        return self._dtr

    @dtr.setter
    def dtr(self, on: bool) -> None:
        self._dtr = bool(on)
        self._on_change(self._rts, self._dtr)

    def drop(self) -> None:
        """Both lines de-asserted (the client is gone)."""
        self._rts = self._dtr = False
        self._on_change(False, False)

    def reset_input_buffer(self) -> None:
        self._purge()

    def reset_output_buffer(self) -> None:
        pass


class Rfc2217Port:
    """Serves the pty ``device_path`` (the controller's port) on 127.0.0.1 with RFC 2217.
    ``on_lines(rts, dtr)`` is called on every change of the modem-control lines."""

    def __init__(self, device_path: str, on_lines: Callable[[bool, bool], None]):
        self.device_path = device_path
        self.on_lines = on_lines
        self._listen, self.port = listen_on_loopback(1)
        self.url = f"rfc2217://127.0.0.1:{self.port}"
        self._stop = StopPipe()
        self._busy = False
        self._client: socket.socket | None = None
        self._thread = threading.Thread(target=self._run, name="sim-rfc2217", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.stop_thread(self._thread)
        self._listen.close()

    def pending(self) -> bool:
        """True while bytes from the client wait to be bridged to the controller (the rig
        holds its clock meanwhile, as for the pty: docs/sim-rig.md)."""
        if self._busy:
            return True
        c = self._client
        if c is None:
            return False
        try:
            return bool(select.select([c], [], [], 0)[0])
        except (OSError, ValueError):
            return False

    def _run(self) -> None:
        while True:
            r, _, _ = select.select([self._listen, self._stop.fd], [], [])
            if self._stop.fd in r:
                return
            try:
                client, _ = self._listen.accept()
            except OSError:
                continue
            try:
                self._serve(client)
            finally:
                self._client = None
                client.close()
            if self._stop.is_set():
                return

    def _serve(self, client: socket.socket) -> None:
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        dev = os.open(self.device_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(dev)
        lock = threading.Lock()

        class _Conn:
            @staticmethod
            def write(data: bytes) -> None:
                with lock:
                    client.sendall(data)

        def purge() -> None:
            try:
                while os.read(dev, 4096):
                    pass
            except (BlockingIOError, OSError):
                pass

        lines = ModemLines(self.on_lines, purge)
        manager = rfc2217.PortManager(lines, _Conn())
        self._client = client
        try:
            while True:
                r, _, _ = select.select([client, dev, self._stop.fd], [], [])
                if self._stop.fd in r:
                    return
                if client in r:
                    self._busy = True
                    try:
                        data = client.recv(4096)
                        if not data:
                            return                    # the client is gone: lines drop below
                        payload = b"".join(manager.filter(data))
                        if payload:
                            _write_all(dev, payload)
                    finally:
                        self._busy = False
                if dev in r:
                    try:
                        data = os.read(dev, 4096)
                    except BlockingIOError:
                        continue
                    if data:
                        _Conn.write(b"".join(manager.escape(data)))
        except OSError:
            return
        finally:
            lines.drop()
            os.close(dev)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        try:
            n = os.write(fd, view)
        except BlockingIOError:
            select.select([], [fd], [], 0.1)
            continue
        view = view[n:]
