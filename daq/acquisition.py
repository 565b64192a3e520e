"""Acquisition of the two accelerometer nodes (feet, head) over any python-can bus.

A reader thread only queues received frames of the nodes, in arrival order (no decoding); the
consumer (:meth:`Acquisition.read_block`) decodes what has arrived in bulk with numpy
(:mod:`daq.frames`), unwraps the 12-bit frame counters, puts every sample at its index on the
shared sample clock (sample index = 3*unwrapped(seq)+k, 0 at start) and hands out blocks of both
nodes aligned on that clock. A frame that never arrived leaves NaN at its place and is counted.

Faults, latched (raised again by every later read_block until the next start()):
* StreamLost: one node's newest sample lags the other's by more than ``stream_timeout_s`` of
  rig time; or no frame at all arrives for ``timeout_s`` (measured by the time policy: wall
  time on hardware, rig time on the simulated rig, :mod:`daq.timing`); or the bus fails.
* SensorFault: a frame's sensor_fault bit, a node STATUS in state FAULT, or a stuck sensor
  (``stuck_samples`` consecutive bit-identical raw samples).
* SensorClipping: a frame's clipping bit (``on_clipping="flag"`` only marks ``Block.clipping``).
"""
from __future__ import annotations

import threading
import time as _time
from collections import deque
from dataclasses import dataclass, field

import can
import numpy as np

from daq import frames as F
from daq.stream import NodeStream
from daq.config import ROLES, NodeConfig
from daq.errors import DaqError, DeviceTimeout, SensorFault, StreamLost
from daq.logs import quiet_benign
from daq.timing import TimePolicy, WallTime

_POLL_S = 0.002


@dataclass(frozen=True)
class Block:
    """``n`` consecutive samples of both nodes from ``first_sample`` on, in m/s² (calibrated).
    ``lost_samples`` counts the NaN entries of both arrays together (``lost_by_node`` each)."""

    first_sample: int
    sample_rate_hz: float
    feet_m_s2: np.ndarray
    head_m_s2: np.ndarray
    lost_samples: int = 0
    clipping: bool = False
    lost_by_node: dict = field(default_factory=dict)

    @property
    def rig_time_s(self) -> float:
        return self.first_sample / self.sample_rate_hz


