"""The engine's moves between steps with every prediction exact: how far above the target the
feet go on the way, offline on the simulated rig's own plant (no sweep, no noise).

    python3 benchmarks/bench_moves.py [--sim-subject ID ...] [--max-hz 12] [--protocol standard]

For each pair of consecutive steps of the protocol's plan with no rest between them, the move
the engine makes from the old step's level to the new one's, where both drives are the exact
ones the level needs (``need``: target / |feet per volt| of the rig's plant, its linear range):
the drive lowered at the old frequency to ``protocols.drive.change_drive_v`` (the dip, the
switch from a lowered drive, the jump at zero drive), the phase-continuous frequency change,
the raise to ``(1 - glide_dip)`` of the new drive at the ``ramp_cycles`` rule and its last part
at ``1 / final_slew_factor`` of it (``Drive.set_drive``), then the new drive held; every rate
as ``Drive._slew_for`` sets it (at most the protocol's ramp rate). The controller is the
simulated one's: a slew-limited, phase-continuous sine. The plant is the simulated rig's
(``SimRig.plant``: exciter, lever, platform, the rig subject, the nodes' anti-alias filter),
started in the steady state of the old step; its amplifier's compression is left out (its
effect on the level is ~0.5 % at the largest drives, the same before and after a move).

Per move it prints the worst of the feet envelope over the move and the new step's settle (as
``bench_overshoot.py`` takes it: |Hilbert| of the feet band-passed to 0.6 x the lower and 1.6 x
the higher frequency, 4th-order Butterworth forward and back) as a percentage above the target,
and the move's motion beyond the settle (the lowering at the old frequency, and the raise and
the settle's level fits where longer than the settle, ``Settle.windows`` with the plant's own
pole as the probe's ringing). The headline: ``HEADLINE moves <subject>: worst +X.XX % (f0 ->
f1 Hz), N of M moves above the tolerance, motion beyond the settles S s``.

What it tells: the move rules alone, with no prediction error to approach from below, near
the loaded platform's mode (2-5 Hz on the simulated rig) pass the tolerance (in the sweeps
those steps' predictions are uncertain, so they are approached from below and updated; a
prediction made exact there would be glided to).
Units: Hz, V peak, m/s² peak, s.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from scipy.signal import butter, hilbert, sosfiltfilt

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from model import build_model, load_subject, resolve_subject   # noqa: E402
from protocols.drive import change_drive_v, slew_v_per_s       # noqa: E402
from protocols.move_plan import (LATE_S, RING_MARGIN, PredictedPlant, Shape,   # noqa: E402
                                 choose, drive_samples)
from protocols.estimate import RingFit                         # noqa: E402
from protocols.options import EngineOptions                    # noqa: E402
from protocols.plan import make_plan                           # noqa: E402
from protocols.settle import RING_BAND, Settle                 # noqa: E402
from protocols.subject_fit import SubjectModes                 # noqa: E402
from protocols.spec import load_protocol                       # noqa: E402
from sim_hardware.plant import BlockStepper                    # noqa: E402
from sim_hardware.rig import SimRig                            # noqa: E402

FS = 1000.0          # the simulated rig's sample rate, Hz
LEAD_S = 12.0        # the old step's drive held this long first (its steady state)
BLOCK = 100


class RigPlant:
    """The simulated rig's linear plant for a rig subject, driven by a controller's sine."""

    def __init__(self, subject: str):
        rig = SimRig(subject=subject)
        self.gain = rig.params.amp_gain_A_per_V
        self.stepper = BlockStepper(rig.plant, FS, BLOCK)
        truth = rig.truth()
        self._per_volt = truth["response_per_volt"]
        ev = np.linalg.eigvals(rig.plant.A)
        low = ev[(ev.imag > 0) & (np.abs(ev) < 2 * np.pi * 5.0)]
        self.pole = low[np.argmin(np.abs(low))]        # the loaded platform's mode

    def need(self, f_hz: float, target: float) -> float:
        """The drive (V peak) that gives ``target`` m/s² peak at the feet at ``f_hz``."""
        return target / float(abs(self._per_volt(np.array([f_hz]))[0, 0]))

    def feet(self, u_v: np.ndarray) -> np.ndarray:
        """Feet m/s² for drive samples ``u_v`` (V at FS), from rest."""
        self.stepper.x[:] = 0.0
        u = u_v * self.gain
        pad = (-len(u)) % BLOCK
        u = np.concatenate([u, np.zeros(pad)])
        y = np.concatenate([self.stepper.step(u[i:i + BLOCK]) for i in range(0, len(u), BLOCK)])
        return y[:len(u) - pad, 0]


def slew(opt: EngineOptions, ramp_rate: float, f: float, top: float, slow: float = 1.0) -> float:
    """``Drive._slew_for``: a full-scale change over ``ramp_cycles`` cycles (x ``slow``), at
    most the protocol's ramp rate, V/s."""
    return slew_v_per_s(ramp_rate, opt.ramp_cycles, f, top, slow)


