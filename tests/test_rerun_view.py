"""The Rerun view: the sink's .rrd read back with rerun's own reader against the HDF5 recording,
the predicted head against the measured one, a sink whose Rerun calls fail, the head filter's
exactness, where the view goes (no display, web server on loopback only)."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from rerun.chunk import RrdReader

from lab.replay import follow, replay
from lab.view import ViewRequest, has_display, open_view
from model import build_model
from protocols import records as R
from sinks import rerun_view as RV
from sinks.head_prediction import HeadPredictor, predicting_model
from sinks.reader import read_recording

pytestmark = pytest.mark.timeout(180)
ROOT = Path(__file__).resolve().parents[1]


def read_rrd(path: Path) -> dict[str, dict]:
    """entity -> {"rows": temporal rows, "static": static rows, "t_ns": rig_time (int64 ns),
    column name -> list of per-row values} for every non-static chunk, in time order."""
    out: dict[str, dict] = {}
    for ch in RrdReader(str(path)).stream():
        e = out.setdefault(ch.entity_path, {"rows": 0, "static": 0, "cols": {}, "t_ns": []})
        if ch.is_static:
            e["static"] += ch.num_rows
            continue
        e["rows"] += ch.num_rows
        b = ch.to_record_batch()
        if "rig_time" in b.schema.names:
            e["t_ns"].append(b.column("rig_time").cast("int64").to_numpy())
        for name in b.schema.names:
            if name not in ("rig_time", "rerun.controls.RowId", "log_time"):
                e["cols"].setdefault(name, []).extend(b.column(name).to_pylist())
    for e in out.values():
        e["t_ns"] = np.concatenate(e["t_ns"]) if e["t_ns"] else np.zeros(0, np.int64)
        order = np.argsort(e["t_ns"], kind="stable")
        e["t_ns"] = e["t_ns"][order]
        e["cols"] = {k: [v[i] for i in order] for k, v in e["cols"].items()}
    return out


def scalars(e: dict) -> np.ndarray:
    return np.array([np.nan if v is None else v[0] for v in e["cols"]["Scalars:scalars"]])


def sweep_cmd(out: Path, *view: str, speed: str = "10") -> list[str]:
    return [sys.executable, "-m", "wbvcli", "sweep", "--subject", "us-50th-male", "--protocol",
            "quick", "--speed", speed, "--yes", "--out", str(out), *(view or ("--no-view",))]


def env(tmp: Path) -> dict:
    e = dict(os.environ, WBVLAB_HOME=str(tmp / "home"), PYTHONPATH=str(ROOT))
    e.pop("DISPLAY", None)
    e.pop("WAYLAND_DISPLAY", None)
    return e


def wait_for_file(folder: Path, proc: subprocess.Popen, timeout_s: float = 60) -> Path:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = sorted(folder.glob("*.h5"))
        if found:
            return found[0]
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else "sweep ended"
        time.sleep(0.05)
    raise AssertionError("no recording appeared")


@pytest.fixture(scope="module")
def followed(tmp_path_factory):
    """A sweep on the simulated rig (another process), followed while it is written
    (``wbv view``'s code path) into an .rrd; then the finished recording."""
    tmp = tmp_path_factory.mktemp("followed")
    proc = subprocess.Popen(sweep_cmd(tmp, "--rrd", str(tmp / "live.rrd")), env=env(tmp),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        h5 = wait_for_file(tmp, proc)
        view = open_view(ViewRequest(rrd=tmp / "followed.rrd"), strict=True)
        errors: list[str] = []
        view.sink.on_error = errors.append
        seen: list[int] = []

        class Count:                         # how many steps each poll had delivered
            n = 0

            def handle(self, r):
                if isinstance(r, R.StepResult):
                    Count.n += 1

            def close(self):
                pass

        counter = Count()
        s = follow(h5, [view.sink, counter], poll_s=0.1,
                   stop=lambda: seen.append(Count.n) or False)
        view.close()
        assert proc.wait(timeout=60) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    return {"h5": h5, "rrd": tmp / "followed.rrd", "live": tmp / "live.rrd", "summary": s,
            "seen": seen,
            "errors": errors, "tmp": tmp}


@pytest.fixture(scope="module")
def replayed(followed, tmp_path_factory):
    out = followed["tmp"] / "replayed.rrd"
    view = open_view(ViewRequest(rrd=out), strict=True, batch_samples=5000)
    errors: list[str] = []
    view.sink.on_error = errors.append
    s = replay(followed["h5"], [view.sink])
    view.close()
    return {"rrd": out, "summary": s, "errors": errors}


def check_rrd_matches_hdf5(rrd: Path, h5: Path, ended: bool = True) -> None:
    rec = read_recording(h5, load_raw=True)
    got = read_rrd(rrd)
    fs = rec.sample_rate_hz
    t_ns = np.round(rec.sample_index() * (1e9 / fs)).astype(np.int64)
    for path, values in ((RV.FEET, rec.feet_m_s2), (RV.HEAD, rec.head_m_s2)):
        e = got[path]
        assert e["rows"] == rec.n_samples, path
        np.testing.assert_array_equal(e["t_ns"], t_ns)
        np.testing.assert_array_equal(scalars(e), values)          # NaN where lost, bit-exact
    assert got[RV.HEAD_PRED]["rows"] == rec.n_samples
    for path, field in ((RV.DRIVE_V, "drive_v_peak"), (RV.DRIVE_HZ, "frequency_hz")):
        e = got[path]
        assert e["rows"] == rec.blocks.size
        b = np.sort(rec.blocks, order="first_sample")
        np.testing.assert_allclose(scalars(e), b[field])
        np.testing.assert_array_equal(e["t_ns"], np.round(b["first_sample"] * 1e9 / fs))
    steps = rec.steps
    for path, value, comp in ((RV.T_MEAS, "transmissibility", "transmissibility"),
                              (RV.PHASE_MEAS, "phase_deg", "phase_deg")):
        e = got[path]
        assert e["rows"] == steps.size                               # one row per step
        np.testing.assert_array_equal(e["t_ns"], np.round(steps["rig_time_s"] * 1e9))
        assert [v[0] for v in e["cols"]["frequency_hz"]] == list(steps["frequency_hz"])
        assert [v[0] for v in e["cols"][comp]] == list(steps[value])
        # the last row is the whole curve: every step, sorted by frequency
        order = np.argsort(steps["frequency_hz"], kind="stable")
        np.testing.assert_array_equal(e["cols"]["BarChart:abscissa"][-1][0]["buffer"],
                                      steps["frequency_hz"][order])
        np.testing.assert_array_equal(e["cols"]["BarChart:values"][-1][0]["buffer"],
                                      steps[value][order])
        assert [len(v[0]["buffer"]) for v in e["cols"]["BarChart:values"]] == \
            list(range(1, steps.size + 1))
    assert [v[0] for v in got[RV.T_MEAS]["cols"]["u_transmissibility"]] == \
        list(steps["u_transmissibility"])
    for path in (RV.T_PRED, RV.PHASE_PRED):
        assert got[path]["static"] == 1
    texts = [v[0] for v in got[RV.EVENTS]["cols"]["TextLog:text"]]
    assert texts[0].startswith("start: subject us-50th-male")
    n_events = sum(1 for e in rec.events if e.kind != "step")
    if ended:
        assert texts[-1].startswith("end: completed")
    assert len(texts) == n_events + 1 + ended                       # + start and end lines


def test_sweep_rrd_matches_hdf5(followed):
    """`wbv sweep --rrd`: the live sink's file against the recording it ran beside."""
    check_rrd_matches_hdf5(followed["live"], followed["h5"])


def test_followed_rrd_matches_hdf5_and_saw_steps_arrive(followed):
    assert followed["errors"] == []
    assert followed["summary"].status == "completed" and followed["summary"].steps == 5
    seen = followed["seen"]
    # `wbv view` saw the recording grow: steps arrived one poll after another, not all at once
    assert len(set(seen)) >= 4 and max(seen) >= 4
    check_rrd_matches_hdf5(followed["rrd"], followed["h5"])


def test_replayed_rrd_matches_hdf5(replayed, followed):
    assert replayed["errors"] == []
    assert replayed["summary"].steps == 5 and replayed["summary"].status == "completed"
    check_rrd_matches_hdf5(replayed["rrd"], followed["h5"])


def test_predicted_head_follows_measured_within_noise(replayed, followed):
    rec = read_recording(followed["h5"], load_raw=True)
    got = read_rrd(replayed["rrd"])
    measured, predicted = scalars(got[RV.HEAD]), scalars(got[RV.HEAD_PRED])
    idx = rec.sample_index()
    other, _ = predicting_model(
        (ROOT / "model/subjects/in-subject-mj.toml").read_text(), {"variant": 3})
    wrong = HeadPredictor.from_model(other, rec.sample_rate_hz).process(
        int(idx[0]), rec.feet_m_s2)
    worse = 0
    for row in rec.steps:
        sel = (idx >= row["first_sample"]) & (idx <= row["last_sample"])
        w = 2 * math.pi * row["frequency_hz"] * idx[sel] / rec.sample_rate_hz
        X = np.c_[np.sin(w), np.cos(w), np.ones(w.size)]
        m = measured[sel]
        noise = m - X @ np.linalg.lstsq(X, m, rcond=None)[0]      # what a sine fit leaves
        resid = m - predicted[sel]
        resid_wrong = m - wrong[sel]
        assert np.std(resid) < 2.0 * np.std(noise), row["frequency_hz"]
        worse += np.std(resid_wrong) > 2.0 * np.std(noise)
    assert worse >= 3             # another subject's model does not pass: the check can fail


def test_head_predictor_is_the_exact_discrete_system_across_blocks_and_gaps():
    model = build_model("us-50th-male", 3)
    ss = model.state_space(("H",))
    fs = 1000.0
    rng = np.random.default_rng(1)
    u = rng.normal(size=3000)
    u[1500:1800] = 0.0                                  # a rest without data (gap below)
    sysd = scipy.signal.cont2discrete((ss.A, ss.B, ss.C, ss.D), 1 / fs, method="foh")
    _, ref, _ = scipy.signal.dlsim(sysd[:4] + (1 / fs,), u)
    hp = HeadPredictor.from_model(model, fs)
    parts = []
    for a, b in ((0, 100), (100, 377), (377, 1500), (1800, 2100), (2100, 3000)):
        parts.append((a, hp.process(a, u[a:b])))
    y = np.full(3000, np.nan)
    for a, p in parts:
        y[a:a + p.size] = p
    keep = ~np.isnan(y)
    # across the gap the state is carried with zero input: exact up to the hold's last sample
    np.testing.assert_allclose(y[keep][:1500], ref[:1500, 0], atol=1e-12)
    np.testing.assert_allclose(y[keep][1500:], ref[1800:, 0], atol=2e-3 * np.abs(ref).max())
    # a sine: gain and phase of the model (first-order hold: no phase error)
    for f in (2.0, 8.0, 30.0):
        hp.reset()
        t = np.arange(8000) / fs
        out = hp.process(0, np.sin(2 * np.pi * f * t))[-4000:]
        X = np.c_[np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)][-4000:]
        c = np.linalg.lstsq(X, out, rcond=None)[0]
        want = complex(model.transmissibility(f, to="H"))
        assert abs(abs(complex(*c)) / abs(want) - 1) < (math.pi * f / fs) ** 2 / 3 + 1e-4
        assert abs(np.angle(complex(*c) / want)) < 1e-6
    # lost samples: NaN out at their place, the filter goes on
    hp.reset()
    v = np.sin(2 * np.pi * 5 * np.arange(200) / fs)
    v[50:53] = np.nan
    out = hp.process(0, v)
    assert np.isnan(out[50:53]).all() and np.isfinite(np.delete(out, [50, 51, 52])).all()


class FailingStream:
    """A RecordingStream whose every call fails (a viewer that went away, a full disk...)."""

    def __getattr__(self, name):
        def fail(*a, **k):
            raise ConnectionError(f"rerun {name} failed")
        return fail


def test_a_failing_view_never_reaches_the_engine(tmp_path):
    from protocols.engine import SweepEngine
    from protocols.plan import make_plan
    from protocols.spec import load_protocol
    from sinks.hdf5 import HDF5Sink
    from support.engine_fakes import FakeRig, ListSink, default_t
    p = load_protocol("quick")
    plan = make_plan(p)
    st = R.SessionStarted("s1", p.name, "2026-01-01T00:00:00+00:00", "0", 1000.0, "", "", "",
                          {}, tuple(s.to_dict() for s in plan))
    reported: list[str] = []
    view = RV.RerunSink(FailingStream(), on_error=reported.append)
    listing = ListSink()
    rig = FakeRig()
    eng = SweepEngine(rig, plan, [HDF5Sink(tmp_path / "r.h5"), view, listing], protocol=p,
                      predict=default_t, started=st)
    end = eng.run()
    assert end.status == "completed" and end.steps_completed == 5
    assert not rig.exciter.on and rig.exciter.actual == 0.0
    rec = read_recording(tmp_path / "r.h5")
    assert rec.status == "completed" and rec.steps.size == 5
    assert len(reported) == RV.MAX_ERRORS and view.disabled
    assert "view disabled" in reported[-1] and reported[0].startswith("view: SessionStarted")


def test_strict_mode_turns_a_malformed_batch_into_a_reported_error(tmp_path):
    import rerun as rr
    bad = R.RawBlock(0, 1000.0, np.zeros(100), np.zeros(99), 0.0, 0.0)   # head one short
    for strict in (True, False):
        stream = rr.RecordingStream("wbvlab-test")
        stream.set_sinks(rr.FileSink(str(tmp_path / f"x{strict}.rrd")))
        reported: list[str] = []
        sink = RV.RerunSink(stream, on_error=reported.append, strict=strict)
        sink.handle(bad)
        sink.close()
        if strict:                          # strict: rerun raises, the sink reports it
            assert len(reported) == 1 and reported[0].startswith("view: RawBlock")
        else:                               # not strict: rerun only warns and drops the rows
            assert reported == []


def test_no_display_means_no_viewer_and_one_line(tmp_path, capsys):
    assert not has_display({})
    assert not has_display({"DISPLAY": ":93"})          # no such X socket
    import io
    out = io.StringIO()
    v = open_view(ViewRequest(auto=True), out=out, env={})
    assert v.sink is None and len(out.getvalue().strip().splitlines()) == 1
    out = io.StringIO()
    v = open_view(ViewRequest(viewer=True, rrd=tmp_path / "a.rrd"), out=out, env={})
    assert v.sink is not None and "no display" in out.getvalue()     # the .rrd still comes
    v.close()


def _listening(port: int) -> list[str]:
    """Local addresses listening on ``port`` (IPv4 and IPv6), from /proc/net."""
    found = []
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for ln in lines:
            parts = ln.split()
            addr, p = parts[1].rsplit(":", 1)
            if int(p, 16) == port and parts[3] == "0A":
                found.append(addr)
    return found


def test_web_viewer_listens_on_loopback_only():
    import io
    out = io.StringIO()
    v = open_view(ViewRequest(web=True), out=out)
    try:
        assert v.url and v.url.startswith("http://127.0.0.1:")
        assert v.url in out.getvalue()
        web_port = int(v.url.split(":")[2].split("/")[0])
        grpc_port = int(v.url.rsplit("%3A", 1)[1].split("%2F")[0])
        for port in (web_port, grpc_port):
            addrs = _listening(port)
            assert addrs and all(a == "0100007F" for a in addrs), (port, addrs)
    finally:
        v.close()
    assert _listening(web_port) == [] and _listening(grpc_port) == []


def test_replay_of_a_recording_whose_writer_was_killed(tmp_path):
    proc = subprocess.Popen(sweep_cmd(tmp_path), env=env(tmp_path), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        h5 = wait_for_file(tmp_path, proc)
        deadline = time.monotonic() + 90
        while read_recording(h5).steps.size < 2:
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, 9)                     # kill -9 the writer (and its simulated rig)
        proc.wait()
    rec = read_recording(h5)
    assert rec.status == "running" and rec.steps.size >= 2
    out = tmp_path / "killed.rrd"
    r = subprocess.run([sys.executable, "-m", "wbvcli", "replay", str(h5), "--rrd", str(out)],
                       env=env(tmp_path), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "interrupted" in r.stdout and f"{rec.steps.size} steps" in r.stdout
    check_rrd_matches_hdf5(out, h5, ended=False)


# ---------------------------------------------------------------- wbv report, wbv export

def _wbv(tmp: Path, *args: str) -> subprocess.CompletedProcess:
    """`wbv ARGS` in this process (the same main() as the console script), output captured."""
    import contextlib
    import io
    from wbvcli.main import main
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in args])
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


