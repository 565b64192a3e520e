"""Damping fit of a standard-protocol recording: fit time, accuracy against the rig's truth, and
model evaluations per second.

Records a standard sweep (37 steps) of the simulated rig whose subject is
tests/data/rig-damped.toml (damping differing from the predicted us-50th-male's), unless a
recording is given; fits a copy with the rig's truth deleted (`lab.fit.fit_recording`, as
`wbv fit` does) and compares with the truth; then times the model alone: head transmissibility
at the protocol's frequencies, one parameter set per call and in batches.

Run: python benchmarks/bench_fit.py [REC.h5] [--speed max]
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from lab.fit import FitOptions, fit_recording  # noqa: E402
from model import SEGMENT_NAMES, load_subject  # noqa: E402
from model.damping import GROUPS, DampingModel  # noqa: E402
from sinks.reader import read_recording  # noqa: E402

RIG_SUBJECT = REPO / "tests" / "data" / "rig-damped.toml"


def record(tmp: Path, speed: str) -> Path:
    env = dict(os.environ, PYTHONPATH=str(REPO), WBVLAB_HOME=str(tmp))
    cmd = [sys.executable, "-m", "wbvcli", "sweep", "--subject", "us-50th-male", "--protocol",
           "standard", "--sim-subject", str(RIG_SUBJECT), "--speed", str(speed), "--yes",
           "--no-view", "--out", str(tmp / "rec")]
    t0 = time.monotonic()
    p = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True)
    if p.returncode != 0:
        print(p.stdout[-2000:], p.stderr[-2000:])
        raise SystemExit(f"sweep failed: exit {p.returncode}")
    print(f"recorded the standard protocol at --speed {speed} in {time.monotonic() - t0:.1f} s")
    return Path(p.stdout.strip().splitlines()[-1].split()[1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", nargs="?", type=Path)
    ap.add_argument("--speed", default="max", help="the sweep's --speed (default max)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_:
        tmp = Path(tmp_)
        src = a.recording or record(tmp, a.speed)
        copy = tmp / "copy.h5"
        shutil.copy2(src, copy)
        with h5py.File(copy, "r+") as f:
            if "rig/sim_truth_json" in f:
                del f["rig/sim_truth_json"]
        t0 = time.perf_counter()
        fit = fit_recording(FitOptions(path=copy))
        t_fit = time.perf_counter() - t0
        r = fit.result
        print(f"fit: {fit.steps_used} steps, {len(r.parameters)} free parameters, "
              f"{t_fit:.2f} s wall (reading and model building included; target < 5 s), "
              f"{r.evaluations} model evaluations, chi2/dof {r.chi2_per_dof:.3f}")
        truth = load_subject(RIG_SUBJECT).damping_ratio
        for g in r.parameters:
            s = GROUPS[g][0]
            v, sd = r.damping_ratio[s], r.stderr[s]
            print(f"  {g:11s} {v:8.4f} ± {sd:9.4g}  truth {truth[s]:6.4f}  "
                  f"({100 * (v / truth[s] - 1):+6.1f} %, {(v - truth[s]) / sd:+6.2f} stderr)  "
                  f"{'determined' if r.determined[s] else 'not determined'}")
        dm_true = DampingModel.from_subject(load_subject(RIG_SUBJECT), fit.variant)
        _, c_true = dm_true.elements(dm_true.damping_ratio)
        for c in r.combinations:
            if c.name.startswith("C") and c.name[1:].isdigit():
                t = c_true[int(c.name[1:]) - 1]
                print(f"  {c.name:11s} {c.value:8.2f} ± {c.stderr:7.3g} N·s/m  truth {t:8.2f}  "
                      f"({100 * (c.value / t - 1):+6.2f} %, {(c.value - t) / c.stderr:+6.2f} "
                      f"stderr)  {'determined' if c.determined else 'not determined'}")
        steps = read_recording(copy).steps
        feet_err = 100 * (r.damping_ratio["RF"] / truth["RF"] - 1)
        feet_k = abs(r.damping_ratio["RF"] - truth["RF"]) / r.stderr["RF"]
        worst = max((abs(r.damping_ratio[GROUPS[g][0]] - truth[GROUPS[g][0]])
                     / r.stderr[GROUPS[g][0]] for g in r.parameters
                     if g != "modulus" and r.determined[GROUPS[g][0]]), default=0.0)
        held = abs(feet_err) <= 10 and feet_k <= 3 and worst <= 3 and t_fit < 5
        print(f"done-when: feet {feet_err:+.1f} % ({feet_k:.2f} stderr; within 10 % and 3); "
              f"determined ratios within {worst:.2f} stderr (3); fit {t_fit:.2f} s (< 5 s): "
              + ("HOLDS" if held else "DOES NOT HOLD"))
    # model evaluations per second (head transmissibility at the recording's frequencies)
    dm = DampingModel.from_subject(load_subject("us-50th-male"), 3)
    f = np.asarray(steps["frequency_hz"])
    rng = np.random.default_rng(0)
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"({os.cpu_count()} cores)")
    for batch in (1, 13, 200):
        zeta = dm.damping_ratio * rng.uniform(0.8, 1.2, size=(batch, len(SEGMENT_NAMES)))
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < 1.0:
            dm.head(zeta, f)
            n += batch
        rate = n / (time.perf_counter() - t0)
        print(f"model evaluations ({f.size} frequencies, batches of {batch:3d}): "
              f"{rate:10,.0f} per second")
    return 0


if __name__ == "__main__":
    sys.exit(main())
