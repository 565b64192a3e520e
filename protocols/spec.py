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
import tomllib
from dataclasses import dataclass
from typing import Any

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
}
EU_EXPOSURE = {"a8_action_m_s2": 0.5, "a8_limit_m_s2": 1.15,
               "vdv_action_m_s175": 9.1, "vdv_limit_m_s175": 21.0}


class ProtocolFileError(ValueError):
    """A mistake in a protocol file. ``str()`` is one line: ``<file>: <field.path>: <reason>``."""

    user_error = True

    def __init__(self, file: str | pathlib.Path, key: str, reason: str):
        self.file, self.key, self.reason = str(file), key, reason
        super().__init__(" ".join(f"{self.file}: {key}: {reason}".split()))


@dataclass(frozen=True)
class Level:
    value: float             # as written in the file, in `unit`
    unit: str                # g_peak | g_rms | m_s2_peak | m_s2_rms
    m_s2_peak: float         # the target feet acceleration, m/s² peak


@dataclass(frozen=True)
class Settle:
    cycles: float            # at least this many cycles of the step's frequency, after convergence
    seconds: float           # and at least this long, s
    from_model: bool         # also wait as long as the predicting model says (one of the two:)
    model_fraction: float | None      # until its head transient is below this fraction, or
    model_tau_multiple: float | None  # this many times its slowest decay time constant
    max_seconds: float | None   # cap on the model-derived settle time, s (None: CEILINGS["step_s"])


@dataclass(frozen=True)
class Measure:
    cycles: float            # minimum dwell: at least this many cycles ...
    seconds: float           # ... and at least this long, s
    target_uncertainty: float | None   # relative standard uncertainty of |H/F| to reach, or None
    max_seconds: float       # longest dwell when a target is set (else = the minimum dwell), s
    expected_snr_db: float   # head SNR assumed for predicting the dwell of a target, dB


@dataclass(frozen=True)
class Rest:
    after_steps: int | None        # rest after this many steps since the last rest ...
    after_exposure_s: float | None  # ... or once this much motion time has accumulated, s
    duration_s: float              # length of each rest (drive off), s


@dataclass(frozen=True)
class Limits:
    platform_m_s2_peak: float     # abort if the feet/platform acceleration exceeds this, m/s² peak
    head_m_s2_peak: float         # abort if the head acceleration exceeds this, m/s² peak
    head_feet_ratio_max: float    # abort if |head|/|feet| exceeds this
    abort_band_db: float          # abort if the feet level leaves target ± this band, dB


@dataclass(frozen=True)
class ExposureLimits:
    a8_action_m_s2: float         # warn above this daily A(8), m/s² (EU: 0.5)
    a8_limit_m_s2: float          # refuse above this daily A(8), m/s² (EU: 1.15)
    vdv_action_m_s175: float      # warn above this daily VDV, m/s^1.75 (EU: 9.1)
    vdv_limit_m_s175: float       # refuse above this daily VDV, m/s^1.75 (EU: 21)


@dataclass(frozen=True, eq=False)
class Protocol:
    name: str
    description: str
    level: Level
    frequencies_hz: tuple[float, ...]   # resolved, in sweep order
    level_tolerance: float              # fraction of the target, e.g. 0.02
    settle: Settle
    measure: Measure
    ramp_rate_v_per_s: float            # drive slew, V/s
    max_drive_v_peak: float             # drive ceiling, V peak
    rest: Rest | None
    limits: Limits
    exposure: ExposureLimits
    source_text: str = ""
    source_path: pathlib.Path | None = None

    @property
    def level_m_s2_peak(self) -> float:
        return self.level.m_s2_peak


