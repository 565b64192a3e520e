"""`wbv sim-rig` ends on SIGTERM / SIGINT however they arrive, bursts included.

Its handler once set a threading.Event: a second signal landing inside the first one's set()
deadlocked the process on the Event's (non-reentrant) lock, and simulated rigs outlived the
sweeps that had started them (found as orphans burning CPU after test_kill_9 runs). The handler
now only notes the signal; this test sends bursts at once after the announcement and asserts
that every rig exits within a few seconds. The race's window is narrow: the old handler passed
these bursts too on a quiet machine, so this guards the behaviour, it does not reproduce the
deadlock on demand."""
from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest


@pytest.mark.timeout(120)
@pytest.mark.parametrize("burst", [(signal.SIGTERM,), (signal.SIGTERM, signal.SIGINT) * 10,
                                   (signal.SIGINT,) * 25])
def test_sim_rig_exits_on_a_burst_of_signals(burst, tmp_path):
    for _ in range(3):
        proc = subprocess.Popen([sys.executable, "-m", "wbvcli", "sim-rig", "--speed", "20",
                                 "--subject", "us-50th-male"], cwd=tmp_path,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "PYTHONWARNINGS": "ignore"})
        try:
            assert proc.stdout.readline().startswith("{"), proc.stderr.read()
            for sig in burst:
                proc.send_signal(sig)
            try:
                status = proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                pytest.fail(f"sim-rig still running 15 s after {len(burst)} signal(s)")
            assert status == 0, proc.stderr.read()
            assert "Traceback" not in proc.stderr.read()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()
            proc.stderr.close()
