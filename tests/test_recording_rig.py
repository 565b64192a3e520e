"""Issue 9 item 6 on the real thing: a sweep on the simulated rig through the real drivers,
read back with plain h5py only - text attributes are str, wall-clock times in the documented
form, and the python-can settings the bus was really opened with (after python-can's own
configuration lookup: CAN_* environment variables, ~/.canrc) under /rig."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import uuid
from pathlib import Path

import h5py
import numpy as np
import pytest

from daq import Acquisition, NodeConfig
from support.engine_harness import tiny_protocol

REPO = Path(__file__).resolve().parents[1]
UTC_FORM = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ$")
NODES = {"feet": NodeConfig("FEET_ACCEL", 1), "head": NodeConfig("HEAD_ACCEL", 2)}


@pytest.mark.timeout(30)
def test_acquisition_reports_the_settings_after_python_cans_lookup(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))                  # ~/.canrc is read from here
    (tmp_path / ".canrc").write_text("[default]\nbitrate = 125000\nrx_queue_size = 5000\n")
    monkeypatch.setenv("CAN_BITRATE", "250000")                # the environment beats the file
    channel = f"t-{uuid.uuid4().hex}"
    acq = Acquisition({"interface": "virtual", "channel": channel}, None, NODES, 1000)
    try:
        s = acq.bus_settings
    finally:
        acq.close()
    assert s["interface"] == "virtual" and s["channel"] == channel
    assert s["bitrate"] == 250000 and s["rx_queue_size"] == 5000   # neither was in the rig config
    assert s["bus_class"] == "VirtualBus" and channel in s["channel_info"]
    # what the rig configuration gives explicitly wins over python-can's sources
    acq = Acquisition({"interface": "virtual", "channel": channel, "bitrate": 500000}, None, NODES, 1000)
    acq.close()
    assert acq.bus_settings["bitrate"] == 500000


@pytest.mark.timeout(120)
def test_sweep_recording_read_with_plain_h5py(tmp_path):
    prot = tiny_protocol(tmp_path, freqs=(5.0, 12.0), rest_after=10)
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(REPO), WBVLAB_HOME=str(tmp_path / "lab"),
               HOME=str(tmp_path), CAN_BITRATE="250000")
    p = subprocess.run([sys.executable, "-m", "wbvcli", "sweep", "--subject", "us-50th-male",
                        "--protocol", str(prot), "--speed", "20", "--yes", "--no-view",
                        "--out", str(out)], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=110)
    assert p.returncode == 0, p.stderr
    [path] = out.glob("*.h5")
    with h5py.File(path, "r") as f:
        a = f.attrs
        assert a["status"] == "completed" and a["format"] == "wbvlab.recording"
        assert a["subject_id"] == "us-50th-male" and a["end_reason"] != ""
        for name in ("started_utc", "ended_utc"):
            assert UTC_FORM.match(a[name]), (name, a[name])
        assert a["started_utc"] <= a["ended_utc"]
        walls = [w.decode() for w in f["events"]["wall_utc"] if w]
        assert walls and all(UTC_FORM.match(w) for w in walls), walls[:3]
        assert UTC_FORM.match(f["end"]["ended_utc"][0].decode())
        bus = f["rig/can_bus"].attrs
        assert bus["bitrate"] == 250000                        # from CAN_BITRATE only
        assert bus["interface"] == "socketcand" and bus["host"] == "127.0.0.1"
        assert isinstance(bus["channel_info"], str) and bus["bus_class"] == "SocketCanDaemonBus"
        settings = json.loads(f["rig/can_bus_json"][()])
        assert settings["bitrate"] == 250000 and settings["port"] == bus["port"]
        announced = json.loads(f["rig/source"][()])["can"]
        assert "bitrate" not in announced                      # the rig did not ask for one
        platform = json.loads(f["rig/source"][()])["platform"]   # its calibration, recorded
        assert platform["moving_mass_kg"] == 53.0 and platform["force_per_volt_N"] == 160.0
        assert np.all(f["steps"]["level_updates"] >= 0)
