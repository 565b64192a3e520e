"""Composition of one sweep session: subject -> model -> plan -> checks -> rig -> sinks -> engine.

:func:`run_sweep` is what ``wbv sweep`` does (the CLI only parses arguments). Order matters for
safety and for "nothing half-written":

1. read and validate everything the user gave (subject, protocol, rig file or the simulated
   rig's announcement, a recording to resume); refuse the protocol against the rig's limits
   (``check_against_rig``) and today's exposure of the subject plus this protocol's predicted
   exposure (``check_exposure``: refuse above the limit value, warn above the action value).
   Any of these is a user error (exit 2): the simulated rig is stopped, no file is created,
   nothing moved.
2. only then the recording file is created and the engine runs (identify, reset, watchdog, loop
   check, steps). Exit status: 0 completed, 3 aborted (rig fault, safety limit, operator),
   130 interrupted (Ctrl-C), 2 user error; a bug keeps its traceback (exit 1) after the drive
   was stopped.

The simulated rig is a separate process (``python -m wbvcli sim-rig``), started here and parsed
from its one announcement line, so ``protocols/`` never imports ``sim_hardware/``; it dies with
this process (PR_SET_PDEATHSIG) and is terminated at the end.
"""
from __future__ import annotations

import ctypes
import dataclasses
import datetime as _dt
import json
import math
import os
import select
import signal
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from protocols import records as R
from protocols.engine import EngineOptions, Operator, SweepEngine, utc_now
from protocols.safety import OperatorAbort, combine_today

EXIT_COMPLETED, EXIT_USER_ERROR, EXIT_ABORTED, EXIT_INTERRUPTED = 0, 2, 3, 130
SOFTWARE_VERSION = "0.1.0"


class SweepInputError(ValueError):
    """A mistake in what the user gave to ``wbv sweep`` (one line; exit status 2)."""

    user_error = True


@dataclass
class SweepOptions:
    """What ``wbv sweep`` was asked. ``rig`` is "sim" or a rig TOML path; ``speed`` (rig time
    per wall time) only for the simulated rig."""

    subject: str | None = None
    protocol: str | None = None
    rig: str = "sim"
    sim_subject: str | None = None
    speed: float | None = None
    out_dir: Path = Path("recordings")
    yes: bool = False
    no_view: bool = True
    resume: Path | None = None
    sim_faults: list[str] = field(default_factory=list)
    variant: int = 3
    seed: int = 0
    sample_rate_hz: float = 1000.0      # nominal, for planning; the rig's own rate is used to run


# ------------------------------------------------------------------ the simulated rig process


def _die_with_parent() -> None:         # runs in the child before exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001 - not Linux: the finally-block still terminates it
        pass
    os.setpgrp()                        # a Ctrl-C at the terminal goes to the sweep only


class SimRigProcess:
    """``python -m wbvcli sim-rig ARGS`` as a child process; ``.announcement`` is its JSON line."""

    def __init__(self, args: list[str], timeout_s: float = 30.0):
        self.proc = subprocess.Popen([sys.executable, "-m", "wbvcli", "sim-rig", *args],
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, preexec_fn=_die_with_parent)
        line = self._first_line(timeout_s)
        try:
            self.announcement = json.loads(line)
        except json.JSONDecodeError:
            err = self._stderr_tail()
            self.stop()
            raise SweepInputError(f"sim-rig: {err or 'did not announce itself'}") from None

    def _first_line(self, timeout_s: float) -> str:
        fd = self.proc.stdout.fileno()
        buf = b""
        deadline = _monotonic() + timeout_s
        while b"\n" not in buf and _monotonic() < deadline:
            r, _, _ = select.select([fd], [], [], 0.2)
            if r:
                chunk = os.read(fd, 65536)
                if not chunk:
                    break
                buf += chunk
        return buf.split(b"\n", 1)[0].decode("utf-8", "replace")

    def _stderr_tail(self) -> str:
        try:
            self.proc.wait(timeout=2)
            text = self.proc.stderr.read().decode("utf-8", "replace").strip()
        except Exception:  # noqa: BLE001
            return ""
        lines = [ln for ln in text.splitlines() if ln.strip()]
        return lines[-1].removeprefix("wbv: error: ") if lines else ""

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for s in (self.proc.stdout, self.proc.stderr):
            if s:
                s.close()


