"""Bad input never moves the platform, never crashes (issue 13). Through ``python3 -m wbvcli``,
every case of each kind ends with exit status 2 and one line ``wbv: error: ...`` naming the key,
no traceback, no raw control character, nothing on stdout (no session started: the rig never
moved) and nothing written to --out."""
from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys

from concurrent.futures import ThreadPoolExecutor

import h5py
import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
US = (REPO / "model" / "subjects" / "us-50th-male.toml").read_text(encoding="utf-8")
QUICK = (REPO / "protocols" / "quick.toml").read_text(encoding="utf-8")
RIG = (REPO / "daq" / "rig.example.toml").read_text(encoding="utf-8")
BIG = "9" * 400                     # beyond a float
HUGE = "9" * 5000                   # beyond Python's 4300-digit int conversion

pytestmark = pytest.mark.timeout(120)


def wbv(args: list[str], cwd: pathlib.Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, WBVLAB_HOME=str(cwd / "home"),
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "wbvcli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=100)


def edit(text: str, key: str, value: str) -> str:
    """``text`` with its first line ``key = ...`` set to ``key = value``."""
    new, n = re.subn(rf"(?m)^{re.escape(key)} = .*$", lambda m: f"{key} = {value}", text, count=1)
    assert n == 1, key
    return new


def assert_refused(proc: subprocess.CompletedProcess, out: pathlib.Path, words) -> str:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-3000:])
    assert len(lines) == 1 and lines[0].startswith("wbv: error: "), proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr and "\x1b" not in proc.stderr
    assert proc.stdout == "", proc.stdout                 # no session line: nothing moved
    assert not out.exists() or list(out.iterdir()) == [], list(out.iterdir())
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def sweep(tmp: pathlib.Path, *, subject: str | bytes = US, protocol: str | bytes = QUICK,
          rig: str | bytes | None = None, args: tuple[str, ...] = ()):
    """Write the files, run ``wbv sweep`` on them; (process, --out folder)."""
    for name, content in (("s.toml", subject), ("p.toml", protocol), ("rig.toml", rig)):
        if content is not None:
            data = content if isinstance(content, bytes) else content.encode("utf-8")
            (tmp / name).write_bytes(data)
    cmd = ["sweep", "--subject", "s.toml", "--protocol", "p.toml", "--out", "out", "--yes",
           "--no-view", *args]
    cmd += ["--rig", "rig.toml"] if rig is not None else ["--speed", "20"]
    return wbv(cmd, tmp), tmp / "out"


_RESULTS: dict[str, tuple] = {}


def refused_case(tmp_path_factory, table: dict, name: str, **fixed):
    """The (process, out) of case ``name`` of ``table``; the first call runs every case of the
    table at once (they are independent processes; this halves the wall time on 2 cores)."""
    key = f"{id(table)}:{name}"
    if key not in _RESULTS:
        def one(item):
            case, (kw, _) = item
            d = tmp_path_factory.mktemp(case)
            return f"{id(table)}:{case}", sweep(d, **{**fixed, **kw})
        with ThreadPoolExecutor(max_workers=3) as ex:
            _RESULTS.update(ex.map(one, table.items()))
    return _RESULTS[key]


# ------------------------------------------------------------------ 1. plausibility of a person

PERSONS = {  # name: (subject text, words the one line must hold)
    "mass_2kg": (edit(US, "mass_kg", "2"), ["s.toml: mass_kg:", "30-250 kg",
                                            "--allow-implausible mass_kg"]),
    "mass_1e9": (edit(US, "mass_kg", "1e9"), ["s.toml: mass_kg:", "30-250 kg"]),
    "waist_above_shoulder": (edit(US, "waist_height", "150.0"),
                             ["anthropometry_cm.waist_height", "70-140 cm"]),
    "armpit_above_shoulder": (edit(US, "armpit_height", "150.0"),
                              ["anthropometry_cm.armpit_height", "shoulder > armpit"]),
    "foot_length_500": (edit(US, "foot_length", "500"), ["anthropometry_cm.foot_length", "18-34 cm"]),
    "height_2000": (edit(US, "standing_height", "2000"),
                    ["anthropometry_cm.standing_height", "125-225 cm"]),
    "head_broader_than_long": (edit(US, "head_breadth", "19.9"),
                               ["anthropometry_cm.head_breadth", "a head is longer"]),
    "calf_thicker_than_thigh": (edit(US, "calf_circumference", "52"),
                                ["anthropometry_cm.calf_circumference", "thigh"]),
    "density": (edit(US, "mass_kg", "240"), ["s.toml: mass_kg:", "kg/m³",
                                             "--allow-implausible density"]),
    "segment_mass_1e6": (US + "\n[segments.CT]\nmass_kg = 1e6\n", ["segments.CT.mass_kg", "kg"]),
    "segment_stiffness_1e-9": (US + "\n[segments.CT]\nstiffness_kN_per_m = 1e-9\n",
                               ["segments.CT.stiffness_kN_per_m", "0.1-100000 kN/m"]),
    "damping_1e6": (US + "\n[damping_ratio]\nH = 1e6\n", ["damping_ratio.H", "0.0001-5"]),
    "model3_torso_5m": (US + "\n[model3]\ntorso_c_cm = 500\n", ["model3.torso_c_cm", "20-100 cm"]),
}


