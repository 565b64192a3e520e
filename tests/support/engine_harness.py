"""Harness: the engine through the real drivers (pty serial, socketcand CAN on 127.0.0.1) against
the simulated rig started in this process (so a test can inject faults at an exact moment and
read the rig's truth), recording with the real HDF5Sink. No tests here."""
from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from daq import open_rig, policy_for
from daq.config import ANNOUNCEMENT_KEYS, RigConfig
from model import build_model, load_subject, resolve_subject
from protocols import records as R
from protocols.engine import SweepEngine, model_predictions, session_options
from protocols.plan import make_plan
from protocols.spec import load_protocol
from sim_hardware import SimRig
from sinks.hdf5 import HDF5Sink
from support.engine_fakes import ListSink


TINY = """
name = "tiny"
description = "three steps for tests"
level_tolerance = 0.02
ramp_rate_v_per_s = 8.0
max_drive_v_peak = 8.0
[level]
value = 0.3
unit = "g_peak"
[frequencies]
values_hz = {freqs}
[settle]
cycles = 3
seconds = 0.3
[measure]
cycles = 5
seconds = {measure_s}
[rest]
after_steps = {rest_after}
duration_s = {rest_s}
[limits]
platform_m_s2_peak = 4.0
head_m_s2_peak = 12.0
head_feet_ratio_max = 5.0
abort_band_db = 1.0
"""


def tiny_protocol(tmp: Path, freqs=(5.0, 12.0, 25.0), measure_s=0.5, rest_after=2, rest_s=1.0,
                  name="tiny.toml") -> Path:
    p = tmp / name
    p.write_text(textwrap.dedent(TINY.format(freqs=list(freqs), measure_s=measure_s,
                                             rest_after=rest_after, rest_s=rest_s)))
    return p


class HookSink:
    """Calls ``fn(record)`` for every record (to inject faults at a chosen moment)."""

    def __init__(self, fn):
        self.fn = fn

    def handle(self, r):
        self.fn(r)

    def close(self):
        pass


@dataclass
class Outcome:
    ended: R.SessionEnded
    engine: SweepEngine
    sink: ListSink
    path: Path
    truth: dict
    after: dict              # controller state queried after the run (before closing)


def run_in_process(tmp: Path, protocol: Path, *, speed: float = 10.0, subject="us-50th-male",
                   sim_subject=None, faults=(), hook: Callable[[Any, SweepEngine, SimRig], None] | None = None,
                   after_run: Callable[[Any, SimRig], dict] | None = None, seed: int = 0,
                   swap_nodes: bool = False, sim_clock: bool = True,
                   enable_line: str = "none") -> Outcome:
    """Run ``protocol`` on a simulated rig in this process, composed as the session does: every
    driver wait on the simulated rig's clock, the rig paced by back-pressure
    (``daq.policy_for``). ``sim_clock=False``: timing as on real hardware (wall clock: the rig
    runs at ``speed`` whatever the host does). ``enable_line``: the simulated rig's amplifier
    inhibit wired to that line of the serial port (then reached over RFC 2217)."""
    sim = SimRig(subject=str(resolve_subject(sim_subject or subject)), speed=speed, seed=seed,
                 faults=faults, enable_line=enable_line)
    ann = sim.start()
    rig = None
    try:
        keys = ANNOUNCEMENT_KEYS if sim_clock else tuple(k for k in ANNOUNCEMENT_KEYS if k != "clock")
        ann = {k: v for k, v in ann.items() if k in keys}
        if swap_nodes:          # a miswired rig: the feet role reads the head node and back
            ann["nodes"] = {"feet": ann["nodes"]["head"], "head": ann["nodes"]["feet"]}
        cfg = RigConfig.from_announcement(ann)
        rig = open_rig(cfg, time=policy_for(cfg.sim_clock, speed))   # waits on the rig's clock
        prot = load_protocol(protocol)
        model = build_model(load_subject(resolve_subject(subject)))
        plan = make_plan(prot, model)
        path = tmp / "rec.h5"
        listing = ListSink()
        holder: dict = {}
        sinks = [HDF5Sink(path), listing,
                 HookSink(lambda r: hook(r, holder["engine"], sim) if hook else None)]
        started = R.SessionStarted(subject, prot.name, "2026-01-01T00:00:00+00:00", "test", 1000.0,
                                   "", prot.source_text, "", model.to_dict(),
                                   tuple(s.to_dict() for s in plan))
        eng = SweepEngine(rig, plan, sinks, protocol=prot, **model_predictions(model),
                          started=started,
                          options=session_options(speed, sim_clock))
        holder["engine"] = eng
        ended = eng.run()
        after = after_run(rig, sim) if after_run else {}
        truth = sim.truth()
        return Outcome(ended, eng, listing, path, truth, after)
    finally:
        if rig is not None:
            try:
                rig.close()
            except Exception:  # noqa: BLE001 - a dead line may refuse ABOR at close
                pass
        sim.stop()


def true_transmissibility(subject: str, f: float) -> complex:
    return complex(build_model(load_subject(resolve_subject(subject))).transmissibility(f, to="H"))


def phase_deg(z: complex) -> float:
    return math.degrees(math.atan2(z.imag, z.real))
