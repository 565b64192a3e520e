"""Benchmark of a whole sweep on the simulated rig, through `wbv sweep` exactly as a user runs it.

    python3 benchmarks/bench_sweep.py [--protocol standard] [--speed 20|max] [--subject ID]
                                      [--sim-subject ID] [--seed N] [--beside]

``--beside``: run a second, identical sweep at the same time (the load of another session).
Prints:
* first, the headline in one line: ``HEADLINE standard --speed 50: 36.1x real time including
  start-up (...); load average A -> B`` (the machine's 1-minute load before and after: figures
  taken on a busy machine are pessimistic), then the CPU both processes used;
* the achieved ratio: rig time / wall time of the command, against the speed asked, and what the
  session itself said ("the simulated rig reached Nx of the Mx asked");
* motion against the plan: the session's motion time vs the plan's predicted motion;
* sweep speed: rig time of the session / wall time of the command (start-up included) and
  rig time / wall time of the engine's run alone (from the recording's first to last sample);
* level control: updates per step (median, max), level error over the measurement windows;
* transmissibility error vs the rig subject's model response (the simulated rig's truth, sensors
  at its default 40 dB SNR): magnitude %, phase °, per step max and median;
* motion against settle + measure (what the steps need anyway), the motion the steps spent on
  level control and ramps (``/steps.level_control_s``), the share of steps that landed with no
  level update, and the session's VDV and A(8);
* exposure time vs a minimum: motion time of the session against, per step, the settle time to
  1 % (4.6 x the slowest decay time constant of the true model seen at the head, at least one
  cycle) plus the dwell that reaches the protocol's target uncertainty at the measured SNR
  (protocols.estimate.samples_for_uncertainty; without a target: the protocol's minimum dwell).
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from model import build_model, load_subject, resolve_subject            # noqa: E402
from protocols.estimate import samples_for_uncertainty                  # noqa: E402
from protocols.drive import change_drive_v                               # noqa: E402
from protocols.estimate import RingFit                                  # noqa: E402
from protocols.settle import Settle                                     # noqa: E402
from protocols.options import EngineOptions                             # noqa: E402
from protocols.plan import Step, predicted_motion_s, slowest_decay_s   # noqa: E402
from protocols.spec import load_protocol                                # noqa: E402
from sinks.reader import read_recording                                 # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocol", default="standard")
    ap.add_argument("--speed", default="20", help="N or max")
    ap.add_argument("--subject", default="us-50th-male")
    ap.add_argument("--sim-subject", default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--beside", action="store_true", help="run a second sweep at the same time")
    a = ap.parse_args()
    sim_subject = a.sim_subject or a.subject
    with tempfile.TemporaryDirectory() as tmp:
        def command(out: str) -> list[str]:
            return [sys.executable, "-m", "wbvcli", "sweep", "--subject", a.subject, "--protocol",
                    a.protocol, "--sim-subject", sim_subject, "--speed", a.speed, "--yes",
                    "--no-view", "--seed", str(a.seed), "--out", out]
        env = {**os.environ, "WBVLAB_HOME": os.path.join(tmp, "home")}
        other = None
        if a.beside:
            os.makedirs(os.path.join(tmp, "beside"))
            other = subprocess.Popen(command(os.path.join(tmp, "beside")), cwd=REPO, env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        load0 = os.getloadavg()[0]
        cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.monotonic()
        proc = subprocess.run(command(tmp), cwd=REPO, capture_output=True, text=True, env=env)
        wall = time.monotonic() - t0
        cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        load = (load0, os.getloadavg()[0])
        if other is not None:
            text, _ = other.communicate()
            lines = text.strip().splitlines()
            print(f"beside: exit {other.returncode}: {lines[-1] if lines else ''}")
        if proc.returncode != 0:
            print(proc.stdout[-2000:], proc.stderr[-2000:])
            print(f"sweep failed: exit {proc.returncode}")
            return 1
        lines = proc.stdout.strip().splitlines()
        path = Path(lines[-1].split()[1])
        said = [ln for ln in lines if ln.startswith("the simulated rig ")]
        rec = read_recording(path)
        rig_s = rec.end.rig_time_s
        # the headline, one line: what the issue asks (rig time / wall time of the command,
        # start-up included), with the machine's load (1-min average before and after)
        print(f"HEADLINE {a.protocol} --speed {a.speed}{' beside another sweep' if a.beside else ''}: "
              f"{rig_s / wall:.1f}x real time including start-up ({len(rec.steps)} steps, "
              f"{rig_s:.1f} s rig time in {wall:.1f} s wall); load average {load[0]:.2f} -> {load[1]:.2f}")
        if other is None:      # both processes of the command (the sweep and its simulated rig)
            user = cpu1.ru_utime - cpu0.ru_utime
            system = cpu1.ru_stime - cpu0.ru_stime
            print(f"CPU of the command (sweep + simulated rig): {user:.1f} s user + {system:.1f} s "
                  f"system = {1e3 * (user + system) / max(rig_s, 1e-9):.1f} ms per second of rig time")
        report(rec, a, wall, sim_subject, said[0] if said else "")
        noise = [ln for ln in (proc.stdout + proc.stderr).splitlines()
                 if "Bad data" in ln or "WARNING" in ln or ln.startswith("can.")]
        print(f"library log lines on the console: {len(noise)}")
        faults = [e.message for e in rec.events if e.kind == "fault"]
        print(f"the session said the rig fell behind: {len(said)} time(s); fault events: "
              f"{len(faults)}{' (' + faults[0] + ')' if faults else ''}")
    return 0


def report(rec, a, wall: float, sim_subject: str, said: str = "") -> None:
    st = rec.steps
    rig_s = rec.end.rig_time_s
    print(f"protocol {a.protocol}, subject {a.subject} (rig: {sim_subject}), --speed {a.speed}, "
          f"{len(st)} steps{' (another sweep beside it)' if a.beside else ''}")
    print(f"sweep speed: {rig_s:.1f} s rig time in {wall:.1f} s wall = {rig_s / wall:.1f}x real "
          f"time (command incl. start-up; asked {a.speed}x){'; the session: ' + said if said else ''}")
    planned = predicted_motion_s(tuple(Step(**d) for d in rec.plan))
    motion_s = rec.end.exposure.motion_s if rec.end.exposure else float("nan")
    print(f"motion vs plan: {motion_s:.1f} s moved, plan predicts {planned:.1f} s "
          f"({motion_s / planned:.2f}x)")
    upd = st["level_updates"]
    err = np.abs(st["level_error_fraction"]) * 100
    print(f"level control: updates per step median {np.median(upd):.1f}, max {upd.max()}, "
          f"histogram {dict(zip(*np.unique(upd, return_counts=True)))}; level error over the "
          f"measurement windows median {np.median(err):.2f} %, max {err.max():.2f} %")
    truth = build_model(load_subject(resolve_subject(sim_subject)))
    t_true = np.array([complex(truth.transmissibility(f, to="H")) for f in st["frequency_hz"]])
    mag = (st["transmissibility"] / np.abs(t_true) - 1) * 100
    ph = (st["phase_deg"] - np.degrees(np.angle(t_true)) + 180) % 360 - 180
    worst = int(np.argmax(np.abs(mag)))
    print(f"transmissibility vs the rig subject's model (sensor SNR 40 dB re 0.3 g): |T| error "
          f"median {np.median(np.abs(mag)):.3f} %, max {np.abs(mag).max():.3f} % (at "
          f"{st['frequency_hz'][worst]:g} Hz, |T| {abs(t_true[worst]):.3f}, head SNR "
          f"{st['snr_db'][worst]:.1f} dB); phase error median {np.median(np.abs(ph)):.3f}°, "
          f"max {np.abs(ph).max():.3f}°")
    within = np.mean((np.abs(mag) <= 2) & (np.abs(ph) <= 2)) * 100
    print(f"steps within 2 % and 2°: {within:.0f} %")
    prot = load_protocol(a.protocol)
    tau = slowest_decay_s(truth)
    fs = rec.sample_rate_hz
    minimum = 0.0
    for f, snr_h, snr_f in zip(st["frequency_hz"], st["snr_db"], st["snr_feet_db"]):
        settle = max(4.6 * tau, 1.0 / f)
        if prot.measure.target_uncertainty is not None:
            dwell = samples_for_uncertainty(prot.measure.target_uncertainty, float(snr_h), fs,
                                            float(f), float(snr_f)) / fs
        else:
            dwell = max(prot.measure.cycles / f, prot.measure.seconds)
        minimum += settle + dwell
    motion = rec.end.exposure.motion_s if rec.end.exposure else float("nan")
    settled = float(np.sum(st["settle_s"]))
    measured = float(np.sum(st["measure_s"]))
    print(f"exposure time: motion {motion:.1f} s (settle {settled:.1f} s + measure {measured:.1f} s "
          f"+ level control and ramps {motion - settled - measured:.1f} s) vs minimum "
          f"{minimum:.1f} s (settle to 1 % = 4.6 x {tau:.2f} s + dwell to the target uncertainty "
          f"at the measured SNR) = {motion / minimum:.2f}x; session {rig_s:.1f} s incl. rests")
    # issue 12: motion against the settle + measure the steps need anyway, and the landings
    per_step = (st["level_control_s"] if "level_control_s" in st.dtype.names
                else np.full(len(st), np.nan))
    control = float(np.nansum(per_step))
    other = motion - settled - measured - control
    landed = np.mean(st["level_updates"] == 0) * 100 if len(st) else float("nan")
    worst_err = err.max() if len(st) else float("nan")
    print(f"motion vs settle + measure: {motion:.1f} s / {settled + measured:.1f} s = "
          f"{motion / max(settled + measured, 1e-9):.2f}x; level control and ramps in the steps "
          f"{control:.1f} s (per step median {np.nanmedian(per_step):.2f} s, max "
          f"{np.nanmax(per_step):.2f} s), loop check and final ramp-out {other:.1f} s")
    print(f"steps landing with no update: {landed:.0f} % ({int(np.sum(st['level_updates'] == 0))}"
          f" of {len(st)}); level error over the measurement windows max {worst_err:.2f} %")
    if rec.end.exposure:
        ex = rec.end.exposure
        print(f"subject's exposure of the session: VDV {ex.vdv_m_s175:.2f} m/s^1.75, A(8) "
              f"{ex.a8_m_s2:.3f} m/s², a_w {ex.aw_m_s2_rms:.3f} m/s² rms over {ex.motion_s:.1f} s")
    opt = EngineOptions()
    base = max(settled + measured, 1e-9)
    ramps = ramp_floor_s(rec, opt.ramp_cycles)
    moved = ramp_floor_s(rec, opt.ramp_cycles, opt)
    print(f"floor of the motion beyond settle + measure (exact predictions, no update; a raise "
          f"after a change inside the settle), under the {opt.ramp_cycles:g}-cycle "
          f"slew rule alone (straight glides between the steps' drives): {ramps:.1f} s; under the "
          f"engine's move rules as well (the dip before a change, the slow end of a raise, the "
          f"switch from a lowered drive, that keep the level within the tolerance on the way): "
          f"{moved:.1f} s; with the loop check, probe and final ramp-out as run ({other:.1f} s): "
          f"motion/(settle+measure) >= {(base + ramps + other) / base:.3f} and "
          f">= {(base + moved + other) / base:.3f}")
    # the issue-12 figures in one line (the goals: <= 1.2x, >= 80 %, <= 1 %)
    ratio = motion / max(settled + measured, 1e-9)
    low = st["frequency_hz"] < 5.0
    print(f"landing (issue 12): motion/(settle+measure) {ratio:.2f} (goal <= 1.2), landed with no "
          f"update {landed:.0f} % (goal >= 80 %), level error max {worst_err:.2f} % (goal <= 1 %); "
          f"level control below 5 Hz {float(np.nansum(per_step[low])):.1f} s, from 5 Hz "
          f"{float(np.nansum(per_step[~low])):.1f} s")


def ramp_floor_s(rec, cycles: float, rules: EngineOptions | None = None) -> float:
    """The least motion (s) of a recording's steps beyond their settle and measurement, with
    every step's drive predicted exactly (the drive its level needed: drive x target / feet)
    and no update: a lowering before a frequency change (at the old frequency) counts whole;
    a raise after it, and a ramp in from 0 (the first step, after a rest), is inside the
    step's settle (``protocols.settle.Settle.run``: the settle counts from the frequency change)
    and counts only where it and the short settle and one level fit after it are longer than
    the settle (its level-fit windows the engine's, shorter near the ringing mode the probe
    fitted); a ramp out before a rest, and the last one, count whole. Block granularity and
    the loop check are not in it. Under the slew rule alone (``rules`` None: a change by a
    fraction x of the larger drive takes x ``cycles`` cycles; a decrease at the old frequency
    before the change, an increase at the new one after it), or under the engine's move rules
    too (``rules``: ``protocols.drive``'s ``move_to`` and ``set_drive``: before a frequency
    change the drive goes to ``change_drive_v``, a raise's last ``glide_dip`` at
    1/``final_slew_factor`` of the slew; a jump beyond ``jump_ratio`` at zero drive)."""
    st = rec.steps
    need = st["drive_v_peak"] * st["target_m_s2_peak"] / st["feet_m_s2_peak"]
    f = st["frequency_hz"]
    settle = st["settle_s"]
    rest = [float(rec.plan[int(i)].get("rest_before_s", 0.0)) for i in st["index"]]
    opt = rules or EngineOptions()

    def ramp(v0: float, v1: float, fr: float, slow: float = 1.0) -> float:
        top = max(v0, v1)
        return abs(v1 - v0) * cycles * slow / (top * fr) if top > 0 else 0.0

    def rise(v0: float, v1: float, fr: float) -> float:           # set_drive's raise
        if rules is None:
            return ramp(v0, v1, fr)
        low = v1 * (1.0 - rules.glide_dip)
        t = ramp(v0, low, fr) if low > v0 else 0.0
        return t + ramp(max(v0, low), v1, fr, rules.final_slew_factor)

    # the settle's level-fit windows, as the engine's (near the ringing the probe fitted, as
    # recorded in its loop_check event, shorter: protocols.settle.Settle.windows)
    windows = Settle(SimpleNamespace(fs=rec.sample_rate_hz), opt, None)
    for e in rec.events:
        d = e.data
        if e.kind == "loop_check" and "ring_frequency_hz" in d:
            windows.use_ring(RingFit(complex(d["feet_m_s2_peak"]), d["ring_frequency_hz"],
                                     d["ring_decay_per_s"], d["ring_m_s2_peak"], 0.0))

    def beyond_settle(raise_s: float, i: int) -> float:            # a raise inside the settle
        least = sum(windows.windows(f[i]))
        return max(0.0, raise_s + min(least, settle[i]) - settle[i]) if raise_s > 0 else 0.0

    total = beyond_settle(rise(0.0, need[0], f[0]), 0)
    for i in range(1, len(st)):
        v0, v1 = need[i - 1], need[i]
        if rest[i] > 0:
            total += ramp(v0, 0.0, f[i - 1]) + beyond_settle(rise(0.0, v1, f[i]), i)
            continue
        low = v1 if rules is None else change_drive_v(rules, f[i - 1], f[i], v0, v1)
        low = min(low, v0)
        total += ramp(v0, low, f[i - 1]) + beyond_settle(rise(low, v1, f[i]) if v1 > low else 0.0, i)
    return float(total + ramp(need[-1], 0.0, f[-1]))


if __name__ == "__main__":
    sys.exit(main())