class _Table:
    """A TOML table being validated: tracks its path, refuses unknown keys."""

    def __init__(self, file: str, path: str, data: Any, allowed: tuple[str, ...]):
        self.file, self.path = file, path
        if not isinstance(data, dict):
            raise ProtocolFileError(file, path or "file", f"must be a table, got {type(data).__name__}")
        for k in data:
            if k not in allowed:
                raise ProtocolFileError(file, self.key(k), f"unknown key (allowed: {', '.join(allowed)})")
        self.data = data

    def key(self, k: str) -> str:
        return f"{self.path}.{k}" if self.path else k

    def err(self, k: str, reason: str) -> ProtocolFileError:
        return ProtocolFileError(self.file, self.key(k), reason)

    def has(self, k: str) -> bool:
        return k in self.data

    def table(self, k: str, allowed: tuple[str, ...], required: bool = True) -> "_Table | None":
        if k not in self.data:
            if required:
                raise self.err(k, "missing (required table)")
            return None
        return _Table(self.file, self.key(k), self.data[k], allowed)

    def string(self, k: str, default: str | None = None) -> str:
        if k not in self.data:
            if default is None:
                raise self.err(k, "missing (required)")
            return default
        v = self.data[k]
        if not isinstance(v, str):
            raise self.err(k, f"must be a string, got {type(v).__name__} {v!r}")
        return v

    def boolean(self, k: str, default: bool) -> bool:
        v = self.data.get(k, default)
        if not isinstance(v, bool):
            raise self.err(k, f"must be true or false, got {type(v).__name__} {v!r}")
        return v

    def number(self, k: str, default: float | None = None, *, positive: bool = True,
               integer: bool = False, ceiling: float | None = None, floor: float | None = None,
               what: str = "") -> float:
        if k not in self.data:
            if default is None:
                raise self.err(k, "missing (required)")
            return default
        return _number(self.err, k, self.data[k], positive=positive, integer=integer,
                       ceiling=ceiling, floor=floor, what=what)

    def numbers(self, k: str, **kw) -> tuple[float, ...]:
        v = self.data[k]
        if not isinstance(v, list) or not v:
            raise self.err(k, f"must be a non-empty list of numbers, got {v!r}")
        return tuple(_number(lambda _k, r: self.err(f"{k}[{i}]", r), k, x, **kw)
                     for i, x in enumerate(v))


