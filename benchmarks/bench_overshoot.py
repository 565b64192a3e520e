"""The feet level on the way, from a recording: how far above the target each move went.

    python3 benchmarks/bench_overshoot.py RECORDING.h5 [...]  [--steps]

For each step, from the end of the previous step's measurement window (the first step: from
0.5 s, the loop check's drive) to the end of its own window (the move, its updates and the
settle): the feet envelope, |Hilbert transform| of the raw feet samples (``/raw``, read with
``sinks.reader.read_recording``) band-passed to 0.6 x the lower and 1.6 x the higher of the two
step frequencies (4th-order Butterworth, forward and back: no phase shift, the noise outside
the band left out), against the step's target. The rule it measures: never above the target by
more than the tolerance (the protocol's, 2 % on the standard protocol), on the way included.
The band keeps the lightly damped modes a frequency change rings (the loaded platform's near
2.5 Hz, the body's near 6 Hz, others near 27 Hz on the simulated rig) beside the drive's own
sine; the sensors' noise in it is ~0.1 % of 0.3 g. Being zero-phase, the filter also rings
*before* a kink of the drive's envelope: the next step's lowering begins as a window ends, and
that rang back into the window's last ~0.3 s (+2.4-2.75 % at the end of 2.5 Hz windows on the
simulated rig, where 2-cycle sine fits over the same samples said +0.2-0.4 %), so the last
``TAIL_CYCLES`` cycles (at least ``TAIL_S``) of each window, a steady drive measured for its
level, are left out of the worst.

Prints first a headline in one line: ``HEADLINE overshoot <file>: worst +X.XX % at F Hz
(t s); N of M steps above the tolerance``, then, with ``--steps``, every step's worst.
Units: m/s², Hz, s; the excess as a percentage of the target.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.signal import butter, hilbert, sosfiltfilt

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sinks.reader import read_recording                                 # noqa: E402


TAIL_CYCLES, TAIL_S = 1.0, 0.5   # the end of a window left out (the filter's ringing back)


def worst_per_step(path: Path) -> list[tuple[float, float, float, float]]:
    """(step Hz, worst envelope / target - 1, at rig time s, tolerance) for every step."""
    rec = read_recording(path, load_raw=True)
    fs = rec.sample_rate_hz
    feet = np.nan_to_num(np.asarray(rec.feet_m_s2, float))
    steps = rec.steps
    tolerance = {int(st["index"]): float(st["tolerance"]) for st in rec.plan}   # plan index
    out = []
    start, prev_f = int(0.5 * fs), None
    pad = int(2.0 * fs)
    for k, s in enumerate(steps):
        f, target = float(s["frequency_hz"]), float(s["target_m_s2_peak"])
        end = int(s["last_sample"]) + 1
        lo = 0.6 * min(f, prev_f or f)
        hi = min(1.6 * max(f, prev_f or f), 0.45 * fs)
        sos = butter(4, [lo, hi], btype="band", fs=fs, output="sos")
        a = max(0, start - pad)
        tail = max(int(round(TAIL_CYCLES * fs / f)), int(round(TAIL_S * fs)))
        stop = max(start + 1, end - tail)
        env = np.abs(hilbert(sosfiltfilt(sos, feet[a:end + pad])))[start - a:stop - a]
        i = int(np.argmax(env)) if env.size else 0
        t = tolerance[int(s["index"])]
        out.append((f, float(env[i] / target - 1.0) if env.size else float("nan"),
                    (start + i) / fs, float(t)))
        start, prev_f = end, f
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recordings", nargs="+", type=Path)
    ap.add_argument("--steps", action="store_true", help="print every step's worst")
    a = ap.parse_args()
    for p in a.recordings:
        rows = worst_per_step(p)
        f, x, t, _tol = max(rows, key=lambda r: r[1])
        over = [r for r in rows if r[1] > r[3]]
        print(f"HEADLINE overshoot {p.name}: worst {100 * x:+.2f} % at {f:g} Hz (t {t:.2f} s); "
              f"{len(over)} of {len(rows)} steps above the tolerance"
              + (": " + ", ".join(f"{r[0]:g} Hz {100 * r[1]:+.1f} %" for r in over) if over else ""))
        if a.steps:
            for f, x, t, tol in rows:
                print(f"  {f:6g} Hz  worst {100 * x:+6.2f} %  at {t:8.2f} s  (tolerance {100 * tol:g} %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
