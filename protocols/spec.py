"""Protocol files (TOML): load, validate, and hold a sweep protocol as frozen data.

A protocol says *what* to do (levels, frequencies, settle/measure/rest rules, limits); the plan
(:mod:`protocols.plan`) resolves it into steps and the engine executes them. Every mistake in a
file is one :class:`ProtocolFileError` line ``"<file>: <field.path>: <reason>"`` raised before
anything moves. Besides what a file says, the software has absolute ceilings of its own
(:data:`CEILINGS`) that no file can lift (e.g. 1.5 g or 200 Hz is refused), and
:func:`check_against_rig` refuses steps a given rig cannot do (drive, displacement).
Units: SI inside (m/s² peak, Hz, s, V peak); g only at the edges (g = 9.80665 m/s²).
The fields and their units are documented in ``docs/protocols.md``.
"""
from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass, fields
from typing import Any

from tomlfields import FieldError, Spec, Table, is_file, loads, names, read_text, spec

G_M_S2 = 9.80665
PROTOCOLS_DIR = pathlib.Path(__file__).resolve().parent
LEVEL_UNITS = {"g_peak": G_M_S2, "g_rms": G_M_S2 * math.sqrt(2.0),
               "m_s2_peak": 1.0, "m_s2_rms": math.sqrt(2.0)}   # factor to m/s² peak

#: Absolute safety ceilings of the software, independent of any file or rig.
CEILINGS = {
    "level_m_s2_peak": 1.0 * G_M_S2,      # feet level <= 1.0 g peak
    "frequency_min_hz": 1.0, "frequency_max_hz": 80.0,
    "platform_limit_m_s2_peak": 1.5 * G_M_S2, "head_limit_m_s2_peak": 3.0 * G_M_S2,
    "head_feet_ratio_max": 10.0, "abort_band_db": 6.0, "level_tolerance": 0.10,
    "max_drive_v_peak": 10.0, "ramp_rate_v_per_s": 20.0, "ramp_rate_min_v_per_s": 0.01,
    "step_s": 600.0, "rest_s": 3600.0, "steps": 500,
    "a8_limit_m_s2": 1.15, "vdv_limit_m_s175": 21.0,          # EU 2002/44/EC limit values
    "session_s": 8 * 3600.0,     # the shortest a protocol can take (steps + rests) <= 8 h
}
#: Texts of a protocol that are printed (its name): at most this many UTF-8 bytes, printable.
NAME_MAX_BYTES = 200


class ProtocolFileError(FieldError):
    """A mistake in a protocol file. ``str()`` is one line: ``<file>: <field.path>: <reason>``."""


STEP_S, REST_S = CEILINGS["step_s"], CEILINGS["rest_s"]
MPS2 = " m/s² peak"
#: Settle time from the model, when neither model_fraction nor model_tau_multiple is given.
DEFAULT_TAU_MULTIPLE = 5.0


@dataclass(frozen=True)
class Level:
    value: float = spec(gt=0)        # as written in the file, in `unit`
    unit: str = spec()               # g_peak | g_rms | m_s2_peak | m_s2_rms
    m_s2_peak: float = spec()        # the target feet acceleration, m/s² peak (computed)


@dataclass(frozen=True)
class Settle:
    # at least this many cycles of the step's frequency, after convergence
    cycles: float = spec(0.0, ge=0)
    seconds: float = spec(0.0, ge=0, ceiling=STEP_S)   # and at least this long, s
    from_model: bool = False         # also wait as long as the predicting model says (one of:)
    model_fraction: float | None = spec(None, gt=0, ceiling=0.5)   # head transient below this, or
    model_tau_multiple: float | None = spec(None, gt=0, ceiling=20.0)  # times the slowest decay
    # cap on the model-derived settle time, s (None: CEILINGS["step_s"])
    max_seconds: float | None = spec(None, gt=0, ceiling=STEP_S)


@dataclass(frozen=True, kw_only=True)
class Measure:
    cycles: float = spec(0.0, ge=0)                  # minimum dwell: at least this many cycles ...
    seconds: float = spec(0.0, ge=0, ceiling=STEP_S)  # ... and at least this long, s
    # relative standard uncertainty of |H/F| to reach, or None
    target_uncertainty: float | None = spec(None, gt=0, ceiling=0.5)
    # longest dwell when a target is set (else = the minimum dwell), s
    max_seconds: float = spec(gt=0, ceiling=STEP_S)
    expected_snr_db: float = spec(40.0, gt=0, ceiling=120.0)   # head SNR assumed for a target, dB


