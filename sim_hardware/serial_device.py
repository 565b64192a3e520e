"""The exciter controller's serial port: the device end of a pseudo-terminal. A client opens
``path`` (``os.ttyname`` of the slave, kept open here) with pyserial like a real port.

Lines end ``\\n``; every line is handed to ``handle(line) -> reply`` and the reply written back
with ``\\n``. Faults act here: ``serial_silence`` loses lines (no reply, no effect), ``garbled``
replaces a reply by bytes that are not protocol text (still one line).
"""
from __future__ import annotations

import os
import select
import sys
import threading
import traceback
import tty
from typing import Callable

from daq import exciter_protocol as P
from sim_hardware.stop_pipe import StopPipe


class PtySerialDevice:
    """Serves ``handle`` on a pty. ``silent()`` and ``garble()`` are polled per line."""

    def __init__(self, handle: Callable[[str], str], silent: Callable[[], bool],
                 garble: Callable[[], bool], garbage: Callable[[str], bytes]):
        self.handle = handle
        self.silent = silent
        self.garble = garble
        self.garbage = garbage
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        os.set_blocking(self.master, False)
        self._poll = select.poll()
        self._poll.register(self.master, select.POLLIN)
        self._busy = False          # a line is being read or answered
        self._stop = StopPipe()
        self._thread = threading.Thread(target=self._run, name="sim-serial", daemon=True)
        self._buf = bytearray()

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.stop_thread(self._thread)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def pending(self) -> bool:
        """True while a request is waiting to be answered (bytes from the client not yet read,
        or a line being handled): the rig holds its clock meanwhile, so that a reply always
        comes at the rig time its request arrived (docs/sim-rig.md, "Rig time and pacing")."""
        if self._busy:
            return True
        try:
            return bool(self._poll.poll(0))
        except (OSError, ValueError):
            return False

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.master, view)
            except BlockingIOError:
                select.select([], [self.master], [], 0.1)
                continue
            except OSError:
                return
            view = view[n:]

    def _run(self) -> None:
        while True:
            r, _, _ = select.select([self.master, self._stop.fd], [], [])
            if self._stop.fd in r:
                return
            self._busy = True
            try:
                self._take()
            finally:
                self._busy = False

    def _take(self) -> None:
        try:
            data = os.read(self.master, 4096)
        except BlockingIOError:
            return
        except OSError:   # no client has the slave open right now
            self._stop.wait(0.01)
            return
        self._buf += data
        while True:
            i = self._buf.find(P.LINE_END)
            if i < 0:
                if len(self._buf) > 4 * P.MAX_LINE_BYTES:   # runaway line: cut it off
                    self._buf.clear()
                return
            raw = bytes(self._buf[:i])
            del self._buf[:i + 1]
            self._line(raw)

    def _line(self, raw: bytes) -> None:
        if self.silent():
            return
        if raw.endswith(b"\r"):
            raw = raw[:-1]
        if len(raw) > P.MAX_LINE_BYTES:
            text = ""              # an over-long line is answered as a syntax error
        else:
            text = raw.decode("ascii", errors="replace")
        try:
            reply = self.handle(text)
        except Exception:  # noqa: BLE001 - a firmware bug still answers the line, and loudly
            traceback.print_exc(file=sys.stderr)
            reply = "ERR " + P.format_error(P.ErrorCode.COMMAND)
        if self.garble():
            self._write(self.garbage(reply) + P.LINE_END)
        else:
            self._write(reply.encode("ascii") + P.LINE_END)