def _monotonic() -> float:
    import time
    return time.monotonic()


# ------------------------------------------------------------------ the operator on stdin


class StdinOperator(Operator):
    """Confirms rests by a line on stdin (Enter). EOF on stdin aborts (use --yes instead)."""

    interactive = True

    def __init__(self, out: TextIO):
        self.out = out

    def prompt(self, message: str) -> None:
        print(f">>> {message}", file=self.out, flush=True)

    def confirmed(self) -> bool:
        r, _, _ = select.select([sys.stdin], [], [], 0)
        if not r:
            return False
        if sys.stdin.readline() == "":
            raise OperatorAbort("stdin closed while waiting for the operator (use --yes)")
        return True


# ------------------------------------------------------------------ composition


@dataclass
class _Inputs:
    subject: Any
    subject_text: str
    protocol: Any
    protocol_text: str
    model: Any
    plan: tuple
    first: int
    sim_subject_path: str | None
    sim_subject_text: str | None
    resumed_from: str | None


def _read_inputs(opt: SweepOptions) -> _Inputs:
    from model import build_model, load_subject, parse_subject, resolve_subject
    from protocols.plan import make_plan
    from protocols.spec import load_protocol, parse_protocol
    resumed_from, first, sim_text = None, 0, None
    if opt.resume is not None:
        from sinks.reader import next_step_index, read_recording
        rec = read_recording(opt.resume)
        if rec.status == "completed":
            raise SweepInputError(f"{opt.resume}: --resume: the sweep was completed; nothing to resume")
        if opt.subject or opt.protocol:
            raise SweepInputError("--resume: takes subject and protocol from the recording; "
                                  "do not give --subject/--protocol")
        subject = parse_subject(rec.subject_source, f"{opt.resume}:/subject/source")
        subject_text = rec.subject_source
        protocol = parse_protocol(rec.protocol_source, f"{opt.resume}:/protocol/source")
        protocol_text = rec.protocol_source
        first = next_step_index(opt.resume)
        resumed_from = str(opt.resume)
        if rec.sim_truth and opt.sim_subject is None:
            sim_text = rec.sim_truth.get("subject_source")
    else:
        if not opt.subject:
            raise SweepInputError("--subject: required (a subject file or a shipped subject id)")
        if not opt.protocol:
            raise SweepInputError("--protocol: required (a protocol file or a shipped name)")
        path = resolve_subject(opt.subject)
        subject = load_subject(path)
        subject_text = Path(path).read_text(encoding="utf-8")
        protocol = load_protocol(opt.protocol)
        protocol_text = protocol.source_text
    model = build_model(subject, variant=opt.variant)
    plan = make_plan(protocol, model, sample_rate_hz=opt.sample_rate_hz)
    if first >= len(plan):
        raise SweepInputError(f"{opt.resume}: --resume: every step is done already")
    _check_predicted_limits(protocol, plan[first:], subject.id)
    sim_path = None
    if opt.sim_subject is not None:
        sim_path = str(resolve_subject(opt.sim_subject))
        load_subject(sim_path)                                  # validate: a user error here
        sim_text = Path(sim_path).read_text(encoding="utf-8")
    return _Inputs(subject, subject_text, protocol, protocol_text, model, plan, first,
                   sim_path, sim_text, resumed_from)


def _check_predicted_limits(protocol: Any, steps: tuple, subject_id: str) -> None:
    """Refuse a protocol whose own limits the model predicts this subject to exceed (head
    acceleration, head/feet ratio at the level held, incl. tolerance): a user error."""
    lim = protocol.limits
    for st in steps:
        t = st.predicted_transmissibility
        if t is None:
            continue
        head = t * st.level_m_s2_peak * (1 + st.tolerance)
        if head > lim.head_m_s2_peak:
            raise SweepInputError(
                f"{protocol.source_path or protocol.name}: limits.head_m_s2_peak: "
                f"{lim.head_m_s2_peak:g} is below the head acceleration the model predicts for "
                f"subject {subject_id} at {st.frequency_hz:g} Hz ({head:.3g} m/s² peak)")
        if t > lim.head_feet_ratio_max:
            raise SweepInputError(
                f"{protocol.source_path or protocol.name}: limits.head_feet_ratio_max: "
                f"{lim.head_feet_ratio_max:g} is below the ratio the model predicts for subject "
                f"{subject_id} at {st.frequency_hz:g} Hz ({t:.3g})")


