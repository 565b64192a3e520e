"""The time policy of the rig's drivers: which clock measures their waits and timeouts.

One object, two settings, chosen where the rig is composed (``daq.open_rig(config, time=...)``;
``policy_for(config)`` picks it from the rig configuration):

* :class:`WallTime` (real hardware, the default): every wait and timeout is wall-clock time,
  exactly as configured (``exciter.timeout_s`` per reply, 1 s for a node's STATUS answer, the
  read timeout of a block). A silent real controller is a fault within that time.
* :class:`SimulatedRigTime` (the simulated rig): every wait is measured on the **rig's clock**,
  read from the simulated rig's clock service (announced as ``clock``; a rig file names it as
  ``sim_clock``). A simulation that falls behind the speed asked (a busy host, a stalled
  process) runs slower and says so (:meth:`SimulatedRigTime.achieved`), never a false fault.
  It also paces the simulated rig by back-pressure: the rig never runs beyond the ``HOLD``
  the host last gave it. With each block the consumer holds the rig at what it asked for plus
  ``LEAD_S`` (in one packet with a ``NOW?`` whose reply :meth:`SimulatedRigTime.now_sample`
  reads next, unless a command went to the rig since: :meth:`TimePolicy.commanded`), so the rig never runs ahead of what the host has seen (this is what makes
  ``--speed max`` possible: the rig runs as fast as its data is consumed); a host that does
  not look (busy, stalled) holds the rig's clock with it.

How a wait works on the simulated rig: the awaited thing is tried in short wall-clock slices;
every ``CHECK_WALL_S`` without it the policy reads the rig's clock and lets the rig run another
``GRANT_S`` of rig time (never more than ``timeout_s + LEAD_S`` beyond where the wait began), so
rig time passes during a wait only while the host keeps watching; the wait fails when
``timeout_s`` of rig time passed since its first check (a timeout is at least ``timeout_s`` of
rig time). The simulated rig holds its clock while a serial line is being answered, so a healthy
reply always comes at zero rig time; a controller that drops lines (``serial_silence``) is a
timeout after ``timeout_s`` of rig time. If the rig's clock does not advance at all for
``STALL_WALL_S`` of wall time while waiting, the simulation is stuck or gone:
:class:`daq.errors.RigClockStalled`.

The clock service's wire format (ASCII lines over TCP on 127.0.0.1, defined here once; the
simulated rig serves it): ``NOW?`` -> ``NOW <rig_sample> <stream_sample> <sample_rate_hz>``
(``rig_sample``: samples since the rig started; ``stream_sample``: the node sample index the
nodes produce next, -1 when they are not streaming); ``HOLD <rig_sample>`` (no reply): produce
no sample at or beyond that rig sample until the next ``HOLD``; ``HOLD -1`` and a client that
disconnects release its hold (the rig then runs at its speed: the host stopped consuming, e.g.
after a lost stream, and must not freeze the rig's ramp-down). Units: s, samples.
"""
from __future__ import annotations

import abc
import select
import socket
import threading
import time
from dataclasses import dataclass
from typing import Callable, TypeVar

from daq.errors import DaqError, RigClockStalled

T = TypeVar("T")

LEAD_S = 0.3            # the simulated rig may run this far (rig time) beyond what was asked for
CHECK_WALL_S = 0.01     # a wait reads the rig's clock this often (wall time) ...
GRANT_S = 0.05          # ... and lets the rig run this much further (rig time)
SLICE_WALL_S = 0.002    # a wait tries the awaited thing in slices this short (wall time)
STALL_WALL_S = 20.0     # the rig's clock frozen this long (wall time) while waiting: stuck
CONNECT_TIMEOUT_S = 5.0

QUERY_NOW = "NOW?"
REPLY_NOW = "NOW"
HOLD = "HOLD"


def format_now(rig_sample: int, stream_sample: int, sample_rate_hz: float) -> str:
    """The clock service's reply to ``NOW?`` (without line end)."""
    return f"{REPLY_NOW} {int(rig_sample)} {int(stream_sample)} {sample_rate_hz:g}"


