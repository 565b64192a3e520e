"""`wbv sweep`: a stepped-sine sweep of a subject on the simulated rig or real hardware.

Thin: parses arguments into :class:`lab.session.SweepOptions` and hands over to
:func:`lab.session.run_sweep`. Exit status: 0 completed; 2 user error (nothing moved, no
file); 3 aborted (rig fault, safety limit, operator); 130 interrupted (Ctrl-C). While it runs,
SIGUSR1 (``kill -USR1 PID``) toggles pause/resume at the next step boundary (during start-up:
a pause at the first step boundary); signals during start-up: :mod:`lab.signals`.
"""
from __future__ import annotations

import argparse
import math
import signal
from pathlib import Path

from lab.session import SweepOptions, run_sweep
from model import parse_allow
from wbvcli.errors import UserInputError


def add_lab_arguments(p: argparse.ArgumentParser) -> None:
    """--lab and --tz, shared by the commands that use the lab's exposure ledger."""
    p.add_argument("--lab", type=Path, metavar="DIR",
                   help="the lab folder holding the exposure ledger (default: $WBVLAB_HOME, else "
                        "the user data folder, ~/.local/share/wbvlab on Linux)")
    p.add_argument("--tz", metavar="AREA/CITY",
                   help="the lab's time zone for 'today' (default: timezone in the lab "
                        "folder's lab.toml, else this machine's)")


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "sweep", help="run a stepped-sine sweep at constant feet acceleration",
        description="Run a stepped-sine sweep of a subject at a constant feet acceleration, "
                    "recorded to HDF5. Default rig: the simulated rig, started by this command. "
                    "Exit status: 0 completed, 2 user error, 3 aborted, 130 Ctrl-C. "
                    "SIGUSR1 toggles pause/resume at the next step boundary.")
    p.add_argument("--subject", metavar="FILE|ID", help="subject TOML file or shipped subject id")
    p.add_argument("--protocol", metavar="FILE|NAME", help="protocol TOML file or shipped name "
                   "(standard, quick)")
    p.add_argument("--rig", default="sim", metavar="sim|RIG.toml",
                   help="'sim' (default: the simulated rig) or a rig configuration file (real hardware)")
    p.add_argument("--sim-subject", metavar="FILE|ID",
                   help="the simulated rig's 'true' subject (default: the predicted one)")
    p.add_argument("--speed", type=_speed, metavar="N|max",
                   help="simulated rig only: run rig time N times faster than real time (default 1); "
                   "max: as fast as this host consumes the rig's data")
    p.add_argument("--out", type=Path, default=Path("recordings"), metavar="DIR",
                   help="folder of the recording (default: recordings/ of the current folder)")
    p.add_argument("--yes", action="store_true",
                   help="continue after rests without asking the operator")
    p.add_argument("--no-view", action="store_true", help="no live view at all")
    p.add_argument("--view", action="store_true",
                   help="the native Rerun viewer, live (only where a display exists; the "
                        "default where there is one)")
    p.add_argument("--web", action="store_true",
                   help="serve the Rerun web viewer on 127.0.0.1 and print its URL")
    p.add_argument("--rrd", type=Path, metavar="FILE.rrd", help="save the live view to a file")
    p.add_argument("--resume", type=Path, metavar="REC.h5",
                   help="continue an aborted recording from its next step, into a new file")
    p.add_argument("--sim-fault", action="append", default=[], metavar="SPEC",
                   help="simulated rig only: inject a fault, NAME@T (rig time s); repeatable")
    p.add_argument("--variant", type=int, default=3, metavar="N",
                   help="model variant used for the prediction (1-4, default 3)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="simulated rig's noise seed")
    p.add_argument("--allow-implausible", action="append", default=[], metavar="KEY[,KEY]",
                   help="a deliberate research exception: accept these subject values although "
                        "outside a human range (e.g. mass_kg, anthropometry_cm.foot_length, "
                        "density); noted in the recording")
    p.add_argument("--force", action="store_true",
                   help="with --resume: resume a recording that another one continued already")
    p.add_argument("--dry-run", action="store_true",
                   help="check every input, print the plan, the predicted head peaks and the "
                        "exposure the sweep would add to today's; start no rig, write nothing")
    p.add_argument("--quiet", "-q", action="store_true",
                   help="no progress lines: only warnings, faults and the last line (the recording)")
    add_lab_arguments(p)
    p.set_defaults(func=run, takes_signals=True)   # held ones: lab.signals takes them over
    return p


def _speed(text: str) -> float:
    """``--speed``: a number, or ``max`` (math.inf: the simulated rig paced by back-pressure)."""
    if text.strip().lower() == "max":
        return math.inf
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number or max (got {text!r})") from None


def run(args: argparse.Namespace) -> int:
    opt = SweepOptions(subject=args.subject, protocol=args.protocol, rig=args.rig,
                       sim_subject=args.sim_subject, speed=args.speed, out_dir=args.out,
                       yes=args.yes, no_view=args.no_view,
                       view=args.view, web=args.web, rrd=args.rrd, resume=args.resume,
                       sim_faults=list(args.sim_fault), variant=args.variant, seed=args.seed,
                       allow_implausible=parse_allow(args.allow_implausible, UserInputError),
                       lab_dir=args.lab, tz=args.tz, dry_run=args.dry_run, force=args.force,
                       quiet=args.quiet)
    try:
        return run_sweep(opt)
    finally:
        # the session is over (drive off, files closed): a late Ctrl-C or SIGTERM while the
        # interpreter exits must not replace the exit status with a traceback or a signal death
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
