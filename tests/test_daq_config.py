"""Rig configuration: the example file loads; every bad field is one RigConfigError line naming it."""
import json
import re
from pathlib import Path

import pytest

from daq import RigConfig, RigConfigError, load_rig_config
from daq.frames import DEFAULT_DBC
from wbvcli.errors import is_user_error

pytestmark = pytest.mark.timeout(30)
EXAMPLE = Path(__file__).resolve().parents[1] / "daq" / "rig.example.toml"


def test_example_file_loads_with_every_field():
    cfg = load_rig_config(EXAMPLE)
    assert cfg.exciter.url == "/dev/ttyUSB0" and cfg.exciter.timeout_s == 0.5
    assert (cfg.exciter.enable_line, cfg.exciter.enable_polarity) == ("rts", "high")
    assert cfg.can == {"interface": "slcan", "channel": "/dev/ttyACM0", "bitrate": 1000000}
    assert cfg.nodes["head"].sensitivity_correction == 1.013 and cfg.nodes["head"].node_id == 2
    assert cfg.nodes["feet"].calibration_date == "2026-03-02"
    assert cfg.limits.max_drive_v_peak == 4.0 and cfg.limits.platform_lever_ratio == 4.0
    assert cfg.sample_rate_hz == 1000 and cfg.stuck_samples == 200 and cfg.dbc_path == DEFAULT_DBC
    assert cfg.source == EXAMPLE.read_text() and cfg.name.startswith("WBV rig 1")
    p = cfg.platform
    assert (p.moving_mass_kg, p.stiffness_N_per_m, p.damping_N_s_per_m, p.force_per_volt_N,
            p.relative_uncertainty, p.calibration_date) == (53.0, 32000.0, 300.0, 160.0, 0.05,
                                                            "2026-03-02")


def test_rig_file_without_platform_works_as_before(tmp_path):
    text = EXAMPLE.read_text()
    p = tmp_path / "rig.toml"
    p.write_text(text[:text.index("\n[platform]")] + "\n")
    cfg = load_rig_config(p)
    assert cfg.platform is None and cfg.limits.max_drive_v_peak == 4.0


def edit(text, old, new):
    assert re.search(old, text, flags=re.M), old
    return re.sub(old, new, text, count=1, flags=re.M)