@pytest.fixture(scope="module")
def group(followed):
    """The followed recording and two copies whose subjects respond 15 % more and less (for the
    group figure): records re-written through the real HDF5 writer."""
    import dataclasses
    from sinks.hdf5 import HDF5Sink
    from sinks.reader import records
    paths = [followed["h5"]]
    for k, scale in ((1, 1.15), (2, 0.85)):
        p = followed["tmp"] / f"group-{k}.h5"
        w = HDF5Sink(p)
        for r in records(followed["h5"]):
            if isinstance(r, R.StepResult):
                r = dataclasses.replace(r, transmissibility=r.transmissibility * scale)
            elif isinstance(r, R.SessionStarted):
                r = dataclasses.replace(r, subject_id=f"S{k}")
            w.handle(r)
        w.close()
        paths.append(p)
    return paths


def test_report_is_an_image_with_the_expected_axes(followed, tmp_path):
    from lab.report import make_figure
    import matplotlib.image
    out = tmp_path / "r.png"
    r = _wbv(tmp_path, "report", followed["h5"], "-o", out, "--variants", "1,3")
    assert r.returncode == 0, r.stderr
    img = matplotlib.image.imread(out)
    assert img.shape[0] > 1000 and img.shape[1] > 1000 and img[..., :3].std() > 0.05
    rec = read_recording(followed["h5"])
    fig = make_figure([rec], (1, 3))
    ax_t, ax_p, ax_l, ax_e = fig.axes[:4]
    assert [a.get_title(loc="left")[:3] for a in (ax_t, ax_p, ax_l, ax_e)] == \
        ["(a)", "(b)", "(c)", "(d)"]
    assert "|T|" in ax_t.get_ylabel() and "phase" in ax_p.get_ylabel()
    assert ax_p.get_xlabel() == "frequency (Hz)" and ax_t.get_xscale() == "log"
    assert "% of target" in ax_l.get_ylabel() and "action value" in ax_e.get_ylabel()
    assert {ln.get_label() for ln in ax_t.get_lines()} >= {"Model 1", "Model 3 (predicting)"}
    bars = ax_t.containers[0]                     # measured with error bars, k = 2
    order = np.argsort(rec.steps["frequency_hz"])
    np.testing.assert_allclose(bars.lines[0].get_ydata(), rec.steps["transmissibility"][order])
    caption = fig.axes[4].texts[0].get_text()
    for word in ("us-50th-male", "quick", rec.started_utc[:10], "SIM-EXCITER", "simulated rig"):
        assert word in caption
    tol = [p for p in ax_l.patches if "tolerance" in p.get_label()]
    assert tol and math.isclose(tol[0].get_extents().height, tol[0].get_extents().height)
    pdf = tmp_path / "r.pdf"
    assert _wbv(tmp_path, "report", followed["h5"], "-o", pdf).returncode == 0
    assert pdf.read_bytes()[:5] == b"%PDF-"


