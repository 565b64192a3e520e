"""SimRig: the simulated rig as a device behind real transports (a pty for the exciter
controller; for the CAN bus a socketcand server on 127.0.0.1, or an slcan adapter on a second
pty), with its physics in rig time.

Rig time is the sample clock: it advances in blocks of ``BLOCK`` samples, paced against the
wall clock at ``speed`` × real time (``"max"``: as fast as the consumer takes the data), never
ahead of what a consumer holding the clock service allows (back-pressure, :mod:`daq.timing`),
and not while a serial request waits for its answer (when the machine cannot keep up, rig time
runs slower; it never skips). Per block: controller (watchdog, ramp, phase) → amplifier nonlinearity →
linear plant (one discrete system, :mod:`sim_hardware.plant`) → over-travel check; per batch of
blocks: sensors → frames → bus.

The controller's serial port is also served over RFC 2217 on 127.0.0.1
(:mod:`sim_hardware.rfc2217_port`), which carries its modem-control lines. With
``enable_line`` "rts" or "dtr" that line is wired to the amplifier's inhibit input: while it is
not asserted (also while no client has the port open) the amplifier's output is zero from the
next block on, whatever the controller does (docs/sim-rig.md, "Drive-enable line").
"""
from __future__ import annotations

import math
import sys
import threading
import time
import traceback

import numpy as np

import model
from daq import frames as F
from sim_hardware.clock import ClockService
from sim_hardware.controller import SimulatedExciterController
from sim_hardware.faults import FAULTS, FaultSpec, make_fault, parse_fault
from sim_hardware.nodes import Node, decode_node_cmd
from sim_hardware.params import RigParams
from sim_hardware.rfc2217_port import Rfc2217Port
from sim_hardware.plant import OUT_DISP, OUT_FEET, OUT_HEAD, BlockStepper, build_continuous
from sim_hardware.sensors import SensorChain
from sim_hardware.serial_device import PtySerialDevice
from sim_hardware.slcan import SlcanDevice
from sim_hardware.socketcand import SocketcandServer

DEFAULT_SUBJECT = "us-50th-male"
NODE_IDS = {"feet": 1, "head": 2}
NODE_MESSAGES = {"feet": "FEET_ACCEL", "head": "HEAD_ACCEL"}
BLOCK = 15                  # samples per physics block (15 ms at 1 kHz)
MAX_BATCH_BLOCKS = 40       # blocks computed per wake-up at most
MIN_WAKE_S = 0.004          # wall time between wake-ups at least (batches blocks at high speed)
CATCH_UP_WALL_S = 0.05      # pace a rig held by its consumer may make up afterwards, wall s
FREE_MAX_SPEED = 1000.0     # --speed max while no consumer holds the clock (nodes idle)
CAN_TRANSPORTS = ("socketcand", "slcan")
ENABLE_LINES = ("rts", "dtr", "none")   # the modem line wired to the amplifier's inhibit input


class SimRigError(ValueError):
    """A bad SimRig argument (user input: one line)."""

    user_error = True


def parse_speed(speed) -> float:
    """``speed``: a number 0 < N <= 1000 (rig time per wall time) or ``"max"`` (as fast as the
    consumer takes the data; returned as ``math.inf``)."""
    if isinstance(speed, str):
        if speed.strip().lower() == "max":
            return math.inf
        try:
            speed = float(speed)
        except ValueError:
            raise SimRigError(f"speed: must be a number > 0 and <= 1000, or max (got {speed!r})") from None
    if isinstance(speed, bool) or not isinstance(speed, (int, float)) or not (
            speed == math.inf or (math.isfinite(speed) and 0 < speed <= 1000)):
        raise SimRigError(f"speed: must be a number > 0 and <= 1000, or max (got {speed!r})")
    return float(speed)


def _load_subject(subject) -> "model.Subject":
    if subject is None:
        return model.load_subject(model.resolve_subject(DEFAULT_SUBJECT))
    if isinstance(subject, model.Subject):
        return subject
    return model.load_subject(model.resolve_subject(subject))


