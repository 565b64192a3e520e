"""The serial backend of the exciter driver: pyserial, so ``url`` is anything
``serial.serial_for_url`` opens (``/dev/ttyUSB0``, ``COM3``, ``loop://``, a pty path,
``socket://host:port``, ``rfc2217://host:port``) at 115200 8N1. A port that fails (device
unplugged, the device process gone) becomes :class:`DeviceTimeout`, never a raw SerialException.

``enable_line`` ("rts", "dtr" or "none"): the modem-control line of this port wired to the
amplifier's inhibit input (docs/hardware.md, "Drive-enable line"), set through pyserial's
``port.rts`` / ``port.dtr``: on a local port the kernel's modem-control ioctls, over
``rfc2217://`` the protocol's SET-CONTROL (a network serial server sets its real port's line).
The line is de-asserted before the port opens and checked to be settable once it is open (a
pseudo-terminal has no modem lines: refused with one line). The kernel drops RTS and DTR when
the port is closed (HUPCL), also when the process dies.
"""
from __future__ import annotations

import time

import serial

from daq import exciter_protocol as P
from daq.config import ENABLE_LINES
from daq.errors import DeviceTimeout, ProtocolError
from daq.exciter import ExciterController, register_backend

try:
    from termios import error as _TermiosError   # tcflush on a pty whose device side is gone
except ImportError:  # pragma: no cover - not POSIX
    _TermiosError = OSError

_PORT_ERRORS = (serial.SerialException, OSError, _TermiosError)


def _open(url: str | None, name: str, timeout_s: float, write_timeout_s: float, enable_line: str):
    """The pyserial port at ``url``; the enable line de-asserted before it opens."""
    network = isinstance(url, str) and url.startswith("rfc2217://")
    try:
        port = serial.serial_for_url(url, baudrate=P.BAUDRATE, timeout=timeout_s, do_not_open=True,
                                     write_timeout=None if network else write_timeout_s)
        if enable_line != "none":
            setattr(port, enable_line, False)
        port.open()
    except (serial.SerialException, OSError, ValueError) as exc:
        raise DeviceTimeout(name, f"cannot open {url!r}: {exc}") from exc
    return _Rfc2217Line(port) if network else port


def _is_pty(url) -> bool:
    return isinstance(url, str) and url.startswith("/dev/pts/")


class _Rfc2217Line:
    """pyserial's ``rfc2217://`` port in the shape the driver uses. pyserial's RFC 2217 client
    renegotiates the whole port whenever its ``timeout`` is set, and waits for the server's
    acknowledgement of every purge, each at least 50 ms of sleeps (measured: 100-150 ms per
    request instead of 0.3 ms): here its timeout stays at a short poll, reads wait for their
    own deadline, and the input is discarded locally (a reply arriving late is dropped by the
    driver's resynchronisation all the same). The modem lines pass through."""

    POLL_S = 0.005

    def __init__(self, port):
        self.port = port
        port.timeout = self.POLL_S
        self.timeout = self.POLL_S

    def write(self, data: bytes) -> int:
        return self.port.write(data)

    def read_until(self, expected: bytes = b"\n", size: int | None = None) -> bytes:
        deadline = time.monotonic() + (self.timeout or 0.0)
        line = bytearray()
        while True:
            c = self.port.read(1)
            if c:
                line += c
                if line.endswith(expected) or (size is not None and len(line) >= size):
                    return bytes(line)
            elif time.monotonic() >= deadline:
                return bytes(line)

    def reset_input_buffer(self) -> None:
        while self.port.in_waiting:
            self.port.read(self.port.in_waiting)

    def close(self) -> None:
        self.port.close()

    rts = property(lambda self: self.port.rts, lambda self, on: setattr(self.port, "rts", on))
    dtr = property(lambda self: self.port.dtr, lambda self, on: setattr(self.port, "dtr", on))


@register_backend("serial")
class SerialExciter(ExciterController):
    """Over pyserial: ``url`` is anything ``serial.serial_for_url`` opens (115200 8N1).

    ``connection`` replaces the pyserial port with an object of the same shape (write,
    read_until, reset_input_buffer, close, timeout), e.g. :class:`daq.testing.ScriptedConnection`.
    """

    def __init__(self, url: str | None = None, *, timeout_s: float = 0.5, write_timeout_s: float = 1.0,
                 name: str = "exciter", connection=None, time=None, enable_line: str = "none"):
        super().__init__(name=name, timeout_s=timeout_s, time=time)
        if enable_line not in ENABLE_LINES:
            raise ValueError(f"enable_line must be one of {', '.join(ENABLE_LINES)} (got {enable_line!r})")
        self.enable_line = enable_line
        if connection is None:
            connection = _open(url, name, timeout_s, write_timeout_s, enable_line)
        self.url = url
        self._port = connection
        self._partial = b""         # the start of a reply line not yet complete
        if enable_line != "none":
            try:
                self._set_enable(False)        # settable at all? (and inhibited from the start)
            except DeviceTimeout:
                self._close()
                raise

    def _set_enable(self, on: bool) -> None:
        try:
            setattr(self._port, self.enable_line, bool(on))
        except (*_PORT_ERRORS, AttributeError) as exc:
            why = getattr(exc, "strerror", None) or exc
            raise DeviceTimeout(self.name, f"cannot set the drive-enable line "
                                           f"{self.enable_line.upper()} of {self.url!r}: {why}"
                                           f"{' (a pseudo-terminal has no modem lines)' if _is_pty(self.url) else ''}"
                                ) from exc

    def _send_line(self, line: str) -> None:
        try:
            self._port.write(line.encode("ascii") + P.LINE_END)
        except _PORT_ERRORS as exc:
            raise DeviceTimeout(self.name, f"write of {line!r} failed (device gone?): {exc}") from exc

    def _recv_line(self, timeout_s: float) -> str | None:
        try:
            if self._port.timeout != timeout_s:
                self._port.timeout = timeout_s
            raw = self._partial + self._port.read_until(P.LINE_END, P.MAX_LINE_BYTES + 2 - len(self._partial))
        except _PORT_ERRORS as exc:
            raise DeviceTimeout(self.name, f"read failed (device gone?): {exc}") from exc
        self._partial = b""
        if not raw.endswith(P.LINE_END):
            if len(raw) >= P.MAX_LINE_BYTES + 2:
                self._discard_input()
                raise ProtocolError(self.name, f"reply longer than {P.MAX_LINE_BYTES} bytes: {raw[:40]!r}...")
            self._partial = raw
            return None
        try:
            return raw[:-1].decode("ascii").rstrip("\r")
        except UnicodeDecodeError:
            raise ProtocolError(self.name, f"reply is not ASCII: {raw!r}") from None

    def _discard_input(self) -> None:
        self._partial = b""
        try:
            self._port.reset_input_buffer()
        except _PORT_ERRORS as exc:
            raise DeviceTimeout(self.name, f"connection lost: {exc}") from exc

    def _close(self) -> None:
        try:
            self._port.close()
        except _PORT_ERRORS:
            pass
