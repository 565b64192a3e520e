"""A full disk mid-sweep is a fault of the session (issue 13 item 4): the HDF5 sink's failing
write (OSError ENOSPC) stops the sweep with a ramp-down and the drive off (verified), exit 3,
the final line (the recording's path) printed, no traceback; the recording holds every step
completed before the disk filled. A failing *view* sink does not stop a sweep (its failures are
warning events: tests/test_rerun_view.py)."""
from __future__ import annotations

import errno
import io
import os
import re
import resource
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

import lab.session
from lab.options import EXIT_ABORTED, SweepOptions
from sinks.reader import read_recording

FULL_AFTER_STEPS = 2
REPO = Path(__file__).resolve().parents[1]


@pytest.mark.timeout(180)
def test_disk_full_mid_sweep_ends_as_a_fault_with_a_readable_recording(tmp_path, lab_home,
                                                                       monkeypatch):
    resize = h5py.Dataset.resize
    failures = []

    def full_disk_resize(self, *args, **kwargs):
        # the disk "fills" once the recording holds FULL_AFTER_STEPS steps: every later
        # growth of a dataset fails as a real full disk does in HDF5 (OSError, ENOSPC)
        if self.file["steps"].shape[0] >= FULL_AFTER_STEPS:
            failures.append(self.name)
            raise OSError(errno.ENOSPC, "No space left on device")
        return resize(self, *args, **kwargs)

    monkeypatch.setattr(h5py.Dataset, "resize", full_disk_resize)
    out_dir = tmp_path / "rec"
    out, err = io.StringIO(), io.StringIO()
    code = lab.session.run_sweep(SweepOptions(subject="us-50th-male", protocol="quick",
                                              speed=float("inf"), yes=True, no_view=True,
                                              out_dir=out_dir), out, err)
    monkeypatch.setattr(h5py.Dataset, "resize", resize)
    stdout, stderr = out.getvalue(), err.getvalue()
    assert failures, "the injected full disk was never hit"
    assert code == EXIT_ABORTED, (stdout, stderr)
    assert "Traceback" not in stderr and "Traceback" not in stdout
    (path,) = sorted(out_dir.glob("*.h5"))
    last = stdout.strip().splitlines()[-1]
    assert str(path) in last and last.endswith("(aborted)"), last
    assert not list(out_dir.glob("*.partial"))
    rec = read_recording(path)                  # readable, with every completed step
    assert len(rec.steps) == FULL_AFTER_STEPS
    printed_steps = [ln for ln in stdout.splitlines() if ln.lstrip().startswith("step ")]
    assert len(printed_steps) >= FULL_AFTER_STEPS, stdout
    assert "cannot write the recording" in stdout + stderr
    # the engine's emergency stop ran and the controller confirmed the drive off
    assert "drive off verified (OUTP? = 0)" in stdout, stdout
    assert "session aborted: RecordingFault" in stdout, stdout
    assert "No space left on device" in stdout + stderr


# -- for real: the operating system refuses the write (no monkeypatching) ----------------------
# A quick sweep's recording is about 1.5 MB; at 1.2 MB the disk "fills" during step 2-4.
LIMIT_BYTES = 1_200_000
SWEEP = [sys.executable, "-m", "wbvcli", "sweep", "--subject", "us-50th-male", "--protocol",
         "quick", "--speed", "max", "--yes", "--no-view"]


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(REPO))


def _check_full_disk_ending(code, stdout, stderr, path, os_words):
    """Exit 3, no traceback and no crash, the drive off (verified), the final line, and the
    recording readable with every step the console printed as completed."""
    assert code == EXIT_ABORTED, (code, stdout[-2000:], stderr[-3000:])
    assert "Traceback" not in stderr + stdout and "Fatal Python error" not in stderr, stderr
    assert stderr.strip() == "", stderr
    last = stdout.strip().splitlines()[-1]
    assert last == f"recording: {path} (aborted)", last
    assert f"cannot write the recording ({os_words})" in stdout, stdout
    assert "drive off verified (OUTP? = 0)" in stdout, stdout
    printed = [ln for ln in stdout.splitlines() if re.match(r"step +\d+/", ln)]
    assert printed, "the disk filled before any step completed: raise LIMIT_BYTES"
    with h5py.File(path, "r") as f:                  # plain h5py opens it: nothing to repair
        assert f["steps"].shape[0] == len(printed)
    rec = read_recording(path, load_raw=True)
    assert rec.damaged == [], rec.damaged
    assert len(rec.steps) == len(printed), (len(rec.steps), printed)
    for i, row in enumerate(rec.steps):              # every completed step's samples are there
        feet, head = rec.step_window(i)
        n = int(row["last_sample"]) - int(row["first_sample"]) + 1
        assert feet.size == head.size == n and np.isfinite(feet).all() and np.isfinite(head).all()


@pytest.mark.timeout(180)
def test_file_size_limit_mid_sweep_is_a_fault_with_a_readable_recording(tmp_path):
    """RLIMIT_FSIZE (needs no root): the kernel refuses writes beyond it with EFBIG ("File too
    large"; Python ignores SIGXFSZ, so the write fails instead of killing the process). This
    is what a full disk does to HDF5: its flush fails half-way (h5py: RuntimeError, not
    OSError), and it cannot close the file afterwards (which crashed the interpreter's exit
    with a segmentation fault before)."""
    out = tmp_path / "rec"

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT_BYTES, LIMIT_BYTES))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    p = subprocess.run([*SWEEP, "--out", str(out)], cwd=tmp_path, env=_env(), preexec_fn=limit,
                       capture_output=True, text=True, timeout=150)
    (path,) = sorted(out.glob("*.h5"))
    assert not list(out.glob("*.partial"))
    assert path.stat().st_size <= LIMIT_BYTES
    _check_full_disk_ending(p.returncode, p.stdout, p.stderr, path, "File too large")


@pytest.mark.timeout(180)
def test_full_tmpfs_mid_sweep_is_a_fault_with_a_readable_recording(tmp_path):
    """--out on a small tmpfs that fills (ENOSPC), mounted in a private mount namespace
    (``unshare -m``: needs root or CAP_SYS_ADMIN; skipped where not permitted). The recording
    is copied out of the namespace before it ends."""
    mnt, copy = tmp_path / "mnt", tmp_path / "copy"
    mnt.mkdir()
    copy.mkdir()
    probe = subprocess.run(["unshare", "-m", "sh", "-c",
                            f"mount -t tmpfs -o size=64k tmpfs '{mnt}'"],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {probe.stderr.strip() or probe.returncode}")
    sweep = " ".join(f"'{a}'" for a in [*SWEEP, "--out", str(mnt)])
    script = (f"mount -t tmpfs -o size={LIMIT_BYTES} tmpfs '{mnt}' || exit 99; {sweep}; rc=$?; "
              f"cp -a '{mnt}/.' '{copy}/'; exit $rc")
    p = subprocess.run(["unshare", "-m", "sh", "-c", script], cwd=tmp_path, env=_env(),
                       capture_output=True, text=True, timeout=150)
    assert p.returncode != 99, p.stderr
    (name,) = [x.name for x in copy.glob("*.h5")]
    assert not list(copy.glob("*.partial"))
    assert not list(mnt.iterdir())                  # the tmpfs never existed out here
    stdout = p.stdout.replace(str(mnt), str(copy))  # the paths printed, as copied
    _check_full_disk_ending(p.returncode, stdout, p.stderr, copy / name,
                            "No space left on device")
