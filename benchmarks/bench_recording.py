"""Benchmark of the HDF5 recording: what it costs the acquisition path and the disk.

Feeds HDF5Sink a synthetic session as fast as it takes it: 2 channels at 1 kHz in RawBlocks of
100 samples (the engine's 0.1 s block), a StepResult + Event + ExposureSummary every 10 s of rig
time. Prints
- sustained write throughput (samples/s per channel) and the speed-up over real time,
- handle(RawBlock) latency (median, p99, max), apart for the blocks that only buffer and those
  that write the buffered raw data and flush,
- flush cost per step (handle(StepResult): raw write + row + flush),
- file size per minute of rig time,
- reader time for the file (read_recording with raw data, records() replay).

Usage: ``python3 benchmarks/bench_recording.py [--minutes M] [--rate HZ] [--block N]``
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocols.records import Event, ExposureSummary, RawBlock, SessionEnded  # noqa: E402
from sinks.hdf5 import HDF5Sink  # noqa: E402
from sinks.reader import read_recording, records  # noqa: E402
from sinks.synthetic import synthetic_session  # noqa: E402


def bench(minutes: float, rate_hz: float, block: int, step_every_s: float = 10.0,
          raw_min_wall_s: float = 0.0) -> dict:
    start = next(iter(synthetic_session(1, sample_rate_hz=rate_hz)))
    template = [r for r in synthetic_session(1) if not isinstance(r, RawBlock)]
    step_tpl = template[1]
    rng = np.random.default_rng(0)
    n_blocks = int(minutes * 60 * rate_hz / block)
    feet = [rng.normal(0, 3, block) for _ in range(16)]
    head = [rng.normal(0, 3, block) for _ in range(16)]
    per_step = int(round(step_every_s * rate_hz / block))
    raw_t, write_t, step_t = [], [], []
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.h5"
        sink = HDF5Sink(path, raw_min_wall_s=raw_min_wall_s)
        sink.handle(start)
        t_all = time.perf_counter()
        for b in range(n_blocks):
            rec = RawBlock(first_sample=b * block, sample_rate_hz=rate_hz, feet_m_s2=feet[b % 16],
                           head_m_s2=head[b % 16], drive_v_peak=0.5, frequency_hz=5.0)
            n_fl = sink.flushes
            t0 = time.perf_counter()
            sink.handle(rec)
            (raw_t if sink.flushes == n_fl else write_t).append(time.perf_counter() - t0)
            if (b + 1) % per_step == 0:
                rig_s = (b + 1) * block / rate_hz
                step = type(step_tpl)(**{**step_tpl.__dict__, "index": len(step_t),
                                         "rig_time_s": rig_s})
                t0 = time.perf_counter()
                sink.handle(step)
                step_t.append(time.perf_counter() - t0)
                sink.handle(Event(rig_s, "step", f"step {len(step_t)}"))
                sink.handle(ExposureSummary(rig_s, 2.0, 0.1, 1.0, 0.1, 1.0))
        sink.handle(SessionEnded("completed", "bench", n_blocks * block / rate_hz, "", len(step_t)))
        sink.close()
        wall = time.perf_counter() - t_all
        size = path.stat().st_size
        t0 = time.perf_counter()
        rec = read_recording(path, load_raw=True)
        t_read = time.perf_counter() - t0
        t0 = time.perf_counter()
        n_rec = sum(1 for _ in records(path))
        t_replay = time.perf_counter() - t0
    samples = n_blocks * block
    raw_ms = np.array(raw_t) * 1e3
    write_ms = np.array(write_t or [0.0]) * 1e3
    step_ms = np.array(step_t) * 1e3
    return {
        "rig_minutes": minutes, "rate_hz": rate_hz, "block": block,
        "samples_per_s": samples / wall, "x_real_time": samples / rate_hz / wall,
        "raw_ms": (np.median(raw_ms), np.percentile(raw_ms, 99), raw_ms.max()),
        "write_ms": (np.median(write_ms), np.percentile(write_ms, 99), write_ms.max(), len(write_t)),
        "step_ms": (np.median(step_ms), np.percentile(step_ms, 99), step_ms.max()) if step_t else (0, 0, 0),
        "flushes": sink.flushes, "mb_per_min": size / 1e6 / minutes, "read_s": t_read,
        "replay_s": t_replay, "records": n_rec, "steps": len(rec.steps),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="rig time to record, min")
    ap.add_argument("--rate", type=float, default=1000.0, help="sample rate, Hz")
    ap.add_argument("--block", type=int, default=100, help="samples per RawBlock")
    a = ap.parse_args()
    for gate in (0.0, 0.1):
        report(bench(a.minutes, a.rate, a.block, raw_min_wall_s=gate), gate)


def report(r: dict, gate: float) -> None:
    how = ("raw written every 0.5 s of rig time, as at --speed <= 5 (raw_min_wall_s=0)" if not gate
           else f"as fast as it goes, raw writes at most every {gate:g} s of wall time (default)")
    print(f"HDF5Sink, 2 channels at {r['rate_hz']:g} Hz, blocks of {r['block']} samples, "
          f"{r['rig_minutes']:g} min of rig time, a step every 10 s; {how}")
    print(f"  sustained write     {r['samples_per_s'] / 1e6:.2f} M samples/s per channel "
          f"({r['x_real_time']:.0f}x real time)")
    print(f"  handle(RawBlock)    buffering only: median {r['raw_ms'][0] * 1e3:.1f} us, p99 "
          f"{r['raw_ms'][1] * 1e3:.1f} us, max {r['raw_ms'][2]:.2f} ms")
    w = r["write_ms"]
    print(f"                      writing raw + flush ({w[3]} blocks): median {w[0]:.2f} ms, "
          f"p99 {w[1]:.2f} ms, max {w[2]:.2f} ms")
    print(f"  flush per step      median {r['step_ms'][0]:.2f} ms, p99 {r['step_ms'][1]:.2f} ms, "
          f"max {r['step_ms'][2]:.2f} ms ({r['flushes']} flushes)")
    print(f"  file size           {r['mb_per_min']:.2f} MB per minute of rig time")
    print(f"  read back           read_recording(load_raw) {r['read_s'] * 1e3:.0f} ms, "
          f"records() replay {r['replay_s'] * 1e3:.0f} ms for {r['records']} records, "
          f"{r['steps']} steps")


if __name__ == "__main__":
    main()