PERSONS = {name: (dict(subject=text), words) for name, (text, words) in PERSONS.items()}


@pytest.mark.parametrize("case", sorted(PERSONS))
def test_a_person_who_cannot_exist_is_refused_before_anything_moves(tmp_path_factory, case):
    assert_refused(*refused_case(tmp_path_factory, PERSONS, case), PERSONS[case][1])


def test_every_shipped_subject_is_plausible():
    from model import check_person, load_subject, shipped_subjects
    for sid, path in shipped_subjects().items():
        assert check_person(load_subject(path)) == [], sid


def test_a_research_exception_is_explicit_and_recorded(tmp_path):
    text = PERSONS["head_broader_than_long"][0]["subject"]
    p = tmp_path / "s.toml"
    p.write_text(text)
    proc = wbv(["model", "describe", str(p)], tmp_path)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and proc.stdout == ""
    ok = wbv(["model", "describe", str(p), "--allow-implausible", "anthropometry_cm.head_breadth"],
             tmp_path)
    assert ok.returncode == 0 and "implausible subject accepted" in ok.stderr, ok.stderr
    for bad in ("head", "anthropometry_cm.nose"):
        typo = wbv(["model", "describe", str(p), "--allow-implausible", bad], tmp_path)
        assert typo.returncode == 2 and typo.stderr.count("\n") == 1
        assert typo.stderr.startswith("wbv: error: --allow-implausible: ")
    # the sweep runs (or ends as a fault of the rig: either way it was allowed to start) and
    # its recording notes what was waived
    proc, out = sweep(tmp_path, subject=text, args=("--allow-implausible", "anthropometry_cm"))
    assert proc.returncode in (0, 3), proc.stderr
    assert "wbv: warning: implausible subject accepted" in proc.stderr
    (rec,) = out.glob("*.h5")
    with h5py.File(rec, "r") as f:
        noted = f["subject"].attrs["implausible_accepted_json"]
    assert "anthropometry_cm.head_breadth" in noted and "a head is longer" in noted


# ------------------------------------------------------------------ 2. protocol arithmetic

def _grid(start, stop, step, measure_s=1.0) -> str:
    text = QUICK.replace("values_hz = [4.0, 6.0, 10.0, 18.0, 30.0]",
                         f"start_hz = {start}\nstop_hz = {stop}\nstep_hz = {step}")
    return edit(text, "seconds", "0.5").replace("cycles = 10\nseconds = 1.0",
                                               f"cycles = 10\nseconds = {measure_s}")


ARITHMETIC = {
    "step_1e-300": (_grid(4.0, 30.0, 1e-300), ["frequencies.step_hz", "steps", "500"]),
    "step_1e-5": (_grid(4.0, 30.0, 1e-5), ["frequencies.step_hz", "2.6e+06 steps"]),
    "finer_than_resolution": (_grid(4.0, 5.0, 0.1), ["frequencies.step_hz", "finer than a "
                                                     "measurement resolves", "0.41 Hz"]),
    "stop_too_close": (_grid(4.0, 6.05, 1.0, measure_s=2.0), ["frequencies.stop_hz", "0.05 Hz"]),
    "too_long_for_a_session": (QUICK.replace(
        "values_hz = [4.0, 6.0, 10.0, 18.0, 30.0]",
        "values_hz = [" + ", ".join(str(4 + 0.5 * k) for k in range(60)) + "]").replace(
        "cycles = 10\nseconds = 1.0", "cycles = 10\nseconds = 500.0"),
        ["frequencies.values_hz", "8.36 h", "ceiling of 8 h"]),
}


ARITHMETIC = {name: (dict(protocol=text), ["p.toml: ", *words])
              for name, (text, words) in ARITHMETIC.items()}


@pytest.mark.parametrize("case", sorted(ARITHMETIC))
def test_protocol_arithmetic_is_refused(tmp_path_factory, case):
    assert_refused(*refused_case(tmp_path_factory, ARITHMETIC, case), ARITHMETIC[case][1])


# ------------------------------------------------------------------ 3. files and paths

