"""Signals at awkward moments of `wbv sweep` (issue 13 item 4): during start-up (while the
simulated rig starts: nothing moves, no recording yet) SIGTERM and Ctrl-C end with one line,
exit 3 / 130 and no file; SIGUSR1 then requests a pause at the first step boundary; Ctrl-C
repeated while the sweep stops and the rig closes never gives a traceback or python-can's
"was not properly shut down"."""
from __future__ import annotations

import os
import signal
import time
import uuid
from pathlib import Path

import pytest

from test_sweep_cli import recordings, sim_processes, start, wait_for

ARGS = ["--subject", "us-50th-male", "--protocol", "quick", "--speed", "max", "--yes",
        "--no-view"]


def _sim_rig_started(mark: str, sweep_pid: int, timeout: float = 60.0) -> None:
    """Wait until the sweep's simulated-rig child process exists (the sweep is then inside
    its start-up, waiting for the rig's announcement)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        for pid in sim_processes(mark):
            if pid == sweep_pid:
                continue
            try:
                if b"sim-rig" in Path(f"/proc/{pid}/cmdline").read_bytes():
                    return
            except OSError:
                continue
        time.sleep(0.005)
    raise AssertionError("the simulated rig never started")


def _finish(p, timeout=90):
    try:
        return p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig, status, line", [
    (signal.SIGTERM, 3, "wbv: terminated (SIGTERM) during start-up: nothing moved, no recording"),
    (signal.SIGINT, 130, "wbv: interrupted (Ctrl-C) during start-up: nothing moved, no recording"),
])
def test_stop_signal_during_startup_is_one_line_and_no_file(tmp_path, sig, status, line):
    out = tmp_path / "rec"
    mark = uuid.uuid4().hex
    p = start([*ARGS, "--out", str(out)], tmp_path, mark=mark)
    _sim_rig_started(mark, p.pid)
    os.kill(p.pid, sig)
    stdout, stderr = _finish(p)
    assert p.returncode == status, (stdout, stderr)
    assert stderr.strip().splitlines() == [line], stderr
    assert "output on" not in stdout and "session:" not in stdout, stdout
    assert recordings(out) == []
    assert not out.exists() or not list(out.iterdir()), list(out.iterdir())   # nothing written
    time.sleep(0.5)
    assert sim_processes(mark) == []              # the simulated rig was stopped too


@pytest.mark.timeout(150)
def test_sigusr1_during_startup_pauses_at_the_first_step_boundary(tmp_path):
    out = tmp_path / "rec"
    mark = uuid.uuid4().hex
    p = start([*ARGS, "--out", str(out)], tmp_path, mark=mark)
    lines: list[str] = []
    try:
        _sim_rig_started(mark, p.pid)
        os.kill(p.pid, signal.SIGUSR1)
        wait_for(p, lines, "paused at a step boundary")
        assert not any(ln.startswith("step ") for ln in lines), lines   # before step 1
        os.kill(p.pid, signal.SIGUSR1)              # resume
    except BaseException:
        _finish(p, timeout=5)
        raise
    rest, stderr = _finish(p)
    assert p.returncode == 0, (lines, rest, stderr)
    assert "pauses at the first step boundary" in stderr, stderr
    assert "Traceback" not in stderr
    assert len(recordings(out)) == 1


@pytest.mark.timeout(120)
def test_repeated_ctrl_c_while_stopping_and_closing_ends_cleanly(tmp_path):
    out = tmp_path / "rec"
    p = start([*ARGS, "--out", str(out)], tmp_path)
    lines: list[str] = []
    try:
        wait_for(p, lines, "step   1/")
        deadline = time.monotonic() + 60
        while p.poll() is None and time.monotonic() < deadline:   # Ctrl-C, again and again
            os.kill(p.pid, signal.SIGINT)
            time.sleep(0.02)
    except BaseException:
        _finish(p, timeout=5)
        raise
    rest, stderr = _finish(p)
    assert p.returncode == 130, (rest, stderr)
    assert "Traceback" not in stderr and "not properly shut down" not in stderr + rest, stderr
    assert all(ln.startswith("wbv: ") for ln in stderr.splitlines() if ln.strip()), stderr
    assert rest.strip().splitlines()[-1].endswith("(aborted)"), rest
    assert len(recordings(out)) == 1


# -- signals during the program's own imports, before run_sweep (lab.early_signals) ------------
import subprocess  # noqa: E402
import sys  # noqa: E402

from test_sweep_cli import REPO  # noqa: E402

_HELD_MASK = (1 << (signal.SIGTERM - 1)) | (1 << (signal.SIGUSR1 - 1))
#: the console script `wbv` does exactly this (pyproject: wbv = "wbvcli.entry:main")
CONSOLE_SCRIPT = ["-c", "import sys; from wbvcli.entry import main; sys.exit(main())"]


def _spawn(out: Path, cwd: Path, mark: str, entry: list[str]):
    env = dict(os.environ, PYTHONPATH=str(REPO), WBV_TEST_MARK=mark)
    return subprocess.Popen([sys.executable, *entry, "sweep", *ARGS, "--out", str(out)],
                            cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _caught(pid: int) -> int:
    """The process's caught-signal mask (/proc/PID/status SigCgt)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("SigCgt:"):
                return int(line.split()[1], 16)
    except OSError:
        pass
    return 0