def parse_now(line: str) -> tuple[int, int, float]:
    """(rig_sample, stream_sample, sample_rate_hz) of a ``NOW`` reply; ValueError otherwise."""
    words = line.split()
    if len(words) != 4 or words[0] != REPLY_NOW:
        raise ValueError(f"not a NOW reply: {line!r}")
    return int(words[1]), int(words[2]), float(words[3])


def format_hold(rig_sample: int) -> str:
    return f"{HOLD} {int(rig_sample)}"


def parse_request(line: str) -> tuple[str, int | None]:
    """("NOW?", None) or ("HOLD", n); ValueError for anything else."""
    words = line.split()
    if words == [QUERY_NOW]:
        return QUERY_NOW, None
    if len(words) == 2 and words[0] == HOLD:
        return HOLD, int(words[1])
    raise ValueError(f"not a clock request: {line!r}")


def parse_address(text: str) -> tuple[str, int]:
    """``"127.0.0.1:40125"`` -> ("127.0.0.1", 40125); ValueError otherwise (loopback only)."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"must be HOST:PORT (got {text!r})")
    if host not in ("127.0.0.1", "localhost"):
        raise ValueError(f"the simulated rig's clock must be on 127.0.0.1 (got {host!r})")
    return "127.0.0.1", int(port)


class TimePolicy(abc.ABC):
    """How the drivers wait. ``simulated`` says which setting it is."""

    simulated: bool = False
    name: str = ""
    #: the rig produces only what the consumer allows (back-pressure), so its backlog is bounded
    #: and the consumer may receive the stream in its own calls (no receive thread)
    consumer_paces: bool = False

    @abc.abstractmethod
    def wait(self, timeout_s: float, attempt: Callable[[float], T | None],
             progressed: Callable[[], bool] | None = None, what: str = "") -> T | None:
        """Call ``attempt(slice_wall_s)`` (which may block up to that long) until it returns
        something other than None, or until ``timeout_s`` of this policy's time passed without
        ``progressed()`` saying that something arrived; then None. ``what`` names the wait."""

    def stream_started(self) -> None:
        """The nodes were (re)started: their sample 0 is now (the simulated rig is asked where
        that is on its clock)."""

    def consumed(self, stream_sample: int, ahead: int = 0) -> None:
        """The consumer has read the nodes' samples before ``stream_sample`` and is about to ask
        for ``ahead`` more (back-pressure on the simulated rig; nothing on hardware)."""

    def commanded(self) -> None:
        """A command is about to go to the rig (a serial request, a node command): whatever is
        known of the rig's 'now' is from before it (the next :meth:`now_sample` asks afresh)."""

    def release(self) -> None:
        """The consumer stops reading (stream stopped or lost): the rig runs at its own pace."""

    def now_sample(self) -> int | None:
        """The node sample index the rig produces next (its 'now'), if the rig can say; None
        on hardware (there the newest sample received is the best estimate). On the simulated
        rig: exact as of the last block asked for (``consumed``), or of this call after a
        command (``commanded``); so it may be below what has arrived since (take the later)."""
        return None

    def achieved(self) -> str | None:
        """One line on how fast the rig ran, if it is a simulation that fell behind; else None."""
        return None

    def close(self) -> None:
        pass


class WallTime(TimePolicy):
    """Real hardware: waits and timeouts on the wall clock, as configured."""

    simulated = False
    name = "wall"

    def wait(self, timeout_s, attempt, progressed=None, what=""):
        deadline = time.monotonic() + timeout_s
        while True:
            r = attempt(max(deadline - time.monotonic(), 0.0))
            if r is not None:
                return r
            if progressed is not None and progressed():
                deadline = time.monotonic() + timeout_s
            elif time.monotonic() >= deadline:
                return None


@dataclass(frozen=True)
class RigNow:
    rig_sample: int
    stream_sample: int
    sample_rate_hz: float


