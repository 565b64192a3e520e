"""The rig configuration: ports, bus, nodes, sensor calibration and the exciter's limits.

Read from a TOML file (:func:`load_rig_config`; example ``daq/rig.example.toml``, reference
``docs/hardware.md``) or built from the simulated rig's announcement line
(:meth:`RigConfig.from_announcement`). Every missing, unknown, wrong-typed or out-of-range field
raises :class:`RigConfigError` (a user error): one line, ``<file>: <field>: <reason>``.
Units: SI, named in the field (``_s``, ``_hz``, ``_v_peak``, ``_m_peak``, ``_m_s2_peak``).
"""
from __future__ import annotations

import datetime as _dt
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from daq import exciter_protocol as P
from daq.frames import DEFAULT_DBC
from tomlfields import FieldError, Spec, Table, loads, names, read_text, spec

ROLES = ("feet", "head")
#: the keys of the simulated rig's announcement that RigConfig.from_announcement reads
ANNOUNCEMENT_KEYS = ("serial_port", "serial_url", "enable_line", "can", "dbc", "nodes", "limits",
                     "platform", "identity", "clock")
ENABLE_LINES = ("rts", "dtr", "none")    # exciter.enable_line (the drive-enable line)
_CAN_INTERFACES = None  # filled lazily from python-can


class RigConfigError(FieldError):
    """A mistake in the rig configuration; ``str()`` names the field and the reason."""


@dataclass(frozen=True)
class ExciterConfig:
    url: str                          # pyserial URL or device path
    backend: str = "serial"           # name registered in daq.exciter.BACKENDS
    timeout_s: float = spec(0.5, gt=0.0, le=30.0)   # reply timeout per command, s
    # amplitude slew rate set at open, V/s
    slew_v_per_s: float = spec(P.DEFAULT_SLEW_V_PER_S, ge=P.SLEW_MIN_V_PER_S, le=P.SLEW_MAX_V_PER_S)
    # controller watchdog set at open, s (0 off, else WDOG_MIN_S..WDOG_MAX_S)
    watchdog_s: float = spec(P.DEFAULT_WDOG_S, ge=0.0, le=P.WDOG_MAX_S)
    # the modem-control line of the port wired to the amplifier's inhibit input: "rts", "dtr",
    # or "none" (no second stop path); docs/hardware.md, "Drive-enable line"
    enable_line: str = "none"
    # "high": the line asserted enables the drive, de-asserted (also: port closed, process
    # dead, cable unplugged) inhibits it. The only polarity accepted: the other is not fail-safe.
    enable_polarity: str = "high"


@dataclass(frozen=True)
class NodeConfig:
    """One accelerometer node. ``sensitivity_correction`` multiplies the node's m/s² (from the
    sensor's calibration: nominal / calibrated sensitivity), so blocks are true m/s²."""

    message: str                      # DBC message of its samples, e.g. "FEET_ACCEL"
    node_id: int = spec(ge=1, le=254)  # address in NODE_CMD (1 feet, 2 head)
    sample_rate_hz: int = spec(1000, ge=1, le=65535)
    sensitivity_correction: float = spec(1.0, ge=0.5, le=2.0)
    sensor_serial: str = ""
    calibration_date: str = ""        # ISO date of the sensor's last calibration
    status_message: str = ""          # its DBC STATUS message; "" = derived (FEET_ACCEL -> FEET_STATUS)


@dataclass(frozen=True)
class RigLimits:
    """What the rig may do; checked before any motion (protocols/) and, for the drive, also
    enforced by the controller (VOLT:LIM is set to ``max_drive_v_peak`` at open). The protocol's
    own abort limits are ``protocols.spec.ProtocolLimits``."""

    # drive ceiling at the amplifier input, V peak
    max_drive_v_peak: float = spec(gt=0.0, le=P.VOLT_MAX_V_PEAK)
    max_displacement_m_peak: float = spec(gt=0.0, le=0.5)   # platform displacement limit, m peak
    platform_lever_ratio: float = spec(1.0, gt=0.0, le=100.0)  # exciter stroke / platform displacement
    min_frequency_hz: float = spec(P.FREQ_MIN_HZ, ge=P.FREQ_MIN_HZ, le=P.FREQ_MAX_HZ)
    max_frequency_hz: float = spec(P.FREQ_MAX_HZ, ge=P.FREQ_MIN_HZ, le=P.FREQ_MAX_HZ)
    # platform acceleration the rig is rated for, m/s² peak
    max_feet_m_s2_peak: float = spec(9.81, gt=0.0, le=100.0)