@dataclass(frozen=True, kw_only=True)
class Rest:
    after_steps: int | None = spec(None, gt=0, ceiling=CEILINGS["steps"])            # rest after this many steps since the last ...
    after_exposure_s: float | None = spec(None, gt=0)     # ... or after this much motion time, s
    duration_s: float = spec(gt=0, ceiling=REST_S, unit=" s")   # length of each rest (drive off), s


@dataclass(frozen=True)
class ProtocolLimits:
    """The protocol's abort limits, watched on every block (the rig's own are daq's RigLimits)."""

    # abort if the feet/platform acceleration exceeds this, m/s² peak
    platform_m_s2_peak: float = spec(gt=0, ceiling=CEILINGS["platform_limit_m_s2_peak"], unit=MPS2)
    # abort if the head acceleration exceeds this, m/s² peak
    head_m_s2_peak: float = spec(gt=0, ceiling=CEILINGS["head_limit_m_s2_peak"], unit=MPS2)
    # abort if |head|/|feet| exceeds this
    head_feet_ratio_max: float = spec(gt=0, ceiling=CEILINGS["head_feet_ratio_max"])
    # abort if the feet level leaves target ± this band, dB
    abort_band_db: float = spec(gt=0, ceiling=CEILINGS["abort_band_db"], unit=" dB")


@dataclass(frozen=True)
class ExposureLimits:
    """Daily-dose limits; the defaults are the EU's (Directive 2002/44/EC, whole body)."""

    a8_action_m_s2: float = spec(0.5, gt=0)           # warn above this daily A(8), m/s²
    a8_limit_m_s2: float = spec(1.15, gt=0, ceiling=CEILINGS["a8_limit_m_s2"])   # refuse above, m/s²
    vdv_action_m_s175: float = spec(9.1, gt=0)        # warn above this daily VDV, m/s^1.75
    vdv_limit_m_s175: float = spec(21.0, gt=0, ceiling=CEILINGS["vdv_limit_m_s175"])  # refuse above


EU_EXPOSURE = {f.name: f.default for f in fields(ExposureLimits)}


@dataclass(frozen=True, eq=False, kw_only=True)
class Protocol:
    name: str = spec(printable=True, max_bytes=NAME_MAX_BYTES)
    description: str = ""
    level: Level
    frequencies_hz: tuple[float, ...]   # resolved, in sweep order
    level_tolerance: float = spec(gt=0, ceiling=CEILINGS["level_tolerance"])  # fraction, e.g. 0.02
    settle: Settle
    measure: Measure
    ramp_rate_v_per_s: float = spec(gt=0, floor=CEILINGS["ramp_rate_min_v_per_s"],
                                    ceiling=CEILINGS["ramp_rate_v_per_s"], unit=" V/s")  # V/s
    max_drive_v_peak: float = spec(gt=0, ceiling=CEILINGS["max_drive_v_peak"], unit=" V peak")
    # a step that cannot reach its level (drive ceiling, level loop, its motion bound):
    # "stop" the sweep (a fault, the default) or "skip" it (ramp down, record why, go on)
    on_unreachable_step: str = spec("stop")
    rest: Rest | None
    limits: ProtocolLimits
    exposure: ExposureLimits
    source_text: str = ""
    source_path: pathlib.Path | None = None

    @property
    def level_m_s2_peak(self) -> float:
        return self.level.m_s2_peak


def parse_protocol(text: str, source: str | pathlib.Path = "<string>",
                   source_path: pathlib.Path | None = None) -> Protocol:
    """Validate protocol TOML text; raises :class:`ProtocolFileError`."""
    file = str(source)
    top = Table(loads(text, file, ProtocolFileError), file, ProtocolFileError).only(_TOP_KEYS)
    return Protocol(**_parse_tables(top), source_text=text, source_path=source_path)


_TOP_KEYS = ("name", "description", "level", "frequencies", "level_tolerance", "settle",
             "measure", "ramp_rate_v_per_s", "max_drive_v_peak", "on_unreachable_step", "rest",
             "limits", "exposure")
#: What ``on_unreachable_step`` may say (see ``docs/protocols.md``).
UNREACHABLE_STEP_ACTIONS = ("stop", "skip")
_BAND = Spec(gt=0, floor=CEILINGS["frequency_min_hz"], ceiling=CEILINGS["frequency_max_hz"],
             unit=" Hz (frequencies must be within 1-80 Hz)")


