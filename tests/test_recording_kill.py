"""A recording is never lost: kill -9 of a writing process at random moments, then read.

The writer is a real subprocess feeding a synthetic session to HDF5Sink; it prints the index
of each step after ``handle()`` returned. After SIGKILL the file must open and hold every step
it reported, with the raw samples those steps refer to. A second test reads a file while its
writer is alive (SWMR reader), as the exposure scan of a parallel session would.
"""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from lab.history import exposures_today
from sinks.reader import RecordingError, read_recording
from sinks.synthetic import synthetic_plan

ROOT = Path(__file__).resolve().parents[1]

WRITER = r"""
import sys, time
from protocols.records import RawBlock, SessionStarted, StepResult, SessionEnded
from sinks.hdf5 import HDF5Sink
from sinks.synthetic import synthetic_session
path, n_steps, block_sleep_s = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
pause_at = int(sys.argv[4]) if len(sys.argv) > 4 else -1
print("ready", flush=True)
sink = HDF5Sink(path)
for rec in synthetic_session(n_steps, block_samples=50, step_s=0.5):
    sink.handle(rec)
    if isinstance(rec, RawBlock):
        time.sleep(block_sleep_s)
    elif isinstance(rec, SessionStarted):
        print("started", flush=True)
    elif isinstance(rec, StepResult):
        print(f"step {rec.index}", flush=True)
        if rec.index == pause_at:
            sys.stdin.readline()
    elif isinstance(rec, SessionEnded):
        print("ended", flush=True)
sink.close()
print("closed", flush=True)
"""


def _start(path: Path, n_steps: int, block_sleep_s: float, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-c", WRITER, str(path), str(n_steps),
                             str(block_sleep_s), *extra], stdout=subprocess.PIPE,
                            stdin=subprocess.PIPE, text=True, env=env, cwd=ROOT)


def _collect(proc: subprocess.Popen, lines: list[str]) -> threading.Thread:
    def run():
        for line in proc.stdout:
            lines.append(line.strip())
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _wait_for(lines: list[str], word: str, timeout_s: float = 20.0) -> None:
    t0 = time.monotonic()
    while word not in lines:
        assert time.monotonic() - t0 < timeout_s, f"writer never printed {word!r}: {lines}"
        time.sleep(0.005)


@pytest.mark.timeout(120)
def test_kill_minus_9_at_random_moments(tmp_path):
    rng = random.Random(4)
    kills = 24
    outcomes = {"before_start": 0, "mid_session": 0, "after_end": 0}
    for k in range(kills):
        path = tmp_path / f"kill{k}.h5"
        # even kills: a paced writer (1 ms per 50-sample block, like a fast simulated sweep);
        # odd kills: a writer that does nothing but write, so kills land inside HDF5 calls
        n_steps, pause_s = (40, 0.001) if k % 2 == 0 else (400, 0.0)
        plan = synthetic_plan(n_steps)
        proc = _start(path, n_steps, pause_s)
        lines: list[str] = []
        reader = _collect(proc, lines)
        try:
            _wait_for(lines, "ready")
            # the first kills land while the file is being created, the rest anywhere from
            # there to beyond the end of the session (~1 s of writing)
            time.sleep(rng.uniform(0.0, 0.008) if k < 3 else rng.uniform(0.0, 1.2))
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        reader.join(timeout=5)
        reported = [int(x.split()[1]) for x in lines if x.startswith("step ")]
        if "started" not in lines:
            outcomes["before_start"] += 1
            # killed while creating: at most a leftover .partial, never a half-made name
            if path.exists():
                read_recording(path)                # must be a complete, readable recording
            continue
        rec = read_recording(path)                  # must open: no RecordingError
        got = rec.steps["index"].tolist()
        assert set(reported) <= set(got), (k, reported, got)
        assert got == list(range(len(got))), (k, got)   # no holes, no garbage rows
        for row in rec.steps:                       # rows are the values written, not fill
            assert row["frequency_hz"] == plan[row["index"]]["frequency_hz"], (k, row)
            assert row["last_sample"] < rec.n_samples, (k, row, rec.n_samples)  # its raw data
        if reported:
            s = rec.steps[reported[-1]]
            feet, head = rec.raw_window(int(s["first_sample"]), int(s["last_sample"]))
            assert feet.size == s["last_sample"] - s["first_sample"] + 1 and head.size == feet.size, k
        if "ended" in lines:
            outcomes["after_end"] += 1
            assert rec.status == "completed", (k, rec.status, lines[-3:])
        elif rec.status == "completed":     # killed between handle(SessionEnded) and its print
            outcomes["after_end"] += 1
            assert len(got) == n_steps and rec.end is not None, (k, got, lines[-3:])
        else:
            outcomes["mid_session"] += 1
            assert rec.status == "running" and rec.interrupted, (k, rec.status, lines[-3:])
    print("kill outcomes:", outcomes)
    assert outcomes["mid_session"] >= kills // 2, outcomes    # most kills hit a live session