@dataclass(frozen=True)
class PlatformCalibration:
    """The empty platform's dynamics referred to the platform (exciter, lever and platform, no
    subject), from an empty-platform calibration ([platform] in the rig file; docs/hardware.md,
    "Empty-platform calibration"): ``M a = (force_per_volt_N) V - k x - c v`` in the amplifier's
    linear range. The level control predicts each step's drive from it and the subject model
    (``protocols.platform_gain``) before any step has been measured."""

    moving_mass_kg: float = spec(gt=0.0, le=1e4)              # moving mass at the platform, kg
    stiffness_N_per_m: float = spec(ge=0.0, le=1e8)          # suspension stiffness, N/m
    damping_N_s_per_m: float = spec(ge=0.0, le=1e6)          # viscous damping, N s/m
    force_per_volt_N: float = spec(gt=0.0, le=1e6)           # platform force per volt of drive, N/V
    # one standard deviation of each of the four, as a fraction of it
    relative_uncertainty: float = spec(0.05, gt=0.0, le=1.0)
    calibration_date: str = ""        # ISO date of the calibration


@dataclass(frozen=True)
class RigConfig:
    exciter: ExciterConfig
    can: dict[str, Any]               # python-can Bus keyword arguments (interface, channel, ...)
    nodes: dict[str, NodeConfig]      # by role: "feet", "head"
    limits: RigLimits
    dbc_path: Path = DEFAULT_DBC
    platform: PlatformCalibration | None = None   # the empty-platform calibration, when given
    # rig time one node may lag the other before StreamLost, s ([acquisition] in the file)
    stream_timeout_s: float = spec(0.25, gt=0.0, le=10.0)
    # bit-identical samples for this long -> SensorFault, s ([acquisition] in the file)
    stuck_s: float = spec(0.2, gt=0.0, le=60.0)
    name: str = spec("", printable=True, max_bytes=200)   # recorded and printed with a session
    identity: str = ""                # what the rig says it is (simulated rig: its announcement)
    source: str = ""                  # the TOML text or announcement JSON as read
    source_path: str = ""
    sim_clock: str = ""               # "127.0.0.1:PORT": a simulated rig's clock service ("" = real hardware)

    @property
    def sample_rate_hz(self) -> int:
        return self.nodes["feet"].sample_rate_hz

    @property
    def stuck_samples(self) -> int:
        return max(2, int(round(self.stuck_s * self.sample_rate_hz)))

    @classmethod
    def from_announcement(cls, ann: dict) -> "RigConfig":
        """The simulated rig's announcement (``serial_port``, ``serial_url``, ``enable_line``,
        ``can``, ``dbc``, ``nodes``, ``limits``, optional ``platform``, ``identity``,
        ``clock``) as a RigConfig; extra CAN keys pass through to python-can."""
        origin = "sim-rig announcement"
        if not isinstance(ann, dict):
            raise RigConfigError(origin, "", "must be a JSON object")
        f = _top(ann, origin)
        f.only(ANNOUNCEMENT_KEYS)
        nodes_in = f.table("nodes")
        nodes = {}
        for role in ROLES:
            n = nodes_in.table(role)
            nodes[role] = {"message": n.value("message", str),
                           "node_id": n.data.get("node_id", {"feet": 1, "head": 2}[role]),
                           "sample_rate_hz": _integral(n.raw("sample_rate_hz"))}
            if n.has("status_message"):
                nodes[role]["status_message"] = n.data["status_message"]
        # a rig whose amplifier inhibit is wired to a modem line is reached over RFC 2217
        # (serial_url), which carries the line; else through the pseudo-terminal (serial_port)
        line = f.value("enable_line", str) if "enable_line" in ann else "none"
        exciter = {"url": f.value("serial_url", str) if line != "none" else f.value("serial_port", str),
                   "enable_line": line}
        data = {"name": "simulated rig", "exciter": exciter,
                "can": dict(f.table("can").data), "nodes": nodes, "limits": f.table("limits").data}
        if "platform" in ann:
            data["platform"] = f.table("platform").data
        if "dbc" in ann:
            data["dbc"] = f.value("dbc", str)
        ident = ann.get("identity", "")
        data["identity"] = ident if isinstance(ident, str) else json.dumps(ident, sort_keys=True)
        if "clock" in ann:
            clock = f.table("clock")
            data["sim_clock"] = f"{clock.data.get('host')}:{clock.data.get('port')}"
        return _build(_top(data, origin), json.dumps(ann, sort_keys=True), None)