def test_group_report_draws_mean_and_extremes(group, tmp_path):
    from lab.report import make_figure
    recs = [read_recording(p) for p in group]
    fig = make_figure(recs)
    ax_t = fig.axes[0]
    labels = [ln.get_label() for ln in ax_t.get_lines()]
    mean = [ln for ln in ax_t.get_lines() if ln.get_label().startswith("group mean (n = 3)")]
    assert mean, labels
    steps = np.sort(recs[0].steps, order="frequency_hz")
    np.testing.assert_allclose(mean[0].get_ydata(), steps["transmissibility"], rtol=1e-12)
    ext = [c.get_label() for c in ax_t.containers]
    assert any("largest" in x and "S1" in x for x in ext) and any("smallest" in x and "S2" in x
                                                                for x in ext)
    r = _wbv(tmp_path, "report", *group, "-o", tmp_path / "g.png")
    assert r.returncode == 0, r.stderr


def test_report_and_export_refuse_bad_input_with_one_line(followed, tmp_path):
    for args in (("report", followed["h5"], "-o", tmp_path / "r.gif"),
                 ("report", tmp_path / "none.h5", "-o", tmp_path / "r.png"),
                 ("report", followed["h5"], "-o", tmp_path / "r.png", "--variants", "1,7"),
                 ("export", followed["h5"], "--mat", tmp_path / "x.txt"),
                 ("export", followed["h5"], "--csv", tmp_path / "no" / "such" / "dir"),
                 ("replay", followed["h5"], "--rrd", tmp_path / "x.txt")):
        r = _wbv(tmp_path, *args)
        assert r.returncode == 2 and r.stderr.count("\n") == 1, (args, r.stderr)
        assert r.stderr.startswith("wbv: error: ")
    assert not list(tmp_path.glob("r.*")) and not (tmp_path / "x.txt").exists()