CASES = [  # (regex to replace, replacement, expected field, reason fragment)
    (r'^url = .*$', '', "exciter.url", "missing"),
    (r'^url = .*$', 'url = ""', "exciter.url", "empty"),
    (r'^url = .*$', 'url = 5', "exciter.url", "must be a string"),
    (r'^backend = .*$', 'backend = "telnet"', "exciter.backend", "unknown backend"),
    (r'^timeout_s = .*$', 'timeout_s = 0', "exciter.timeout_s", "> 0"),
    (r'^timeout_s = .*$', 'timeout_s = "fast"', "exciter.timeout_s", "a number"),
    (r'^slew_v_per_s = .*$', 'slew_v_per_s = 50.0', "exciter.slew_v_per_s", "<= 20"),
    (r'^watchdog_s = .*$', 'watchdog_s = 0.05', "exciter.watchdog_s", "0 (off)"),
    (r'^watchdog_s = .*$', 'watchdog_s = 2.0\nwatchdog = 1', "exciter.watchdog", "unknown field"),
    (r'^interface = "slcan".*$', 'interface = "slcann"', "can.interface", "not a python-can interface"),
    (r'^interface = "slcan".*$', 'interface = "udp_multicast"', "can.interface", "loopback"),
    (r'^interface = "slcan".*$', '', "can.interface", "missing"),
    (r'^channel = "/dev/ttyACM0".*$', '', "can.channel", "missing"),
    (r'^bitrate = .*$', 'bitrate = 1e6', "can.bitrate", "an integer"),
    (r'^bitrate = .*$', 'bitrate = true', "can.bitrate", "an integer"),
    (r'^bitrate = .*$', 'bitrate = [1]', "can.bitrate", "an integer"),
    (r'^stream_timeout_s = .*$', 'stream_timeout_s = -1', "acquisition.stream_timeout_s", "> 0"),
    (r'^stuck_s = .*$', 'stuck = 0.2', "acquisition.stuck", "unknown field"),
    (r'^message = "FEET_ACCEL".*$', 'message = "KNEE_ACCEL"', "nodes.feet.message", "no message"),
    (r'^message = "FEET_ACCEL".*$', 'message = "HEAD_ACCEL"', "nodes.head.message", "must differ"),
    (r'^node_id = 1 .*$', 'node_id = 0', "nodes.feet.node_id", ">= 1"),
    (r'^node_id = 1 .*$', '', "nodes.feet.node_id", "missing"),
    (r'^sample_rate_hz = 1000 .*$', 'sample_rate_hz = 500', "nodes.head.sample_rate_hz", "one sample clock"),
    (r'^sample_rate_hz = 1000 .*$', 'sample_rate_hz = 1000.5', "nodes.feet.sample_rate_hz", "an integer"),
    (r'^sensitivity_correction = 1.0 .*$', 'sensitivity_correction = 3.0', "nodes.feet.sensitivity_correction", "<= 2"),
    (r'^sensitivity_correction = 1.0 .*$', 'sensitivity_correction = nan', "nodes.feet.sensitivity_correction", "finite"),
    (r'^calibration_date = 2026-03-02 .*$', 'calibration_date = "March"', "nodes.feet.calibration_date", "YYYY-MM-DD"),
    (r'^sensor_serial = "PCB.*$', 'sensor_serial = "x"\nsensitivity = 1.0', "nodes.feet.sensitivity", "unknown field"),
    (r'^\[nodes.head\]$', '[nodes.knee]', "nodes.knee", "unknown field"),
    (r'^max_drive_v_peak = .*$', 'max_drive_v_peak = 12.0', "limits.max_drive_v_peak", "<= 10"),
    (r'^max_drive_v_peak = .*$', 'max_drive_v_peak = 0', "limits.max_drive_v_peak", "> 0"),
    (r'^max_drive_v_peak = .*$', '', "limits.max_drive_v_peak", "missing"),
    (r'^max_displacement_m_peak = .*$', 'max_displacement_m_peak = -0.01', "limits.max_displacement_m_peak", "> 0"),
    (r'^platform_lever_ratio = .*$', 'platform_lever_ratio = 0', "limits.platform_lever_ratio", "> 0"),
    (r'^max_frequency_hz = .*$', 'max_frequency_hz = 0.7', "limits.max_frequency_hz", ">= limits.min_frequency_hz"),
    (r'^max_frequency_hz = .*$', 'max_frequency_hz = 500.0', "limits.max_frequency_hz", "<= 200"),
    (r'^max_feet_m_s2_peak = .*$', 'max_feet_m_s2_peak = 4.9\nmax_head_g = 1', "limits.max_head_g", "unknown field"),
    (r'^# dbc = .*$', 'dbc = "nope.dbc"', "dbc", "no such file"),
    (r'^name = .*$', 'name = "x"\ncolour = "red"', "colour", "unknown field"),
    (r'^\[limits\]$', '[limitz]', "limitz", "unknown field"),
    (r'^moving_mass_kg = .*$', 'moving_mass_kg = 0', "platform.moving_mass_kg", "> 0"),
    (r'^moving_mass_kg = .*$', '', "platform.moving_mass_kg", "missing"),
    (r'^stiffness_N_per_m = .*$', 'stiffness_N_per_m = -1.0', "platform.stiffness_N_per_m", ">= 0"),
    (r'^stiffness_N_per_m = .*$', 'stiffness_N_per_m = 1e8', "platform.stiffness_N_per_m",
     "above the exciter's 200 Hz"),
    (r'^damping_N_s_per_m = .*$', 'damping_N_s_per_m = inf', "platform.damping_N_s_per_m", "finite"),
    (r'^force_per_volt_N = .*$', 'force_per_volt_N = "160 N/V"', "platform.force_per_volt_N", "a number"),
    (r'^relative_uncertainty = .*$', 'relative_uncertainty = 5', "platform.relative_uncertainty", "<= 1"),
    (r'^calibration_date = 2026-03-02 # optional.*$', 'calibration_date = "yesterday"',
     "platform.calibration_date", "YYYY-MM-DD"),
    (r'^\[platform\].*$', '[platform]\nmass_kg = 53.0', "platform.mass_kg", "unknown field"),
]


@pytest.mark.parametrize("old, new, field, reason", CASES, ids=[c[2] + ":" + c[3] for c in CASES])
def test_every_bad_field_is_one_line_naming_it(tmp_path, old, new, field, reason):
    p = tmp_path / "rig.toml"
    p.write_text(edit(EXAMPLE.read_text(), old, new))
    with pytest.raises(RigConfigError) as ei:
        load_rig_config(p)
    msg = str(ei.value)
    assert is_user_error(ei.value) and "\n" not in msg
    assert msg.startswith(f"{p}: {field}: "), msg
    assert reason in msg, msg


