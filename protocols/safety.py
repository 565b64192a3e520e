"""Safety of the person on the rig: checks before motion, conditions watched during motion.

During motion the engine hands every acquired block to each :class:`Condition` (Bluesky's
suspenders are the model, but here every condition *aborts*): a condition that finds the rig
outside its limits raises :class:`SafetyFault` with a one-line ``cause``. Driver faults
(``daq.DaqError``: timeouts, garbled replies, lost streams, stuck or clipping sensors, E-stop,
over-travel, watchdog) are faults of the same severity; the engine treats both alike: ramp down,
drive off, record the cause.

Before motion: :func:`check_ceilings` (defence in depth against the software's ceilings, also when
a plan was built elsewhere), :func:`evaluate_loop_check` (feet respond to the drive in
proportion, the head sensor is alive and plausible, the channels are not swapped).
Units: m/s² peak, V peak, Hz, s, dB.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from daq.exciter import ExciterStatus
from protocols.estimate import fit_last_cycles
from protocols.interfaces import Phase


class SafetyFault(Exception):
    """A safety condition tripped during motion (or a pre-motion check failed on the rig).
    ``cause`` is one line; ``kind`` a short machine-readable name."""

    def __init__(self, cause: str, kind: str = "safety"):
        super().__init__(cause)
        self.cause, self.kind = cause, kind


class UnreachableStep(SafetyFault):
    """A step that cannot reach its level: more drive than the ceiling (``drive_max``), a level
    loop that does not converge (``level_loop``), or the step's own motion bound passed
    (``motion_bound``). Raised where it is found (the drive unchanged or still as it was); the
    engine stops the sweep with it (a fault) or, where the protocol says
    ``on_unreachable_step = "skip"``, ramps the drive down and goes on with the next step."""


class OperatorAbort(Exception):
    """The operator stopped the sweep (not a rig fault)."""


@dataclass(frozen=True)
class BlockContext:
    """What a condition sees for one block, read in ``phase``. ``target_m_s2_peak`` is 0 when
    no target applies."""

    feet_m_s2: np.ndarray          # this block, m/s²
    head_m_s2: np.ndarray
    sample_rate_hz: float
    first_sample: int
    frequency_hz: float
    drive_v_peak: float            # target drive, V peak
    target_m_s2_peak: float
    phase: Phase
    status: ExciterStatus          # the controller poll (STAT?) made for this block
    lost_samples: int = 0


class Condition:
    """One thing watched on every block; ``check`` raises SafetyFault. ``reset`` is called when
    the engine starts a new step or changes phase discontinuously (history no longer valid)."""

    def check(self, ctx: BlockContext) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def reset(self) -> None:
        pass


class PeakLimit(Condition):
    """|a| of one channel above a limit (m/s² peak) in any valid sample of the block."""

    def __init__(self, channel: str, limit_m_s2_peak: float):
        self.channel, self.limit = channel, float(limit_m_s2_peak)

    def check(self, ctx: BlockContext) -> None:
        x = ctx.feet_m_s2 if self.channel == "feet" else ctx.head_m_s2
        peak = float(np.nanmax(np.abs(x))) if np.isfinite(x).any() else 0.0
        if peak > self.limit:
            name = "platform (feet)" if self.channel == "feet" else "head"
            raise SafetyFault(f"{name} acceleration {peak:.3g} m/s² exceeds the limit "
                              f"{self.limit:.3g} m/s² peak", kind=f"{self.channel}_limit")


class _Window:
    """The last ``seconds`` of both channels (for fits over whole cycles)."""

    def __init__(self, seconds: float):
        self.seconds = seconds
        self.feet: deque[np.ndarray] = deque()
        self.head: deque[np.ndarray] = deque()
        self.n = 0

    def push(self, ctx: BlockContext) -> None:
        keep = int(self.seconds * ctx.sample_rate_hz)
        self.feet.append(ctx.feet_m_s2)
        self.head.append(ctx.head_m_s2)
        self.n += len(ctx.feet_m_s2)
        while self.feet and self.n - len(self.feet[0]) >= keep:
            self.n -= len(self.feet.popleft())
            self.head.popleft()

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(self.feet), np.concatenate(self.head)

    def clear(self) -> None:
        self.feet.clear()
        self.head.clear()
        self.n = 0


class _Windowed(Condition):
    """A condition on sine-fit amplitudes over the last whole cycles (>= ``min_cycles`` cycles and
    >= ``min_s`` seconds); only evaluated in ``phases`` and once the window is full."""

    phases: tuple[Phase, ...] = (Phase.SETTLE, Phase.MEASURE)

    def __init__(self, min_cycles: float = 2.0, min_s: float = 0.2):
        self.min_cycles, self.min_s = min_cycles, min_s
        self.window = _Window(1.0)

    def reset(self) -> None:
        self.window.clear()

    def amplitudes(self, ctx: BlockContext) -> tuple[float, float] | None:
        if ctx.phase not in self.phases or ctx.frequency_hz <= 0:
            self.window.clear()
            return None
        span = max(self.min_cycles / ctx.frequency_hz, self.min_s)
        self.window.seconds = span
        self.window.push(ctx)
        if self.window.n < span * ctx.sample_rate_hz:
            return None
        feet, head = self.window.arrays()
        first = ctx.first_sample + len(ctx.feet_m_s2) - len(feet)
        fs, f = ctx.sample_rate_hz, ctx.frequency_hz
        a_f = abs(fit_last_cycles(feet, fs, f, first))
        a_h = abs(fit_last_cycles(head, fs, f, first))
        if not (math.isfinite(a_f) and math.isfinite(a_h)):
            return None             # too many samples lost for a fit: StreamHealth's concern
        return a_f, a_h


#: A run of bit-identical samples this long (s) at the end of a window, when a windowed limit trips,
#: names the trip a stuck sensor: a sine of <= 80 Hz sampled at 1 kHz repeats a value for a few
#: samples at its peaks (quantisation), never for 20 ms; the acquisition's own stuck check needs
#: the rig's stuck_s (0.2 s) and may come after a ratio or band limit computed from the frozen data.
STUCK_NAMING_S = 0.02


def stuck_run(x: np.ndarray) -> int:
    """Number of trailing samples of ``x`` identical to its last one (NaN: 0)."""
    if x.size == 0 or not np.isfinite(x[-1]):
        return 0
    differs = np.flatnonzero(x != x[-1])
    return int(x.size - 1 - differs[-1]) if differs.size else int(x.size)


def _name_a_stuck_sensor(cond: "_Windowed", ctx: BlockContext, what: str) -> None:
    """Raise a 'sensor stuck' SafetyFault instead of ``what`` when a channel is frozen."""
    feet, head = cond.window.arrays()
    for node, x in (("head", head), ("feet", feet)):
        n = stuck_run(x)
        if n >= max(5, STUCK_NAMING_S * ctx.sample_rate_hz):
            raise SafetyFault(f"{node} sensor stuck: its last {n} samples "
                              f"({n / ctx.sample_rate_hz * 1e3:.0f} ms) are identical "
                              f"({x[-1]:.4g} m/s²); {what}", kind="sensor_stuck")


class LevelBand(_Windowed):
    """The feet level leaves target ± abort band (dB) after the level has converged."""

    def __init__(self, abort_band_db: float, **kw):
        super().__init__(**kw)
        self.band_db = float(abort_band_db)

    def check(self, ctx: BlockContext) -> None:
        amps = self.amplitudes(ctx)
        if amps is None or ctx.target_m_s2_peak <= 0:
            return
        a_f = amps[0]
        err_db = 20.0 * math.log10(max(a_f, 1e-12) / ctx.target_m_s2_peak)
        if abs(err_db) > self.band_db:
            _name_a_stuck_sensor(self, ctx, f"the feet level is {err_db:+.1f} dB off the target")
            raise SafetyFault(f"feet level {a_f:.3g} m/s² peak is {err_db:+.1f} dB off the target "
                              f"{ctx.target_m_s2_peak:.3g} (abort band ±{self.band_db:g} dB)",
                              kind="level_band")


class RatioLimit(_Windowed):
    """|head| / |feet| (sine-fit amplitudes) above a limit while the drive is on."""

    phases = (Phase.LEVEL, Phase.SETTLE, Phase.MEASURE)

    def __init__(self, ratio_max: float, **kw):
        super().__init__(**kw)
        self.ratio_max = float(ratio_max)

    def check(self, ctx: BlockContext) -> None:
        amps = self.amplitudes(ctx)
        if amps is None:
            return
        a_f, a_h = amps
        if a_f > 0.05 * max(ctx.target_m_s2_peak, 1e-9) and a_h / a_f > self.ratio_max:
            _name_a_stuck_sensor(self, ctx, f"the head/feet ratio {a_h / a_f:.2f} computed "
                                 f"from it exceeds the limit {self.ratio_max:g}")
            raise SafetyFault(f"head/feet ratio {a_h / a_f:.2f} exceeds the limit "
                              f"{self.ratio_max:g}", kind="ratio_limit")


class ControllerStatus(Condition):
    """Trip and saturation bits of the exciter controller's STAT? poll (the driver may already
    raise DeviceFault for trips; this also catches a status object that merely reports them)."""

    def check(self, ctx: BlockContext) -> None:
        st = ctx.status
        for tripped, kind, text in ((st.estop, "estop", "E-stop pressed"),
                                    (st.overtravel, "overtravel", "over-travel trip"),
                                    (st.watchdog, "watchdog", "controller watchdog tripped"),
                                    (st.tripped, "tripped", "controller output tripped")):
            if tripped:
                raise SafetyFault(f"exciter controller reports: {text}", kind=kind)
        if st.saturated:
            raise SafetyFault("exciter amplifier saturated (drive clipped at its limit)",
                              kind="saturated")
        if ctx.phase != Phase.IDLE and ctx.drive_v_peak > 0 and not st.output_on:
            raise SafetyFault("exciter output went off by itself during motion", kind="output_off")


class StreamHealth(Condition):
    """Lost samples (NaN) above ``max_fraction`` of the last ``window_s`` of rig time."""

    def __init__(self, max_fraction: float = 0.02, window_s: float = 1.0):
        self.max_fraction, self.window_s = max_fraction, window_s
        self.hist: deque[tuple[int, int]] = deque()

    def reset(self) -> None:
        self.hist.clear()

    def check(self, ctx: BlockContext) -> None:
        n = len(ctx.feet_m_s2)
        lost = int(max(ctx.lost_samples, np.count_nonzero(~np.isfinite(ctx.feet_m_s2)),
                       np.count_nonzero(~np.isfinite(ctx.head_m_s2))))
        self.hist.append((n, lost))
        total = sum(h[0] for h in self.hist)
        while self.hist and total - self.hist[0][0] >= self.window_s * ctx.sample_rate_hz:
            total -= self.hist.popleft()[0]
        lost_sum = sum(h[1] for h in self.hist)
        if total >= 0.5 * self.window_s * ctx.sample_rate_hz and lost_sum > self.max_fraction * total:
            raise SafetyFault(f"data stream degraded: {lost_sum} of {total} samples lost in the "
                              f"last {total / ctx.sample_rate_hz:.2g} s", kind="stream_loss")


class DailyDose(Condition):
    """Today's dose of the subject (today's earlier sessions plus this one, from the session's
    live ``exposure.ExposureMeter``) against the daily limits in force (``spec.ExposureLimits``:
    the protocol's, EU values unless stricter), block by block, whatever the plan said.

    Reaching an action value (A(8) or VDV) calls ``on_action(message, data)`` once for each
    quantity (the engine records a ``warning`` Event); reaching a limit value raises
    SafetyFault (kind ``exposure_limit``): the drive ramps down and the session ends as a
    fault. Units: m/s² (A(8)), m/s^1.75 (VDV)."""

    def __init__(self, meter: Any, limits: Any, on_action: Callable[[str, dict], None]):
        self.meter, self.limits, self.on_action = meter, limits, on_action
        self.reported: set[str] = set()      # quantities whose action value was reported

    def check(self, ctx: BlockContext) -> None:
        x = self.meter.summary()
        lim = self.limits
        for name, today, action, limit, unit in (
                ("A(8)", x.a8_today_m_s2, lim.a8_action_m_s2, lim.a8_limit_m_s2, "m/s²"),
                ("VDV", x.vdv_today_m_s175, lim.vdv_action_m_s175, lim.vdv_limit_m_s175, "m/s^1.75")):
            data = {"quantity": name, "today": today, "action": action, "limit": limit}
            if today >= limit:
                raise SafetyFault(f"today's {name} of the subject reached {today:.3g} {unit}: the "
                                  f"daily limit value {limit:g} {unit} (the session stops "
                                  f"whatever the plan said)", kind="exposure_limit")
            if today >= action and name not in self.reported:
                self.reported.add(name)
                self.on_action(f"today's {name} of the subject reached the action value "
                               f"{action:g} {unit} ({today:.3g} {unit}, limit {limit:g})", data)


def motion_conditions(limits: Any) -> list[Condition]:
    """The conditions watched on every block, from a protocol's ``ProtocolLimits``."""
    return [ControllerStatus(), StreamHealth(),
            PeakLimit("feet", limits.platform_m_s2_peak),
            PeakLimit("head", limits.head_m_s2_peak),
            RatioLimit(limits.head_feet_ratio_max),
            LevelBand(limits.abort_band_db)]


# ---------------------------------------------------------------- before motion


def check_ceilings(plan: Any, protocol: Any, ceilings: dict[str, float]) -> None:
    """Defence in depth: every planned step within the software's ceilings (the protocol loader
    enforces them too). Raises SafetyFault (the plan was not built from a valid file)."""
    for step in plan:
        f, a = step.frequency_hz, step.target_m_s2_peak
        if not (ceilings["frequency_min_hz"] <= f <= ceilings["frequency_max_hz"]):
            raise SafetyFault(f"step {step.index}: {f:g} Hz beyond the software ceilings", "ceiling")
        if not (0 < a <= ceilings["level_m_s2_peak"]):
            raise SafetyFault(f"step {step.index}: {a:g} m/s² peak beyond the ceiling", "ceiling")
    if protocol.max_drive_v_peak > ceilings["max_drive_v_peak"]:
        raise SafetyFault("max drive beyond the software ceiling", "ceiling")


@dataclass(frozen=True)
class LoopCheckResult:
    """Outcome of the low-level loop check at one frequency and two small drives."""

    frequency_hz: float
    drives_v_peak: tuple[float, float]
    feet_m_s2_peak: tuple[float, float]
    head_m_s2_peak: tuple[float, float]
    gain_v_per_m_s2: float           # drive per feet acceleration at the higher drive
    proportionality: float           # (feet2/feet1) / (drive2/drive1), ideal 1
    transmissibility: complex        # head/feet measured
    predicted_transmissibility: complex
    noise_m_s2_peak: float           # feet amplitude with the drive off (at the same frequency)

    def to_dict(self) -> dict:
        return {"frequency_hz": self.frequency_hz, "drives_v_peak": list(self.drives_v_peak),
                "feet_m_s2_peak": list(self.feet_m_s2_peak),
                "head_m_s2_peak": list(self.head_m_s2_peak),
                "gain_v_per_m_s2": self.gain_v_per_m_s2, "proportionality": self.proportionality,
                "transmissibility": abs(self.transmissibility),
                "predicted_transmissibility": abs(self.predicted_transmissibility)}


def evaluate_loop_check(r: LoopCheckResult, *, proportion_tol: float = 0.25,
                        snr_min: float = 10.0, magnitude_factor: float = 2.0) -> None:
    """Raise SafetyFault unless: the feet respond above the noise and in proportion to the drive
    (within ``proportion_tol``), the head responds above the noise, and the measured head/feet
    ratio is within ``magnitude_factor`` of the prediction and nearer to it than to its inverse
    (swapped channels)."""
    f1, f2 = r.feet_m_s2_peak
    h1, h2 = r.head_m_s2_peak
    noise = max(r.noise_m_s2_peak, 1e-6)
    if not (f2 > snr_min * noise and f1 > 0.5 * snr_min * noise):
        raise SafetyFault(f"loop check: the feet sensor does not respond to the drive "
                          f"({f2:.3g} m/s² peak at {r.drives_v_peak[1]:g} V, noise {noise:.2g})",
                          "loop_check")
    if abs(r.proportionality - 1.0) > proportion_tol:
        raise SafetyFault(f"loop check: feet response not proportional to the drive (ratio "
                          f"{r.proportionality:.2f}, expected 1 ± {proportion_tol:g})", "loop_check")
    if not h2 > snr_min * noise:
        raise SafetyFault(f"loop check: the head sensor does not respond ({h2:.3g} m/s² peak)",
                          "loop_check")
    t, tp = r.transmissibility, r.predicted_transmissibility
    mag_err = abs(math.log(abs(t) / abs(tp)))
    swapped_err = abs(math.log(abs(t) * abs(tp)))
    if abs(math.log(abs(tp))) > math.log(1.2) and swapped_err < mag_err:
        raise SafetyFault(f"loop check: head/feet ratio {abs(t):.2f} looks inverted (predicted "
                          f"{abs(tp):.2f}): feet and head channels swapped?", "loop_check")
    if mag_err > math.log(magnitude_factor):
        raise SafetyFault(f"loop check: head/feet ratio {abs(t):.2f} is implausible (predicted "
                          f"{abs(tp):.2f}, allowed x/÷{magnitude_factor:g})", "loop_check")


def loop_check_frequency(frequencies_hz, predicted_t) -> float:
    """The plan frequency where the predicted |T| is farthest from 1 (a swap shows best), among
    the plan's frequencies up to 20 Hz (the rig's stroke is smallest at low frequencies, so
    prefer frequencies >= 3 Hz)."""
    cands = [f for f in frequencies_hz if 3.0 <= f <= 20.0] or list(frequencies_hz)
    return max(cands, key=lambda f: abs(math.log(abs(predicted_t(f)))))
