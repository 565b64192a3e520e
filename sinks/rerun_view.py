"""RerunSink: the session as a Rerun recording (live view, web view or .rrd), one code path for a
live sweep and a replay.

Entity paths (a contract: tests and users' scripts rely on them; more may be added, none renamed),
all on the duration timeline ``rig_time`` (seconds of rig time since sample 0 of the session):

============================== ===============================================================
``/feet/measured``             feet (platform) acceleration, m/s², one row per sample
``/head/measured``             head acceleration, m/s², one row per sample
``/head/predicted``            the measured feet filtered through the subject's model, m/s², one
                               row per sample (:mod:`sinks.head_prediction`)
``/feet/level_m_s2_peak``      per completed step: the feet level reached, m/s² peak (extra)
``/feet/target_m_s2_peak``     per completed step: its target, m/s² peak (extra)
``/drive/amplitude_v``         drive target, V peak, one row per acquisition block
``/drive/frequency_hz``        excitation frequency, Hz (0 at rest), one row per block
``/transmissibility/measured`` one row per completed step (see below)
``/phase/measured``            one row per completed step, degrees
``/transmissibility/predicted`` the model's |T| over the protocol's range (static)
``/transmissibility/predicted_p05`` the 5th and 95th percentiles of the model's |T| at the
``/transmissibility/predicted_p95`` plan's step frequencies (``model.band``; static)
``/phase/predicted``           the model's phase over the protocol's range, degrees (static)
``/events``                    text log: start, rests, pauses, level warnings, faults, the end
============================== ===============================================================

**Transmissibility and phase against frequency.** Rerun has no x-y scatter plot. A curve over
frequency is shown as a ``BarChart`` whose ``abscissa`` is the frequency in Hz, in a
``BarChartView`` beside the time plots (a custom "frequency" timeline would only show when the
whole viewer is switched to that timeline). Each row of ``/transmissibility/measured`` is the
curve *so far*: the |T| of every step completed up to that rig time, sorted by frequency, so
scrubbing the timeline replays how the curve grew; the row also carries the completed step's own
``frequency_hz``, ``transmissibility`` and ``u_transmissibility`` (standard uncertainty) as
extra components (``/phase/measured`` likewise with ``phase_deg``, ``u_phase_deg``). The
predicted curve is static: a dense bar chart (240 frequencies) over the protocol's range. Rerun
draws no error bars; ``wbv report`` does. **The prediction band**: the plan's steps carry the 5-95 %
band of |T| that the application layer computed (``lab.inputs.with_band``); it is drawn as two
more bar charts, ``/transmissibility/predicted_p05`` (dark red) over ``_p95`` (light red), one bar
per step frequency, ``BAND_WIDTH`` as wide as the measured bars so that those stay visible, in
the same view (a plan without a band gives neither). The engine's ``outside_band`` event (a
measured step outside the band; information, not a fault) is a line of ``/events``.

**Live, sooner than a block.** The engine hands the sinks a block of 0.1 s; the oldest sample
of a block has waited that long already. :meth:`RerunSink.preview` takes the samples of a block
while it is being read (``lab.live_preview`` reads the engine's block in pieces of about 20 ms
and shows each piece here first); the block's RawBlock then adds only its drive rows (samples
already shown are not sent twice). Live sending is paced by wall time: what waits is sent when
the last send is at least ``min_interval_s`` (10 ms) old, so a fast sweep sends a few blocks per
call instead of one call per block. A replay gathers ``batch_samples`` instead.

**Errors never reach the engine.** Every Rerun call is guarded: an exception becomes a message
passed to ``on_error`` (the session turns it into an Event; a replay prints it), the failing batch
is dropped, and after ``MAX_ERRORS`` failures the sink stops calling Rerun at all. The sweep, the
drive and the HDF5 recording are unaffected.

The ``RecordingStream`` (where the data goes: a file, a viewer, a web server) is made by the
caller (:mod:`lab.view`); this module only logs.
"""
from __future__ import annotations

import json
import math
import time
from typing import Any, Callable

import numpy as np

from protocols.records import (Event, ExposureSummary, RawBlock, SessionEnded, SessionStarted,
                               StepResult)
from sinks.head_prediction import HeadPredictor, predicting_model

try:                                      # rerun-sdk is a core dependency; import it once here
    import rerun as rr
    import rerun.blueprint as rrb
