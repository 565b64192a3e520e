"""SimRigProcess: ``python -m wbvcli sim-rig ARGS`` as a child process, the one wrapper used by
``wbv sweep``, the tests and the benchmarks.

The child runs in its own session and process group (a Ctrl-C at the terminal reaches the sweep
only, which then stops the rig itself), is told to die with its parent (Linux
``PR_SET_PDEATHSIG``: a sweep killed with ``kill -9`` takes its rig with it, whose watchdog
would otherwise stop the drive), and has its stderr drained continuously (a chatty rig can never
block on a full pipe). :meth:`SimRigProcess.stop` terminates the whole group (SIGTERM, then
SIGKILL after ``kill_timeout_s``) so no rig outlives its user.
"""
from __future__ import annotations

import ctypes
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time

from lab.processes import stop_process_group

PR_SET_PDEATHSIG = 1


class SimRigProcessError(RuntimeError):
    """The rig process did not start; ``reason`` is the last line it wrote on stderr (without
    the ``wbv: error:`` prefix) or what went wrong, the message also carries its stderr."""

    def __init__(self, message: str, reason: str):
        super().__init__(message)
        self.reason = reason


def _die_with_parent() -> None:         # runs in the child between fork and exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except Exception:  # noqa: BLE001 - not Linux: stop() still terminates the group
        pass


class SimRigProcess:
    """Context manager; ``announcement`` is the dict the rig printed, ``proc`` the Popen."""

    def __init__(self, args=(), start_timeout_s: float = 30.0, kill_timeout_s: float = 5.0,
                 python: str = sys.executable, while_starting=None):
        self.args = [str(a) for a in args]
        #: called once the child is spawned, before its announcement is awaited: work of the
        #: caller's that then runs beside the rig's own start-up (on another core)
        self.while_starting = while_starting
        self.start_timeout_s = start_timeout_s
        self.kill_timeout_s = kill_timeout_s
        self.python = python
        self.proc: subprocess.Popen | None = None
        self.announcement: dict | None = None
        self.returncode: int | None = None
        self._stderr = bytearray()
        self._stderr_thread: threading.Thread | None = None

    @property
    def stderr_text(self) -> str:
        """What the rig wrote on stderr so far (the last 64 KiB), read continuously."""
        return self._stderr.decode(errors="replace")

    def _last_stderr_line(self) -> str:
        lines = [ln for ln in self.stderr_text.splitlines() if ln.strip()]
        return lines[-1].removeprefix("wbv: error: ").strip() if lines else ""

    def _drain_stderr(self, stream) -> None:
        while True:
            chunk = stream.read1(4096) if hasattr(stream, "read1") else stream.read(4096)
            if not chunk:
                return
            self._stderr += chunk
            del self._stderr[:-65536]

    def __enter__(self) -> "SimRigProcess":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def start(self) -> dict:
        """Start the rig and read its announcement; SimRigProcessError if it does not start."""
        self.proc = subprocess.Popen([self.python, "-m", "wbvcli", "sim-rig", *self.args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     stdin=subprocess.DEVNULL, start_new_session=True,
                                     preexec_fn=_die_with_parent)
        self._stderr_thread = threading.Thread(target=self._drain_stderr, args=(self.proc.stderr,),
                                               name="sim-rig-stderr", daemon=True)
        self._stderr_thread.start()
        deadline = time.monotonic() + self.start_timeout_s
        if self.while_starting is not None:
            self.while_starting()
        line = b""
        while not line.endswith(b"\n"):
            left = deadline - time.monotonic()
            r, _, _ = select.select([self.proc.stdout], [], [], max(left, 0))
            if not r:
                self._fail(f"gave no announcement within {self.start_timeout_s:g} s")
            chunk = os.read(self.proc.stdout.fileno(), 65536)
            if not chunk:
                self._fail("exited before announcing itself")
            line += chunk
        try:
            self.announcement = json.loads(line.decode("utf-8", "replace"))
        except json.JSONDecodeError:
            self._fail("did not announce itself (no JSON line)")
        return self.announcement

    def _fail(self, what: str):
        self.stop()
        reason = self._last_stderr_line() or what
        raise SimRigProcessError(f"sim-rig {what} ({self.returncode}): {self.stderr_text.strip()}",
                                 reason)

    def stop(self) -> int | None:
        """SIGTERM the process group, wait, SIGKILL if needed; returns the exit status."""
        p = self.proc
        if p is None:
            return self.returncode
        self.returncode = stop_process_group(p, self.kill_timeout_s)
        if self._stderr_thread is not None:
            self._stderr_thread.join(2.0)
        for f in (p.stdout, p.stderr):
            if f is not None:
                f.close()
        self.proc = None
        return self.returncode
