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
        """``OUTP ON`` (ramp to target) / ``OUTP OFF`` (ramp to 0, then off)."""
        self.command("OUTP", bool(on))

    def output_on(self) -> bool:
        return self._query_parsed("OUTP?", P.parse_onoff, "0 or 1")

    def status(self) -> ExciterStatus:
        """``STAT?`` decoded (does not raise on trips; see :meth:`check`)."""
        bits = self._query_parsed("STAT?", P.parse_status, "a status integer")
        return ExciterStatus.from_bits(int(bits))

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
        """``ABOR``: ramp to 0 at the abort slew and output off, at once.

        Tries hard: on a failed attempt the input is discarded and ``ABOR`` is sent again; if
        that fails too, ``OUTP OFF`` is tried as a last resort. Unless an ``ABOR`` was
        acknowledged, raises the first failure (a DaqError) after trying everything.
        """
        first: DaqError | None = None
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
                    try:
                        self._discard_input()
                    except DaqError:
                        pass
        raise DeviceTimeout(self.name, f"ABOR not acknowledged after 2 tries and OUTP OFF: {first}") from first

    def close(self) -> None:
        """Release the connection (idempotent). Does not change the output: call abort() first."""
        with self._lock:
            if not self._closed:
                self._closed = True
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