except ImportError as _exc:               # pragma: no cover - a broken install
    rr = rrb = None
    _IMPORT_ERROR = str(_exc)
else:
    _IMPORT_ERROR = ""

TIMELINE = "rig_time"
FEET, HEAD, HEAD_PRED = "/feet/measured", "/head/measured", "/head/predicted"
FEET_LEVEL, FEET_TARGET = "/feet/level_m_s2_peak", "/feet/target_m_s2_peak"
DRIVE_V, DRIVE_HZ = "/drive/amplitude_v", "/drive/frequency_hz"
T_MEAS, PHASE_MEAS = "/transmissibility/measured", "/phase/measured"
T_PRED, PHASE_PRED = "/transmissibility/predicted", "/phase/predicted"
T_P05, T_P95 = "/transmissibility/predicted_p05", "/transmissibility/predicted_p95"
EVENTS = "/events"
ENTITY_PATHS = (FEET, HEAD, HEAD_PRED, DRIVE_V, DRIVE_HZ, T_MEAS, PHASE_MEAS, T_PRED, PHASE_PRED,
                EVENTS, T_P05, T_P95)
#: live: what waits is sent once the last send is this old (wall time, s)
MIN_INTERVAL_S = 0.01
PREDICTED_POINTS = 240
MAX_ERRORS = 5
FAULT_KINDS = ("fault", "abort", "error", "estop")
WARN_KINDS = ("warning", "pause", "level")
COLORS = {"measured": (31, 119, 180), "predicted": (255, 127, 14), "feet": (44, 160, 44),
          "target": (120, 120, 120), "drive": (148, 103, 189), "band_low": (120, 20, 20, 230),
          "band_high": (214, 39, 40, 200)}
#: the band's bars, as a fraction of the measured bars' width (narrower: both stay visible)
BAND_WIDTH = 0.5