class Acquisition:
    """Time-aligned blocks of feet and head acceleration (m/s²) from a python-can bus.

    One consumer thread calls read_block/newest_sample (not thread-safe among themselves);
    frames queue up between calls (a receive thread on hardware; on the simulated rig's clock,
    ``TimePolicy.consumer_paces``, the socket holds them and the rig waits for the consumer), so
    read continuously while streaming (about 13 k frames per second at 20x real time).

    ``bus_kwargs`` go to ``can.Bus`` as they are (interface, channel, bitrate, ...); ``nodes``
    maps role ("feet", "head") to :class:`daq.config.NodeConfig`; ``sample_rate_hz`` is the
    shared sample clock. ``stuck_samples`` defaults to 0.2 s of samples.
    """

    def __init__(self, bus_kwargs: dict, dbc_path=None, nodes: dict[str, NodeConfig] | None = None,
                 sample_rate_hz: int = 1000, stream_timeout_s: float = 0.25,
                 stuck_samples: int | None = None, on_clipping: str = "raise",
                 command_timeout_s: float = 1.0, time: TimePolicy | None = None):
        if nodes is None or set(nodes) != set(ROLES):
            raise ValueError(f"nodes must map exactly {ROLES} to NodeConfig")
        if on_clipping not in ("raise", "flag"):
            raise ValueError("on_clipping must be 'raise' or 'flag'")
        self.sample_rate_hz = int(sample_rate_hz)
        self.stream_timeout_s = float(stream_timeout_s)
        self.stuck_samples = int(stuck_samples or max(2, round(0.2 * self.sample_rate_hz)))
        self.command_timeout_s = float(command_timeout_s)
        self.time = time or WallTime()
        self._raise_clipping = on_clipping == "raise"
        self._db = F.load_dbc(dbc_path)
        self._streams = {r: NodeStream(r, F.check_accel_layout(self._db, nodes[r].message),
                                    nodes[r].sensitivity_correction) for r in ROLES}
        self._accel_ids = frozenset(s.layout.frame_id for s in self._streams.values())
        self._rx: deque = deque()     # (arbitration id, payload) of both nodes, arrival order
        self._status_msg = {}
        for r in ROLES:
            msg = self._db.get_message_by_name(nodes[r].status_message or F.status_message_for(nodes[r].message))
            self._status_msg[msg.frame_id] = (r, msg)
        self._status_q: deque = deque()
        self._bad_frames: dict[int, int] = {}
        self._cursor = 0
        self._started = False
        self._fault: DaqError | None = None
        self._reader_error: BaseException | None = None
        self._arrived = False         # frames arrived since the last look (a wait's progress)
        quiet_benign()
        try:
            # python-can's own lookup (CAN_* environment, can.rc, ~/.canrc ...) done once here,
            # so that bus_settings is exactly what the bus was opened with
            self.bus_settings = dict(can.util.load_config(config=dict(bus_kwargs)))
            self._bus = can.Bus(ignore_config=True, **self.bus_settings)
        except (can.CanError, OSError, ValueError, TypeError, ImportError) as exc:
            raise DaqError(f"CAN bus {bus_kwargs}: cannot open: {exc}") from exc
        #: effective python-can keyword arguments, with the opened bus' class and channel_info
        self.bus_settings.update(bus_class=type(self._bus).__name__,
                                 channel_info=str(getattr(self._bus, "channel_info", "")))
        self._bus_desc = f"{self.bus_settings.get('interface')}:{self.bus_settings.get('channel')}"
        self._stop_evt = threading.Event()
        self._thread: threading.Thread | None = None
        if not self.time.consumer_paces:
            self._thread = threading.Thread(target=self._reader, name="daq-can-reader", daemon=True)
            self._thread.start()

    # --- receiving: queue the nodes' frames, nothing else -----------------------------------
    # On hardware a receive thread queues frames between the consumer's calls (a real bus does
    # not wait). Where the rig produces only what the consumer allows (the simulated rig's
    # back-pressure, ``TimePolicy.consumer_paces``) the backlog is bounded, so the consumer
    # receives in its own calls (``_pump``): no hand-over of Python's interpreter lock between
    # two threads at every syscall of the control loop.
    def _take(self, msg) -> None:
        fid = msg.arbitration_id
        if fid in self._accel_ids:
            if len(msg.data) == 8 and not msg.is_extended_id:
                self._rx.append((fid, msg.data))
            else:  # wrong length or an extended id that happens to match: not ours
                self._bad_frames[fid] = self._bad_frames.get(fid, 0) + 1
        elif fid in self._status_msg and len(msg.data) == 4 and not msg.is_extended_id:
            self._status_q.append((fid, bytes(msg.data)))

    def _reader(self) -> None:
        recv, take, stop = self._bus.recv, self._take, self._stop_evt
        try:
            while not stop.is_set():
                msg = recv(0.05)
                if msg is not None:
                    take(msg)
        except Exception as exc:  # noqa: BLE001 - handed to the consumer as StreamLost
            self._reader_error = exc

    def _pump(self, timeout_s: float = 0.0) -> None:
        """Without a receive thread: take in every frame received, waiting up to ``timeout_s``
        (wall time) for the first; with one: wait ``timeout_s``."""
        if self._thread is not None:
            if timeout_s > 0:
                _time.sleep(timeout_s)
            return
        if self._reader_error is not None or self._stop_evt.is_set():
            return
        recv, take = self._bus.recv, self._take
        try:
            msg = recv(timeout_s)
            while msg is not None:
                take(msg)
                msg = recv(0.0)
        except Exception as exc:  # noqa: BLE001 - handed to the consumer as StreamLost
            self._reader_error = exc

    # --- node commands ---------------------------------------------------------------------
    def _command(self, command: int, rate: int, done, what: str) -> dict[str, dict]:
        """Send NODE_CMD to all nodes; wait until each node's STATUS satisfies ``done``."""
        self._check_reader()
        self._status_q.clear()
        fid, data = F.encode_node_cmd(self._db, F.NODE_ALL, command, rate)
        self.time.commanded()
        try:
            self._bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False), timeout=1.0)
        except (can.CanError, OSError) as exc:
            raise DaqError(f"CAN bus {self._bus_desc}: cannot send NODE_CMD {what}: {exc}") from exc
        answers: dict[str, dict] = {}

        def all_answered(slice_s: float):
            self._pump()
            self._check_reader()
            while self._status_q:
                fid, payload = self._status_q.popleft()
                role, msg = self._status_msg[fid]
                st = msg.decode(payload, decode_choices=False)
                if done(st):
                    answers[role] = st
            if len(answers) == len(ROLES):
                return answers
            self._pump(min(slice_s, _POLL_S))
            return None

        if self.time.wait(self.command_timeout_s, all_answered, what=f"STATUS answers to NODE_CMD {what}") is None:
            missing = "+".join(r for r in ROLES if r not in answers)
            unit = " of rig time" if self.time.simulated else ""
            raise DeviceTimeout(f"accelerometer {missing}",
                                f"no STATUS answer to NODE_CMD {what} within {self.command_timeout_s:g} s{unit}")
        return answers

    def start(self) -> None:
        """Stop, set the sample rate, start both nodes at once; sample 0 is the start."""
        self._command(F.CMD_STOP, 0, lambda st: st["state"] == F.STATE_IDLE, "STOP")
        rate = self.sample_rate_hz
        ans = self._command(F.CMD_SET_RATE, rate,
                            lambda st: st["sample_rate_hz"] == rate or st["error"] == 2, "SET_RATE")
        for role, st in ans.items():
            if st["error"] == 2 or st["sample_rate_hz"] != rate:
                raise DaqError(f"accelerometer {role}: sample rate {rate} Hz not supported")
        self._rx.clear()  # nodes are idle: whatever was queued is from before
        for s in self._streams.values():
            s.reset()
        self._cursor, self._fault, self._started = 0, None, True
        ans = self._command(F.CMD_START, rate, lambda st: st["state"] in (F.STATE_STREAMING, F.STATE_FAULT),
                            "START")
        for role, st in ans.items():
            if st["state"] == F.STATE_FAULT:
                self._started = False
                raise SensorFault(role, f"node refused START: {F.STATUS_ERRORS.get(st['error'], st['error'])}")
        self.time.stream_started()
        self.time.consumed(0)

    def _latch(self, exc: DaqError) -> None:
        """A stream fault: latched until the next start(); the consumer stops reading."""
        self._fault = exc
        try:
            self.time.release()
        except DaqError:
            pass

    def stop(self) -> None:
        """NODE_CMD STOP to all nodes (waits briefly for their answer; never raises on that)."""
        was = self._started
        self._started = False
        if was and self._reader_error is None:
            try:
                self._command(F.CMD_STOP, 0, lambda st: st["state"] == F.STATE_IDLE, "STOP")
            except DaqError:
                pass
        try:
            self.time.release()
        except DaqError:
            pass

    def close(self) -> None:
        """Stop the nodes, the reader thread and the bus (idempotent)."""
        if self._stop_evt.is_set():
            return
        try:
            self.stop()
        finally:
            self._stop_evt.set()
            if self._thread is not None:
                self._thread.join(timeout=2.0)
            self._bus.shutdown()

    def __enter__(self) -> "Acquisition":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- consumer --------------------------------------------------------------------------
    @property
    def counters(self) -> dict[str, dict[str, int]]:
        """Per node: frames (received, unique), lost_frames, lost_samples (delivered as NaN),
        duplicate_frames, late_frames (arrived after their samples were delivered), bad_frames
        (the node's id with a wrong length or extended id; since the bus was opened)."""
        out = {r: dict(s.counters) for r, s in self._streams.items()}
        for r, s in self._streams.items():
            out[r]["bad_frames"] = self._bad_frames.get(s.layout.frame_id, 0)
        return out

    def _check_reader(self) -> None:
        if self._reader_error is not None:
            raise StreamLost("feet+head", f"CAN bus {self._bus_desc} receive failed: {self._reader_error}")

    def _poll(self) -> None:
        """Take in what arrived and check for faults (latching any)."""
        if self._fault is not None:
            raise self._fault
        try:
            self._pump()
            self._check_reader()
            rx = self._rx
            items = [rx.popleft() for _ in range(len(rx))]   # one snapshot of both nodes
            for s in self._streams.values():
                fid = s.layout.frame_id
                s.drain([d for i, d in items if i == fid], self._cursor, self.stuck_samples, self._raise_clipping)
            if items:
                self._arrived = True
            while self._status_q:
                fid, payload = self._status_q.popleft()
                role, msg = self._status_msg[fid]
                st = msg.decode(payload, decode_choices=False)
                if st["state"] == F.STATE_FAULT or st["error"] == 3:
                    raise SensorFault(role, f"node status {'FAULT' if st['state'] == F.STATE_FAULT else 'error'}: "
                                            f"{F.STATUS_ERRORS.get(st['error'], st['error'])}")
            feet, head = self._streams["feet"], self._streams["head"]
            limit = self.stream_timeout_s * self.sample_rate_hz
            for a, b in ((feet, head), (head, feet)):
                lag = a.newest_sample - b.newest_sample
                if lag > limit:
                    raise StreamLost(b.role, f"no frames for {lag / self.sample_rate_hz:.3f} s of rig time "
                                             f"while {a.role} runs (limit {self.stream_timeout_s:g} s)")
        except DaqError as exc:
            self._latch(exc)
            raise

    def newest_sample(self) -> int:
        """The newest sample index both nodes have reached (-1 before any): the rig's 'now' x
        rate. Received, or on the simulated rig its clock's (``TimePolicy.now_sample``: exact as
        of the last block asked for, or of this call after a command to the rig), which may be
        ahead of what has arrived yet, and is known after a stream fault too (then returned
        instead of raising the fault)."""
        now = self.time.now_sample() if self._started else None
        if now is not None and self._fault is not None:
            return now - 1
        self._poll()
        received = min(s.newest_sample for s in self._streams.values())
        return received if now is None else max(received, now - 1)

    def read_block(self, n_samples: int, timeout_s: float = 1.0) -> Block:
        """The next ``n_samples`` of both nodes (blocking). ``timeout_s``: time without any frame
        arriving after which the streams count as lost (StreamLost); wall time on hardware, rig
        time on the simulated rig (the time policy)."""
        if not self._started:
            raise DaqError("acquisition: read_block() before start()")
        n = int(n_samples)
        if n <= 0:
            raise ValueError(f"n_samples must be > 0 (got {n_samples})")
        if self._fault is not None:      # latched: the consumer has stopped (no new hold)
            raise self._fault
        end = self._cursor + n - 1
        self.time.consumed(self._cursor, ahead=n)
        streams = self._streams.values()

        def complete(slice_s: float):
            self._poll()
            if all(s.newest_sample >= end for s in streams):
                return True
            self._pump(min(slice_s, _POLL_S))
            return None

        def progressed() -> bool:
            arrived, self._arrived = self._arrived, False
            return arrived

        self._arrived = False
        if self.time.wait(timeout_s, complete, progressed, what="accelerometer frames") is None:
            waiting = "+".join(r for r, s in self._streams.items() if s.newest_sample < end)
            unit = "rig" if self.time.simulated else "wall"
            exc = StreamLost(waiting, f"no frames for {timeout_s:g} s of {unit} time")
            self._latch(exc)
            raise exc
        base = self._cursor
        (fv, fl, fc), (hv, hl, hc) = (self._streams[r].take(base, n) for r in ROLES)
        self._cursor += n
        return Block(base, float(self.sample_rate_hz), fv, hv, fl + hl, fc or hc, {"feet": fl, "head": hl})