def test_missing_table_and_unreadable_files(tmp_path):
    p = tmp_path / "rig.toml"
    text = EXAMPLE.read_text()
    p.write_text(text[:text.index("[limits]")])
    with pytest.raises(RigConfigError, match=r": limits: missing$"):
        load_rig_config(p)
    p.write_text("[exciter\nurl=1")
    with pytest.raises(RigConfigError, match="not valid TOML"):
        load_rig_config(p)
    with pytest.raises(RigConfigError, match="cannot read"):
        load_rig_config(tmp_path / "absent.toml")


def test_relative_dbc_and_pass_through_can_keys(tmp_path):
    (tmp_path / "my.dbc").write_text(DEFAULT_DBC.read_text())
    text = edit(EXAMPLE.read_text(), r'^# dbc = .*$', 'dbc = "my.dbc"')
    text = edit(text, r'^bitrate = .*$', 'bitrate = 500000\ntty_baudrate = 921600')
    p = tmp_path / "rig.toml"
    p.write_text(text)
    cfg = load_rig_config(p)
    assert cfg.dbc_path == tmp_path / "my.dbc"
    assert cfg.can["tty_baudrate"] == 921600 and cfg.can["bitrate"] == 500000


ANN = {"serial_port": "/dev/pts/7", "can": {"interface": "socketcand", "channel": "can0",
                                            "host": "127.0.0.1", "port": 29536},
       "dbc": str(DEFAULT_DBC),
       "nodes": {"feet": {"message": "FEET_ACCEL", "sample_rate_hz": 1000.0},
                 "head": {"message": "HEAD_ACCEL", "sample_rate_hz": 1000, "node_id": 2,
                          "status_message": "HEAD_STATUS"}},
       "limits": {"max_drive_v_peak": 8.0, "max_displacement_m_peak": 0.025},
       "identity": "wbvlab,SIM-EXCITER-4L,SIM00001,1.0"}


def test_from_announcement():
    cfg = RigConfig.from_announcement(json.loads(json.dumps(ANN)))
    assert cfg.exciter.url == "/dev/pts/7"
    assert cfg.can == ANN["can"]
    assert cfg.nodes["feet"].node_id == 1 and cfg.nodes["head"].status_message == "HEAD_STATUS"
    assert cfg.sample_rate_hz == 1000 and cfg.limits.max_drive_v_peak == 8.0
    assert cfg.limits.platform_lever_ratio == 1.0
    assert cfg.identity == ANN["identity"] and json.loads(cfg.source) == ANN
    assert cfg.platform is None                   # an announcement without one
    ann = {**json.loads(json.dumps(ANN)), "platform": dict(PLATFORM)}
    p = RigConfig.from_announcement(ann).platform
    assert (p.moving_mass_kg, p.stiffness_N_per_m, p.damping_N_s_per_m, p.force_per_volt_N,
            p.relative_uncertainty) == (53.0, 32000.0, 300.0, 160.0, 0.05)


PLATFORM = {"moving_mass_kg": 53.0, "stiffness_N_per_m": 32000.0, "damping_N_s_per_m": 300.0,
            "force_per_volt_N": 160.0}


@pytest.mark.parametrize("mutate, field", [
    (lambda a: a.pop("serial_port"), "serial_port"),
    (lambda a: a["can"].pop("interface"), "can.interface"),
    (lambda a: a["nodes"].pop("head"), "nodes.head"),
    (lambda a: a["nodes"]["feet"].pop("message"), "nodes.feet.message"),
    (lambda a: a["limits"].pop("max_drive_v_peak"), "limits.max_drive_v_peak"),
    (lambda a: a["limits"].update(max_drive_v_peak=99.0), "limits.max_drive_v_peak"),
    (lambda a: a.update(dbc="/nonexistent.dbc"), "dbc"),
    (lambda a: a.update(colour="red"), "colour"),
    (lambda a: a.update(platform={**PLATFORM, "force_per_volt_N": 0.0}), "platform.force_per_volt_N"),
    (lambda a: a.update(platform={k: v for k, v in PLATFORM.items() if k != "damping_N_s_per_m"}),
     "platform.damping_N_s_per_m"),
])
def test_bad_announcement_names_the_field(mutate, field):
    ann = json.loads(json.dumps(ANN))
    mutate(ann)
    with pytest.raises(RigConfigError) as ei:
        RigConfig.from_announcement(ann)
    assert str(ei.value).startswith(f"sim-rig announcement: {field}"), str(ei.value)