def blueprint():
    """The layout the view opens on: head measured vs predicted, feet level and drive on the
    left; transmissibility and phase measured vs predicted, and the events, on the right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.TimeSeriesView(name="head: measured vs predicted (m/s²)", origin="/head"),
                rrb.TimeSeriesView(name="feet (m/s²) and level per step (m/s² peak)",
                                   origin="/feet"),
                rrb.Horizontal(
                    rrb.TimeSeriesView(name="drive (V peak)", origin=DRIVE_V),
                    rrb.TimeSeriesView(name="frequency (Hz)", origin=DRIVE_HZ)),
                row_shares=[3, 2, 1.5]),
            rrb.Vertical(
                rrb.BarChartView(name="|T| head/feet vs frequency (Hz): measured, predicted, "
                                      "5-95 % band", origin="/transmissibility"),
                rrb.BarChartView(name="phase (deg) vs frequency (Hz)", origin="/phase"),
                rrb.TextLogView(name="events", origin=EVENTS),
                row_shares=[2, 2, 1.5]),
            column_shares=[3, 2]),
        collapse_panels=True)


def _ns(sample_index: np.ndarray, sample_rate_hz: float) -> np.ndarray:
    """Rig time of sample indices as integer nanoseconds (timedelta64[ns])."""
    return np.round(np.asarray(sample_index, np.float64) * (1e9 / sample_rate_hz)).astype(
        "int64").astype("timedelta64[ns]")


class RerunSink:
    """Sink logging every record to ``stream`` (a ``rerun.RecordingStream``).

    ``on_error(message)``: called (at most ``MAX_ERRORS`` + 1 times) when a Rerun call fails.
    ``strict``: pass Rerun's strict mode to every call (tests: a malformed batch raises, and
    is reported through ``on_error`` like any other failure).
    ``batch_samples``: None (live): what waits is sent as soon as the last send is
    ``min_interval_s`` of wall time (``clock``) old; a number (replay, as fast as possible):
    consecutive blocks are gathered and sent together once that many samples are waiting. Either
    way everything waiting is sent before any other record (a Rerun call costs about 0.3 ms
    whatever its size).
    """

    def __init__(self, stream: Any, *, on_error: Callable[[str], None] | None = None,
                 strict: bool = False, send_blueprint: bool = True,
                 batch_samples: int | None = None, min_interval_s: float = MIN_INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic):
        self.stream = stream
        self.on_error = on_error
        self.strict = bool(strict)
        self.send_blueprint = send_blueprint
        self.errors: list[str] = []
        self.disabled = rr is None or stream is None
        self.predictor: HeadPredictor | None = None
        self.prediction_note = ""
        self._fs = 1000.0
        self._steps: list[StepResult] = []
        self._rig_s = 0.0
        self._closed = False
        self.batch_samples = batch_samples
        self.min_interval_s = float(min_interval_s)
        self.clock = clock
        self._last_send = -math.inf                 # clock() of the last send
        self._pending: list[tuple] = []            # (ns, feet, head, predicted) of samples
        self._pending_drive: list[tuple] = []      # (ns of a block's first sample, V, Hz)
        self._pending_n = 0
        self._shown_until = 0                      # samples before this index were previewed
        self._reporting = False
        if rr is None:
            self._fail(f"rerun-sdk not importable ({_IMPORT_ERROR}); no view")

    # -- the Sink interface ---------------------------------------------------------------------
    def handle(self, record: Any) -> None:
        if self.disabled or self._reporting:      # _reporting: our own error, as an Event
            return
        try:
            if isinstance(record, RawBlock):
                self._block(record)
                return
            if self._pending or self._pending_drive:
                self._flush_blocks()
            if isinstance(record, StepResult):
                self._step(record)
            elif isinstance(record, Event):
                self._event(record)
            elif isinstance(record, SessionStarted):
                self._started(record)
            elif isinstance(record, SessionEnded):
                self._ended(record)
            elif isinstance(record, ExposureSummary):
                pass                           # shown by the report and the console
        except Exception as exc:  # noqa: BLE001 - a view must never stop a sweep
            self._fail(f"{type(record).__name__}: {type(exc).__name__}: {exc}")

    def preview(self, block: Any) -> None:
        """Samples of a block that the engine is still reading (``first_sample``,
        ``sample_rate_hz``, ``feet_m_s2``, ``head_m_s2``; ``daq.Block`` or a RawBlock): shown now;
        the RawBlock that later covers them adds only its drive rows. Never raises."""
        if self.disabled or self._reporting:
            return
        try:
            n = len(block.feet_m_s2)
            first = int(block.first_sample)
            if n == 0 or first + n <= self._shown_until:
                return
            self._samples(first, float(block.sample_rate_hz), block.feet_m_s2, block.head_m_s2)
            self._maybe_flush()
        except Exception as exc:  # noqa: BLE001 - a view must never stop a sweep
            self._fail(f"preview: {type(exc).__name__}: {exc}")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.stream is None or rr is None or self.disabled:
            return
        try:
            if (self._pending or self._pending_drive) and not self.disabled:
                self._flush_blocks()
            self.stream.flush()
        except Exception as exc:  # noqa: BLE001
            self._fail(f"flush: {type(exc).__name__}: {exc}")

    # -- errors ---------------------------------------------------------------------------------
    def _fail(self, message: str) -> None:
        message = " ".join(str(message).split())[:300]
        self.errors.append(message)
        if len(self.errors) >= MAX_ERRORS and not self.disabled:
            self.disabled = True
            message += f" (view disabled after {len(self.errors)} errors)"
        if self.on_error is not None and len(self.errors) <= MAX_ERRORS + 1:
            self._reporting = True
            try:
                self.on_error(f"view: {message}")
            except Exception:  # noqa: BLE001 - the reporter itself must not raise either
                pass
            finally:
                self._reporting = False

    # -- records --------------------------------------------------------------------------------
    def _send(self, path: str, ns: np.ndarray, values: np.ndarray) -> None:
        self.stream.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=ns)],
                                 columns=rr.Scalars.columns(scalars=values), strict=self.strict)

    def _log(self, path: str, *parts: Any, static: bool = False) -> None:
        self.stream.log(path, *parts, static=static, strict=self.strict)

    def _at(self, rig_time_s: float) -> None:
        self.stream.set_time(TIMELINE, duration=np.timedelta64(int(round(rig_time_s * 1e9)), "ns"))

    def _started(self, s: SessionStarted) -> None:
        self._fs = float(s.sample_rate_hz)
        self._steps = []
        self._shown_until = 0
        try:
            self.stream.set_log_time_enabled(False)     # rig time only: replays are identical
        except Exception:  # noqa: BLE001 - older SDKs
            pass
        if self.send_blueprint:
            self.stream.send_blueprint(blueprint())
        styles = ((FEET, "feet measured", "feet"), (HEAD, "head measured", "measured"),
                  (HEAD_PRED, "head predicted", "predicted"),
                  (FEET_LEVEL, "feet level per step (m/s² peak)", "feet"),
                  (FEET_TARGET, "target (m/s² peak)", "target"),
                  (DRIVE_V, "drive (V peak)", "drive"), (DRIVE_HZ, "frequency (Hz)", "drive"))
        for path, name, colour in styles:
            if path in (FEET_LEVEL, FEET_TARGET):        # one value per step: points
                style = rr.SeriesPoints(colors=[COLORS[colour]], names=[name],
                                        markers=["circle" if path == FEET_LEVEL else "cross"],
                                        marker_sizes=[4.0])
            else:
                style = rr.SeriesLines(colors=[COLORS[colour]], names=[name])
            self._log(path, style, static=True)
        model, note = predicting_model(s.subject_source, s.model_parameters)
        self.prediction_note = note
        self.predictor = HeadPredictor.from_model(model, self._fs) if model is not None else None
        self._at(0.0)
        resumed = f", resuming {s.resumed_from} at step {s.first_step_index + 1}" if s.resumed_from else ""
        self._log(EVENTS, rr.TextLog(
            f"start: subject {s.subject_id}, protocol {s.protocol_name}, {len(s.plan)} steps, "
            f"{self._fs:g} Hz, started {s.started_utc}{resumed}", level="INFO"))
        if note:
            self._log(EVENTS, rr.TextLog(f"prediction: {note}",
                                         level="WARN" if model is None else "INFO"))
        if model is not None:
            self._predicted_curves(model, s.plan)
        self._band(s.plan)
        self.stream.reset_time()

    def _predicted_curves(self, model: Any, plan: tuple) -> None:
        freqs = [float(p["frequency_hz"]) for p in plan if p.get("frequency_hz")]
        lo, hi = (min(freqs), max(freqs)) if freqs else (1.0, 50.0)
        if hi <= lo:
            lo, hi = lo * 0.8, hi * 1.2
        f = np.linspace(lo, hi, PREDICTED_POINTS)
        t = np.asarray(model.transmissibility(f, to="H"), complex)
        width = [float(f[1] - f[0])]
        self._log(T_PRED, rr.BarChart(np.abs(t), abscissa=f, widths=width * f.size,
                                      color=COLORS["predicted"]), static=True)
        self._log(PHASE_PRED, rr.BarChart(np.degrees(np.angle(t)), abscissa=f,
                                          widths=width * f.size, color=COLORS["predicted"]),
                  static=True)

    def _band(self, plan: tuple) -> None:
        """The plan's 5-95 % band of |T| at its step frequencies (static), if it has one."""
        band = sorted((float(p["frequency_hz"]), float(p["predicted_p05"]),
                       float(p["predicted_p95"])) for p in plan
                      if p.get("frequency_hz") and p.get("predicted_p05") is not None
                      and p.get("predicted_p95") is not None)
        if band:
            fb, lo, hi = (np.array(c) for c in zip(*band))
            w = [BAND_WIDTH * _bar_width(fb)] * fb.size
            self._log(T_P95, rr.BarChart(hi, abscissa=fb, widths=w, color=COLORS["band_high"]),
                      static=True)
            self._log(T_P05, rr.BarChart(lo, abscissa=fb, widths=w, color=COLORS["band_low"]),
                      static=True)

    def _block(self, b: RawBlock) -> None:
        n = len(b.feet_m_s2)
        if n == 0:
            return
        skip = min(max(self._shown_until - b.first_sample, 0), n)   # previewed already
        if skip < n:
            self._samples(b.first_sample + skip, b.sample_rate_hz, b.feet_m_s2[skip:],
                          b.head_m_s2[skip:])
        self._pending_drive.append((_ns(np.array([b.first_sample]), b.sample_rate_hz)[0],
                                    float(b.drive_v_peak), float(b.frequency_hz)))
        self._rig_s = max(self._rig_s, (b.first_sample + n) / b.sample_rate_hz)
        self._maybe_flush()

    def _samples(self, first: int, fs: float, feet: Any, head: Any) -> None:
        """Queue samples ``first ...`` (the predicted head computed now: its state runs on)."""
        feet = np.asarray(feet, np.float64)
        idx = first + np.arange(feet.size, dtype=np.int64)
        predicted = (self.predictor.process(first, feet) if self.predictor is not None
                     else None)
        self._pending.append((_ns(idx, fs), feet, np.asarray(head, np.float64), predicted))
        self._pending_n += feet.size
        self._shown_until = first + feet.size
        self._rig_s = max(self._rig_s, self._shown_until / fs)

    def _maybe_flush(self) -> None:
        if self.batch_samples is None:
            if self.clock() - self._last_send >= self.min_interval_s:
                self._flush_blocks()
        elif self._pending_n >= self.batch_samples:
            self._flush_blocks()

    def _flush_blocks(self) -> None:
        """Send what waits: one send_columns per entity for all of it."""
        pend, self._pending, self._pending_n = self._pending, [], 0
        drive, self._pending_drive = self._pending_drive, []
        if pend:
            ns = np.concatenate([p[0] for p in pend])
            self._send(FEET, ns, np.concatenate([p[1] for p in pend]))
            self._send(HEAD, ns, np.concatenate([p[2] for p in pend]))
            if all(p[3] is not None for p in pend):
                self._send(HEAD_PRED, ns, np.concatenate([p[3] for p in pend]))
        if drive:
            starts = np.array([d[0] for d in drive])
            self._send(DRIVE_V, starts, np.array([d[1] for d in drive]))
            self._send(DRIVE_HZ, starts, np.array([d[2] for d in drive]))
        self._last_send = self.clock()

    def _step(self, r: StepResult) -> None:
        self._steps.append(r)
        self._rig_s = max(self._rig_s, r.rig_time_s)
        steps = sorted(self._steps, key=lambda s: s.frequency_hz)
        f = np.array([s.frequency_hz for s in steps])
        width = _bar_width(f)
        self._at(r.rig_time_s)
        self._log(T_MEAS, rr.BarChart(np.array([s.transmissibility for s in steps]), abscissa=f,
                                      widths=[width] * f.size, color=COLORS["measured"]),
                  rr.AnyValues(frequency_hz=r.frequency_hz, transmissibility=r.transmissibility,
                               u_transmissibility=r.u_transmissibility,
                               predicted_transmissibility=r.predicted_transmissibility))
        self._log(PHASE_MEAS, rr.BarChart(np.array([s.phase_deg for s in steps]), abscissa=f,
                                          widths=[width] * f.size, color=COLORS["measured"]),
                  rr.AnyValues(frequency_hz=r.frequency_hz, phase_deg=r.phase_deg,
                               u_phase_deg=r.u_phase_deg,
                               predicted_phase_deg=r.predicted_phase_deg))
        self._log(FEET_LEVEL, rr.Scalars(r.feet_m_s2_peak))
        self._log(FEET_TARGET, rr.Scalars(r.target_m_s2_peak))
        self.stream.reset_time()

    def _event(self, e: Event) -> None:
        if e.kind == "step":
            return                              # the step's own rows say it
        level = ("ERROR" if e.kind in FAULT_KINDS else
                 "WARN" if e.kind in WARN_KINDS else "INFO")
        text = f"{e.kind}: {e.message}"
        if e.data and e.kind in FAULT_KINDS:
            text += " " + json.dumps(e.data, default=str, allow_nan=True)[:400]
        self._rig_s = max(self._rig_s, e.rig_time_s)
        self._at(e.rig_time_s)
        self._log(EVENTS, rr.TextLog(text, level=level))
        self.stream.reset_time()

    def _ended(self, e: SessionEnded) -> None:
        self._at(max(e.rig_time_s, self._rig_s))
        x = e.exposure
        expo = (f"; exposure A(8) {x.a8_m_s2:.3f} m/s², VDV {x.vdv_m_s175:.2f} m/s^1.75"
                if x is not None else "")
        self._log(EVENTS, rr.TextLog(
            f"end: {e.status}: {e.reason} ({e.steps_completed} steps){expo}",
            level="INFO" if e.status == "completed" else "ERROR"))
        self.stream.reset_time()


def _bar_width(f: np.ndarray) -> float:
    """Bar width, Hz: 60 % of the closest spacing of the measured frequencies (bars never
    overlap), at most 1 Hz."""
    if f.size < 2:
        return 0.5
    gaps = np.diff(f)
    gaps = gaps[gaps > 0]
    return float(min(1.0, 0.6 * gaps.min())) if gaps.size else 0.5