def _wait_held(p, timeout: float = 30.0) -> None:
    """Until the program holds SIGTERM and SIGUSR1 (its first line ran): Python itself catches
    neither, so both bits set means lab.early_signals.hold() is in place."""
    t0 = time.monotonic()
    while _caught(p.pid) & _HELD_MASK != _HELD_MASK:
        assert p.poll() is None, p.communicate()
        assert time.monotonic() - t0 < timeout, "the signals were never held"
        time.sleep(0.0005)


def _nothing_left(tmp_path: Path, out: Path, mark: str, before: set[str]) -> None:
    assert not out.exists() or not list(out.iterdir()), list(out.iterdir())
    # no stray file in the cwd either (--out may exist, empty: the start-up checks that it can
    # be written, with a probe file it removes again, before any rig starts)
    assert {x.name for x in tmp_path.iterdir()} <= before | {out.name}
    time.sleep(0.3)
    assert sim_processes(mark) == []


STOP_LINES = {signal.SIGTERM: (3, "wbv: terminated (SIGTERM) during start-up: nothing moved, "
                                  "no recording"),
              signal.SIGINT: (130, "wbv: interrupted (Ctrl-C) during start-up: nothing moved, "
                                   "no recording")}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig, delay_s, entry", [
    (signal.SIGTERM, 0.0, ["-m", "wbvcli"]),
    (signal.SIGTERM, 0.3, CONSOLE_SCRIPT),
    (signal.SIGTERM, 1.5, ["-m", "wbvcli"]),
    (signal.SIGINT, 0.0, CONSOLE_SCRIPT),
    (signal.SIGINT, 0.3, ["-m", "wbvcli"]),
    (signal.SIGINT, 1.5, ["-m", "wbvcli"]),
], ids=lambda v: getattr(v, "name", None) or (f"{v}s" if isinstance(v, float) else
                                              "script" if v is CONSOLE_SCRIPT else "m"))
def test_stop_signal_during_the_imports_is_one_line_and_nothing_else(tmp_path, sig, delay_s,
                                                                     entry):
    """SIGTERM / Ctrl-C from the program's first line on, while it imports its modules (about
    2-4 s before run_sweep installs its handlers): one line, exit 3 / 130, nothing moved (no
    "output on"), no file, no simulated rig left. Before lab.early_signals, SIGTERM killed the
    process silently and Ctrl-C gave a KeyboardInterrupt traceback from some import."""
    out, mark = tmp_path / "rec", uuid.uuid4().hex
    before = {x.name for x in tmp_path.iterdir()}
    p = _spawn(out, tmp_path, mark, entry)
    _wait_held(p)
    time.sleep(delay_s)
    os.kill(p.pid, sig)
    stdout, stderr = _finish(p)
    status, line = STOP_LINES[sig]
    assert p.returncode == status, (stdout, stderr)
    assert stderr.strip().splitlines() == [line], stderr
    assert stdout == "", stdout                              # no session line: nothing moved
    _nothing_left(tmp_path, out, mark, before)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=lambda s: s.name)
def test_stop_signal_at_once_after_spawn_moves_nothing_and_leaves_nothing(tmp_path, sig):
    """Sent at once after the spawn, the signal may still land in the interpreter's own
    start-up (about 40 ms, before any line of wbv runs), where no Python program can catch it:
    then the process ends by the signal without a word. Either way: no traceback, nothing
    moved, no file, no simulated rig."""
    out, mark = tmp_path / "rec", uuid.uuid4().hex
    before = {x.name for x in tmp_path.iterdir()}
    p = _spawn(out, tmp_path, mark, ["-m", "wbvcli"])
    os.kill(p.pid, sig)
    stdout, stderr = _finish(p)
    status, line = STOP_LINES[sig]
    assert (p.returncode, stderr.strip()) in ((status, line), (-sig, "")), (p.returncode, stderr)
    assert stdout == "" and "Traceback" not in stderr
    _nothing_left(tmp_path, out, mark, before)


@pytest.mark.timeout(150)
def test_sigusr1_during_the_imports_pauses_before_the_first_step(tmp_path):
    """SIGUSR1 while the program imports: not its default (death without a word) but, as in
    the rest of the start-up, a pause at the first step boundary; a SIGTERM in the pause ends
    the sweep (exit 3, the recording aborted, the drive off)."""
    out, mark = tmp_path / "rec", uuid.uuid4().hex
    p = _spawn(out, tmp_path, mark, CONSOLE_SCRIPT)
    lines: list[str] = []
    try:
        _wait_held(p)
        time.sleep(0.3)
        os.kill(p.pid, signal.SIGUSR1)
        wait_for(p, lines, "paused at a step boundary")
        assert not any(ln.startswith("step ") for ln in lines), lines     # before step 1
        os.kill(p.pid, signal.SIGTERM)
    except BaseException:
        _finish(p, timeout=5)
        raise
    rest, stderr = _finish(p)
    assert p.returncode == 3, (lines, rest, stderr)
    assert stderr.strip().splitlines()[0] == ("wbv: pause requested during start-up (SIGUSR1): "
                                              "the sweep pauses at the first step boundary "
                                              "(SIGUSR1 again resumes)"), stderr
    assert "Traceback" not in stderr
    assert rest.strip().splitlines()[-1].endswith("(aborted)"), rest
    assert len(recordings(out)) == 1
    time.sleep(0.3)
    assert sim_processes(mark) == []
