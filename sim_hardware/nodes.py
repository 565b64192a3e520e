"""The two accelerometer nodes' firmware: NODE_CMD handling, the sample counter, and packing
samples into the DBC's acceleration frames (layout checked against ``daq/accel.dbc`` by
``daq.frames.check_accel_layout``; STATUS and NODE_CMD go through cantools).

Sample clock: a node's sample 0 is the rig sample at which its START took effect (all nodes
addressed by one START restart at the same rig sample); frame j carries node samples 3j..3j+2
and ``seq = j mod 4096``. Only the rig's own sample rate is supported (SET_RATE to anything else
answers error 2).
"""
from __future__ import annotations

import numpy as np

from daq import frames as F


class Node:
    """One node's state. ``name`` is "feet" or "head"; times in rig seconds."""

    def __init__(self, db, name: str, node_id: int, message: str, sample_rate_hz: int):
        self.name = name
        self.node_id = node_id
        self.layout = F.check_accel_layout(db, message)
        self.status_msg = db.get_message_by_name(F.status_message_for(message))
        self.sample_rate_hz = sample_rate_hz
        self.streaming = False
        self.pending_start = False
        self.start_sample = 0          # rig sample index of node sample 0
        self.frames_sent = 0
        self._carry_raw = np.zeros(0, dtype=np.int16)
        self._carry_clip = np.zeros(0, dtype=bool)
        self.last_status_s = -1e9
        self.error = 0
        self.stopped_fault = False     # node_stop fault: silent

    def status_payload(self, fault: bool) -> tuple[int, bytes]:
        streaming = self.streaming or self.pending_start
        state = F.STATE_FAULT if fault else (F.STATE_STREAMING if streaming else F.STATE_IDLE)
        err = 3 if fault else self.error
        data = self.status_msg.encode({"state": state, "error": err,
                                       "sample_rate_hz": self.sample_rate_hz})
        return self.status_msg.frame_id, bytes(data)

    def command(self, command: int, rate_hz: int) -> None:
        """Apply a NODE_CMD addressed to this node (START takes effect at the next block)."""
        self.error = 0
        if command == F.CMD_START:
            self.pending_start = True
        elif command == F.CMD_STOP:
            self.streaming = self.pending_start = False
        elif command == F.CMD_SET_RATE:
            if rate_hz != self.sample_rate_hz:
                self.error = 2
        else:
            self.error = 1

    def begin_block(self, first_sample: int) -> None:
        if self.pending_start:
            self.pending_start = False
            self.streaming = True
            self.start_sample = first_sample
            self.frames_sent = 0
            self._carry_raw = self._carry_raw[:0]
            self._carry_clip = self._carry_clip[:0]

    def pack(self, raw: np.ndarray, clip: np.ndarray, fault: bool
             ) -> tuple[np.ndarray, np.ndarray, bytes]:
        """Samples of one batch → (frame indices, node sample index of each frame's a0, payloads)."""
        raw = np.concatenate([self._carry_raw, raw])
        clip = np.concatenate([self._carry_clip, clip])
        n = (raw.size // F.SAMPLES_PER_FRAME) * F.SAMPLES_PER_FRAME
        self._carry_raw, self._carry_clip = raw[n:], clip[n:]
        nf = n // F.SAMPLES_PER_FRAME
        idx = self.frames_sent + np.arange(nf)
        self.frames_sent += nf
        arr = np.zeros(nf, dtype=F.ACCEL_DTYPE)
        c = clip[:n].reshape(nf, F.SAMPLES_PER_FRAME).any(axis=1)
        arr["hdr"] = (idx % F.SEQ_MODULO) | (c.astype(np.int64) << 12) | (int(fault) << 13)
        arr["a"] = raw[:n].reshape(nf, F.SAMPLES_PER_FRAME)
        return idx, idx * F.SAMPLES_PER_FRAME, arr.tobytes()


def decode_node_cmd(db, data: bytes) -> tuple[int, int, int] | None:
    """(node, command, sample_rate_hz) of a NODE_CMD payload, or None if it does not decode."""
    try:
        d = db.get_message_by_name(F.NODE_CMD).decode(data, decode_choices=False)
    except Exception:  # noqa: BLE001 - a malformed frame from the bus is ignored, as a node would
        return None
    return int(d["node"]), int(d["command"]), int(d["sample_rate_hz"])
