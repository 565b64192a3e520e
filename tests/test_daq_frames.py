"""The bulk numpy decoder against cantools' decoding of the shipped DBC, and the seq unwrap."""
import numpy as np
import pytest

from daq import DaqError
from daq import frames as F

pytestmark = pytest.mark.timeout(30)


def test_bulk_decoder_matches_cantools_sample_by_sample():
    db = F.load_dbc()
    rng = np.random.default_rng(1)
    for name in ("FEET_ACCEL", "HEAD_ACCEL"):
        msg = db.get_message_by_name(name)
        layout = F.check_accel_layout(db, name)
        payloads = []
        for _ in range(2000):
            payloads.append(bytes(msg.encode({
                "seq": int(rng.integers(0, 4096)), "clipping": int(rng.integers(0, 2)),
                "sensor_fault": int(rng.integers(0, 2)), "reserved": int(rng.integers(0, 4)),
                **{f"a{k}": float(rng.integers(-32768, 32768)) * 0.001 for k in range(3)}})))
        payloads.append(bytes(msg.encode({"seq": 4095, "clipping": 1, "sensor_fault": 0, "reserved": 0,
                                          "a0": -32.768, "a1": 32.767, "a2": 0.0})))
        d = F.decode_accel(b"".join(payloads))
        for i, p in enumerate(payloads):
            ref = msg.decode(p, decode_choices=False, scaling=True)
            assert d.seq[i] == ref["seq"]
            assert d.clipping[i] == bool(ref["clipping"]) and d.fault[i] == bool(ref["sensor_fault"])
            for k in range(3):
                assert d.raw[i, k] * layout.scale_m_s2 + layout.offset_m_s2 == pytest.approx(ref[f"a{k}"], abs=1e-12)
        assert layout.scale_m_s2 == 0.001


def test_layout_check_refuses_a_dbc_the_fast_path_would_misread(tmp_path):
    base = F.DEFAULT_DBC.read_text()
    for old, new, match in ((" SG_ seq : 0|12@1+", " SG_ seq : 0|11@1+", "seq"),
                            (" SG_ a1 : 32|16@1- (0.001,0)", " SG_ a1 : 32|16@1- (0.002,0)", "scale"),
                            (" SG_ a2 : 48|16@1-", " SG_ a2 : 48|16@1+", "a2")):
        bad = tmp_path / "bad.dbc"
        bad.write_text(base.replace(old, new, 1))
        db = F.load_dbc(bad)
        with pytest.raises(DaqError, match=match):
            F.check_accel_layout(db, "FEET_ACCEL")
    F.check_accel_layout(db, "HEAD_ACCEL")  # untouched message still fine
    with pytest.raises(DaqError, match="no message"):
        F.check_accel_layout(db, "KNEE_ACCEL")


def test_unwrap_handles_wrap_duplicates_and_reordering():
    frames = np.array([0, 1, 2, 4094, 4095, 4096, 4097, 4097, 4099, 4098, 8200])
    seq = (frames % 4096).astype(np.uint16)
    out = F.unwrap_seq(seq[:3], -1)
    assert out.tolist() == [0, 1, 2]
    # continue a stream that already reached 4093
    out = F.unwrap_seq(seq[3:10], 4093)
    assert out.tolist() == [4094, 4095, 4096, 4097, 4097, 4099, 4098]
    assert F.unwrap_seq(np.array([5], np.uint16), -1).tolist() == [5]      # first frames lost


def test_node_cmd_encoding_matches_dbc():
    db = F.load_dbc()
    fid, data = F.encode_node_cmd(db, 255, F.CMD_SET_RATE, 1000)
    assert fid == 128 and data == bytes([255, 3, 0xE8, 0x03])
    assert F.status_message_for("HEAD_ACCEL") == "HEAD_STATUS"