def _frequencies(t: Table) -> tuple[tuple[float, ...], str, tuple[float, ...]]:
    """(the sweep's frequencies, the form used, the start/stop grid (empty for values_hz))."""
    forms = [k for k in ("values_hz", "step_hz", "per_octave") if t.has(k)]
    if len(forms) != 1:
        raise t.err("values_hz" if not forms else forms[1], "give exactly one of values_hz, "
                    "start_hz/stop_hz/step_hz, start_hz/stop_hz/per_octave")
    if forms[0] == "values_hz":
        if t.has("start_hz") or t.has("stop_hz"):
            raise t.err("start_hz" if t.has("start_hz") else "stop_hz", "not used with values_hz")
        points = list(t.numbers("values_hz", _BAND))
    else:
        f0, f1 = t.value("start_hz", float, bounds=_BAND), t.value("stop_hz", float, bounds=_BAND)
        if f1 <= f0:
            raise t.err("stop_hz", f"must be greater than start_hz ({f1:g} <= {f0:g})")
        if forms[0] == "step_hz":
            d = t.value("step_hz", float, bounds=Spec(gt=0))
            span = (f1 - f0) / d                       # may be 1e300: never make that list
            if span + 1 > CEILINGS["steps"]:
                raise t.err("step_hz", f"{d:g} Hz from {f0:g} to {f1:g} Hz makes {span + 1:.4g} "
                            f"steps; beyond the software's ceiling of {CEILINGS['steps']}")
            n = int(math.floor(span * (1 + 1e-9)))
            points = [f0 + k * d for k in range(n + 1)]
        else:
            per = t.value("per_octave", int, bounds=Spec(gt=0, ceiling=48))
            n = int(math.floor(per * math.log2(f1 / f0) * (1 + 1e-9)))
            points = [round(f0 * 2.0 ** (k / per), 2) for k in range(n + 1)]
        points.append(f1)                                   # stop is always a step
    grid = tuple(points) if forms[0] != "values_hz" else ()
    if t.has("refine_hz"):
        points += t.numbers("refine_hz", _BAND)
    order = t.value("order", str, "ascending")
    if order not in ("ascending", "descending"):
        raise t.err("order", f"must be \"ascending\" or \"descending\", got {order!r}")
    out = sorted({round(f, 3) for f in points}, reverse=order == "descending")
    if len(out) > CEILINGS["steps"]:
        raise t.err("values_hz" if forms[0] == "values_hz" else forms[0],
                    f"{len(out)} steps is beyond the software's ceiling of {CEILINGS['steps']}")
    return tuple(out), forms[0], grid


def _check_arithmetic(t: Table, form: str, grid: tuple[float, ...], freqs: tuple[float, ...],
                      settle: Settle, measure: Measure, rest: Rest | None) -> None:
    """Refuse a grid finer than a measurement resolves, and a sweep longer than a session.

    A measurement of T seconds resolves frequencies 1/T apart (its minimum dwell: cycles/f or
    seconds, the longer); a start/stop grid whose step (or whose last step before stop_hz) is
    finer than that at the step's upper frequency measures nothing new. The shortest a protocol
    can take (each step's minimum settle and dwell, plus the rests after_steps asks for) must be
    within CEILINGS["session_s"] (8 h, the reference period of the daily exposure A(8)).
    """
    def dwell(f: float) -> float:
        return max(measure.cycles / f, measure.seconds)
    points = sorted({round(f, 3) for f in grid})
    for i, (lo, hi) in enumerate(zip(points, points[1:])):
        resolution = 1.0 / dwell(hi)
        if hi - lo < resolution * (1 - 1e-9):
            last = i == len(points) - 2 and i > 0 and hi - lo < points[i] - points[i - 1]
            raise t.err("stop_hz" if last else form,
                        f"{lo:g} -> {hi:g} Hz is a step of {hi - lo:.4g} Hz, finer than a "
                        f"measurement resolves ({resolution:.3g} Hz = 1 / its minimum dwell "
                        f"{dwell(hi):.3g} s at {hi:g} Hz); widen the step or lengthen [measure]")
    shortest = sum(max(settle.cycles / f, settle.seconds) + dwell(f) for f in freqs)
    if rest is not None and rest.after_steps:
        shortest += (len(freqs) - 1) // rest.after_steps * rest.duration_s
    if shortest > CEILINGS["session_s"]:
        raise t.err(form, f"{len(freqs)} steps take at least {shortest / 3600:.3g} h (each "
                    "step's minimum settle and dwell, and the rests); beyond the software's "
                    f"ceiling of {CEILINGS['session_s'] / 3600:g} h for one session")