def move(plant: RigPlant, opt: EngineOptions, ramp_rate: float, f0: float, f1: float,
         v0: float, v1: float, settle_s: float, windows_s: float, target: float,
         change_v: float | None = None, hold_s: float = 0.0, final: float | None = None):
    """(worst envelope / target - 1 over the move and the settle, motion beyond the settle s,
    change drive V peak) of the engine's move from ``f0``, ``v0`` to ``f1``, ``v1``: by its
    rules, or in a shape (``change_v``, ``hold_s`` after the change, the last part's slow
    factor ``final``: ``protocols.move_plan.Shape``). The drive as the planner makes it
    (``move_plan.drive_samples``), after ``LEAD_S`` of the old step's sine from rest."""
    low = change_drive_v(opt, f0, f1, v0, v1) if change_v is None else min(change_v, v0)
    shape = Shape(low, hold_s, opt.final_slew_factor if final is None else final)

    def slew_for(f, top, slow):
        return slew(opt, ramp_rate, f, top, slow)
    u, change, end = drive_samples(f0, v0, f1, v1, shape, slew_for, opt.glide_dip,
                                   settle_s + 6.0, fs=FS, lead_s=LEAD_S)
    feet = plant.feet(u)
    sos = butter(4, [0.6 * min(f0, f1), 1.6 * max(f0, f1)], btype="band", fs=FS, output="sos")
    env = np.abs(hilbert(sosfiltfilt(sos, feet)))
    a = int(round(change * FS))                       # from the change to the settle's end
    worst = float(env[a:a + int(round(settle_s * FS))].max()) / target - 1.0
    lower = change - LEAD_S
    beyond = lower + max(0.0, end - change + windows_s - settle_s)
    return worst, beyond, low


def own_plant(subject: str) -> PredictedPlant:
    """``protocols.move_plan``'s predicted plant with the simulated rig's own platform and
    subject (what the engine's fit approaches: the planner's best case)."""
    params = SimRig(subject=subject).params
    modes = build_model(load_subject(resolve_subject(subject))).modes(("H", "force"))
    d, poles, residues = SubjectModes(modes).mass_terms()
    q = (-np.log(params.force_per_volt_N), params.moving_mass_kg, params.stiffness_N_per_m,
         params.damping_N_s_per_m, 1.0, 0.0)
    return PredictedPlant(q, d, poles, residues)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-subject", action="append", help="rig subjects (default: "
                    "us-50th-male and in-50th-male)")
    ap.add_argument("--protocol", default="standard")
    ap.add_argument("--predicting", default="us-50th-male", help="the model the plan is made with")
    ap.add_argument("--max-hz", type=float, default=12.0, help="moves up to this frequency")
    a = ap.parse_args()
    prot = load_protocol(a.protocol)
    plan = make_plan(prot, build_model(load_subject(resolve_subject(a.predicting))))
    opt = EngineOptions()
    for subject in a.sim_subject or ["us-50th-male", "in-50th-male"]:
        plant = RigPlant(subject)
        settle = Settle(SimpleNamespace(fs=FS), opt, None)
        p = plant.pole
        settle.use_ring(RingFit(1.0 + 0j, p.imag / (2 * np.pi), -p.real, 0.3, 0.0))
        own = own_plant(subject)
        rows = []
        for s0, s1 in zip(plan, plan[1:]):
            if s1.rest_before_s > 0 or s1.frequency_hz > a.max_hz:
                continue
            f0, f1, target = s0.frequency_hz, s1.frequency_hz, s1.level_m_s2_peak
            v0, v1 = plant.need(f0, s0.level_m_s2_peak), plant.need(f1, target)
            windows = sum(settle.windows(f1))
            worst, beyond, low = move(plant, opt, prot.ramp_rate_v_per_s, f0, f1, v0, v1,
                                      s1.settle_s, windows, target)
            planned = None
            if max(f0, f1) <= RING_BAND * p.imag / (2 * np.pi):   # where the engine plans it
                def slew_for(f, top, slow):
                    return slew_v_per_s(prot.ramp_rate_v_per_s, opt.ramp_cycles, f, top, slow)
                tol = s1.tolerance - RING_MARGIN
                shape = choose(own, f0, v0, f1, v1, low, slew_for, opt.glide_dip, s1.settle_s,
                               windows, tol, tol)
                late = max(move(plant, opt, prot.ramp_rate_v_per_s, f0, f1, v0, v1, s1.settle_s,
                                windows, target, shape.change_v, shape.hold_s + d, shape.final)[0]
                           for d in LATE_S)
                planned = (shape, late)
            rows.append((f0, f1, v0, v1, low, worst, beyond, s1.tolerance, planned))
        over = [r for r in rows if r[5] > r[7]]
        w = max(rows, key=lambda r: r[5])
        shaped = [r for r in rows if r[8] is not None]
        print(f"HEADLINE moves {subject}: the rules: worst {100 * w[5]:+.2f} % ({w[0]:g} -> "
              f"{w[1]:g} Hz), {len(over)} of {len(rows)} moves above the tolerance, motion beyond "
              f"the settles {sum(r[6] for r in rows):.1f} s; planned near the mode "
              f"({len(shaped)} moves): worst {100 * max(r[8][1] for r in shaped):+.2f} % (raise up "
              f"to {max(LATE_S):g} s late), {sum(r[8][1] > r[7] for r in shaped)} above, motion "
              f"{sum(r[8][0].cost_s for r in shaped):.1f} s against the rules' "
              f"{sum(r[6] for r in shaped):.1f} s (loaded platform's mode "
              f"{p.imag / (2 * np.pi):.2f} Hz, decay {-p.real:.2f} /s)")
        for f0, f1, v0, v1, low, worst, beyond, tol, planned in rows:
            line = (f"  {f0:5g} -> {f1:5g} Hz  drive {v0:.3f} -> {v1:.3f} V, changed at {low:.3f} V "
                    f"({low / v0:.2f} x old)  worst {100 * worst:+6.2f} %"
                    f"{' *' if worst > tol else '  '}  beyond the settle {beyond:.2f} s")
            if planned is not None:
                sh, late = planned
                line += (f" | planned: at {sh.change_v / v0:.2f} x old, held {sh.hold_s:g} s, "
                         f"last part 1/{sh.final:g}: worst {100 * late:+.2f} %"
                         f"{' *' if late > tol else '  '} beyond {sh.cost_s:.2f} s")
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
