"""``wbv sim-rig``: run the simulated rig until SIGTERM/SIGINT; prints one JSON line first."""
from __future__ import annotations

import json
import signal
import sys
import time

from wbvcli.errors import UserInputError


def add_parser(sub):
    p = sub.add_parser("sim-rig", help="run the simulated rig (pty serial + socketcand CAN)",
                       description="Run the simulated rig. Prints one JSON line (serial_port, "
                       "serial_url, enable_line, can, dbc, nodes, limits, identity, clock) and runs "
                       "until terminated.")
    p.add_argument("--subject", default=None, help="subject file or shipped id (default us-50th-male)")
    p.add_argument("--speed", default="1", metavar="N|max",
                   help="rig time per wall time (default 1); max: as fast as the host consumes the data")
    p.add_argument("--seed", type=int, default=0, help="random seed (noise, bias, sway, faults)")
    p.add_argument("--fault", action="append", default=[], metavar="NAME[@T][:K=V,...]",
                   help="a fault to inject (at rig time T s); repeatable")
    p.add_argument("--sample-rate", type=int, default=1000, dest="sample_rate_hz",
                   help="node sample rate in Hz (default 1000)")
    p.add_argument("--variant", type=int, default=3, help="body model variant (default 3)")
    p.add_argument("--snr-db", type=float, default=40.0, dest="snr_db",
                   help="sensor SNR in dB relative to a 0.3 g feet sine (default 40)")
    p.add_argument("--can", choices=("socketcand", "slcan"), default="socketcand", dest="can_transport",
                   help="CAN transport: socketcand on 127.0.0.1 (default, fast) or an slcan adapter "
                   "on a pty (python-can's slcan client manages about 4x real time)")
    p.add_argument("--enable-line", choices=("rts", "dtr", "none"), default="none",
                   dest="enable_line",
                   help="the serial port's modem line wired to the amplifier's inhibit input "
                   "(served with the port over RFC 2217, announced as serial_url): while it is not "
                   "asserted the amplifier gives no output (default none: not wired)")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from sim_hardware.faults import parse_fault

    from sim_hardware.rig import SimRig, SimRigError, parse_speed
    try:
        speed = parse_speed(args.speed)
    except SimRigError:
        raise UserInputError(f"--speed: must be a number > 0 and <= 1000, or max (got {args.speed})") from None
    faults = [parse_fault(f) for f in args.fault]          # all user input checked before the rig
    stop: list[int] = []

    def on_signal(signum, frame):
        # only a list append, no lock: a handler that sets a threading.Event can deadlock when a
        # second signal lands inside the first one's set() (the Event's lock is not reentrant);
        # that left simulated rigs running forever after their sweep was killed
        stop.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    # the rig's clock and serial threads answer within 0.2 ms while its physics thread computes
    # a batch (Python's default hand-over of the interpreter lock is 5 ms: at --speed 50 that
    # would be 0.25 s of rig time per answer)
    sys.setswitchinterval(0.0002)
    rig = SimRig(subject=args.subject, speed=speed, seed=args.seed, faults=faults,
                 sample_rate_hz=args.sample_rate_hz, variant=args.variant, snr_db=args.snr_db,
                 can_transport=args.can_transport, enable_line=args.enable_line)
    try:
        ann = rig.start()
        sys.stdout.write(json.dumps(ann) + "\n")
        sys.stdout.flush()
        while not stop:
            time.sleep(0.05)
            if rig.failed is not None:
                print(f"wbv: sim-rig stopped: {type(rig.failed).__name__}: {rig.failed}", file=sys.stderr)
                return 1
    finally:
        rig.stop()
        for s, h in old.items():
            signal.signal(s, h)
    return 0
