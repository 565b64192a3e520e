"""The exciter-controller driver: a small abstract base in python-can's shape (the base does the
command set on top of line primitives; transports are backends registered by name). The serial
backend (pyserial URL: a device path, ``loop://``, a pty path) is :mod:`daq.serial_exciter`.

Every request line gets exactly one reply line (see :mod:`daq.exciter_protocol`): ``OK``, a value,
or ``ERR <code>,"<text>"`` (-> :class:`DeviceError`). No reply within the timeout ->
:class:`DeviceTimeout`, and whatever arrives late is discarded: the input buffer is reset after a
timeout and before every request, so a late reply is never taken as the answer to the next one.
A reply that does not parse -> :class:`ProtocolError`. Units: Hz, V peak, V/s, s.

Reply timeouts are measured by the controller's :class:`daq.timing.TimePolicy` (``time``): wall
time on real hardware (the default), rig time on the simulated rig (see :mod:`daq.timing`).

The drive-enable line (docs/hardware.md, "Drive-enable line"): where the transport has one (a
modem-control line of the serial port wired to the amplifier's inhibit input,
:meth:`ExciterController._set_enable`), it is a second stop path independent of the serial
protocol. It is asserted only in :meth:`ExciterController.output` ``(True)``, just before
``OUTP ON`` (the engine calls it once every limit has been checked), and dropped on every ending
path: at once in :meth:`abort` when the serial link is in doubt (a request timed out or failed)
or when ``ABOR`` is not acknowledged; once the controller reports its output off (``OUTP?``,
``STAT?``: the ramp-down is done); when ``OUTP ON`` fails; and in :meth:`close`. While the
controller answers, a stop therefore keeps its ramp (``ABOR``: 50 V/s); when it does not, the
line cuts the drive at once.
"""
from __future__ import annotations

import abc
import importlib
import math
import threading
from dataclasses import dataclass
from typing import Callable


from daq import exciter_protocol as P
from daq.errors import DaqError, DeviceError, DeviceFault, DeviceTimeout, ProtocolError
from daq.timing import TimePolicy, WallTime

#: backends by name: a class, or "module:Class" imported on first use (python-can's way)
BACKENDS: dict[str, "type[ExciterController] | str"] = {"serial": "daq.serial_exciter:SerialExciter"}
RESYNC_TIMEOUTS = 4   # resynchronising after a timeout may take this many reply timeouts


def register_backend(name: str) -> Callable[[type], type]:
    """Class decorator: make a controller class openable as ``open_exciter(..., backend=name)``."""

    def deco(cls: type) -> type:
        BACKENDS[name] = cls
        return cls

    return deco


def open_exciter(url: str, backend: str = "serial", **kwargs) -> "ExciterController":
    """Open the exciter controller at ``url`` through the backend named ``backend``."""
    try:
        cls = BACKENDS[backend]
    except KeyError:
        raise ValueError(f"unknown exciter backend {backend!r} (known: {', '.join(sorted(BACKENDS))})") from None
    if isinstance(cls, str):
        module, _, name = cls.partition(":")
        cls = BACKENDS[backend] = getattr(importlib.import_module(module), name)
    return cls(url, **kwargs)


@dataclass(frozen=True)
class ExciterStatus:
    """The controller's ``STAT?`` bits, decoded. ``raw`` is the integer as replied."""

    output_on: bool
    ramping: bool
    estop: bool        # E-stop button pressed now
    overtravel: bool   # over-travel trip latched
    watchdog: bool     # watchdog trip latched
    saturated: bool    # amplifier at its drive limit now (a warning, not a trip)
    tripped: bool      # any latched trip; output refused until *CLS
    raw: int = 0

    @classmethod
    def from_bits(cls, bits: int) -> "ExciterStatus":
        s = P.Status(bits)
        return cls(bool(s & P.Status.OUTPUT_ON), bool(s & P.Status.RAMPING), bool(s & P.Status.ESTOP),
                   bool(s & P.Status.OVERTRAVEL), bool(s & P.Status.WATCHDOG),
                   bool(s & P.Status.SATURATED), bool(s & P.Status.TRIPPED), int(bits))

    def fault(self) -> str | None:
        """One-line cause when the status shows a trip (E-stop, over-travel, watchdog), else None."""
        causes = [name for flag, name in ((self.estop, "E-stop pressed"), (self.overtravel, "over-travel trip"),
                                          (self.watchdog, "watchdog trip")) if flag]
        if not causes and self.tripped:
            causes = ["output tripped"]
        return ", ".join(causes) + " (send *CLS after clearing the cause)" if causes else None