def _number(err, k, v, *, positive=True, integer=False, ceiling=None, floor=None, what=""):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise err(k, f"must be a number, got {type(v).__name__} {v!r}")
    if integer and not (isinstance(v, int) or float(v).is_integer()):
        raise err(k, f"must be a whole number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise err(k, f"must be finite, got {v!r}")
    if positive and x <= 0:
        raise err(k, f"must be > 0 (got {v!r})")
    if not positive and x < 0:
        raise err(k, f"must be >= 0 (got {v!r})")
    if floor is not None and x < floor:
        raise err(k, f"{v!r} is below the software's safety floor {floor:g}{what}")
    if ceiling is not None and x > ceiling:
        raise err(k, f"{v!r} is beyond the software's safety ceiling {ceiling:g}{what}")
    return x


def parse_protocol(text: str, source: str | pathlib.Path = "<string>",
                   source_path: pathlib.Path | None = None) -> Protocol:
    """Validate protocol TOML text; raises :class:`ProtocolFileError`."""
    file = str(source)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProtocolFileError(file, "file", f"is not valid TOML ({exc})") from None
    fields = _parse_tables(_Table(file, "", data, _TOP_KEYS))
    return Protocol(**fields, source_text=text, source_path=source_path)


_TOP_KEYS = ("name", "description", "level", "frequencies", "level_tolerance", "settle",
             "measure", "ramp_rate_v_per_s", "max_drive_v_peak", "rest", "limits", "exposure")


def _frequencies(t: _Table) -> tuple[float, ...]:
    lo, hi = CEILINGS["frequency_min_hz"], CEILINGS["frequency_max_hz"]
    band = dict(floor=lo, ceiling=hi, what=" Hz (frequencies must be within 1-80 Hz)")
    forms = [k for k in ("values_hz", "step_hz", "per_octave") if t.has(k)]
    if len(forms) != 1:
        raise t.err("values_hz" if not forms else forms[1], "give exactly one of values_hz, "
                    "start_hz/stop_hz/step_hz, start_hz/stop_hz/per_octave")
    if forms[0] == "values_hz":
        if t.has("start_hz") or t.has("stop_hz"):
            raise t.err("start_hz" if t.has("start_hz") else "stop_hz", "not used with values_hz")
        points = list(t.numbers("values_hz", **band))
    else:
        f0, f1 = t.number("start_hz", **band), t.number("stop_hz", **band)
        if f1 <= f0:
            raise t.err("stop_hz", f"must be greater than start_hz ({f1:g} <= {f0:g})")
        if forms[0] == "step_hz":
            d = t.number("step_hz")
            n = int(math.floor((f1 - f0) / d * (1 + 1e-9))) if (f1 - f0) / d < 10_000 else 10_000
            points = [f0 + k * d for k in range(n + 1)]
        else:
            per = t.number("per_octave", integer=True, ceiling=48)
            n = int(math.floor(per * math.log2(f1 / f0) * (1 + 1e-9)))
            points = [round(f0 * 2.0 ** (k / per), 2) for k in range(n + 1)]
        points.append(f1)                                   # stop is always a step
    if t.has("refine_hz"):
        points += t.numbers("refine_hz", **band)
    order = t.string("order", "ascending")
    if order not in ("ascending", "descending"):
        raise t.err("order", f"must be \"ascending\" or \"descending\", got {order!r}")
    out = sorted({round(f, 3) for f in points}, reverse=order == "descending")
    if len(out) > CEILINGS["steps"]:
        raise t.err("values_hz" if forms[0] == "values_hz" else forms[0],
                    f"{len(out)} steps is beyond the software's ceiling of {CEILINGS['steps']}")
    return tuple(out)


def _parse_tables(top: _Table) -> dict[str, Any]:
    file, step_s = top.file, CEILINGS["step_s"]
    name = top.string("name").strip()
    if not name:
        raise top.err("name", "must not be empty")
    lv = top.table("level", ("value", "unit"))
    unit = lv.string("unit")
    if unit not in LEVEL_UNITS:
        raise lv.err("unit", f"must be one of {', '.join(LEVEL_UNITS)}, got {unit!r}")
    value = lv.number("value")
    level_m_s2 = value * LEVEL_UNITS[unit]
    if level_m_s2 > CEILINGS["level_m_s2_peak"] * (1 + 1e-12):
        raise lv.err("value", f"{value:g} {unit} ({level_m_s2:.4g} m/s², {level_m_s2 / G_M_S2:.3g} g "
                     "peak) is beyond the software's safety ceiling of 1.0 g peak")
    freqs = _frequencies(top.table("frequencies", ("values_hz", "start_hz", "stop_hz", "step_hz",
                                                   "per_octave", "refine_hz", "order")))
    f_min = min(freqs)
    tol = top.number("level_tolerance", ceiling=CEILINGS["level_tolerance"])

    st = top.table("settle", ("cycles", "seconds", "from_model", "model_fraction",
                              "model_tau_multiple", "max_seconds"))
    from_model = st.boolean("from_model", False)
    for k in ("model_fraction", "model_tau_multiple", "max_seconds"):
        if st.has(k) and not from_model:
            raise st.err(k, "only used with from_model = true")
    if st.has("model_fraction") and st.has("model_tau_multiple"):
        raise st.err("model_tau_multiple", "give model_fraction or model_tau_multiple, not both")
    frac = st.number("model_fraction", ceiling=0.5) if st.has("model_fraction") else None
    settle = Settle(cycles=st.number("cycles", 0.0, positive=False),
                    seconds=st.number("seconds", 0.0, positive=False, ceiling=step_s),
                    from_model=from_model, model_fraction=frac,
                    model_tau_multiple=None if (frac is not None or not from_model)
                    else st.number("model_tau_multiple", 5.0, ceiling=20.0),
                    max_seconds=st.number("max_seconds", ceiling=step_s)
                    if st.has("max_seconds") else None)
    if settle.cycles <= 0 and settle.seconds <= 0 and not settle.from_model:
        raise st.err("cycles", "give cycles or seconds > 0 (or from_model = true)")
    if settle.cycles / f_min > step_s:
        raise st.err("cycles", f"{settle.cycles:g} cycles at {f_min:g} Hz is beyond the software's "
                     f"ceiling of {step_s:g} s per step")

    ms = top.table("measure", ("cycles", "seconds", "target_uncertainty", "max_seconds",
                               "expected_snr_db"))
    m_cyc = ms.number("cycles", 0.0, positive=False)
    m_sec = ms.number("seconds", 0.0, positive=False, ceiling=step_s)
    target = ms.number("target_uncertainty", ceiling=0.5) if ms.has("target_uncertainty") else None
    if m_cyc <= 0 and m_sec <= 0 and target is None:
        raise ms.err("cycles", "give cycles or seconds > 0, or target_uncertainty")
    min_dwell = max(m_cyc / f_min, m_sec)
    if min_dwell > step_s:
        raise ms.err("cycles", f"a {min_dwell:g} s dwell at {f_min:g} Hz is beyond the software's "
                     f"ceiling of {step_s:g} s per step")
    if target is not None:
        m_max = ms.number("max_seconds", ceiling=step_s)
        if m_max < min_dwell:
            raise ms.err("max_seconds", f"must be >= the minimum dwell {min_dwell:g} s "
                         f"(cycles/seconds at {f_min:g} Hz)")
    elif ms.has("max_seconds"):
        raise ms.err("max_seconds", "only used with target_uncertainty")
    else:
        m_max = min_dwell
    measure = Measure(m_cyc, m_sec, target, m_max,
                      ms.number("expected_snr_db", 40.0, floor=0.0, ceiling=120.0))

    ramp = top.number("ramp_rate_v_per_s", floor=CEILINGS["ramp_rate_min_v_per_s"],
                      ceiling=CEILINGS["ramp_rate_v_per_s"], what=" V/s")
    drive = top.number("max_drive_v_peak", ceiling=CEILINGS["max_drive_v_peak"], what=" V peak")

    rest = None
    rt = top.table("rest", ("after_steps", "after_exposure_s", "duration_s"), required=False)
    if rt is not None:
        rest = Rest(int(rt.number("after_steps", integer=True)) if rt.has("after_steps") else None,
                    rt.number("after_exposure_s") if rt.has("after_exposure_s") else None,
                    rt.number("duration_s", ceiling=CEILINGS["rest_s"], what=" s"))
        if rest.after_steps is None and rest.after_exposure_s is None:
            raise rt.err("after_steps", "give after_steps or after_exposure_s (or both)")

    lt = top.table("limits", ("platform_m_s2_peak", "head_m_s2_peak", "head_feet_ratio_max",
                              "abort_band_db"))
    limits = Limits(
        lt.number("platform_m_s2_peak", ceiling=CEILINGS["platform_limit_m_s2_peak"], what=" m/s² peak"),
        lt.number("head_m_s2_peak", ceiling=CEILINGS["head_limit_m_s2_peak"], what=" m/s² peak"),
        lt.number("head_feet_ratio_max", ceiling=CEILINGS["head_feet_ratio_max"]),
        lt.number("abort_band_db", ceiling=CEILINGS["abort_band_db"], what=" dB"))
    held = level_m_s2 * (1 + tol)
    if limits.platform_m_s2_peak < held:
        raise lt.err("platform_m_s2_peak", f"{limits.platform_m_s2_peak:g} is below the level "
                     f"{level_m_s2:.4g} m/s² peak x (1 + level_tolerance) = {held:.4g}")
    tol_db = 20 * math.log10(1 + tol)
    if limits.abort_band_db <= tol_db:
        raise lt.err("abort_band_db", f"{limits.abort_band_db:g} dB must be wider than "
                     f"level_tolerance {tol:g} ({tol_db:.3g} dB)")

    et = top.table("exposure", tuple(EU_EXPOSURE), required=False)
    ex = {k: (et.number(k, v, ceiling=CEILINGS.get(k)) if et else v) for k, v in EU_EXPOSURE.items()}
    for act, lim in (("a8_action_m_s2", "a8_limit_m_s2"), ("vdv_action_m_s175", "vdv_limit_m_s175")):
        if ex[act] > ex[lim]:
            raise ProtocolFileError(file, f"exposure.{act}", f"{ex[act]:g} must be <= {lim} {ex[lim]:g}")
    return dict(name=name, description=top.string("description", ""),
                level=Level(value, unit, level_m_s2), frequencies_hz=freqs, level_tolerance=tol,
                settle=settle, measure=measure, ramp_rate_v_per_s=ramp, max_drive_v_peak=drive,
                rest=rest, limits=limits, exposure=ExposureLimits(**ex))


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
    if not p.is_file():
        why = "is not a regular file" if p.exists() else \
            f"not found (not a file and not a shipped protocol: {', '.join(shipped)})"
        raise ProtocolFileError(p, "file", why)
    try:
        text = p.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ProtocolFileError(p, "file", f"cannot be read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise ProtocolFileError(p, "file", "is not UTF-8 text") from None
    return parse_protocol(text, p, p)


def check_against_rig(protocol: Protocol, limits: Any) -> None:
    """Refuse a protocol whose steps a rig cannot do; raises :class:`ProtocolFileError`.

    ``limits``: a ``daq.config.Limits`` (or a ``RigConfig``, whose ``.limits`` is used), or any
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