class SimulatedRigTime(TimePolicy):
    """The simulated rig: waits on its clock, read from its clock service at ``address``
    (``(host, port)`` or ``"host:port"``); ``speed`` is what was asked (None = as fast as
    possible), for :meth:`achieved`."""

    simulated = True
    name = "simulated rig"
    consumer_paces = True

    def __init__(self, address, speed: float | None = None):
        host, port = parse_address(address) if isinstance(address, str) else (address[0], int(address[1]))
        try:
            self._sock = socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S)
        except OSError as exc:
            raise DaqError(f"simulated rig clock {host}:{port}: cannot connect: {exc}") from exc
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock.settimeout(STALL_WALL_S)
        self._lock = threading.Lock()
        self._buf = b""
        self._unread = 0              # NOW? requests sent whose replies have not been read
        self._prefetched = False      # the unread NOW? was sent with the consumer's last hold
        self._held = -1               # the hold sent last (rig sample)
        self._offset = 0              # rig sample of the nodes' sample 0 (their last START)
        self._closed = False
        self.speed = speed
        first = self._query()
        self.sample_rate_hz = first.sample_rate_hz
        self._lead = max(1, int(round(LEAD_S * self.sample_rate_hz)))
        self._grant = max(1, int(round(GRANT_S * self.sample_rate_hz)))
        self._t0 = (time.monotonic(), first.rig_sample)
        self._hold(first.rig_sample + self._lead)     # from now on the rig runs as the host looks

    # --- the clock service -------------------------------------------------------------------
    def _send(self, line: str) -> None:
        try:
            self._sock.sendall(line.encode("ascii") + b"\n")
        except OSError as exc:
            raise RigClockStalled(f"simulated rig clock: connection lost ({exc}): the simulation is gone") from exc

    def _query(self, ask: bool = True) -> RigNow:
        """The rig's 'now': the reply to a ``NOW?`` sent now (``ask``), or to the one sent last
        (a prefetch: see :meth:`consumed`); replies to earlier requests are read and dropped."""
        with self._lock:
            if self._closed:
                raise RigClockStalled("simulated rig clock: closed")
            if ask:
                self._send(QUERY_NOW)
                self._unread += 1
            self._prefetched = False
            line = b""
            while self._unread > 0:
                while b"\n" not in self._buf:
                    self._receive(block=True)
                line, _, self._buf = self._buf.partition(b"\n")
                self._unread -= 1
        try:
            return RigNow(*parse_now(line.decode("ascii", "replace")))
        except ValueError as exc:
            raise RigClockStalled(f"simulated rig clock: {exc}") from None

    def _receive(self, block: bool) -> None:
        """Append what the clock service sent to the buffer (``block``: wait for something)."""
        try:
            if not block and not select.select([self._sock], [], [], 0)[0]:
                return
            chunk = self._sock.recv(4096)
        except socket.timeout:
            raise RigClockStalled(f"simulated rig clock: no answer for {STALL_WALL_S:g} s of "
                                  "wall time: the simulation is stuck") from None
        except OSError as exc:
            raise RigClockStalled(f"simulated rig clock: connection lost ({exc})") from exc
        if not chunk:
            raise RigClockStalled("simulated rig clock: connection closed: the simulation is gone")
        self._buf += chunk

    def _drop_answered(self) -> None:
        """Drop the replies to earlier NOW? that have arrived (never waits); keeps the last
        unread one pending."""
        if self._unread <= 1:
            return
        self._receive(block=False)
        while self._unread > 1 and b"\n" in self._buf:
            self._buf = self._buf.partition(b"\n")[2]
            self._unread -= 1

    def _hold(self, rig_sample: int, prefetch: bool = False) -> None:
        """Send ``HOLD rig_sample`` (if it changed); ``prefetch``: a ``NOW?`` in the same packet
        (one wake-up of the rig's clock service; the reply is read when it is needed)."""
        with self._lock:
            if self._closed:
                return
            lines = [format_hold(rig_sample)] if rig_sample != self._held else []
            if prefetch:
                lines.append(QUERY_NOW)
            if lines:
                self._send("\n".join(lines))
            if prefetch:
                self._unread += 1
                self._prefetched = True
                self._drop_answered()
        self._held = rig_sample

    # --- the policy --------------------------------------------------------------------------
    def stream_started(self) -> None:
        now = self._query()
        if now.stream_sample >= 0:
            self._offset = now.rig_sample - now.stream_sample

    def consumed(self, stream_sample: int, ahead: int = 0) -> None:
        # the hold (a lead beyond what is asked for) and a NOW? in one packet, once per block:
        # the reply is read by the next now_sample() (the rig's 'now' as of this call, exact
        # and never ahead of the rig), unless a command went to the rig in between
        target = self._offset + int(stream_sample) + int(ahead) + self._lead
        if self._held < 0 or target > self._held or self._held - target > 2 * self._lead:
            self._hold(target, prefetch=True)
        else:
            self._hold(self._held, prefetch=True)

    def commanded(self) -> None:
        self._prefetched = False

    def release(self) -> None:
        self._hold(-1)

    def now_sample(self) -> int | None:
        s = self._query(ask=not self._prefetched).stream_sample
        return s if s >= 0 else None

    def wait(self, timeout_s, attempt, progressed=None, what=""):
        fs = self.sample_rate_hz
        next_check = time.monotonic() + CHECK_WALL_S
        start = None                       # rig sample at the first check
        last_rig, last_change = None, time.monotonic()
        while True:
            r = attempt(SLICE_WALL_S)
            if r is not None:
                return r
            if progressed is not None and progressed():
                start = None
                continue
            now_wall = time.monotonic()
            if now_wall < next_check:
                continue
            next_check = now_wall + CHECK_WALL_S
            now = self._query()
            if start is None:
                start = now.rig_sample
            elif (now.rig_sample - start) / fs >= timeout_s:
                return attempt(0.0)
            # let rig time pass for this wait, only as fast as the host keeps watching
            if self._held >= 0:
                self._hold(max(self._held, min(now.rig_sample + self._grant,
                                               start + int(timeout_s * fs) + self._lead)))
            if now.rig_sample != last_rig:
                last_rig, last_change = now.rig_sample, now_wall
            elif now_wall - last_change > STALL_WALL_S:
                raise RigClockStalled(f"simulated rig: its clock has not advanced for {STALL_WALL_S:g} s of "
                                      f"wall time while waiting{' for ' + what if what else ''}: "
                                      "the simulation is stuck")

    def achieved(self) -> str | None:
        """"the simulated rig reached 38x of the 100x asked" when it ran below 90 % of the
        speed asked (or always, with no speed asked: as fast as the host consumed)."""
        try:
            now = self._query()
        except DaqError:
            return None
        wall = time.monotonic() - self._t0[0]
        if wall <= 0:
            return None
        ratio = (now.rig_sample - self._t0[1]) / self.sample_rate_hz / wall
        if self.speed is None:
            return f"the simulated rig ran at {ratio:.1f}x real time (as fast as the host consumed)"
        if ratio < 0.9 * self.speed:
            return f"the simulated rig reached {ratio:.1f}x of the {self.speed:g}x asked"
        return None

    def achieved_ratio(self) -> float:
        """Rig time / wall time since this policy was created."""
        now = self._query()
        return (now.rig_sample - self._t0[1]) / self.sample_rate_hz / max(time.monotonic() - self._t0[0], 1e-9)

    def close(self) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                try:
                    self._sock.close()
                except OSError:
                    pass


def policy_for(sim_clock: str | tuple | None, speed: float | None = None) -> TimePolicy:
    """The policy for a rig: :class:`SimulatedRigTime` when it names a simulated rig's clock
    (``sim_clock``), else :class:`WallTime`."""
    if sim_clock:
        return SimulatedRigTime(sim_clock, speed)
    return WallTime()