class ExciterController(abc.ABC):
    """The command set of the exciter controller over any line transport.

    Subclasses implement :meth:`_send_line`, :meth:`_recv_line`, :meth:`_discard_input` and
    :meth:`_close`. Calls are serialised by a lock, so :meth:`abort` may come from another thread.
    """

    def __init__(self, *, name: str = "exciter", timeout_s: float = 0.5, time: TimePolicy | None = None):
        if not (timeout_s > 0):
            raise ValueError(f"timeout_s must be > 0 (got {timeout_s})")
        self.name = name
        self.timeout_s = float(timeout_s)
        self.time = time or WallTime()
        self._lock = threading.RLock()
        self._closed = False
        self._desynced = False      # a request timed out: replies may be out of step
        self._identity = ""         # the *IDN? reply, once identify() has seen it
        self.enable_asserted = False   # the drive-enable line (if the transport has one)

    # --- transport primitives -------------------------------------------------------------
    @abc.abstractmethod
    def _send_line(self, line: str) -> None:
        """Send one request line (the backend adds the line end). Raise DaqError on failure."""

    @abc.abstractmethod
    def _recv_line(self, timeout_s: float) -> str | None:
        """One reply line without its line end, or None when none is complete within timeout_s
        (wall time; a partial line is kept for the next call)."""

    @abc.abstractmethod
    def _discard_input(self) -> None:
        """Throw away anything received and not yet read."""

    def _close(self) -> None:
        """Release the transport."""

    #: the drive-enable line's name ("rts", "dtr"), or "none" where the transport has none
    enable_line = "none"

    def _set_enable(self, on: bool) -> None:
        """Set the drive-enable line (True: the amplifier may drive). Raise DaqError when the
        line cannot be set. Transports without a line (``enable_line == "none"``) do nothing."""

    # --- the drive-enable line ---------------------------------------------------------------
    def _enable(self) -> None:
        """Assert the drive-enable line (the drive is about to start); raises if it cannot."""
        if self.enable_line != "none":
            self._set_enable(True)
            self.enable_asserted = True

    def drop_enable(self) -> None:
        """De-assert the drive-enable line: the amplifier is inhibited at once, whatever the
        controller does. Never raises (it is called on ending paths); idempotent."""
        if self.enable_line == "none":
            return
        try:
            self._set_enable(False)
        except Exception:  # noqa: BLE001 - a stop path: the port may be the fault
            pass
        self.enable_asserted = False

    def _output_seen(self, on: bool) -> None:
        """The controller reported its output state: once it is off (ramp-down done), the
        enable line drops too."""
        if not on and self.enable_asserted:
            self.drop_enable()

    # --- requests -------------------------------------------------------------------------
    def request(self, line: str, *, resync: bool = True) -> str:
        """Send one line, return its one reply line (``ERR`` replies raise DeviceError).

        After a timeout the line is out of step (a late reply may still come), so the next
        request first resynchronises (``resync``): it sends ``*IDN?`` and discards reply lines
        until the identity comes back; everything the device sent before it is stale.
        """
        with self._lock:
            if self._closed:
                raise DeviceTimeout(self.name, f"connection closed, cannot send {line!r}")
            if self._desynced and resync:
                self._resync()
            self._discard_input()
            self._desynced = True  # until a complete reply line has been read
            self.time.commanded()
            self._send_line(line)
            reply = self.time.wait(self.timeout_s, self._recv_line, what=f"the reply to {line!r}")
            if reply is None:
                self._discard_input()
                raise DeviceTimeout(self.name, f"no reply to {line!r} within {self.timeout_s:g} s"
                                               f"{' of rig time' if self.time.simulated else ''}")
            self._desynced = False
        if reply.startswith(P.ERR_PREFIX):
            try:
                code, text = P.parse_error(reply[len(P.ERR_PREFIX):])
            except ValueError:
                raise ProtocolError(self.name, f"malformed error reply {reply!r} to {line!r}") from None
            raise DeviceError(self.name, code, text, line)
        return reply

    def _resync(self) -> None:
        """Send ``*IDN?`` and drop reply lines until the identity comes back (within
        RESYNC_TIMEOUTS x timeout_s: a device that answered late may still be busy)."""
        self._discard_input()
        self.time.commanded()
        self._send_line("*IDN?")
        seen = [0]

        def identity_line(slice_s: float):
            reply = self._recv_line(slice_s)
            if reply is None:
                return None
            if reply == self._identity if self._identity else (reply.count(",") >= 3 and
                                                                not reply.startswith(P.ERR_PREFIX)):
                return True
            seen[0] += 1
            return False if seen[0] >= P.ERROR_QUEUE_DEPTH else None

        found = self.time.wait(RESYNC_TIMEOUTS * self.timeout_s, identity_line, what="the reply to '*IDN?'")
        if found is None:
            raise DeviceTimeout(self.name, f"no reply to '*IDN?' within {RESYNC_TIMEOUTS * self.timeout_s:g} s "
                                           "(resynchronising after a timeout)")
        if not found:
            raise ProtocolError(self.name, "could not resynchronise after a timeout: no identity reply")
        self._desynced = False

    def command(self, header: str, arg: float | bool | None = None) -> None:
        """A setting command; its reply must be ``OK``."""
        line = P.format_command(header, arg)
        reply = self.request(line)
        if reply != P.OK:
            raise ProtocolError(self.name, f"expected OK in reply to {line!r}, got {reply!r}")

    def query(self, header: str) -> str:
        return self.request(P.format_command(header))

    def _query_parsed(self, header: str, parse: Callable[[str], object], what: str):
        reply = self.query(header)
        try:
            return parse(reply)
        except ValueError:
            raise ProtocolError(self.name, f"expected {what} in reply to {header!r}, got {reply!r}") from None

    def _number(self, header: str) -> float:
        return self._query_parsed(header, P.parse_number, "a number")

    # --- the command set ------------------------------------------------------------------
    def identify(self) -> str:
        """``*IDN?``: maker,model,serial,firmware."""
        reply = self.query("*IDN?")
        if not reply or reply == P.OK:
            raise ProtocolError(self.name, f"expected an identity in reply to '*IDN?', got {reply!r}")
        self._identity = reply
        return reply

    def reset(self) -> None:
        """``*RST``: output off, drive 0 V, defaults (latched trips are kept)."""
        self.command("*RST")

    def clear(self) -> None:
        """``*CLS``: clear the error queue and latched trips."""
        self.command("*CLS")

    def set_frequency(self, hz: float) -> None:
        self.command("FREQ", _in_range("frequency Hz", hz, P.FREQ_MIN_HZ, P.FREQ_MAX_HZ))

    def frequency(self) -> float:
        """The sine frequency, Hz."""
        return self._number("FREQ?")

    def set_amplitude(self, v_peak: float) -> None:
        """Target drive amplitude, V peak; the controller ramps to it at the slew rate."""
        self.command("VOLT", _in_range("amplitude V peak", v_peak, 0.0, P.VOLT_MAX_V_PEAK))

    def amplitude(self) -> float:
        """The target drive amplitude, V peak."""
        return self._number("VOLT?")

    def actual_amplitude(self) -> float:
        """The actual (ramped) drive amplitude, V peak."""
        return self._number("VOLT:ACT?")

    def set_slew(self, v_per_s: float) -> None:
        self.command("VOLT:SLEW", _in_range("slew V/s", v_per_s, P.SLEW_MIN_V_PER_S, P.SLEW_MAX_V_PER_S))

    def slew(self) -> float:
        """The amplitude slew rate, V/s."""
        return self._number("VOLT:SLEW?")

    def set_limit(self, v_peak: float) -> None:
        """Drive ceiling, V peak (the controller refuses VOLT above it)."""
        self.command("VOLT:LIM", _in_range("limit V peak", v_peak, 0.0, P.VOLT_MAX_V_PEAK))

    def limit(self) -> float:
        return self._number("VOLT:LIM?")

    def set_watchdog(self, s: float) -> None:
        """Watchdog time, s (0 disables): no command for that long trips the output off."""
        if s != 0:
            _in_range("watchdog s", s, P.WDOG_MIN_S, P.WDOG_MAX_S)
        self.command("SYST:WDOG", float(s))

    def watchdog(self) -> float:
        return self._number("SYST:WDOG?")

    def output(self, on: bool) -> None:
        """``OUTP ON`` (ramp to target) / ``OUTP OFF`` (ramp to 0, then off). ``OUTP ON``
        asserts the drive-enable line first (raising, before anything moves, if it cannot);
        if ``OUTP ON`` fails, the line drops again. ``OUTP OFF`` leaves the line for the
        ramp-down: it drops once the controller reports the output off."""
        if not on:
            self.command("OUTP", False)
            return
        self._enable()
        try:
            self.command("OUTP", True)
        except BaseException:
            self.drop_enable()
            raise

    def output_on(self) -> bool:
        on = self._query_parsed("OUTP?", P.parse_onoff, "0 or 1")
        self._output_seen(bool(on))
        return on

    def status(self) -> ExciterStatus:
        """``STAT?`` decoded (does not raise on trips; see :meth:`check`)."""
        bits = self._query_parsed("STAT?", P.parse_status, "a status integer")
        st = ExciterStatus.from_bits(int(bits))
        self._output_seen(st.output_on)
        return st

    def check(self) -> ExciterStatus:
        """``STAT?``; raises DeviceFault when it shows E-stop, over-travel or a watchdog trip."""
        st = self.status()
        cause = st.fault()
        if cause:
            raise DeviceFault(self.name, st, cause)
        return st

    def errors(self) -> list[tuple[int, str]]:
        """Drain the error queue (``SYST:ERR?`` until ``0,"No error"``), oldest first."""
        out: list[tuple[int, str]] = []
        for _ in range(P.ERROR_QUEUE_DEPTH + 1):
            entry = self._query_parsed("SYST:ERR?", P.parse_error, 'an error entry <code>,"<text>"')
            if entry[0] == 0:
                return out
            out.append(entry)
        raise ProtocolError(self.name, f"error queue not empty after {P.ERROR_QUEUE_DEPTH + 1} reads")

    def abort(self) -> None:
        """``ABOR``: ramp to 0 at the abort slew and output off, at once. The drive-enable line
        drops first when the serial link is in doubt, else as soon as an attempt fails.

        Tries hard: on a failed attempt the input is discarded and ``ABOR`` is sent again; if
        that fails too, ``OUTP OFF`` is tried as a last resort. Unless an ``ABOR`` was
        acknowledged, raises the first failure (a DaqError) after trying everything.
        """
        first: DaqError | None = None
        if self._desynced:               # the serial link is in doubt: cut the drive now
            self.drop_enable()
        with self._lock:
            for attempt in ("ABOR", "ABOR", "OUTP OFF"):
                try:
                    reply = self.request(attempt, resync=False)
                    if reply != P.OK:
                        raise ProtocolError(self.name, f"expected OK in reply to {attempt!r}, got {reply!r}")
                    if attempt == "ABOR":
                        return
                except DaqError as exc:
                    first = first or exc
                    self.drop_enable()   # not acknowledged: the line stops the drive
                    try:
                        self._discard_input()
                    except DaqError:
                        pass
        raise DeviceTimeout(self.name, f"ABOR not acknowledged after 2 tries and OUTP OFF: {first}") from first

    def close(self) -> None:
        """Release the connection (idempotent); the drive-enable line drops first. Does not
        send anything to the controller: call abort() first."""
        with self._lock:
            if not self._closed:
                self._closed = True
                self.drop_enable()
                self._close()

    def __enter__(self) -> "ExciterController":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _in_range(what: str, value: float, lo: float, hi: float) -> float:
    value = float(value)
    if not math.isfinite(value) or not (lo <= value <= hi):
        raise ValueError(f"{what} must be within {lo:g}..{hi:g} (got {value})")
    return value