def _check_options(opt: SweepOptions) -> None:
    if opt.rig != "sim":
        if opt.speed is not None:
            raise SweepInputError("--speed: only for the simulated rig (--rig sim)")
        if opt.sim_subject is not None or opt.sim_faults:
            raise SweepInputError("--sim-subject/--sim-fault: only for the simulated rig (--rig sim)")
    if opt.speed is not None and not (0 < opt.speed <= 1000 and math.isfinite(opt.speed)):
        raise SweepInputError(f"--speed: must be > 0 and <= 1000 (got {opt.speed:g})")
    if opt.variant not in (1, 2, 3, 4):
        raise SweepInputError(f"--variant: must be 1, 2, 3 or 4 (got {opt.variant})")
    if opt.out_dir.exists() and not opt.out_dir.is_dir():
        raise SweepInputError(f"--out: {opt.out_dir} exists and is not a folder")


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


def _exposure_check(inp: _Inputs, opt: SweepOptions) -> tuple[tuple[float, float], str | None]:
    """(today's earlier (A8, VDV), warning or None); refuses (user error) above the limits."""
    from protocols.exposure import check_exposure
    from protocols.plan import predicted_exposure
    from sinks.reader import exposures_today
    import warnings
    today = _dt.datetime.now(_dt.timezone.utc).date()
    # A recording that cannot be read is left out of today's exposure: the operator must see
    # that (it may hide exposure of this subject), so every warning is passed on, not silenced.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        earlier = exposures_today(opt.out_dir, inp.subject.id, today) if opt.out_dir.is_dir() else []
    for w in caught:
        print(f"wbv: warning: today's exposure: {w.message}", file=sys.stderr)
    predicted = predicted_exposure(inp.plan[inp.first:])
    check = check_exposure(predicted, earlier, inp.protocol.exposure)
    if check.status == "refuse":
        raise SweepInputError(f"exposure: subject {inp.subject.id}: {check.reason}")
    return combine_today(earlier), (check.reason if check.status == "warning" else None)


