"""The live view, sooner than the engine's block: the acquisition read in pieces, each piece
shown to the view as soon as it is read.

The engine reads blocks of ``EngineOptions.block_s`` (0.1 s): its safety checks, the
controller's heartbeat and the HDF5 recording run per block, and a block is handed to the sinks
only when its last sample has arrived, so the oldest sample of a block is already 0.1 s old when
the view gets it (live lag p50 about 160 ms at 1 kHz, against the goal of 100 ms). Making the
engine's block smaller would double the heartbeat polls and the HDF5 flushes of every sweep.

:class:`PreviewAcquisition` stands between the engine and the acquisition instead: it reads the
engine's block of ``n`` samples as consecutive reads of equal pieces of at most ``piece`` samples,
hands each piece to
``preview`` (the Rerun sink's :meth:`sinks.rerun_view.RerunSink.preview`) the moment it is read,
and returns to the engine the one block they make: the same samples, the same counts of lost
samples, the same clipping flag, the same timeouts (each read waits at most ``timeout_s``
without a frame, as the whole block did). The engine, its checks and the recording see exactly
what they saw before; the block comes no later (the view's Rerun calls, made per block in the
engine's loop before, now happen while the rest of the block is awaited, except the last
piece's, and the block's own record only queues its drive rows).

It pays only where a block takes long in wall time: :func:`live_preview` puts it in when a live
view is open and a piece of ``PREVIEW_WALL_S`` (20 ms of wall time) is shorter than the engine's
block, i.e. at below 5x real time (hardware always runs at 1x). Faster, a block takes 20 ms of
wall time or less anyway, and the engine reads as before.

A stream fault in the middle of a block (StreamLost, SensorFault...) raises to the engine as it
did; the pieces already shown then are in the view but not in the recording, exactly as the
samples of that unfinished block were lost to the recording before. ``preview`` must never
raise (the Rerun sink guards itself); anything it raises is swallowed here all the same.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import numpy as np

from daq.acquisition import Block

#: a piece of the engine's block is about this long in wall time (s)
PREVIEW_WALL_S = 0.02


class PreviewAcquisition:
    """The engine's acquisition, read in pieces of ``piece`` samples shown to ``preview``
    (see the module doc). Everything but :meth:`read_block` is the acquisition's own."""

    def __init__(self, acquisition: Any, preview: Callable[[Block], None], piece: int):
        if piece < 1:
            raise ValueError(f"piece must be >= 1 sample (got {piece})")
        self._acq = acquisition
        self._preview = preview
        self.piece = int(piece)

    @property
    def sample_rate_hz(self) -> float:
        return self._acq.sample_rate_hz

    def start(self) -> None:
        self._acq.start()

    def stop(self) -> None:
        self._acq.stop()

    def newest_sample(self) -> int:
        return self._acq.newest_sample()

    def __getattr__(self, name: str) -> Any:        # counters, bus_settings, close, time ...
        return getattr(self._acq, name)

    def read_block(self, n_samples: int, timeout_s: float = 1.0) -> Block:
        n = int(n_samples)
        if n <= self.piece:
            return self._show(self._acq.read_block(n, timeout_s=timeout_s))
        count = -(-n // self.piece)                  # pieces of equal size, none above piece
        edges = [round(i * n / count) for i in range(count + 1)]
        return join_blocks([self._show(self._acq.read_block(b - a, timeout_s=timeout_s))
                            for a, b in zip(edges[:-1], edges[1:])])

    def _show(self, block: Block) -> Block:
        try:
            self._preview(block)
        except Exception:  # noqa: BLE001 - the view never reaches the engine
            pass
        return block


def join_blocks(parts: list[Block]) -> Block:
    """Consecutive blocks as one (samples concatenated, losses added, clipping or-ed)."""
    first = parts[0]
    lost_by_node: dict = {}
    for p in parts:
        for node, k in p.lost_by_node.items():
            lost_by_node[node] = lost_by_node.get(node, 0) + k
    return dataclasses.replace(
        first, feet_m_s2=np.concatenate([p.feet_m_s2 for p in parts]),
        head_m_s2=np.concatenate([p.head_m_s2 for p in parts]),
        lost_samples=sum(p.lost_samples for p in parts),
        clipping=any(p.clipping for p in parts), lost_by_node=lost_by_node)


def preview_piece(sample_rate_hz: float, speed: float, block_samples: int,
                  wall_s: float = PREVIEW_WALL_S) -> int | None:
    """Samples per piece for a rig at ``speed`` x real time (a piece lasting ``wall_s`` of wall
    time), or None when that is no shorter than the engine's block of ``block_samples``."""
    if not math.isfinite(speed) or speed <= 0 or wall_s <= 0:
        return None
    piece = max(1, int(round(sample_rate_hz * wall_s * speed)))
    return piece if piece < block_samples else None


def live_preview(rig: Any, sink: Any, speed: float, block_s: float,
                 wall_s: float = PREVIEW_WALL_S) -> Any:
    """``rig`` as the engine should get it: its acquisition a :class:`PreviewAcquisition`
    showing pieces to ``sink.preview`` where that shortens the live lag (see the module doc),
    else ``rig`` itself. ``block_s``: the engine's block (``EngineOptions.block_s``)."""
    if sink is None or not hasattr(sink, "preview"):
        return rig
    fs = float(rig.acquisition.sample_rate_hz)
    piece = preview_piece(fs, speed, max(1, int(round(block_s * fs))), wall_s)
    if piece is None:
        return rig
    return RigWithPreview(rig, PreviewAcquisition(rig.acquisition, sink.preview, piece))


class RigWithPreview:
    """``rig`` with ``acquisition`` in its place; everything else is the rig's own."""

    def __init__(self, rig: Any, acquisition: PreviewAcquisition):
        self._rig = rig
        self.exciter, self.config = rig.exciter, rig.config
        self.acquisition = acquisition

    def __getattr__(self, name: str) -> Any:
        return getattr(self._rig, name)