@pytest.mark.timeout(60)
def test_reader_while_writer_alive(tmp_path):
    path = tmp_path / "live.h5"
    proc = _start(path, 10, 0.0, "3")              # writer waits after step 3
    lines: list[str] = []
    reader = _collect(proc, lines)
    try:
        _wait_for(lines, "step 3")
        rec = read_recording(path)
        assert rec.status == "running" and rec.steps["index"].tolist() == [0, 1, 2, 3]
        got = exposures_today(tmp_path, "S01", "2026-12-14")
        # step 3's ExposureSummary comes after it; the raw motion of step 3 counts all the same
        assert len(got) == 1 and got[0].motion_s == pytest.approx(2.0)
        proc.stdin.write("\n")
        proc.stdin.flush()
        _wait_for(lines, "closed")
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        reader.join(timeout=5)
    rec = read_recording(path, load_raw=True)
    assert rec.status == "completed" and len(rec.steps) == 10
    assert np.isfinite(rec.feet_m_s2).sum() > 0


@pytest.mark.timeout(60, method="thread")      # a hang inside HDF5's C code ignores signals
def test_truncated_file_fails_fast(tmp_path):
    """A truncated copy (e.g. a half-finished copy to a USB stick) must not hang the reader."""
    path = tmp_path / "src.h5"
    proc = _start(path, 6, 0.0)
    assert proc.wait(timeout=30) == 0
    data = path.read_bytes()
    for frac in (0.1, 0.5, 0.9):
        cut = tmp_path / f"cut{frac}.h5"
        cut.write_bytes(data[: int(len(data) * frac)])
        t0 = time.monotonic()
        with pytest.raises(RecordingError):
            read_recording(cut)
        assert time.monotonic() - t0 < 5.0


@pytest.mark.timeout(60, method="thread")
def test_swmr_read_attempts_are_limited(tmp_path):
    """Past the truncation check (as if a file were damaged in place), HDF5's SWMR reader
    must give up within seconds, not retry for minutes."""
    from sinks.h5open import _open_swmr
    from sinks.hdf5 import HDF5Sink
    from sinks.synthetic import synthetic_session
    path = tmp_path / "src.h5"
    sink = HDF5Sink(path)
    for rec in synthetic_session(3):
        sink.handle(rec)
    sink.close()
    data = path.read_bytes()
    failed = 0
    for frac in (0.2, 1 / 3, 0.5, 0.8):
        cut = tmp_path / f"cut{frac:.2f}.h5"
        cut.write_bytes(data[: int(len(data) * frac)])
        t0 = time.monotonic()
        try:
            with _open_swmr(cut) as f:
                f.visititems(lambda name, obj: obj[()] if hasattr(obj, "shape") else None)
        except (OSError, RuntimeError, KeyError):
            failed += 1
        assert time.monotonic() - t0 < 5.0, frac
    assert failed >= 1                     # the damage was seen, and quickly


@pytest.mark.timeout(60, method="thread")
def test_a_live_writers_file_seen_short_is_opened_once_it_has_grown(tmp_path):
    """A file its writer still holds (superblock marked open for SWMR writing) may be read at
    a moment when it is shorter than its superblock says (the writer extending it): HDF5's
    plain open then says "truncated file" before it looks at the writer's mark; that is no
    damaged copy, and the reader waits briefly for the file to grow (seen following a sweep
    on a busy host). A file so marked that stays short is still refused, fast."""
    import h5py

    from sinks.h5open import open_h5
    path = tmp_path / "src.h5"
    proc = _start(path, 4, 0.0, "1")                 # pauses after step 1, the file held
    lines: list[str] = []
    _collect(proc, lines)
    try:
        _wait_for(lines, "step 1")
        data = path.read_bytes()                     # as a reader sees it now: marked open
    finally:
        proc.stdin.write("\n")
        proc.stdin.flush()
        assert proc.wait(timeout=30) == 0
    assert data[11] & 0x5, "the live file's superblock is marked open for writing"
    live = tmp_path / "live.h5"
    live.write_bytes(data[: len(data) - 4096])
    with pytest.raises(OSError, match="truncated"):
        h5py.File(live, "r")                         # what HDF5 alone says of it
    grow = threading.Timer(0.05, lambda: live.write_bytes(data))
    grow.start()
    try:
        with open_h5(live) as f:
            assert "steps" in f
    finally:
        grow.join()
    short = tmp_path / "short.h5"
    short.write_bytes(data[: len(data) - 4096])
    t0 = time.monotonic()
    with pytest.raises(RecordingError, match="truncated"):
        open_h5(short)
    assert time.monotonic() - t0 < 5.0
