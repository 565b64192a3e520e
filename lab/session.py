"""Composition of one sweep session: subject -> model -> plan -> checks -> rig -> sinks -> engine.

:func:`run_sweep` is what ``wbv sweep`` does (the CLI only parses arguments). Order matters for
safety and for "nothing half-written":

1. read and validate everything the user gave (subject, protocol, rig file or the simulated
   rig's announcement, a recording to resume, once only; :mod:`lab.inputs`); refuse the protocol
   against the rig's limits (``check_against_rig``) and today's exposure of the subject (the lab's
   exposure ledger, :mod:`lab.ledger`, for the lab's calendar day) plus this protocol's
   predicted exposure (``check_exposure``: refuse above the limit value, warn above the action
   value). Any of these is a user error (exit 2): the simulated rig is stopped, no file is
   created, nothing moved. ``--dry-run`` stops here: it prints the plan and the checks
   (:mod:`lab.dryrun`), starts no rig and writes nothing.
2. only then the recording file is created and the engine runs (identify, reset, watchdog, loop
   check, steps); the ledger's row of the session is written after every step. Exit status: 0 completed, 3 aborted (rig fault, safety limit, operator),
   130 interrupted (Ctrl-C), 2 user error; a bug keeps its traceback (exit 1) after the drive
   was stopped. Signals are handled from the first line (:class:`lab.signals.SweepSignals`):
   SIGTERM / Ctrl-C during start-up end it at the next checkpoint with one line, exit 3 / 130,
   no file; SIGUSR1 then asks for a pause at the first step boundary; a further Ctrl-C while
   the rig closes is a note, never a traceback.

The simulated rig is a separate process (``python -m wbvcli sim-rig``, :mod:`lab.simrig`),
started here and parsed from its one announcement line; it dies with this process and is
terminated at the end.
"""
from __future__ import annotations

import datetime as _dt
import importlib
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any, TextIO

from daq import open_rig, policy_for
from daq.config import ANNOUNCEMENT_KEYS, RigConfig, RigLimits, load_rig_config
from daq.errors import DaqError
from daq.logs import LibraryLog
from lab.daily import limits_dict
from lab.dryrun import exposure_lines, plan_lines
from lab.library_log import LibraryLogEvents
from lab.inputs import SweepInputs, check_options, check_out_dir, read_inputs
from lab.labdir import LabDay, lab_day, lab_folder
from lab.ledger import Ledger, LedgerSink, SessionRow
from lab.live_preview import live_preview
from lab.operator import StdinOperator
from lab.options import (EXIT_ABORTED, EXIT_COMPLETED, EXIT_INTERRUPTED, EXIT_USER_ERROR,
                         SweepInputError, SweepOptions)
from lab.signals import StartupStopped, SweepSignals
from lab.simrig import SimRigProcess, SimRigProcessError
from lab.version import VERSION
from lab.view import open_view, sweep_request
from model import resolve_subject
from protocols import records as R
from protocols.engine import SweepEngine, model_predictions, session_options, utc_now
from protocols.exposure import ExposureCheck, check_exposure, combine_today
from protocols.plan import predicted_exposure
from protocols.spec import check_against_rig
from sim_hardware.params import RigParams
from sinks.console import ConsoleSink, print_recording_path
from sinks.hdf5 import HDF5Sink

__all__ = ["run_sweep", "SweepOptions", "SweepInputError", "EXIT_COMPLETED", "EXIT_USER_ERROR",
           "EXIT_ABORTED", "EXIT_INTERRUPTED"]


NO_ENABLE_LINE = ("no drive-enable line (rig file: exciter.enable_line = \"none\"): the serial "
                  "protocol and the controller's watchdog are the only stops; a second, independent "
                  "stop path needs a modem line wired to the amplifier's inhibit input "
                  "(docs/hardware.md, \"Drive-enable line\")")