def _parse_tables(top: Table) -> dict[str, Any]:
    name = top.field(Protocol, "name").strip()
    if not name:
        raise top.err("name", "must not be empty")
    lv = top.table("level", allowed=("value", "unit"))
    unit = lv.field(Level, "unit")
    if unit not in LEVEL_UNITS:
        raise lv.err("unit", f"must be one of {', '.join(LEVEL_UNITS)}, got {unit!r}")
    value = lv.field(Level, "value")
    level = Level(value=value, unit=unit, m_s2_peak=value * LEVEL_UNITS[unit])
    if level.m_s2_peak > CEILINGS["level_m_s2_peak"] * (1 + 1e-12):
        raise lv.err("value", f"{value:g} {unit} ({level.m_s2_peak:.4g} m/s², "
                     f"{level.m_s2_peak / G_M_S2:.3g} g peak) is beyond the software's safety "
                     "ceiling of 1.0 g peak")
    ft = top.table("frequencies", allowed=(
        "values_hz", "start_hz", "stop_hz", "step_hz", "per_octave", "refine_hz", "order"))
    freqs, form, grid = _frequencies(ft)
    f_min = min(freqs)
    tol = top.field(Protocol, "level_tolerance")
    settle = _settle(top.table("settle", allowed=names(Settle)), f_min)
    measure = _measure(top.table("measure", allowed=names(Measure)), f_min)

    rest = None
    rt = top.table("rest", None, allowed=names(Rest))
    if rt is not None:
        rest = rt.build(Rest)
        if rest.after_steps is None and rest.after_exposure_s is None:
            raise rt.err("after_steps", "give after_steps or after_exposure_s (or both)")

    _check_arithmetic(ft, form, grid, freqs, settle, measure, rest)

    lt = top.table("limits", allowed=names(ProtocolLimits))
    limits = lt.build(ProtocolLimits)
    held = level.m_s2_peak * (1 + tol)
    if limits.platform_m_s2_peak < held:
        raise lt.err("platform_m_s2_peak", f"{limits.platform_m_s2_peak:g} is below the level "
                     f"{level.m_s2_peak:.4g} m/s² peak x (1 + level_tolerance) = {held:.4g}")
    tol_db = 20 * math.log10(1 + tol)
    if limits.abort_band_db <= tol_db:
        raise lt.err("abort_band_db", f"{limits.abort_band_db:g} dB must be wider than "
                     f"level_tolerance {tol:g} ({tol_db:.3g} dB)")

    et = top.table("exposure", Table({}, top.file, top.error, "exposure"),
                   allowed=names(ExposureLimits))
    exposure = et.build(ExposureLimits)
    for act, lim in (("a8_action_m_s2", "a8_limit_m_s2"), ("vdv_action_m_s175", "vdv_limit_m_s175")):
        a, b = getattr(exposure, act), getattr(exposure, lim)
        if a > b:
            raise et.err(act, f"{a:g} must be <= {lim} {b:g}")
    on_unreachable = top.field(Protocol, "on_unreachable_step")
    if on_unreachable not in UNREACHABLE_STEP_ACTIONS:
        raise top.err("on_unreachable_step", "must be \"stop\" or \"skip\", got "
                      f"{on_unreachable!r}")
    return dict(name=name, description=top.field(Protocol, "description"), level=level,
                frequencies_hz=freqs, level_tolerance=tol, settle=settle, measure=measure,
                ramp_rate_v_per_s=top.field(Protocol, "ramp_rate_v_per_s"),
                max_drive_v_peak=top.field(Protocol, "max_drive_v_peak"),
                on_unreachable_step=on_unreachable, rest=rest, limits=limits, exposure=exposure)


def _settle(st: Table, f_min: float) -> Settle:
    from_model = st.field(Settle, "from_model")
    for k in ("model_fraction", "model_tau_multiple", "max_seconds"):
        if st.has(k) and not from_model:
            raise st.err(k, "only used with from_model = true")
    if st.has("model_fraction") and st.has("model_tau_multiple"):
        raise st.err("model_tau_multiple", "give model_fraction or model_tau_multiple, not both")
    model_only = from_model and not st.has("model_fraction")
    settle = st.build(Settle, model_tau_multiple=st.field(
        Settle, "model_tau_multiple", DEFAULT_TAU_MULTIPLE if model_only else None))
    if settle.cycles <= 0 and settle.seconds <= 0 and not settle.from_model:
        raise st.err("cycles", "give cycles or seconds > 0 (or from_model = true)")
    if settle.cycles / f_min > STEP_S:
        raise st.err("cycles", f"{settle.cycles:g} cycles at {f_min:g} Hz is beyond the software's "
                     f"ceiling of {STEP_S:g} s per step")
    return settle


