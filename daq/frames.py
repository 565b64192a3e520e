"""CAN frames of the accelerometer nodes: the DBC (``daq/accel.dbc``, the one definition) read
with cantools, plus a bulk numpy decoder of the acceleration frames for the receive path.

The bulk decoder assumes the layout the shipped DBC gives (little-endian: ``seq`` bits 0-11,
``clipping`` bit 12, ``sensor_fault`` bit 13, ``a0``/``a1``/``a2`` signed 16 bit at bits 16/32/48,
linear scale to m/s², 8 bytes). :func:`check_accel_layout` verifies that against the DBC actually
loaded and refuses a DBC that differs, so the fast path can never silently disagree with it;
tests check it against cantools' decoding sample by sample.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cantools
import numpy as np

from daq.errors import DaqError

DEFAULT_DBC = Path(__file__).with_name("accel.dbc")
SAMPLES_PER_FRAME = 3
SEQ_MODULO = 4096
NODE_CMD = "NODE_CMD"
NODE_ALL = 255
CMD_START, CMD_STOP, CMD_SET_RATE = 1, 2, 3
STATE_IDLE, STATE_STREAMING, STATE_FAULT = 0, 1, 2
STATUS_ERRORS = {0: "none", 1: "bad command", 2: "unsupported sample rate", 3: "sensor fault"}

#: one acceleration frame as numpy sees its 8 bytes
ACCEL_DTYPE = np.dtype([("hdr", "<u2"), ("a", "<i2", (SAMPLES_PER_FRAME,))])
_SEQ_MASK, _CLIP_BIT, _FAULT_BIT = 0x0FFF, 1 << 12, 1 << 13

_EXPECTED = {  # signal: (start bit, length, signed)
    "seq": (0, 12, False), "clipping": (12, 1, False), "sensor_fault": (13, 1, False),
    "a0": (16, 16, True), "a1": (32, 16, True), "a2": (48, 16, True),
}


def load_dbc(path: str | Path | None = None) -> cantools.database.can.Database:
    """Load the DBC (default: the shipped ``daq/accel.dbc``)."""
    path = Path(path) if path is not None else DEFAULT_DBC
    try:
        return cantools.database.load_file(str(path), database_format="dbc")
    except (OSError, cantools.database.UnsupportedDatabaseFormatError, ValueError) as exc:
        raise DaqError(f"dbc {path}: cannot load: {exc}") from exc


@dataclass(frozen=True)
class AccelLayout:
    """What the bulk decoder needs of one acceleration message. Units: m/s² per LSB."""

    frame_id: int
    name: str
    scale_m_s2: float
    offset_m_s2: float


def check_accel_layout(db, message_name: str) -> AccelLayout:
    """Verify the DBC message has the layout :func:`decode_accel` assumes; DaqError otherwise."""
    try:
        msg = db.get_message_by_name(message_name)
    except KeyError:
        raise DaqError(f"dbc: no message {message_name!r}") from None
    if msg.length != 8 or msg.is_extended_frame:
        raise DaqError(f"dbc: message {message_name}: must be an 8-byte standard frame")
    sigs = {s.name: s for s in msg.signals}
    for name, (start, length, signed) in _EXPECTED.items():
        s = sigs.get(name)
        if s is None or (s.start, s.length, s.is_signed, s.byte_order) != (start, length, signed, "little_endian"):
            raise DaqError(f"dbc: message {message_name}: signal {name} is not {length} bit "
                           f"{'signed' if signed else 'unsigned'} little-endian at bit {start}")
    scales = {(sigs[f"a{k}"].scale, sigs[f"a{k}"].offset) for k in range(SAMPLES_PER_FRAME)}
    if len(scales) != 1:
        raise DaqError(f"dbc: message {message_name}: a0..a2 must share one scale and offset")
    scale, offset = scales.pop()
    return AccelLayout(msg.frame_id, message_name, float(scale), float(offset))


@dataclass
class DecodedFrames:
    """A batch of acceleration frames decoded in bulk (arrays of one length n)."""

    seq: np.ndarray        # uint16 (n,), frame counter modulo 4096
    clipping: np.ndarray   # bool (n,)
    fault: np.ndarray      # bool (n,)
    raw: np.ndarray        # int16 (n, 3), the samples as sent (LSB)


def decode_accel(payloads: bytes | bytearray) -> DecodedFrames:
    """Decode concatenated 8-byte acceleration payloads at once (see module docstring)."""
    arr = np.frombuffer(payloads, dtype=ACCEL_DTYPE)
    hdr = arr["hdr"]
    return DecodedFrames(hdr & _SEQ_MASK, (hdr & _CLIP_BIT) != 0, (hdr & _FAULT_BIT) != 0, arr["a"])


def unwrap_seq(seq: np.ndarray, prev_frame: int) -> np.ndarray:
    """Unwrapped frame indices of ``seq`` (modulo 4096), continuing from ``prev_frame``.

    Each frame is placed within -2048..+2047 frames of the one before it, so duplicates and
    frames a little out of order land where they belong; a gap of 2048 frames or more (6144
    samples) between two received frames of one node cannot be told from wraparound.
    """
    if seq.size == 0:
        return np.empty(0, dtype=np.int64)
    s = seq.astype(np.int64)
    prev_mod = prev_frame % SEQ_MODULO
    d = np.diff(s, prepend=prev_mod)
    d = (d + SEQ_MODULO // 2) % SEQ_MODULO - SEQ_MODULO // 2
    return prev_frame + np.cumsum(d)


def encode_node_cmd(db, node: int, command: int, sample_rate_hz: int = 0) -> tuple[int, bytes]:
    """(arbitration id, payload) of a NODE_CMD frame."""
    msg = db.get_message_by_name(NODE_CMD)
    data = msg.encode({"node": node, "command": command, "sample_rate_hz": int(sample_rate_hz)})
    return msg.frame_id, bytes(data)


def status_message_for(message_name: str) -> str:
    """The status message of a node whose acceleration message is ``message_name``."""
    base = message_name[:-len("_ACCEL")] if message_name.endswith("_ACCEL") else message_name
    return f"{base}_STATUS"