LONG = "x" * 300 + ".toml"          # one component longer than a file system holds (255 bytes)
FILES = {  # name: (keyword arguments of sweep(), words)
    "subject_400_digits": (dict(subject=edit(US, "mass_kg", BIG)),
                           ["s.toml: mass_kg: must be finite", "400 digits"]),
    "subject_5000_digits": (dict(subject=edit(US, "mass_kg", HUGE)),
                            ["s.toml: toml: is not valid TOML", "4300 digits"]),
    "protocol_400_digits": (dict(protocol=edit(QUICK, "ramp_rate_v_per_s", BIG)),
                            ["p.toml: ramp_rate_v_per_s: must be finite"]),
    "protocol_400_digit_integer": (dict(protocol=edit(QUICK, "after_steps", BIG)),
                                   ["p.toml: rest.after_steps:", "ceiling"]),
    "protocol_5000_digits": (dict(protocol=edit(QUICK, "ramp_rate_v_per_s", HUGE)),
                             ["p.toml: file: is not valid TOML"]),
    "rig_400_digits": (dict(rig=edit(RIG, "bitrate", BIG)), ["rig.toml: can.bitrate: must be <="]),
    "rig_400_digit_passthrough": (dict(rig=RIG.replace("bitrate = 1000000", "bitrate = 1000000\n"
                                                       f"tty_baudrate = {BIG}")),
                                  ["rig.toml: can.tty_baudrate: must be <="]),
    "rig_5000_digits": (dict(rig=edit(RIG, "bitrate", HUGE)), ["rig.toml: file: is not valid TOML"]),
    "rig_platform_mass": (dict(rig=edit(RIG, "moving_mass_kg", "-53.0")),
                          ["rig.toml: platform.moving_mass_kg: must be > 0"]),
    "rig_not_utf8": (dict(rig=RIG.encode() + b"\nname = \"\xff\"\n"), ["rig.toml: file: is not UTF-8"]),
    "rig_binary": (dict(rig=b"\x7fELF\x02\x01\x01\x00" + bytes(range(256))),
                   ["rig.toml: file: is a binary file"]),
    "subject_binary": (dict(subject=b"\x89HDF\r\n\x1a\n\x00\x00"), ["s.toml: file: is a binary file"]),
    "protocol_not_utf8": (dict(protocol=QUICK.encode("utf-16")), ["p.toml: file: is"]),
    "subject_2MB": (dict(subject=US + "#" * 2_000_000), ["s.toml: file: is", "at most 1000000 bytes"]),
}


@pytest.mark.parametrize("case", sorted(FILES))
def test_file_errors_are_one_line(tmp_path_factory, case):
    assert_refused(*refused_case(tmp_path_factory, FILES, case), FILES[case][1])


@pytest.mark.parametrize("option", ["--subject", "--protocol", "--rig", "--sim-subject"])
def test_overlong_paths_are_one_line(tmp_path, option):
    args = {"--subject": "us-50th-male", "--protocol": "quick"}
    args[option] = LONG if option != "--protocol" else "d/" * 2100 + "p.toml"   # > PATH_MAX too
    cmd = ["sweep", *[x for kv in args.items() for x in kv], "--out", "out", "--yes", "--no-view"]
    proc = wbv(cmd, tmp_path)
    assert_refused(proc, tmp_path / "out", ["file: cannot read (File name too long)"])


# ------------------------------------------------------------------ 5. ids and printed texts

IDS = {  # name: (keyword arguments of sweep(), words)
    "id_300_chars": (dict(subject=edit(US, "id", '"' + "a" * 300 + '"')),
                     ["s.toml: id: is 300 bytes long in UTF-8; at most 200"]),
    "id_multibyte": (dict(subject=edit(US, "id", '"' + "é" * 150 + '"')), ["s.toml: id: is 300 bytes"]),
    "id_escape": (dict(subject=edit(US, "id", r'"a\u001b[2Jb"')),
                  ["s.toml: id: contains the control character U+001B at character 2"]),
    "id_newline": (dict(subject=edit(US, "id", r'"a\nsession completed: all steps completed"')),
                   ["s.toml: id: contains the control character U+000A"]),
    "id_bidi": (dict(subject=edit(US, "id", r'"abc\u202edcba"')), ["U+202E"]),
    "protocol_name_escape": (dict(protocol=edit(QUICK, "name", r'"q\u001b[31m"')),
                             ["p.toml: name: contains the control character U+001B"]),
    "rig_name_escape": (dict(rig=edit(RIG, "name", r'"rig\u001b]0;x\u0007"')),
                        ["rig.toml: name: contains the control character U+001B"]),
}


@pytest.mark.parametrize("case", sorted(IDS))
def test_ids_and_printed_texts_are_safe(tmp_path_factory, case):
    assert_refused(*refused_case(tmp_path_factory, IDS, case), IDS[case][1])


