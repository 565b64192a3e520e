"""`wbv sweep` end to end: the command in a subprocess starts the simulated rig as its own
subprocess and talks to it through the real drivers (pty serial, socketcand CAN on 127.0.0.1).
What is checked is what the user and the recording see: exit status, the last line, the file."""
from __future__ import annotations

import hashlib
import math
import os
import random
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from lab.simrig import SimRigProcess
from model import build_model, load_subject, resolve_subject
from protocols.estimate import fit_amplitude
from sinks.reader import read_recording
from support.engine_harness import tiny_protocol
from support.rigtime import event_time_s, recorded_rig_time_s, wait_recording

REPO = Path(__file__).resolve().parents[1]
TARGET = 0.3 * 9.80665


def start(args, cwd, *, stdin=subprocess.DEVNULL, mark=None):
    env = dict(os.environ, PYTHONPATH=str(REPO), WBV_TEST_MARK=mark or uuid.uuid4().hex)
    return subprocess.Popen([sys.executable, "-m", "wbvcli", "sweep", *args], cwd=cwd, env=env,
                            stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def run(args, cwd, timeout=90):
    p = start(args, cwd)
    try:
        out, err = p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    return p.returncode, out, err


def wait_for(p, lines: list, needle: str, timeout=60.0) -> None:
    """Read p's stdout lines into `lines` until one contains needle."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        line = p.stdout.readline()
        if not line:
            raise AssertionError(f"exited before {needle!r}: {''.join(lines)}")
        lines.append(line)
        if needle in line:
            return
    raise AssertionError(f"timeout waiting for {needle!r}")


def signal_at(p, needle: str, sig: int, timeout=30.0) -> tuple[list[str], str, str]:
    """Send ``sig`` to the sweep ``p`` once a stdout line contains ``needle``; returns (the lines
    read before, the rest of stdout, stderr). The process group is killed if it outlives this."""
    lines: list[str] = []
    try:
        wait_for(p, lines, needle)
        os.kill(p.pid, sig)
        rest, err = p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    return lines, rest, err


def sim_processes(mark: str) -> list[int]:
    """Pids of live processes started with WBV_TEST_MARK=mark (the sweep and its sim rig)."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if f"WBV_TEST_MARK={mark}".encode() in (d / "environ").read_bytes():
                stat = (d / "stat").read_text()
                if stat.rsplit(")", 1)[1].split()[0] != "Z":
                    found.append(int(d.name))
        except OSError:
            continue
    return found


def recordings(out: Path) -> list[Path]:
    return sorted(out.glob("*.h5")) if out.exists() else []


@pytest.mark.timeout(120)
def test_quick_sweep_meets_level_and_truth(tmp_path):
    """The quick protocol predicted for one subject, run on a rig whose "true" subject is
    another: level within ±2 % at every step, ≤ 3 updates (median ≤ 2), measured |T| and phase
    within 2 % and 2° of the rig subject's model at every step, the rest where the plan says."""
    code, out, err = run(["--subject", "us-50th-male", "--protocol", "quick", "--sim-subject",
                          "in-50th-male", "--speed", "20", "--yes", "--no-view", "--out", "rec"],
                         tmp_path)
    assert code == 0, err
    last = out.strip().splitlines()[-1]
    assert last.startswith("recording: ") and last.endswith("(completed)")
    path = tmp_path / last.split()[1]
    assert path.parent == tmp_path / "rec" and path.name.startswith("us-50th-male-")
    rec = read_recording(path, load_raw=True)
    a = rec.attributes
    assert a["format"] == "wbvlab.recording" and rec.status == "completed"
    assert a["subject_id"] == "us-50th-male" and a["protocol_name"] == "quick"
    steps = rec.steps
    assert list(steps["frequency_hz"]) == [4.0, 6.0, 10.0, 18.0, 30.0]
    assert np.all(np.abs(steps["feet_m_s2_peak"] / TARGET - 1) <= 0.02)
    assert np.all(np.abs(steps["level_error_fraction"]) <= 0.02)
    assert steps["level_updates"].max() <= 3 and np.median(steps["level_updates"]) <= 2
    truth = build_model(load_subject(resolve_subject("in-50th-male")))
    pred = build_model(load_subject(resolve_subject("us-50th-male")))
    t_true = np.array([complex(truth.transmissibility(f, to="H")) for f in steps["frequency_hz"]])
    t_pred = np.array([complex(pred.transmissibility(f, to="H")) for f in steps["frequency_hz"]])
    assert np.max(np.abs(np.abs(t_true) / np.abs(t_pred) - 1)) > 0.03   # the two subjects differ
    assert np.all(np.abs(steps["transmissibility"] / np.abs(t_true) - 1) <= 0.02)
    dphi = (steps["phase_deg"] - np.degrees(np.angle(t_true)) + 180) % 360 - 180
    assert np.all(np.abs(dphi) <= 2.0)
    assert np.allclose(steps["predicted_transmissibility"], np.abs(t_pred), rtol=1e-9)
    # the rest: after 3 steps, 3 s, drive off (the recorded raw data shows no motion)
    rests = [e for e in rec.events if e.kind == "rest" and "duration_s" in e.data]
    assert len(rests) == 1 and rests[0].data["duration_s"] == 3.0
    t_rest = rests[0].rig_time_s
    assert steps["rig_time_s"][2] <= t_rest < steps["rig_time_s"][3]
    idx = rec.sample_index()
    quiet = rec.feet_m_s2[(idx >= (t_rest + 0.5) * 1000) & (idx < (t_rest + 2.5) * 1000)]
    assert quiet.size > 1000 and fit_amplitude(quiet, 1000.0, 10.0) < 0.05
    assert rec.exposure and rec.exposure[-1].motion_s > 10


BAD_PROTOCOLS = {
    "level-1.5g": ("[level]\nvalue = 0.3", "[level]\nvalue = 1.5", "level.value"),
    "200Hz": ("values_hz = [5.0, 12.0, 25.0]", "values_hz = [5.0, 200.0]", "frequencies"),
    "stroke": ("values_hz = [5.0, 12.0, 25.0]", "values_hz = [1.5, 12.0]", "displacement"),
    "head-limit": ("head_m_s2_peak = 12.0", "head_m_s2_peak = 6.0", "head_m_s2_peak"),
    "exposure": ("abort_band_db = 1.0", "abort_band_db = 1.0\n[exposure]\na8_action_m_s2 = 0.005\n"
                 "a8_limit_m_s2 = 0.01\nvdv_action_m_s175 = 9.1\nvdv_limit_m_s175 = 21.0", "A(8)"),
}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("case", [*BAD_PROTOCOLS, "no-protocol", "no-subject", "speed-real-rig",
                                  "bad-rig-file", "bad-fault", "resume-not-recording"])
def test_refused_inputs_exit_2_no_file(tmp_path, case):
    prot = tiny_protocol(tmp_path)
    args = ["--subject", "us-50th-male", "--protocol", str(prot), "--speed", "20", "--yes",
            "--out", "rec"]
    want = None
    if case in BAD_PROTOCOLS:
        old, new, want = BAD_PROTOCOLS[case]
        text = prot.read_text()
        assert old in text
        prot.write_text(text.replace(old, new))
    elif case == "no-protocol":
        args[3], want = "no-such-protocol", "not found"
    elif case == "no-subject":
        args[1], want = str(tmp_path / "missing.toml"), "missing.toml"
    elif case == "speed-real-rig":
        (tmp_path / "rig.toml").write_text("name = 'x'\n")
        args += ["--rig", str(tmp_path / "rig.toml")]
        want = "--speed"
    elif case == "bad-rig-file":
        (tmp_path / "rig.toml").write_text("name = 'x'\n")
        args = [a for a in args if a not in ("--speed", "20")] + ["--rig", str(tmp_path / "rig.toml")]
        want = "rig.toml"
    elif case == "bad-fault":
        args += ["--sim-fault", "meteor@3"]
        want = "meteor"
    elif case == "resume-not-recording":
        (tmp_path / "x.h5").write_bytes(b"not hdf5")
        args = ["--resume", str(tmp_path / "x.h5"), "--yes", "--out", "rec"]
    code, out, err = run(args, tmp_path)
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wbv: error: "), err
    assert "Traceback" not in err
    if want:
        assert want in lines[0]
    assert recordings(tmp_path / "rec") == []          # nothing half-written
    assert "output on" not in out                       # nothing moved


@pytest.mark.timeout(150)
def test_ctrl_c_then_resume_into_new_file(tmp_path, lab_home):
    prot = tiny_protocol(tmp_path, freqs=(5.0, 8.0, 12.0, 25.0), rest_after=10)
    p = start(["--subject", "us-50th-male", "--protocol", str(prot), "--speed", "20", "--yes",
               "--out", "rec"], tmp_path)
    _, rest, err = signal_at(p, "step   2/4", signal.SIGINT)
    assert p.returncode == 130, err
    last = rest.strip().splitlines()[-1]
    assert last.startswith("recording: ") and last.endswith("(aborted)")
    old = tmp_path / last.split()[1]
    rec = read_recording(old)
    assert rec.status == "aborted" and "Ctrl-C" in rec.end.reason
    done = len(rec.steps)
    assert 2 <= done < 4
    abort = next(e for e in rec.events if e.kind == "abort")
    assert abort.data["verified"] and abort.data["drive_off_s"] <= 0.5
    digest = hashlib.sha256(old.read_bytes()).hexdigest()

    code, out, err = run(["--resume", str(old), "--speed", "20", "--yes", "--out", "rec"], tmp_path)
    assert code == 0, err
    new = tmp_path / out.strip().splitlines()[-1].split()[1]
    assert new != old and hashlib.sha256(old.read_bytes()).hexdigest() == digest
    rec2 = read_recording(new)
    assert rec2.status == "completed" and rec2.resumed_from == str(old)
    assert list(rec2.steps["index"]) == list(range(done, 4))
    assert rec2.attributes["subject_id"] == "us-50th-male"
    assert np.all(np.abs(rec2.steps["level_error_fraction"]) <= 0.02)
    # a completed recording cannot be resumed
    code, out, err = run(["--resume", str(new), "--yes", "--out", "rec"], tmp_path)
    assert code == 2 and "nothing to resume" in err
    # nor can the aborted one a second time: exit 2, naming the recording that continued it,
    # nothing written (no recording, the ledger unchanged)
    ledger = sorted((p.name, p.read_bytes()) for p in lab_home.glob("exposure.sqlite*"))
    code, out, err = run(["--resume", str(old), "--speed", "20", "--yes", "--out", "rec"], tmp_path)
    assert code == 2 and err.startswith("wbv: error: ") and str(new.resolve()) in err, err
    assert len(err.strip().splitlines()) == 1 and "--force" in err
    assert len(recordings(tmp_path / "rec")) == 2 and "output on" not in out
    assert sorted((p.name, p.read_bytes()) for p in lab_home.glob("exposure.sqlite*")) == ledger


@pytest.mark.timeout(150)
def test_kill_9_at_random_moments_leaves_readable_file(tmp_path):
    rnd = random.Random(4)
    prot = tiny_protocol(tmp_path, freqs=(5.0, 12.0, 25.0), rest_after=1, rest_s=2.0)
    for k, needle in enumerate(["loop check passed", "step   1/3", "rest over"]):
        out_dir = tmp_path / f"rec{k}"
        mark = uuid.uuid4().hex
        p = start(["--subject", "us-50th-male", "--protocol", str(prot), "--speed", "20",
                   "--yes", "--out", str(out_dir)], tmp_path, mark=mark)
        lines: list[str] = []
        try:
            wait_for(p, lines, needle)
            time.sleep(rnd.uniform(0.0, 0.3))
            os.kill(p.pid, signal.SIGKILL)
            p.wait(timeout=10)
        finally:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
        printed = sum(1 for ln in lines if ln.startswith("step "))
        files = recordings(out_dir)
        assert len(files) == 1
        rec = read_recording(files[0])
        assert rec.status == "running" and rec.interrupted      # the writer died
        assert len(rec.steps) >= printed
        assert rec.subject_id == "us-50th-male"
        # the simulated rig died with the sweep (its watchdog would have stopped the drive)
        t0 = time.monotonic()
        while sim_processes(mark) and time.monotonic() - t0 < 10:
            time.sleep(0.1)
        assert sim_processes(mark) == []


@pytest.mark.timeout(120)
def test_pause_and_resume_by_signal(tmp_path):
    prot = tiny_protocol(tmp_path, rest_after=10)
    p = start(["--subject", "us-50th-male", "--protocol", str(prot), "--speed", "20", "--yes",
               "--out", "rec"], tmp_path)
    lines: list[str] = []
    try:
        wait_for(p, lines, "step   1/3")
        os.kill(p.pid, signal.SIGUSR1)
        wait_for(p, lines, "pause:")
        # stay paused 12 s of rig time (longer than the watchdog), read on the recording's
        # sample clock while the sweep writes it
        wait_recording(tmp_path / "rec", lambda r: event_time_s(r, "pause") is not None
                       and recorded_rig_time_s(r) >= event_time_s(r, "pause") + 12.0,
                       "12 s of rig time after the pause")
        os.kill(p.pid, signal.SIGUSR1)
        rest, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 0, err
    rec = read_recording(tmp_path / rest.strip().splitlines()[-1].split()[1], load_raw=True)
    ev = {e.kind: e for e in rec.events if e.kind in ("pause", "resume")}
    assert set(ev) == {"pause", "resume"}
    t_p, t_r = ev["pause"].rig_time_s, ev["resume"].rig_time_s
    assert t_r - t_p >= 5.0
    # at a step boundary (after step 1, or after step 2 if the signal came while it started)
    ends = list(rec.steps["rig_time_s"])
    k = max(i for i, t in enumerate(ends) if t <= t_p)
    assert k in (0, 1) and t_r < ends[k + 1]
    idx = rec.sample_index()
    paused = rec.feet_m_s2[(idx >= (t_p + 1) * 1000) & (idx < (t_r - 0.5) * 1000)]
    f_k = float(rec.steps["frequency_hz"][k])
    assert fit_amplitude(paused, 1000.0, f_k) < 0.05             # drive off while paused
    assert len(rec.steps) == 3 and np.all(np.abs(rec.steps["level_error_fraction"]) <= 0.02)


@pytest.mark.timeout(120)
def test_rest_waits_for_operator_on_stdin(tmp_path):
    prot = tiny_protocol(tmp_path, freqs=(5.0, 12.0), rest_after=1, rest_s=1.0)
    p = start(["--subject", "us-50th-male", "--protocol", str(prot), "--speed", "20",
               "--out", "rec"], tmp_path, stdin=subprocess.PIPE)
    lines: list[str] = []
    try:
        wait_for(p, lines, "press Enter")
        # the sweep waits for the operator: 5 s of rig time on the recording's sample clock
        wait_recording(tmp_path / "rec", lambda r: event_time_s(r, "rest", "waiting") is not None
                       and recorded_rig_time_s(r) >= event_time_s(r, "rest", "waiting") + 5.0,
                       "5 s of rig time waiting for the operator")
        p.stdin.write("\n")
        p.stdin.flush()
        rest, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 0, err
    rec = read_recording(tmp_path / rest.strip().splitlines()[-1].split()[1])
    waits = [e for e in rec.events if e.kind == "rest"]
    t_wait = next(e.rig_time_s for e in waits if "waiting for the operator" in e.message)
    t_go = next(e.rig_time_s for e in waits if "continuing" in e.message)
    assert t_go - t_wait >= 3.0 and len(rec.steps) == 2


@pytest.mark.timeout(90)
def test_rig_that_does_not_answer_exit_3_no_file(tmp_path):
    code, out, err = run(["--subject", "us-50th-male", "--protocol", str(tiny_protocol(tmp_path)),
                          "--speed", "20", "--yes", "--out", "rec", "--sim-fault",
                          "serial_silence"], tmp_path)
    assert code == 3, err
    assert "rig fault" in err and "nothing moved" in err and "Traceback" not in err
    assert recordings(tmp_path / "rec") == []


@pytest.mark.timeout(150)
def test_todays_earlier_exposure_counts(tmp_path):
    """A second session of the same subject on the same day is refused when the first one's
    recorded A(8) plus the second's predicted A(8) exceed the protocol's limit value."""
    from protocols.plan import make_plan, predicted_exposure
    from protocols.spec import load_protocol
    prot = tiny_protocol(tmp_path, freqs=(5.0, 12.0), rest_after=10)
    code, out, err = run(["--subject", "us-50th-male", "--protocol", str(prot), "--speed", "20",
                          "--yes", "--out", "rec"], tmp_path)
    assert code == 0, err
    first = read_recording(recordings(tmp_path / "rec")[0])
    a8_first = first.exposure[-1].a8_m_s2
    model = build_model(load_subject(resolve_subject("us-50th-male")))
    a8_pred = predicted_exposure(make_plan(load_protocol(prot), model)).a8_m_s2
    assert a8_first > 0.2 * a8_pred
    limit = math.sqrt(a8_pred ** 2 + (0.5 * a8_first) ** 2)      # alone fine, with the first not
    prot.write_text(prot.read_text() + f"[exposure]\na8_action_m_s2 = {limit / 2}\n"
                    f"a8_limit_m_s2 = {limit}\nvdv_action_m_s175 = 9.1\nvdv_limit_m_s175 = 21.0\n")
    code, out, err = run(["--subject", "us-50th-male", "--protocol", str(prot), "--speed", "20",
                          "--yes", "--out", "rec"], tmp_path)
    assert code == 2 and "earlier" in err and "limit value" in err, err
    assert len(recordings(tmp_path / "rec")) == 1
    # another subject is not affected by that subject's earlier exposure, only warned
    code, out, err = run(["--subject", "in-50th-male", "--protocol", str(prot), "--speed", "20",
                          "--yes", "--out", "rec"], tmp_path)
    assert code == 0, err
    assert "warning" in err and "action value" in err
    # the final console line shows the protocol's own action and limit values, not the EU ones
    final = next(ln for ln in out.splitlines() if ln.startswith("exposure: "))
    assert f"action {limit / 2:g}, limit {limit:g})" in final and "action 9.1, limit 21)" in final


@pytest.mark.timeout(120)
@pytest.mark.parametrize("line", ["none", "rts"])
def test_explicit_rig_file_drives_that_rig(tmp_path, line):
    """Real hardware is reached only through an explicit rig file: here one that names the
    ports of a simulated rig started separately (at 5x, which the sweep does not know: it runs
    with the watchdog and timeouts of real time). With ``line`` rts the rig's amplifier inhibit
    is wired to RTS and the rig file says so (the port over RFC 2217, which carries the line);
    without, the sweep says at its start that it has no drive-enable line."""
    with SimRigProcess(["--speed", "5", "--enable-line", line]) as proc:
        ann = proc.announcement
        can = ann["can"]
        exciter = (f'url = "{ann["serial_port"]}"' if line == "none" else
                   f'url = "{ann["serial_url"]}"\nenable_line = "{line}"\nenable_polarity = "high"')
        (tmp_path / "rig.toml").write_text(f"""
name = "bench rig"
[exciter]
{exciter}
[can]
interface = "{can['interface']}"
channel = "{can['channel']}"
host = "{can['host']}"
port = {can['port']}
[acquisition]
stream_timeout_s = 1.0
[nodes.feet]
message = "FEET_ACCEL"
node_id = 1
[nodes.head]
message = "HEAD_ACCEL"
node_id = 2
[limits]
max_drive_v_peak = 8.0
max_displacement_m_peak = 0.025
[platform]
moving_mass_kg = 53.0
stiffness_N_per_m = 32000.0
damping_N_s_per_m = 300.0
force_per_volt_N = 160.0
calibration_date = 2026-12-01
""")
        prot = tiny_protocol(tmp_path, freqs=(6.0, 12.0), rest_after=10, measure_s=0.5)
        code, out, err = run(["--subject", "us-50th-male", "--protocol", str(prot), "--rig",
                              str(tmp_path / "rig.toml"), "--yes", "--out", "rec"], tmp_path)
    assert code == 0, err
    rec = read_recording(tmp_path / out.strip().splitlines()[-1].split()[1])
    assert rec.status == "completed" and len(rec.steps) == 2
    assert 'name = "bench rig"' in rec.rig_source and rec.sim_truth is None
    assert "calibration_date = 2026-12-01" in rec.rig_source      # [platform] recorded
    start = next(e for e in rec.events if e.kind == "start")
    assert "watchdog 2 s" in start.message
    warned = [e.message for e in rec.events if e.kind == "warning" and "drive-enable" in e.message]
    assert len(warned) == (1 if line == "none" else 0), warned