def run_sweep(opt: SweepOptions, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Run one sweep session; returns the exit status (see module doc). User errors raise
    (``user_error`` exceptions) before anything moved and before any file exists."""
    out = out or sys.stdout
    err = err or sys.stderr
    _check_options(opt)
    inp = _read_inputs(opt)
    from model import resolve_subject
    sim = None
    temps: list[str] = []
    try:
        from daq.config import RigConfig, load_rig_config
        if opt.rig == "sim":
            speed = 1.0 if opt.speed is None else float(opt.speed)
            args = ["--speed", f"{speed:g}", "--seed", str(opt.seed)]
            sim_subject_path = inp.sim_subject_path
            if sim_subject_path is None and inp.sim_subject_text is not None:
                sim_subject_path = _temp_toml(inp.sim_subject_text, temps)
            if sim_subject_path is None:
                sim_subject_path = (str(resolve_subject(opt.subject)) if opt.subject
                                    else _temp_toml(inp.subject_text, temps))
            args += ["--subject", sim_subject_path]
            for f in opt.sim_faults:
                args += ["--fault", f]
            sim = SimRigProcess(args)
            known = ("serial_port", "can", "dbc", "nodes", "limits", "identity")
            cfg = RigConfig.from_announcement({k: v for k, v in sim.announcement.items()
                                               if k in known})
            # the stream timeout is in rig time; at --speed N it is N times shorter in wall
            # time, where host scheduling jitter (tens of ms on a busy machine) is not a fault
            cfg = dataclasses.replace(cfg, stream_timeout_s=max(cfg.stream_timeout_s,
                                                                0.025 * speed))
            # the serial reply timeout is wall time: scale it so that a silent controller is
            # still reported within ~1 s of rig time (floor 50 ms: pty round trips are
            # p99 <= 5 ms under load, see benchmarks/bench_acquisition.py)
            cfg = dataclasses.replace(cfg, exciter=dataclasses.replace(
                cfg.exciter, timeout_s=max(0.05, min(cfg.exciter.timeout_s, 1.0 / speed))))
        else:
            speed = 1.0
            cfg = load_rig_config(opt.rig)
        from protocols.spec import check_against_rig
        check_against_rig(inp.protocol, _rig_limits(cfg))
        exposure_before, warning = _exposure_check(inp, opt)
        if warning:
            print(f"wbv: warning: {warning}", file=err, flush=True)
        return _run(opt, inp, cfg, speed, exposure_before, warning, out, sim)
    finally:
        if sim is not None:
            sim.stop()
        for t in temps:
            Path(t).unlink(missing_ok=True)


def _temp_toml(text: str, temps: list[str]) -> str:
    """A subject text (from a recording) as a file for the simulated rig; removed at the end."""
    tmp = tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False, encoding="utf-8")
    tmp.write(text)
    tmp.close()
    temps.append(tmp.name)
    return tmp.name


def _run(opt, inp, cfg, speed, exposure_before, warning, out, sim) -> int:
    from daq import open_rig
    from sinks.console import ConsoleSink, print_recording_path
    from sinks.hdf5 import HDF5Sink
    from daq.errors import DaqError
    try:
        rig = open_rig(cfg)            # identifies the exciter; output off; nothing moves
    except DaqError as exc:
        print(f"wbv: rig fault: {exc} (nothing moved, no recording)", file=sys.stderr, flush=True)
        return EXIT_ABORTED
    try:
        try:
            opt.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SweepInputError(f"--out: {opt.out_dir}: cannot create the folder "
                                  f"({exc.strerror or exc})") from None
        path = _recording_path(opt.out_dir, inp.subject.id)
        sinks = [HDF5Sink(path), ConsoleSink(out)]
        sim_truth = None
        if sim is not None:
            sim_truth = {"subject_source": inp.sim_subject_text or inp.subject_text,
                         "speed": speed, "seed": opt.seed, "faults": list(opt.sim_faults),
                         "variant": opt.variant}
        started = R.SessionStarted(
            subject_id=inp.subject.id, protocol_name=inp.protocol.name, started_utc=utc_now(),
            software_version=SOFTWARE_VERSION, sample_rate_hz=float(rig.acquisition.sample_rate_hz),
            subject_source=inp.subject_text, protocol_source=inp.protocol_text,
            rig_source=json.dumps(sim.announcement) if sim is not None else cfg.source,
            model_parameters=inp.model.to_dict(),
            plan=tuple(s.to_dict() for s in inp.plan), sim_truth=sim_truth,
            resumed_from=inp.resumed_from, first_step_index=inp.first)
        options = EngineOptions(speed=speed, watchdog_s=max(2.0, 0.5 * speed))
        operator = None if opt.yes else StdinOperator(out)
        model = inp.model
        engine = SweepEngine(rig, inp.plan, sinks, protocol=inp.protocol,
                             predict=lambda f: complex(model.transmissibility(f, to="H")),
                             started=started, options=options, operator=operator,
                             exposure_before=exposure_before)
        if warning:
            engine.startup_warnings.append(f"exposure: {warning}")
        old = _install_pause_signal(engine)
        try:
            ended = engine.run()
        finally:
            _restore_signal(old)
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
                  file=sys.stderr, flush=True)


def _install_pause_signal(engine: SweepEngine):
    """SIGUSR1 toggles pause/resume at the next step boundary; SIGINT (Ctrl-C) and SIGTERM stop
    the sweep safely at the next block (ramp-down, drive off, recording closed)."""
    try:
        return {signal.SIGUSR1: signal.signal(signal.SIGUSR1, lambda *_: engine.toggle_pause()),
                signal.SIGINT: signal.signal(signal.SIGINT, lambda *_: engine.interrupt()),
                signal.SIGTERM: signal.signal(signal.SIGTERM,
                                              lambda *_: engine.request_stop("terminated (SIGTERM)"))}
    except ValueError:               # not in the main thread
        return None


def _restore_signal(old) -> None:
    for sig, handler in (old or {}).items():
        signal.signal(sig, handler)
