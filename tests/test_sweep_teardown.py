"""`wbv sweep` at the seams between the parts: what the operator sees when the controller dies
mid-sweep, and when an earlier recording of the day cannot be read for the exposure check."""
from __future__ import annotations

import pytest

from sinks.reader import read_recording
from test_sweep_cli import recordings, run


@pytest.mark.timeout(120)
def test_controller_silent_mid_sweep_aborts_with_one_line_no_traceback(tmp_path):
    out = tmp_path / "rec"
    # at --speed 5 the sweep's start-up (about 1-2 s of wall time) is 5-10 s of rig time, so a
    # silence at 30 s of rig time falls inside the quick sweep (about 45 s of rig time)
    status, stdout, stderr = run(["--subject", "us-50th-male", "--protocol", "quick",
                                  "--speed", "5", "--yes", "--out", str(out),
                                  "--sim-fault", "serial_silence@30"], tmp_path)
    assert status == 3, (stdout, stderr)
    assert "Traceback" not in stderr, stderr
    assert all(line.startswith("wbv: ") for line in stderr.splitlines() if line.strip()), stderr
    assert "CHECK THAT THE DRIVE IS OFF" in stderr   # the final ABOR cannot be acknowledged
    assert stdout.strip().splitlines()[-1].endswith("(aborted)")
    (path,) = recordings(out)
    rec = read_recording(path)
    assert rec.status == "aborted" and rec.attributes["status"] == "aborted"
    faults = [e for e in rec.events if e.kind == "fault"]
    assert faults and "DeviceTimeout" in faults[0].message
    # the drive did stop: the controller's own watchdog ended the motion (seen on the feet)
    assert any(e.kind == "abort" and "went quiet" in e.message for e in rec.events)
    # wbv sweep's simulated rig is wired with a drive-enable line: the event names it as a stopper
    assert any(e.kind == "abort" and "(drive-enable line or controller watchdog)" in e.message
               for e in rec.events)


@pytest.mark.timeout(120)
def test_unreadable_ledger_refuses_before_anything_moves(tmp_path, lab_home):
    """Without the exposure ledger today's exposure is unknown: one line naming it, exit 2,
    nothing moved, no recording."""
    lab_home.mkdir(parents=True)
    (lab_home / "exposure.sqlite").write_bytes(b"not an SQLite database at all" * 100)
    out = tmp_path / "rec"
    status, stdout, stderr = run(["--subject", "us-50th-male", "--protocol", "quick",
                                  "--speed", "20", "--yes", "--out", str(out)], tmp_path)
    assert status == 2, (stdout, stderr)
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wbv: error: exposure ledger "), stderr
    assert "exposure.sqlite" in lines[0] and "--rebuild" in lines[0]
    assert recordings(out) == [] and "output on" not in stdout