def test_export_csv_and_mat_open_in_other_tools(followed, tmp_path):
    import csv
    import scipy.io
    rec = read_recording(followed["h5"], load_raw=True)
    assert _wbv(tmp_path, "export", followed["h5"], "--csv", tmp_path / "csv").returncode == 0
    with open(tmp_path / "csv" / "steps.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == rec.steps.size
    assert [float(r["frequency_hz"]) for r in rows] == list(rec.steps["frequency_hz"])
    assert [float(r["transmissibility_ratio"]) for r in rows] == list(rec.steps["transmissibility"])
    assert {"feet_m_s2_peak", "phase_deg", "u_phase_deg", "thd_head_fraction"} <= set(rows[0])
    with open(tmp_path / "csv" / "raw.csv", newline="", encoding="utf-8") as fh:
        raw = list(csv.reader(fh))
    assert raw[0] == ["sample_index", "rig_time_s", "feet_m_s2", "head_m_s2", "drive_v_peak",
                      "frequency_hz"]
    assert len(raw) - 1 == rec.n_samples
    np.testing.assert_array_equal(np.array([float(r[2]) for r in raw[1:]]), rec.feet_m_s2)
    with open(tmp_path / "csv" / "events.csv", newline="", encoding="utf-8") as fh:
        events = list(csv.DictReader(fh))
    assert [e["message"] for e in events] == [e.message for e in rec.events]
    with open(tmp_path / "csv" / "model_segments.csv", newline="", encoding="utf-8") as fh:
        segs = list(csv.DictReader(fh))
    assert [s["name"] for s in segs][:3] == ["H", "N", "UT"] and "mass_kg" in segs[0]

    mat = tmp_path / "rec.mat"
    assert _wbv(tmp_path, "export", followed["h5"], "--mat", mat).returncode == 0
    m = scipy.io.loadmat(mat, squeeze_me=True, struct_as_record=False)
    np.testing.assert_array_equal(m["steps"].frequency_hz, rec.steps["frequency_hz"])
    np.testing.assert_array_equal(m["steps"].transmissibility_ratio, rec.steps["transmissibility"])
    np.testing.assert_array_equal(m["raw"].head_m_s2, rec.head_m_s2)
    assert list(m["events"].message) == [e.message for e in rec.events]
    np.testing.assert_allclose(m["model"].natural_frequencies_hz,
                               rec.model_parameters["natural_frequencies_hz"])
    assert m["metadata"].subject_id == "us-50th-male" and m["model"].response.frequency_hz.size


def test_a_failing_view_in_a_sweep_becomes_events_and_the_recording_is_complete(
        tmp_path, monkeypatch):
    """wbv sweep's composition with a view whose every Rerun call fails: the sweep completes,
    the drive ends off, every step is recorded and the failures are warning events in it."""
    import lab.session
    from lab.options import SweepOptions
    from lab.view import View

    def failing_view(req, *, out=None, on_error=None, **kw):
        return View(FailingStream(), RV.RerunSink(FailingStream(), on_error=on_error))

    monkeypatch.setattr(lab.session, "open_view", failing_view)
    monkeypatch.setenv("WBVLAB_HOME", str(tmp_path / "home"))
    import io
    out, err = io.StringIO(), io.StringIO()
    code = lab.session.run_sweep(SweepOptions(
        subject="us-50th-male", protocol="quick", speed=10, yes=True, out_dir=tmp_path / "rec",
        no_view=False, rrd=tmp_path / "v.rrd"), out=out, err=err)
    assert code == 0, err.getvalue()
    (path,) = (tmp_path / "rec").glob("*.h5")
    rec = read_recording(path)
    assert rec.status == "completed" and rec.steps.size == 5
    warnings = [e for e in rec.events if e.kind == "warning" and e.message.startswith("view: ")]
    assert len(warnings) == RV.MAX_ERRORS and "view disabled" in warnings[-1].message
    assert [e for e in rec.events if e.kind == "drive"][-1].message.startswith("drive off")


def test_report_draws_saved_fits_and_the_prediction_band(followed, tmp_path):
    import shutil
    from lab.report import make_figure, read_fits
    rec_path = tmp_path / "fitted.h5"
    shutil.copy(followed["h5"], rec_path)
    r = _wbv(tmp_path, "fit", rec_path, "--save")
    assert r.returncode == 0, r.stderr
    rec = read_recording(rec_path)
    rec.fits = read_fits(rec_path)
    assert len(rec.fits) == 1 and rec.fits[0]["label"].startswith("damping fit /fits/1")
    ax_t = make_figure([rec], band=True).axes[0]
    assert any(ln.get_label().startswith("damping fit /fits/1") for ln in ax_t.get_lines())
    band = [c for c in ax_t.collections if c.get_label() == "5-95 % prediction band"]
    assert band


# ---------------------------------------------------------------- the prediction band

def static_bars(path: Path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(abscissa, values) of the static bar chart at ``entity`` of an .rrd."""
    for ch in RrdReader(str(path)).stream():
        if ch.entity_path == entity and ch.is_static:
            b = ch.to_record_batch()
            if "BarChart:values" in b.schema.names:
                return (np.asarray(b.column("BarChart:abscissa").to_pylist()[-1][0]["buffer"]),
                        np.asarray(b.column("BarChart:values").to_pylist()[-1][0]["buffer"]))
    raise AssertionError(f"no static bar chart at {entity}")


@pytest.mark.parametrize("which", ["live", "rrd"])
def test_band_rows_bracket_the_predicted_curve(followed, replayed, which):
    """A real sweep's plan carries the model's 5-95 % band (lab.inputs.with_band): the live
    file and the replay draw it at /transmissibility/predicted_p05 and _p95, one bar per step
    frequency, bracketing the prediction there."""
    rrd = followed["live"] if which == "live" else replayed["rrd"]
    rec = read_recording(followed["h5"])
    plan = sorted(rec.plan, key=lambda p: p["frequency_hz"])
    f_lo, lo = static_bars(rrd, RV.T_P05)
    f_hi, hi = static_bars(rrd, RV.T_P95)
    want_f = np.array([p["frequency_hz"] for p in plan])
    np.testing.assert_array_equal(f_lo, want_f)
    np.testing.assert_array_equal(f_hi, want_f)
    np.testing.assert_array_equal(lo, [p["predicted_p05"] for p in plan])
    np.testing.assert_array_equal(hi, [p["predicted_p95"] for p in plan])
    nominal = np.array([p["predicted_transmissibility"] for p in plan])
    assert np.all(lo <= nominal) and np.all(nominal <= hi) and np.all(hi - lo > 0.01 * nominal)
    # the drawn predicted curve (240 frequencies) runs between the band's rows as well
    f_pred, t_pred = static_bars(rrd, RV.T_PRED)
    t_at = np.interp(want_f, f_pred, t_pred)
    assert np.all(lo <= t_at * 1.01) and np.all(t_at <= hi * 1.01), (lo, t_at, hi)
    # and the band sits in the blueprint's |T| view (origin /transmissibility)
    assert RV.T_P05.startswith("/transmissibility/") and RV.T_P95 in RV.ENTITY_PATHS


def test_a_step_outside_the_band_is_an_event_in_the_view(tmp_path):
    """The engine's outside_band event (information) reaches /events and the recording."""
    from protocols.engine import SweepEngine
    from protocols.plan import make_plan
    from protocols.spec import load_protocol
    from sinks.hdf5 import HDF5Sink
    from support.engine_fakes import FakeRig, default_t
    import dataclasses
    p = load_protocol("quick")
    plan = list(make_plan(p))
    plan = [dataclasses.replace(s, predicted_p05=0.5 * abs(default_t(s.frequency_hz)),
                                predicted_p95=1.5 * abs(default_t(s.frequency_hz)))
            for s in plan]
    plan[2] = dataclasses.replace(plan[2], predicted_p05=20.0, predicted_p95=21.0)  # far off
    st = R.SessionStarted("s1", p.name, "2026-01-01T00:00:00Z", "0", 1000.0, "", "", "",
                          {}, tuple(s.to_dict() for s in plan))
    view = open_view(ViewRequest(rrd=tmp_path / "band.rrd"), strict=True)
    errors: list[str] = []
    view.sink.on_error = errors.append
    end = SweepEngine(FakeRig(), plan, [HDF5Sink(tmp_path / "r.h5"), view.sink], protocol=p,
                      predict=default_t, started=st).run()
    view.close()
    assert end.status == "completed" and errors == []
    rec = read_recording(tmp_path / "r.h5")
    outside = [e for e in rec.events if e.kind == "outside_band"]
    assert len(outside) == 1 and outside[0].message.startswith("step 3: |T|")
    got = read_rrd(tmp_path / "band.rrd")
    texts = [v[0] for v in got[RV.EVENTS]["cols"]["TextLog:text"]]
    lines = [t for t in texts if t.startswith("outside_band: ")]
    assert lines == [f"outside_band: {outside[0].message}"]
    i = texts.index(lines[0])
    assert got[RV.EVENTS]["t_ns"][i] == round(outside[0].rig_time_s * 1e9)
    f_lo, lo = static_bars(tmp_path / "band.rrd", RV.T_P05)
    assert lo[list(f_lo).index(plan[2].frequency_hz)] == 20.0