#: the simulated rig of a sweep has its amplifier's inhibit input wired to this line of the
#: controller's serial port (served over RFC 2217; docs/hardware.md, "Drive-enable line")
SIM_ENABLE_LINE = "rts"


def run_sweep(opt: SweepOptions, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Run one sweep session; returns the exit status (see module doc). User errors raise
    (``user_error`` exceptions) before anything moved and before any file exists."""
    out = out or sys.stdout
    err = err or sys.stderr
    signals = SweepSignals(err).install()     # from the first line: start-up is covered too
    try:
        return _session(opt, out, err, signals)
    except StartupStopped as exc:
        print(f"wbv: {exc}", file=err, flush=True)
        return exc.status
    finally:
        signals.restore()


def _session(opt: SweepOptions, out: TextIO, err: TextIO, signals: SweepSignals) -> int:
    signals.check()                                 # a stop held during the imports
    check_options(opt)
    view_req = sweep_request(opt.no_view, opt.view, opt.web, opt.rrd)
    view_req.check()
    folder = lab_folder(opt.lab_dir)
    day = lab_day(folder, opt.tz)
    with Ledger(folder, readonly=True) as seen:     # creates nothing; missing = no sessions
        inp = read_inputs(opt, seen)
        today = seen.sessions(inp.subject.id, day.today())
    for finding in inp.implausible_accepted:
        print(f"wbv: warning: implausible subject accepted (--allow-implausible): {finding}",
              file=err, flush=True)
    if opt.dry_run:
        return _dry_run(opt, inp, today, day, out)
    check_out_dir(opt.out_dir)                      # a probe written before any rig starts
    signals.check()
    sim = None
    temps: list[str] = []
    try:
        if opt.rig == "sim":
            speed = 1.0 if opt.speed is None else float(opt.speed)
            sim = _start_sim_rig(opt, inp, speed, temps)
            signals.check()
            cfg = _sim_rig_config(sim.announcement, speed)
        else:
            speed = 1.0
            cfg = load_rig_config(opt.rig)
        check_against_rig(inp.protocol, _rig_limits(cfg))
        check = _exposure_check(inp, today)
        warning = check.reason if check.status == "warning" else None
        if warning:
            print(f"wbv: warning: {warning}", file=err, flush=True)
        return _run(opt, inp, cfg, speed, combine_today(today), warning, out, err, sim, folder, day,
                    view_req, signals)
    finally:
        if sim is not None:
            sim.stop()
        for t in temps:
            Path(t).unlink(missing_ok=True)


def _start_sim_rig(opt: SweepOptions, inp: SweepInputs, speed: float,
                   temps: list[str]) -> SimRigProcess:
    args = ["--speed", "max" if math.isinf(speed) else f"{speed:g}", "--seed", str(opt.seed),
            "--enable-line", SIM_ENABLE_LINE]
    sim_subject_path = inp.sim_subject_path
    if sim_subject_path is None and inp.sim_subject_text is not None:
        sim_subject_path = _temp_toml(inp.sim_subject_text, temps)
    if sim_subject_path is None:
        sim_subject_path = (str(resolve_subject(opt.subject)) if opt.subject
                            else _temp_toml(inp.subject_text, temps))
    args += ["--subject", sim_subject_path]
    for f in opt.sim_faults:
        args += ["--fault", f]
    # what the engine needs first (the exposure meter's filters) imports while the rig starts
    sim = SimRigProcess(args, while_starting=lambda: importlib.import_module("scipy.signal"))
    try:
        sim.start()
    except SimRigProcessError as exc:
        raise SweepInputError(f"sim-rig: {exc.reason}") from None
    return sim


def _sim_rig_config(announcement: dict, speed: float) -> RigConfig:
    # no timeout is scaled here: on the simulated rig the drivers measure their waits on the
    # rig's clock (daq.timing.SimulatedRigTime, chosen in _run from cfg.sim_clock)
    return RigConfig.from_announcement({k: v for k, v in announcement.items()
                                        if k in ANNOUNCEMENT_KEYS})


def _rig_limits(cfg: Any) -> dict:
    lim = cfg.limits
    return {"max_drive_v_peak": lim.max_drive_v_peak,
            "max_displacement_m_peak": lim.max_displacement_m_peak,
            "min_frequency_hz": lim.min_frequency_hz, "max_frequency_hz": lim.max_frequency_hz,
            "max_feet_m_s2_peak": lim.max_feet_m_s2_peak}


def _recording_path(out_dir: Path, subject_id: str) -> Path:
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in subject_id) or "subject"
    p = out_dir / f"{safe}-{stamp}.h5"
    k = 2
    while p.exists():
        p = out_dir / f"{safe}-{stamp}-{k}.h5"
        k += 1
    return p


def _exposure_check(inp: SweepInputs, today: list[SessionRow]) -> ExposureCheck:
    """Today's earlier sessions plus this sweep's predicted exposure against the protocol's
    limits; refuses (user error) above a limit value."""
    check = check_exposure(predicted_exposure(inp.plan[inp.first:]), today, inp.protocol.exposure)
    if check.status == "refuse":
        raise SweepInputError(f"exposure: subject {inp.subject.id}: {check.reason}")
    return check


def _dry_run(opt: SweepOptions, inp: SweepInputs, today: list[SessionRow], day: LabDay,
             out: TextIO) -> int:
    """Every check of a real sweep that needs no rig; the plan and the exposure printed."""
    if opt.rig == "sim":
        p = RigParams()                 # what the simulated rig announces as its limits
        limits = RigLimits(max_drive_v_peak=p.max_drive_v_peak,
                        max_displacement_m_peak=p.max_displacement_m_peak,
                        platform_lever_ratio=p.lever_ratio)
    else:
        limits = load_rig_config(opt.rig).limits
    check_against_rig(inp.protocol, limits)
    steps = inp.plan[inp.first:]
    rig = "simulated" if opt.rig == "sim" else str(opt.rig)
    for line in plan_lines(inp.subject.id, inp.protocol, steps, inp.first, rig):
        print(line, file=out)
    check = check_exposure(predicted_exposure(steps), today, inp.protocol.exposure)
    for line in exposure_lines(steps, check, combine_today(today), len(today),
                               day.today().isoformat(), day.name,
                               limits_dict(inp.protocol.exposure)):
        print(line, file=out)
    out.flush()
    if check.status == "refuse":
        raise SweepInputError(f"exposure: subject {inp.subject.id}: {check.reason}")
    print("dry run: no rig started, nothing written", file=out, flush=True)
    return EXIT_COMPLETED


def _temp_toml(text: str, temps: list[str]) -> str:
    """A subject text (from a recording) as a file for the simulated rig; removed at the end."""
    tmp = tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False, encoding="utf-8")
    tmp.write(text)
    tmp.close()
    temps.append(tmp.name)
    return tmp.name


def _started_record(opt: SweepOptions, inp: SweepInputs, cfg: Any, speed: float, rig: Any,
                    sim: SimRigProcess | None) -> R.SessionStarted:
    sim_truth = None
    if sim is not None:
        sim_truth = {"subject_source": inp.sim_subject_text or inp.subject_text,
                     "speed": speed, "seed": opt.seed, "faults": list(opt.sim_faults),
                     "variant": opt.variant}
    return R.SessionStarted(
        subject_id=inp.subject.id, protocol_name=inp.protocol.name, started_utc=utc_now(),
        software_version=VERSION, sample_rate_hz=float(rig.acquisition.sample_rate_hz),
        subject_source=inp.subject_text, protocol_source=inp.protocol_text,
        rig_source=json.dumps(sim.announcement) if sim is not None else cfg.source,
        model_parameters=inp.model.to_dict(),
        plan=tuple(s.to_dict() for s in inp.plan), sim_truth=sim_truth,
        resumed_from=inp.resumed_from, first_step_index=inp.first,
        implausible_accepted=inp.implausible_accepted,
        can_bus=rig.acquisition.bus_settings)


def _view_error(running: dict, message: str, err: TextIO) -> None:
    """A failing view is a warning in the recording (an Event) while the engine runs, else a
    line on stderr; it never stops the sweep."""
    engine = running.get("engine")
    if engine is not None:                 # every sink gets it; none of them can raise here
        engine.emitter.event_safe("warning", message, source="view")
    else:
        print(f"wbv: warning: {message}", file=err, flush=True)


def _run(opt, inp, cfg, speed, exposure_before, warning, out, err, sim, folder, day,
         view_req, signals) -> int:
    library_log = LibraryLog().install()     # python-can's log lines: recorded, not printed
    try:
        # the time policy (daq.timing): the rig's clock on a simulated rig, wall time on hardware
        time_policy = policy_for(cfg.sim_clock, None if math.isinf(speed) else speed)
        rig = open_rig(cfg, time=time_policy)   # identifies the exciter; output off; nothing moves
    except DaqError as exc:
        library_log.uninstall()
        print(f"wbv: rig fault: {exc} (nothing moved, no recording)", file=err, flush=True)
        return EXIT_ABORTED
    try:
        signals.check()                  # a stop during start-up: the rig closes, no file
        try:
            opt.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SweepInputError(f"--out: {opt.out_dir}: cannot create the folder "
                                  f"({exc.strerror or exc})") from None
        path = _recording_path(opt.out_dir, inp.subject.id)
        ledger = Ledger(folder)          # before the recording: a ledger error leaves no file
        console = ConsoleSink(out, exposure_limits=limits_dict(inp.protocol.exposure),
                              quiet=opt.quiet)
        sinks = [HDF5Sink(path), LedgerSink(ledger, path, day), console]
        sinks.insert(0, LibraryLogEvents(library_log, sinks))
        running: dict = {}            # the view's errors become events while the engine runs
        view = open_view(view_req, out=err, on_error=lambda m: _view_error(running, m, err))
        if view.sink is not None:
            sinks.append(view.sink)
        started = _started_record(opt, inp, cfg, speed, rig, sim)
        options = session_options(speed, rig.time.simulated)
        operator = None if opt.yes else StdinOperator(out)
        model = inp.model
        # the live view gets each ~20 ms of a block as it is read (lab.live_preview)
        engine_rig = live_preview(rig, view.sink, speed, options.block_s)
        engine = SweepEngine(engine_rig, inp.plan, sinks, protocol=inp.protocol,
                             **model_predictions(model), started=started, options=options,
                             operator=operator, exposure_before=exposure_before)
        if warning:
            engine.startup_warnings.append(f"exposure: {warning}")
        if rig.exciter.enable_line == "none":
            engine.startup_warnings.append(NO_ENABLE_LINE)
        running["engine"] = engine
        try:
            signals.attach(engine)       # a stop signalled before raises here: no file yet
            ended = engine.run()
        finally:
            signals.detach()             # a 2nd Ctrl-C while the rig closes: a note, ignored
            running.clear()
            view.close()
        achieved = rig.time.achieved()       # "the simulated rig reached 38x of the 100x asked"
        if achieved and not opt.quiet:       # --quiet: the recording's path only
            print(achieved, file=out, flush=True)
        print_recording_path(path, out, ended.status)
        if ended.status == "completed":
            return EXIT_COMPLETED
        return EXIT_INTERRUPTED if engine.interrupted else EXIT_ABORTED
    finally:
        try:
            rig.close()
        except DaqError as exc:
            # the engine has already stopped the drive (or said loudly that it could not);
            # a controller that is gone cannot acknowledge the final ABOR: say so, no traceback
            print(f"wbv: rig fault while closing: {exc} - CHECK THAT THE DRIVE IS OFF",
                  file=err, flush=True)
        library_log.uninstall()