def _top(data: Any, origin: str | Path) -> Table:
    """A rig file's (or announcement's) top table; its documentation calls keys "fields"."""
    return Table(data, origin, RigConfigError, noun="field")


def _integral(v):
    """JSON has no integers distinct from floats for some writers: 1000.0 -> 1000."""
    return int(v) if isinstance(v, float) and v.is_integer() else v


def load_rig_config(path: str | Path) -> RigConfig:
    """Read and validate a rig TOML file; RigConfigError on any problem."""
    p = Path(path)
    text = read_text(p, RigConfigError)
    return _build(_top(loads(text, p, RigConfigError), p), text, p.parent, source_path=str(p))


def _build(f: Table, source: str, base_dir: Path | None, source_path: str = "") -> RigConfig:
    f.only(("name", "exciter", "can", "dbc", "nodes", "limits", "platform", "acquisition",
            "identity", "sim_clock"))
    sim_clock = f.field(RigConfig, "sim_clock")
    if sim_clock:
        from daq.timing import parse_address  # noqa: PLC0415 - the clock's wire format lives there
        try:
            parse_address(sim_clock)
        except ValueError as exc:
            raise f.err("sim_clock", str(exc)) from None
    ex = f.table("exciter", allowed=names(ExciterConfig))
    from daq.exciter import BACKENDS  # noqa: PLC0415 - registry lives with the drivers
    exciter = ex.build(ExciterConfig)
    if exciter.backend not in BACKENDS:
        raise ex.err("backend", f"unknown backend {exciter.backend!r} "
                     f"(known: {', '.join(sorted(BACKENDS))})")
    if 0 < exciter.watchdog_s < P.WDOG_MIN_S:
        raise ex.err("watchdog_s", f"must be 0 (off) or >= {P.WDOG_MIN_S:g} (got {exciter.watchdog_s:g})")
    if not exciter.url:
        raise ex.err("url", "must not be empty")
    if exciter.enable_line not in ENABLE_LINES:
        raise ex.err("enable_line", f"must be one of {', '.join(map(repr, ENABLE_LINES))} "
                     f"(got {exciter.enable_line!r})")
    if exciter.enable_polarity != "high":
        raise ex.err("enable_polarity", f"must be 'high' (got {exciter.enable_polarity!r}): the line "
                     "asserted enables the drive, so that a closed port, a dead process or an unplugged "
                     "cable (line de-asserted) inhibits it")
    can_kwargs = _can(f.table("can"))
    nodes_f = f.table("nodes", allowed=ROLES)
    nodes = {role: _node(nodes_f.table(role, allowed=names(NodeConfig))) for role in ROLES}
    if nodes["feet"].sample_rate_hz != nodes["head"].sample_rate_hz:
        raise nodes_f.err("head.sample_rate_hz", "must equal nodes.feet.sample_rate_hz (one sample clock)")
    for a in ("message", "node_id"):
        if getattr(nodes["feet"], a) == getattr(nodes["head"], a):
            raise nodes_f.err(f"head.{a}", f"must differ from nodes.feet.{a}")
    lim = f.table("limits", allowed=names(RigLimits))
    limits = lim.build(RigLimits)
    if limits.max_frequency_hz < limits.min_frequency_hz:
        raise lim.err("max_frequency_hz", f"must be >= limits.min_frequency_hz ({limits.min_frequency_hz:g})")
    platform = None
    if f.has("platform"):
        platform = _platform(f.table("platform", allowed=names(PlatformCalibration)))
    acq = f.table("acquisition", Table({}, f.file, f.error, "acquisition"),
                  allowed=("stream_timeout_s", "stuck_s"))
    dbc = f.value("dbc", str, "")
    dbc_path = DEFAULT_DBC if not dbc else Path(dbc) if base_dir is None else (base_dir / dbc)
    try:
        found = dbc_path.is_file()
    except OSError as exc:                       # e.g. a name longer than the file system holds
        raise f.err("dbc", f"cannot read ({exc.strerror or exc})") from None
    if not found:
        raise f.err("dbc", f"no such file {str(dbc_path)!r}")
    _check_messages(f, dbc_path, nodes)
    return RigConfig(exciter=exciter, can=can_kwargs, nodes=nodes, limits=limits, dbc_path=dbc_path,
                     platform=platform,
                     stream_timeout_s=acq.field(RigConfig, "stream_timeout_s"),
                     stuck_s=acq.field(RigConfig, "stuck_s"), name=f.field(RigConfig, "name"),
                     identity=f.field(RigConfig, "identity"), source=source, source_path=source_path,
                     sim_clock=sim_clock)


