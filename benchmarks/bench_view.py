"""Benchmark of the Rerun view: replay speed, the live sink's CPU cost, the live lag.

1. **Replay of a 30-minute session to .rrd** (goal: <= 10 s, >= 100x real time, start-up
   included). The session is **recorded on the simulated rig** first: ``wbv sweep`` as a child
   process at ``--speed max``, ``--no-view``, on the shipped ``us-50th-male``, with the shipped
   ``standard`` protocol (37 steps, 2-50 Hz, rests) whose dwell is stretched to 37 s per step so
   that the session lasts about 30 minutes of rig time (written next to the recording as
   ``bench-30min.toml``; the recording time is printed). ``--synthetic`` synthesises the session
   instead (the former fallback: the subject's model response + noise, every record kind, the
   real HDF5 writer); ``--recording REC.h5`` replays a given recording.
   Measured: ``python -m wbvcli replay REC --rrd OUT`` as a child process (wall time, start-up
   included), and the replay in this process.
2. **Live sink CPU cost** per second of acquisition: the first 120 s of the session fed to the
   sink as a live sweep at 1x does (a file output; the sink's wall clock replaced by the rig's, so
   its pacing is the real-time one): (a) the engine's 0.1 s blocks only (before), (b) each block
   shown first in 20 ms pieces (``lab.live_preview``, after). Process CPU time (all threads,
   rerun's encoder included) per second of acquisition.
3. **Live lag**, sample acquired -> sent to Rerun, at 1 kHz per node: a real ``wbv sweep`` in this
   process (``lab.session.run_sweep``: the simulated rig in its own process, the CAN and serial
   drivers, the engine, HDF5, ledger, console and the view to an .rrd), ``quick`` protocol at
   ``--speed 1``, twice: with the engine's 0.1 s blocks only (before) and with the pieces (after).
   *Sent* is when ``send_columns`` of ``/feet/measured`` returned for the sample (rerun's own
   encoder and transport come after). *Acquired* is the sample's instant on the rig's sample
   clock, t0 + k / f_s: t0 is the earliest wall time consistent with every answer of the rig's
   clock service (``NOW?`` polled every 10 ms: a sample the rig says it has produced was acquired
   before the answer came), so the lag is a lower bound by at most about a millisecond; the drift
   of that estimate over the run is printed. Every sample's lag counts (p50, p95, max); samples
   of the first 2 s are left out (start-up). The process CPU time per second of rig time of
   both runs is printed too (the whole sweep process: engine, drivers, HDF5 and view).

Usage: ``python3 benchmarks/bench_view.py [--minutes 30] [--synthetic | --recording REC.h5]
[--no-live]``
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lab.inputs import with_band  # noqa: E402
from lab.live_preview import preview_piece  # noqa: E402
from lab.replay import replay  # noqa: E402
from lab.view import ViewRequest, open_view  # noqa: E402
from model import build_model, load_subject, resolve_subject  # noqa: E402
from protocols import records as R  # noqa: E402
from protocols.plan import make_plan  # noqa: E402
from protocols.spec import load_protocol  # noqa: E402
from sinks.hdf5 import HDF5Sink  # noqa: E402
from sinks.head_prediction import HeadPredictor  # noqa: E402
from sinks.reader import read_recording, records  # noqa: E402

G = 9.80665
KEYS = ("ramp_in_s", "level_control_s", "settle_s", "measure_s")


def synthetic_session(minutes: float, fs: float = 1000.0, block: int = 100, seed: int = 0):
    """Records of a standard-protocol session stretched to ``minutes`` of rig time (see doc)."""
    rng = np.random.default_rng(seed)
    path = resolve_subject("us-50th-male")
    subject = load_subject(path)
    model = build_model(subject)
    plan = with_band(make_plan(load_protocol("standard"), model), subject, 3)
    total = sum(sum(getattr(s, k) or 0 for k in KEYS) + (s.rest_before_s or 0) for s in plan)
    scale = minutes * 60.0 / total
    truth = HeadPredictor.from_model(model, fs)
    yield R.SessionStarted(
        subject_id="us-50th-male", protocol_name="standard", started_utc="2026-12-15T05:00:00Z",
        software_version="bench", sample_rate_hz=fs, subject_source=Path(path).read_text(),
        protocol_source=load_protocol("standard").source_text, rig_source="{}",
        model_parameters=model.to_dict(), plan=tuple(s.to_dict() for s in plan),
        rig_identity="synthetic (benchmarks/bench_view.py)")
    sample, motion = 0, 0.0
    a = 0.3 * G

    def blocks(seconds, f_hz, amp, drive):
        nonlocal sample
        for _ in range(max(1, int(round(seconds * fs / block)))):
            t = (sample + np.arange(block)) / fs
            feet = amp * np.sin(2 * np.pi * f_hz * t) + rng.normal(0, 0.01, block)
            head = truth.process(sample, feet) + rng.normal(0, 0.01, block)
            yield R.RawBlock(sample, fs, feet, head, drive, f_hz)
            sample += block

    for st in plan:
        if st.rest_before_s:
            yield R.Event(sample / fs, "rest", f"rest: {st.rest_before_s * scale:.0f} s")
            yield from blocks(st.rest_before_s * scale, 0.0, 0.0, 0.0)
        dwell = sum(getattr(st, k) or 0 for k in KEYS) * scale
        first = sample
        yield from blocks(dwell, st.frequency_hz, a, 2.5)
        motion += dwell
        t = complex(model.transmissibility(st.frequency_hz, to="H"))
        yield R.StepResult(
            index=st.index, frequency_hz=st.frequency_hz, target_m_s2_peak=a, feet_m_s2_peak=a,
            head_m_s2_peak=a * abs(t), transmissibility=abs(t),
            phase_deg=math.degrees(np.angle(t)), u_transmissibility=1e-3, u_phase_deg=0.05,
            predicted_transmissibility=abs(t), predicted_phase_deg=math.degrees(np.angle(t)),
            drive_v_peak=2.5, level_updates=1, level_error_fraction=0.0, settle_s=st.settle_s,
            measure_s=st.measure_s, snr_db=45.0, snr_feet_db=45.0, thd_feet=0.005,
            thd_head=0.005, first_sample=first, last_sample=sample - 1, rig_time_s=sample / fs,
            exposure_s=motion)
        yield R.Event(sample / fs, "step", f"step {st.index + 1}: {st.frequency_hz:g} Hz")
        aw = a / math.sqrt(2) * 0.7
        yield R.ExposureSummary(motion, aw, aw * math.sqrt(motion / 28800), aw * motion ** 0.25,
                                aw * math.sqrt(motion / 28800), aw * motion ** 0.25)
    yield R.SessionEnded("completed", "bench", sample / fs, "2026-12-15T05:30:00Z", len(plan))


def write_session(path: Path, minutes: float) -> None:
    w = HDF5Sink(path)
    for r in synthetic_session(minutes):
        w.handle(r)
    w.close()


LONG_PROTOCOL_EDITS = (('name = "standard"', 'name = "bench-30min"'),
                       ("\nseconds = 2.0\n", "\nseconds = 37.0\n"),
                       ("max_seconds = 15.0", "max_seconds = 45.0"),
                       ("after_exposure_s = 120.0", "after_exposure_s = 300.0"))


def long_protocol(path: Path) -> Path:
    """The shipped standard protocol, dwell 37 s per step (about 30 min of rig time)."""
    text = load_protocol("standard").source_text
    for old, new in LONG_PROTOCOL_EDITS:
        if text.count(old) != 1:
            raise SystemExit(f"standard.toml changed: {old!r} is not there once; update the bench")
        text = text.replace(old, new)
    path.write_text(text)
    return path


def record_session(tmp: Path) -> tuple[Path, float]:
    """A ~30-min session recorded on the simulated rig at --speed max: (recording, wall s)."""
    out = tmp / "recorded"
    env = dict(os.environ, PYTHONPATH=str(ROOT), WBVLAB_HOME=str(tmp / "home"))
    env.pop("DISPLAY", None)
    cmd = [sys.executable, "-m", "wbvcli", "sweep", "--subject", "us-50th-male", "--protocol",
           str(long_protocol(tmp / "bench-30min.toml")), "--speed", "max", "--yes",
           "--no-view", "--quiet", "--out", str(out)]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    found = sorted(out.glob("*.h5"))
    if r.returncode != 0 or not found:
        raise SystemExit(f"recording the session failed (exit {r.returncode}): "
                         f"{r.stderr.strip()[-500:]}")
    return found[0], wall


def bench_replay(rec_path: Path, tmp: Path) -> dict:
    rec = read_recording(rec_path)
    rig_s = rec.n_samples / rec.sample_rate_hz
    out = tmp / "replay.rrd"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("DISPLAY", None)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "wbvcli", "replay", str(rec_path), "--rrd", str(out)],
                       env=env, capture_output=True, text=True)
    wall_cli = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"replay failed: {r.stderr.strip()}")
    out2 = tmp / "replay2.rrd"
    t0 = time.perf_counter()
    view = open_view(ViewRequest(rrd=out2), batch_samples=5000)
    s = replay(rec_path, [view.sink])
    view.close()
    wall_in = time.perf_counter() - t0
    return {"rig_s": rig_s, "wall_cli_s": wall_cli, "wall_inproc_s": wall_in,
            "steps": s.steps, "rrd_mb": out.stat().st_size / 1e6}


def bench_live_cpu(rec_path: Path, tmp: Path, pieces: bool, seconds: float = 120.0) -> dict:
    """The sink as at 1x real time: blocks only, or each block first in 20 ms pieces."""
    items = []
    rig_s = 0.0
    for r in records(rec_path):
        items.append(r)
        if isinstance(r, R.RawBlock):
            rig_s = (r.first_sample + len(r.feet_m_s2)) / r.sample_rate_hz
            if rig_s >= seconds:
                break
    now = [0.0]                                    # the sink's clock: rig time (1x)
    view = open_view(ViewRequest(rrd=tmp / f"live{int(pieces)}.rrd"))
    view.sink.clock = lambda: now[0]
    piece = preview_piece(1000.0, 1.0, 100) or 100
    sends = [0]
    real_send = view.sink._send

    def counted(*a):
        sends[0] += 1
        real_send(*a)

    view.sink._send = counted
    c0, w0 = time.process_time(), time.perf_counter()
    for r in items:
        if isinstance(r, R.RawBlock):
            n = len(r.feet_m_s2)
            for a in range(0, n, piece if pieces else n):
                now[0] = (r.first_sample + min(a + piece, n)) / r.sample_rate_hz
                if pieces:
                    view.sink.preview(dataclasses.replace(
                        r, first_sample=r.first_sample + a, feet_m_s2=r.feet_m_s2[a:a + piece],
                        head_m_s2=r.head_m_s2[a:a + piece]))
        view.sink.handle(r)
    view.close()
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    return {"rig_s": rig_s, "cpu_s": cpu, "wall_s": wall, "sends_per_s": sends[0] / rig_s}


def bench_live_lag(tmp: Path, pieces: bool, protocol: str = "quick") -> dict:
    """A real `wbv sweep` at 1x in this process, the view to an .rrd; see the module doc."""
    import io
    import threading
    import lab.session as S
    from lab.options import SweepOptions
    from sinks import rerun_view as RV
    sent: list[tuple[float, int, int]] = []           # (monotonic, first, last sample)
    answers: list[tuple[float, int]] = []             # (monotonic after NOW?, stream sample)
    box: dict = {}
    real_policy_for, real_send, real_preview = S.policy_for, RV.RerunSink._send, S.live_preview

    def policy_for(*a, **k):
        box["policy"] = real_policy_for(*a, **k)
        return box["policy"]

    def timed_send(self, path, ns, values):
        real_send(self, path, ns, values)
        if path == RV.FEET:
            k = np.asarray(ns).astype("int64") * self._fs / 1e9
            sent.append((time.monotonic(), int(round(k[0])), int(round(k[-1]))))

    stop = threading.Event()

    def poll_clock():
        while not stop.wait(0.01):
            pol = box.get("policy")
            if pol is None:
                continue
            try:
                s_next = pol.now_sample()
            except Exception:  # noqa: BLE001 - the rig closed
                return
            if s_next is not None and s_next > 0:
                answers.append((time.monotonic(), s_next))

    S.policy_for, RV.RerunSink._send = policy_for, timed_send
    if not pieces:
        S.live_preview = lambda rig, *a, **k: rig
    poller = threading.Thread(target=poll_clock, daemon=True)
    poller.start()
    out, err = io.StringIO(), io.StringIO()
    os.environ["WBVLAB_HOME"] = str(tmp / "home")
    c0 = time.process_time()
    try:
        code = S.run_sweep(SweepOptions(
            subject="us-50th-male", protocol=protocol, speed=1.0, yes=True, quiet=True,
            out_dir=tmp / f"lag{int(pieces)}", no_view=False,
            rrd=tmp / f"lag{int(pieces)}.rrd"), out=out, err=err)
    finally:
        cpu = time.process_time() - c0
        stop.set()
        poller.join(2.0)
        S.policy_for, RV.RerunSink._send, S.live_preview = real_policy_for, real_send, real_preview
    if code != 0:
        raise SystemExit(f"the lag sweep failed (exit {code}): {err.getvalue().strip()[-400:]}")
    fs = 1000.0
    a = np.array(answers, float)
    est = a[:, 0] - (a[:, 1] - 1) / fs                 # t0 <= each of these
    t0 = est.min()
    late = est[a[:, 1] > a[-1, 1] - 5 * fs]            # the last 5 s of the run
    lags, oldest = [], []
    for t, k0, k1 in sent:
        k = np.arange(max(k0, int(2 * fs)), k1 + 1)
        if k.size:
            lag = t - (t0 + k / fs)
            lags.append(lag)
            oldest.append(lag[0])
    lag = np.concatenate(lags) * 1e3
    rig_s = sent[-1][2] / fs
    return {"samples": lag.size, "p50": float(np.median(lag)),
            "p95": float(np.percentile(lag, 95)), "max": float(lag.max()),
            "oldest_p50": float(np.median(oldest) * 1e3), "sends_per_s": len(sent) / rig_s,
            "drift_ms": float((late.min() - t0) * 1e3), "cpu_per_s": cpu / rig_s,
            "rig_s": rig_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="--synthetic: its length")
    ap.add_argument("--recording", type=Path, help="replay this recording instead")
    ap.add_argument("--synthetic", action="store_true",
                    help="synthesise the session instead of recording it on the simulated rig")
    ap.add_argument("--no-live", action="store_true", help="skip the live-lag part (2 sweeps at 1x)")
    a = ap.parse_args()
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        rec = a.recording
        if rec is None and a.synthetic:
            rec = tmp / "session.h5"
            t0 = time.perf_counter()
            write_session(rec, a.minutes)
            print(f"synthesised {a.minutes:g} min session ({rec.stat().st_size / 1e6:.0f} MB HDF5)"
                  f" in {time.perf_counter() - t0:.1f} s")
        elif rec is None:
            rec, wall = record_session(tmp)
            got = read_recording(rec)
            rig_s = got.n_samples / got.sample_rate_hz
            print(f"recorded on the simulated rig: {rig_s / 60:.1f} min of rig time, "
                  f"{got.steps.size} steps, status {got.status}, in {wall:.1f} s wall "
                  f"(`wbv sweep --speed max`, start-up included: {rig_s / wall:.1f}x real time; "
                  f"{rec.stat().st_size / 1e6:.0f} MB HDF5)")
        r = bench_replay(rec, tmp)
        print(f"replay to .rrd: {r['rig_s'] / 60:.1f} min of rig time, {r['steps']} steps: "
              f"`wbv replay --rrd` {r['wall_cli_s']:.2f} s incl. start-up "
              f"({r['rig_s'] / r['wall_cli_s']:.0f}x real time; goal <= 10 s, >= 100x), "
              f"in-process {r['wall_inproc_s']:.2f} s; .rrd {r['rrd_mb']:.0f} MB")
        for pieces in (False, True):
            c = bench_live_cpu(rec, tmp, pieces)
            print(f"live sink at 1x, {'20 ms pieces (after)' if pieces else '0.1 s blocks (before)'}"
                  f": {1e3 * c['cpu_s'] / c['rig_s']:.1f} ms CPU per second of acquisition "
                  f"({100 * c['cpu_s'] / c['rig_s']:.1f} % of one core, all threads), "
                  f"{c['sends_per_s']:.0f} send_columns/s")
        if not a.no_live:
            for pieces in (False, True):
                g = bench_live_lag(tmp, pieces)
                print(f"live lag at 1 kHz per node, acquired -> sent, "
                      f"{'20 ms pieces (after)' if pieces else '0.1 s blocks (before)'}: "
                      f"p50 {g['p50']:.1f} ms, p95 {g['p95']:.1f} ms, max {g['max']:.1f} ms "
                      f"(goal < 100 ms; {g['samples']} samples, oldest of a send p50 "
                      f"{g['oldest_p50']:.1f} ms, {g['sends_per_s']:.0f} sends/s, t0 drift "
                      f"{g['drift_ms']:.1f} ms); sweep process CPU {100 * g['cpu_per_s']:.0f} % "
                      f"of one core")
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