class SimRig:
    """The simulated rig. Times in rig seconds; see docs/sim-rig.md."""

    def __init__(self, subject=None, speed: float = 1.0, seed: int = 0, faults=(),
                 sample_rate_hz: int = 1000, variant: int = 3, snr_db: float = 40.0,
                 params: RigParams | None = None, can_transport: str = "socketcand",
                 enable_line: str = "none"):
        speed = parse_speed(speed)
        if isinstance(sample_rate_hz, bool) or not isinstance(sample_rate_hz, int) \
                or not 100 <= sample_rate_hz <= 10000:
            raise SimRigError(f"sample_rate_hz: must be an integer 100..10000 (got {sample_rate_hz!r})")
        if not (isinstance(snr_db, (int, float)) and math.isfinite(snr_db)):
            raise SimRigError(f"snr_db: must be a finite number (got {snr_db!r})")
        if can_transport not in CAN_TRANSPORTS:
            raise SimRigError(f"can_transport: must be one of {', '.join(CAN_TRANSPORTS)} (got {can_transport!r})")
        self.can_transport = can_transport
        if enable_line not in ENABLE_LINES:
            raise SimRigError(f"enable_line: must be one of {', '.join(ENABLE_LINES)} (got {enable_line!r})")
        self.enable_line = enable_line
        self._lines = {"rts": False, "dtr": False}   # the port's modem lines (RFC 2217 client)
        self.inhibit_onsets = 0                      # times the inhibit cut a live drive
        self.inhibit_sample = -1                     # rig sample of the last such cut
        model.check_variant(variant, "variant", SimRigError)
        self.params = params or RigParams()
        self.speed = float(speed)
        self.seed = int(seed)
        self.fs = sample_rate_hz
        self.variant = variant
        self.snr_db = float(snr_db)
        self.subject = _load_subject(subject)
        self.body = model.build_model(self.subject, variant)
        self.plant = build_continuous(self.params, self.body.state_space(("H", "force")), self.fs)
        self.stepper = BlockStepper(self.plant, self.fs, BLOCK)
        self._schedule = sorted((f if isinstance(f, FaultSpec) else parse_fault(str(f))
                                 for f in faults), key=lambda f: f.at_s)
        ss = np.random.SeedSequence(self.seed)
        r_sensor, r_loss, r_serial, r_misc = (np.random.default_rng(s) for s in ss.spawn(4))
        self._rng_loss, self._rng_serial = r_loss, r_serial
        p = self.params
        noise = p.noise_reference_m_s2_peak / math.sqrt(2) * 10 ** (-self.snr_db / 20)
        self.noise_m_s2_rms = noise
        bias = r_misc.uniform(-p.bias_max_m_s2, p.bias_max_m_s2, 2)
        sway_amp = p.sway_m_s2_rms / math.sqrt(len(p.sway_freqs_hz) / 2)
        sway = tuple((sway_amp, f, float(r_misc.uniform(0, 2 * math.pi))) for f in p.sway_freqs_hz)
        self.sensors = {
            "feet": SensorChain(r_sensor, p.sensor_lsb_m_s2, p.sensor_range_m_s2, noise, float(bias[0])),
            "head": SensorChain(r_sensor, p.sensor_lsb_m_s2, p.sensor_range_m_s2, noise, float(bias[1]), sway),
        }
        self.identity = f"wbvlab,SIM-EXCITER-4L,SIM{self.seed:05d},1.0"
        self.controller = SimulatedExciterController(self.identity, p.amp_saturation_v, self.fs)
        self.db = F.load_dbc()
        self.nodes = {n: Node(self.db, n, NODE_IDS[n], NODE_MESSAGES[n], self.fs) for n in NODE_IDS}
        self.active: dict[str, dict] = {}
        self.sample = 0
        self.lag_s = 0.0
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._serial: PtySerialDevice | None = None
        self._rfc2217: Rfc2217Port | None = None
        self._can: SocketcandServer | SlcanDevice | None = None
        self._clock: ClockService | None = None
        self._wake = threading.Event()
        self.announcement: dict | None = None
        self.failed: BaseException | None = None     # set if rig time stopped on an exception

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> dict:
        """Open the pty and the socketcand server, start rig time; returns the announcement."""
        if self.announcement is not None:
            return self.announcement
        self._serial = PtySerialDevice(self._serial_line, self._serial_silent, self._serial_garble,
                                       self._garbage)
        self._can = (SocketcandServer if self.can_transport == "socketcand" else SlcanDevice)(self._can_frame)
        self._clock = ClockService(self._clock_now, self._wake.set)
        self._rfc2217 = Rfc2217Port(self._serial.path, self._modem_lines)
        self._serial.start()
        self._rfc2217.start()
        self._can.start()
        self._clock.start()
        self._thread = threading.Thread(target=self._run, name="sim-rig-clock", daemon=True)
        self._thread.start()
        p = self.params
        self.announcement = {
            "serial_port": self._serial.path,
            "serial_url": self._rfc2217.url,
            "enable_line": self.enable_line,
            "can": self._can.bus_kwargs(),
            "dbc": str(F.DEFAULT_DBC),
            "nodes": {n: {"message": NODE_MESSAGES[n], "sample_rate_hz": self.fs,
                          "node_id": NODE_IDS[n], "status_message": F.status_message_for(NODE_MESSAGES[n])}
                      for n in NODE_IDS},
            "limits": {"max_drive_v_peak": p.max_drive_v_peak,
                       "max_displacement_m_peak": p.max_displacement_m_peak,
                       "platform_lever_ratio": p.lever_ratio},
            # the empty-platform calibration a lab fills in (docs/hardware.md): the simulated
            # platform's own dynamics referred to the platform, exact here
            "platform": {"moving_mass_kg": p.moving_mass_kg,
                         "stiffness_N_per_m": p.stiffness_N_per_m,
                         "damping_N_s_per_m": p.damping_N_s_per_m,
                         "force_per_volt_N": p.force_per_volt_N,
                         # exact for the linear plant; the amplifier's compression changes its
                         # gain by up to ~0.5 % over the drive range (amp_h2, amp_h3)
                         "relative_uncertainty": 0.01},
            "identity": self.identity,
            "clock": self._clock.address(),
        }
        return self.announcement

    def stop(self) -> None:
        """Stop rig time and close the transports (idempotent)."""
        self._stop.set()
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(5.0)
        if self._clock is not None:
            self._clock.stop()
            self._clock = None
        if self._can is not None:
            self._can.stop()
            self._can = None
        if self._rfc2217 is not None:
            self._rfc2217.stop()
            self._rfc2217 = None
        if self._serial is not None:
            self._serial.stop()
            self._serial = None

    def __enter__(self) -> "SimRig":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def rig_time_s(self) -> float:
        return self.sample / self.fs

    # -- test API -------------------------------------------------------------------------------
    def inject(self, name: str, at_s: float | None = None, **params) -> None:
        """Make fault ``name`` (see FAULTS) active now, or at rig time ``at_s`` (s), with its
        keyword parameters."""
        spec = make_fault(name, at_s=0.0 if at_s is None else at_s, **params)
        with self._lock:
            if at_s is None or at_s <= self.rig_time_s:
                self._activate(spec)
            else:
                self._schedule = sorted(self._schedule + [spec], key=lambda f: f.at_s)

    def clear(self, name: str) -> None:
        """End fault ``name`` (E-stop: the button is released; latched trips stay until *CLS)."""
        if name not in FAULTS:
            raise SimRigError(f"fault: unknown fault {name!r} (known: {', '.join(FAULTS)})")
        with self._lock:
            params = self.active.pop(name, None)
            if params is None:
                return
            if name == "estop":
                self.controller.release_estop()
            elif name in ("stuck", "clipping", "sensor_fault"):
                s = self.sensors[params["node"]]
                if name == "stuck":
                    s.stuck_raw = None
                elif name == "clipping":
                    s.clip_range = None
                else:
                    s.fault = False
            elif name == "node_stop":
                self.nodes[params["node"]].stopped_fault = False

    def truth(self) -> dict:
        """What the rig really is: subject, damping, and callables for its true responses."""
        body, plant, gain, fs = self.body, self.plant, self.params.amp_gain_A_per_V, self.fs
        return {
            "subject_id": self.subject.id,
            "subject_mass_kg": self.subject.mass_kg,
            "variant": self.variant,
            "damping_ratio": dict(self.subject.damping_ratio),
            "transmissibility": lambda f, to="H": body.transmissibility(f, to=to),
            "apparent_mass_kg": body.apparent_mass_kg,
            # linear-range rig response per volt of drive: (3, n) feet m/s², head m/s², disp m;
            # includes the nodes' anti-alias filter (identical on both nodes) and the drive's
            # first-order hold between samples (fundamental gain sinc²(f/fs))
            "response_per_volt": lambda f: (plant.frequency_response(f) * gain
                                            * np.sinc(np.atleast_1d(f) / fs) ** 2),
            "params": self.params.to_dict(),
            "noise_m_s2_rms": self.noise_m_s2_rms,
            "bias_m_s2": {n: s.bias for n, s in self.sensors.items()},
            "rig_time_s": self.rig_time_s,
            "lag_s": self.lag_s,
            "active_faults": {k: dict(v) for k, v in self.active.items()},
            "frames_sent": {n: nd.frames_sent for n, nd in self.nodes.items()},
            "can_dropped_bytes": self._can.dropped_bytes if self._can else 0,
            "modem_lines": dict(self._lines),
            "drive_inhibited": self._inhibited(),
            "inhibit_onsets": self.inhibit_onsets,
            "inhibit_sample": self.inhibit_sample,
        }

    # -- faults ---------------------------------------------------------------------------------
    def _activate(self, spec: FaultSpec) -> None:
        name, prm = spec.name, spec.params
        self.active[name] = dict(prm)
        if name == "estop":
            self.controller.trip("estop")
        elif name == "overtravel":
            self.controller.trip("overtravel")
        elif name == "stuck":
            self.sensors[prm["node"]].freeze()
        elif name == "clipping":
            self.sensors[prm["node"]].clip_range = prm["range_m_s2"]
        elif name == "sensor_fault":
            self.sensors[prm["node"]].fault = True
        elif name == "node_stop":
            self.nodes[prm["node"]].stopped_fault = True

    # -- serial side ----------------------------------------------------------------------------
    def _modem_lines(self, rts: bool, dtr: bool) -> None:
        with self._lock:
            was = self._inhibited()
            self._lines = {"rts": bool(rts), "dtr": bool(dtr)}
            if self._inhibited() and not was and self.controller.actual_v > 0:
                self.inhibit_onsets += 1
                self.inhibit_sample = self.sample     # the amplifier output is 0 from here on

    def _inhibited(self) -> bool:
        """The amplifier's inhibit input is active: its line is wired and not asserted."""
        return self.enable_line != "none" and not self._lines[self.enable_line]

    def _serial_line(self, line: str) -> str:
        with self._lock:
            return self.controller.handle_line(line, self.rig_time_s)

    def _serial_silent(self) -> bool:
        return "serial_silence" in self.active

    def _serial_garble(self) -> bool:
        g = self.active.get("garbled")
        return g is not None and self._rng_serial.random() < g["rate"]

    def _garbage(self, reply: str) -> bytes:
        n = int(self._rng_serial.integers(4, 24))
        return bytes(self._rng_serial.integers(0x80, 0xFF, n, dtype=np.uint8))

    # -- CAN side -------------------------------------------------------------------------------
    def _can_frame(self, can_id: int, data: bytes) -> None:
        if can_id != self.db.get_message_by_name(F.NODE_CMD).frame_id:
            return
        cmd = decode_node_cmd(self.db, data)
        if cmd is None:
            return
        node_sel, command, rate = cmd
        replies = []
        with self._lock:
            for nd in self.nodes.values():
                if node_sel in (nd.node_id, F.NODE_ALL) and not nd.stopped_fault:
                    nd.command(command, rate)       # START counts from the next block
                    replies.append(nd.status_payload(self.sensors[nd.name].fault))
            t = self.rig_time_s
            if self._can is not None:
                for fid, payload in replies:
                    self._can.send_frames(fid, np.array([t]), payload, len(payload))

    # -- rig time -------------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._pace()
        except BaseException as exc:  # noqa: BLE001 - a dead clock must be loud, not silent
            self.failed = exc
            traceback.print_exc(file=sys.stderr)
            with self._lock:
                self.controller.trip("estop")     # a rig whose clock died cuts its drive
            self._stop.set()

    def _clock_now(self) -> tuple[int, int, float]:
        """(rig sample, node sample index produced next or -1 when idle, sample rate)."""
        with self._lock:
            nd = self.nodes["feet"]
            stream = self.sample - nd.start_sample if nd.streaming else 0 if nd.pending_start else -1
            return self.sample, stream, float(self.fs)

    def _limit(self) -> int | None:
        """The rig sample the clock may not reach (the lowest hold of the clock's clients), or None."""
        return self._clock.hold() if self._clock is not None else None

    def _pace(self) -> None:
        rate = min(self.speed, FREE_MAX_SPEED) * self.fs    # rig samples per wall second
        wall0, s0 = time.monotonic(), self.sample
        while not self._stop.is_set():
            serial, rfc = self._serial, self._rfc2217
            if (serial is not None and serial.pending()) or (rfc is not None and rfc.pending()):
                # a request is being answered
                self._stop.wait(0.0002)
                continue
            limit = self._limit()
            if limit is not None and math.isinf(self.speed):
                due = limit                                 # --speed max: the consumer paces
            else:
                due = s0 + int((time.monotonic() - wall0) * rate)
                if limit is not None:
                    due = min(due, limit)
            nblocks = (due - self.sample) // BLOCK
            if nblocks <= 0:
                if limit is not None and limit - self.sample < BLOCK:   # held by the consumer
                    self._wake.clear()
                    if self._limit() == limit:
                        self._wake.wait(0.02)
                    # after a hold the rig may make up at most CATCH_UP_WALL_S of its pace
                    # (always within the consumer's hold); what it is behind beyond that is lost
                    now = time.monotonic()
                    if not math.isfinite(self.speed):        # max: only the hold paces it
                        wall0, s0 = now, self.sample
                        continue
                    behind_s = (s0 + (now - wall0) * rate - self.sample) / rate
                    if behind_s > CATCH_UP_WALL_S:
                        self.lag_s += (behind_s - CATCH_UP_WALL_S) * self.speed
                        wall0, s0 = now - CATCH_UP_WALL_S, self.sample
                    continue
                wait = (self.sample + BLOCK - due) / rate
                self._stop.wait(min(max(wait, MIN_WAKE_S), 0.02))
                continue
            if nblocks > MAX_BATCH_BLOCKS:
                nblocks = MAX_BATCH_BLOCKS
                behind_s = (due - self.sample) / rate
                if behind_s > 0.05:                     # cannot keep up: rig time runs slower
                    self.lag_s += behind_s
                    wall0, s0 = time.monotonic(), self.sample
            self._advance(nblocks)

    def _advance(self, nblocks: int) -> None:
        ctrl, p = self.controller, self.params
        first = self.sample
        with self._lock:
            t0 = first / self.fs
            while self._schedule and self._schedule[0].at_s <= t0:
                self._activate(self._schedule.pop(0))
            stall = self.active.get("stall")
            if stall is not None:            # the machine does not run the rig for a while
                time.sleep(stall["wall_s"])
                if stall["every_s"] > 0:
                    self._schedule = sorted(self._schedule + [make_fault(
                        "stall", at_s=t0 + stall["every_s"], wall_s=stall["wall_s"],
                        every_s=stall["every_s"])], key=lambda f: f.at_s)
                del self.active["stall"]
            for nd in self.nodes.values():
                nd.begin_block(first)
            idle_status = []
            for nd in self.nodes.values():
                if not (nd.streaming or nd.pending_start) and not nd.stopped_fault \
                        and t0 - nd.last_status_s >= p.status_idle_period_s:
                    period = p.status_idle_period_s     # exact mean rate, no burst after a pause
                    nd.last_status_s = t0 if t0 - nd.last_status_s > 2 * period else nd.last_status_s + period
                    idle_status.append(nd.status_payload(self.sensors[nd.name].fault))
        outs = []
        gain, vs, lim = p.amp_gain_A_per_V, p.amp_saturation_v, p.max_displacement_m_peak
        c2, c3 = p.amp_h2 / vs, p.amp_h3 / (vs * vs)
        zero = np.zeros(BLOCK)
        for b in range(nblocks):
            with self._lock:
                ctrl.check_watchdog((first + b * BLOCK) / self.fs)
                v = ctrl.drive(BLOCK)
                if self._inhibited():
                    v = None                 # the amplifier is inhibited: no output at all
            if v is None:
                i = zero
            else:        # amplifier: distortion, then saturation, then transconductance
                i = gain * np.clip(v * (1.0 + v * (c2 - c3 * v)), -vs, vs)
            y = self.stepper.step(i)
            d = y[:, OUT_DISP]
            if d.max() > lim or -d.min() > lim or "overtravel" in self.active:
                with self._lock:
                    ctrl.trip("overtravel")
            outs.append(y)
        y = np.concatenate(outs)
        n = y.shape[0]
        t = (first + np.arange(n)) / self.fs
        recs = []
        with self._lock:
            loss = self.active.get("can_loss")
            for name, col in (("feet", OUT_FEET), ("head", OUT_HEAD)):
                raw, clip, fault = self.sensors[name].sample(y[:, col], t)
                nd = self.nodes[name]
                if not nd.streaming or nd.pending_start or nd.stopped_fault:
                    continue
                _, sidx, payload = nd.pack(raw, clip, fault)
                ts = (nd.start_sample + sidx) / self.fs
                rec = np.frombuffer(payload, dtype=np.uint8).reshape(-1, 8)
                if loss is not None and loss["node"] in ("all", name):
                    keep = self._rng_loss.random(rec.shape[0]) >= loss["rate"]
                    rec, ts = rec[keep], ts[keep]
                recs.append((np.full(ts.size, nd.layout.frame_id), ts, rec))
            self.sample = first + n
            # sent under the lock, so a STATUS answer to STOP can never overtake older frames
            bus = self._can
            if bus is None:
                return
            for fid, payload in idle_status:
                bus.send_frames(fid, np.array([t0]), payload, len(payload))
            if recs:                                     # both nodes interleaved in time order
                ids, ts, data = (np.concatenate(x) for x in zip(*recs))
                order = np.argsort(ts, kind="stable")
                bus.send_frames(ids[order], ts[order], data[order].tobytes())