def test_a_path_with_control_characters_is_printed_escaped(tmp_path):
    proc = wbv(["sweep", "--subject", "\x1b[2Jnobody", "--protocol", "quick", "--out", "out",
                "--yes", "--no-view"], tmp_path)
    line = assert_refused(proc, tmp_path / "out", ["\\x1b[2Jnobody: file: not found"])
    assert "\x1b" not in line


# ------------------------------------------------------------------ 3. arguments (before the rig)

def _unwritable() -> str:
    """A folder even root cannot write in (sysfs), or skip."""
    probe = pathlib.Path("/sys/kernel")
    try:
        fd = os.open(probe / "wbv-probe", os.O_CREAT | os.O_WRONLY)
    except OSError:
        return str(probe / "wbv-recordings")
    os.close(fd)
    os.unlink(probe / "wbv-probe")
    pytest.skip("no folder that cannot be written on this machine")


@pytest.mark.parametrize("case", ["unwritable", "overlong", "not_a_folder", "speed_0",
                                  "speed_nan", "speed_text", "unknown_option"])
def test_argument_errors_are_one_line_before_the_rig(tmp_path, case):
    (tmp_path / "afile").write_text("x")
    out, extra, words = "out", [], []
    if case == "unwritable":
        out, words = _unwritable(), ["--out: ", "a recording cannot be written there"]
    elif case == "overlong":
        out, words = "r/" + "x" * 300, ["--out: ", "File name too long"]
    elif case == "not_a_folder":
        out, words = "afile", ["--out: afile exists and is not a folder"]
    elif case.startswith("speed"):
        extra = ["--speed", {"speed_0": "0", "speed_nan": "nan", "speed_text": "fast"}[case]]
        words = ["--speed"]
    else:
        extra, words = ["--colour", "red"], ["sweep: unrecognized arguments: --colour red",
                                             "(see wbv sweep --help)"]
    proc = wbv(["sweep", "--subject", "us-50th-male", "--protocol", "quick", "--out", out,
                "--yes", "--no-view", *extra], tmp_path)
    assert_refused(proc, tmp_path / "out", words)
    assert not (tmp_path / "r").exists()                # a folder made for nothing is removed


# ------------------------------------------------------------------ 4. a stuck sensor is named

def test_a_frozen_channel_trips_as_a_stuck_sensor_not_as_a_ratio():
    import numpy as np
    from daq.exciter import ExciterStatus
    from protocols.interfaces import Phase
    from protocols.safety import BlockContext, RatioLimit, SafetyFault
    fs, f = 1000.0, 6.0
    t = np.arange(2000) / fs
    feet = 2.94 * np.sin(2 * np.pi * f * t)
    head = 20.0 * feet                      # beyond the ratio 5 ...
    st = ExciterStatus(True, False, False, False, False, False, False)

    def trip(head):
        cond = RatioLimit(5.0)
        with pytest.raises(SafetyFault) as ei:
            for k in range(20):
                s = slice(100 * k, 100 * k + 100)
                cond.check(BlockContext(feet[s], head[s], fs, 100 * k, f, 1.0, 2.94,
                                        Phase.MEASURE, st, 0))
        return ei.value
    assert "head/feet ratio" in str(trip(head)) and trip(head).kind == "ratio_limit"
    frozen = head.copy()
    frozen[300:] = frozen[300]              # ... while the head sensor is frozen
    e = trip(frozen)
    assert e.kind == "sensor_stuck" and str(e).startswith("head sensor stuck: its last ")


# ------------------------------------------------------------------ 4. drive state unknown: NaN

@pytest.mark.timeout(90)
def test_a_dead_serial_line_records_the_drive_as_unknown_not_0_v(tmp_path):
    import numpy as np
    from sinks.reader import read_recording
    from support.engine_harness import run_in_process, tiny_protocol
    from test_safety_faults import inject_in_step2
    hook, state = inject_in_step2("serial_silence", {})
    out = run_in_process(tmp_path, tiny_protocol(tmp_path, measure_s=3.0), hook=hook, speed=10.0)
    assert out.ended.status == "aborted", out.ended
    if not state["done"]:
        pytest.skip(f"the session ended before the line went dead: {out.ended.reason}")
    assert "DeviceTimeout" in out.ended.reason, out.ended
    rec = read_recording(out.path)
    rec.load_raw()
    fault = next(e for e in rec.events if e.kind == "fault")
    after = rec.sample_index() > fault.data["front_sample"]
    drive = rec.drive_v_peak[after]
    assert drive.size > 0 and np.isnan(drive).any()         # unknown, while the line is dead
    assert not (drive == 0.0).any()                         # never claimed 0 V unconfirmed
    assert (rec.drive_v_peak[~after] > 0).any()             # the known drive before the fault