def _measure(ms: Table, f_min: float) -> Measure:
    cycles, seconds = ms.field(Measure, "cycles"), ms.field(Measure, "seconds")
    target = ms.field(Measure, "target_uncertainty")
    if cycles <= 0 and seconds <= 0 and target is None:
        raise ms.err("cycles", "give cycles or seconds > 0, or target_uncertainty")
    min_dwell = max(cycles / f_min, seconds)
    if min_dwell > STEP_S:
        raise ms.err("cycles", f"a {min_dwell:g} s dwell at {f_min:g} Hz is beyond the software's "
                     f"ceiling of {STEP_S:g} s per step")
    if target is not None:
        longest = ms.field(Measure, "max_seconds")
        if longest < min_dwell:
            raise ms.err("max_seconds", f"must be >= the minimum dwell {min_dwell:g} s "
                         f"(cycles/seconds at {f_min:g} Hz)")
    elif ms.has("max_seconds"):
        raise ms.err("max_seconds", "only used with target_uncertainty")
    else:
        longest = min_dwell
    return ms.build(Measure, cycles=cycles, seconds=seconds, target_uncertainty=target,
                    max_seconds=longest)


def shipped_protocols() -> dict[str, pathlib.Path]:
    """name -> path of the protocol files shipped in ``protocols/`` (``standard``, ``quick``)."""
    return {p.stem: p for p in sorted(PROTOCOLS_DIR.glob("*.toml"))}


def load_protocol(name_or_path: str | pathlib.Path) -> Protocol:
    """Read and validate a protocol: a shipped name (``"standard"``, ``"quick"``) or a TOML path."""
    shipped = shipped_protocols()
    if not isinstance(name_or_path, pathlib.Path) and str(name_or_path) in shipped:
        p = shipped[str(name_or_path)]
    else:
        p = pathlib.Path(name_or_path)
    if not is_file(p, ProtocolFileError):
        why = "is not a regular file" if p.exists() else \
            f"not found (not a file and not a shipped protocol: {', '.join(shipped)})"
        raise ProtocolFileError(p, "file", why)
    text = read_text(p, ProtocolFileError)
    return parse_protocol(text, p, p)


def check_against_rig(protocol: Protocol, limits: Any) -> None:
    """Refuse a protocol whose steps a rig cannot do; raises :class:`ProtocolFileError`.

    ``limits``: a ``daq.config.RigLimits`` (or a ``RigConfig``, whose ``.limits`` is used), or any
    object or mapping with those names: ``max_displacement_m_peak`` (platform, m peak),
    ``max_drive_v_peak`` (V peak), ``min_frequency_hz``/``max_frequency_hz``,
    ``max_feet_m_s2_peak`` (alias ``max_acceleration_m_s2_peak``); absent ones are not checked.
    A step's peak displacement is a/(2πf)² at the highest level the engine holds,
    a·(1 + level_tolerance).
    """
    if not isinstance(limits, dict) and hasattr(limits, "limits"):
        limits = limits.limits

    def get(*names):
        for name in names:
            v = limits.get(name) if isinstance(limits, dict) else getattr(limits, name, None)
            if v is not None:
                return float(v)
        return None

    file = str(protocol.source_path or protocol.name)
    max_drive = get("max_drive_v_peak")
    if max_drive is not None and protocol.max_drive_v_peak > max_drive:
        raise ProtocolFileError(file, "max_drive_v_peak", f"{protocol.max_drive_v_peak:g} V peak is "
                                f"beyond the rig's max_drive_v_peak {max_drive:g} V")
    a = protocol.level_m_s2_peak * (1.0 + protocol.level_tolerance)
    a_max = get("max_feet_m_s2_peak", "max_acceleration_m_s2_peak")
    if a_max is not None and a > a_max:
        raise ProtocolFileError(file, "level", f"{a:.4g} m/s² peak (incl. tolerance) is beyond the "
                                f"rig's max_feet_m_s2_peak {a_max:g}")
    x_max, f_lo, f_hi = get("max_displacement_m_peak"), get("min_frequency_hz"), get("max_frequency_hz")
    for f in protocol.frequencies_hz:
        if (f_lo is not None and f < f_lo) or (f_hi is not None and f > f_hi):
            raise ProtocolFileError(file, "frequencies", f"{f:g} Hz is outside the rig's range "
                                    f"{f_lo if f_lo is not None else 0:g}-{f_hi if f_hi is not None else math.inf:g} Hz")
        if x_max is not None:
            x = a / (2.0 * math.pi * f) ** 2
            if x > x_max:
                raise ProtocolFileError(file, "frequencies", f"{f:g} Hz needs {x * 1e3:.1f} mm peak "
                                        f"displacement at {a:.3g} m/s² peak, beyond the rig's "
                                        f"max_displacement_m_peak {x_max * 1e3:.1f} mm")