def _check_messages(f: Table, dbc_path: Path, nodes: dict[str, NodeConfig]) -> None:
    from daq.errors import DaqError  # noqa: PLC0415
    from daq.frames import check_accel_layout, load_dbc  # noqa: PLC0415

    try:
        db = load_dbc(dbc_path)
    except DaqError as exc:
        raise f.err("dbc", str(exc)) from None
    for role, node in nodes.items():
        try:
            check_accel_layout(db, node.message)
        except DaqError as exc:
            raise f.err(f"nodes.{role}.message", str(exc)) from None
        if node.status_message:
            try:
                db.get_message_by_name(node.status_message)
            except KeyError:
                raise f.err(f"nodes.{role}.status_message", f"no message {node.status_message!r} in the dbc") from None


def _can(c: Table) -> dict[str, Any]:
    global _CAN_INTERFACES
    if _CAN_INTERFACES is None:
        import can  # noqa: PLC0415

        _CAN_INTERFACES = set(can.interfaces.VALID_INTERFACES)
    interface = c.value("interface", str)
    if interface not in _CAN_INTERFACES:
        raise c.err("interface", f"not a python-can interface: {interface!r}")
    if interface == "udp_multicast":
        raise c.err("interface", "udp_multicast leaves loopback; use slcan, socketcand or serial")
    if "channel" not in c.data:
        raise c.err("channel", "missing")
    if not isinstance(c.data["channel"], (str, int)) or isinstance(c.data["channel"], bool):
        raise c.err("channel", f"must be a string or an integer (got {c.data['channel']!r})")
    out: dict[str, Any] = {"interface": interface, "channel": c.data["channel"]}
    if "bitrate" in c.data:
        out["bitrate"] = c.value("bitrate", int, bounds=Spec(ge=1, le=8_000_000))
    for k, v in c.data.items():  # interface-specific keyword arguments pass through
        if k in out:
            continue
        if not isinstance(v, (str, int, float, bool)):
            raise c.err(k, f"must be a string, number or boolean (got {type(v).__name__})")
        if isinstance(v, int) and not isinstance(v, bool):
            v = c.value(k, int, bounds=Spec(ge=-2**63, le=2**63 - 1))    # what a driver can take
        elif isinstance(v, float):
            v = c.value(k, float)                                         # finite
        out[k] = v
    return out


def _date(t: Table, k: str) -> str:
    """An optional date field (a TOML date or "YYYY-MM-DD") as an ISO string, "" when absent."""
    cal = t.data.get(k, "")
    if isinstance(cal, _dt.date):
        return cal.isoformat()
    if cal:
        cal = t.value(k, str)
        try:
            _dt.date.fromisoformat(cal)
        except ValueError:
            raise t.err(k, f"must be a date YYYY-MM-DD (got {cal!r})") from None
    return cal


def _node(n: Table) -> NodeConfig:
    return n.build(NodeConfig, calibration_date=_date(n, "calibration_date"))


def _platform(t: Table) -> PlatformCalibration:
    """[platform]: every number finite and within its bounds; a platform whose suspension
    and moving mass put its own resonance above the exciter's frequency range is a typo (a
    stiffness in N/mm, a mass in g), refused with the field named."""
    cal = t.build(PlatformCalibration, calibration_date=_date(t, "calibration_date"))
    f0 = math.sqrt(cal.stiffness_N_per_m / cal.moving_mass_kg) / (2 * math.pi)
    if f0 > P.FREQ_MAX_HZ:
        raise t.err("stiffness_N_per_m", f"{cal.stiffness_N_per_m:g} N/m with "
                    f"{cal.moving_mass_kg:g} kg puts the empty platform's resonance at "
                    f"{f0:.0f} Hz, above the exciter's {P.FREQ_MAX_HZ:g} Hz: wrong unit?")
    return cal
