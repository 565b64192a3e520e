"""Receive state of one accelerometer node: places bulk-decoded frames at their sample index
(3*unwrapped(seq)+k) and hands out samples in order, with NaN where a frame never came.

Counting (exact, per node): ``frames`` received (unique, placed), ``lost_frames`` /
``lost_samples`` delivered as NaN (a frame is counted when its last sample is delivered),
``duplicate_frames`` (same frame index again: the first copy is kept), ``late_frames``
(arrived after its samples had been delivered: ignored). Flags checked per batch, before any
sample is placed: sensor_fault bit -> SensorFault, clipping bit -> SensorClipping (unless only
flagged), ``stuck_samples`` consecutive bit-identical raw samples -> SensorFault.
"""
from __future__ import annotations

import numpy as np

from daq import frames as F
from daq.errors import SensorClipping, SensorFault


class NodeStream:
    """Per-node receive state: samples not yet delivered, from sample index ``base`` on."""

    def __init__(self, role: str, layout: F.AccelLayout, correction: float):
        self.role, self.layout = role, layout
        self.gain = layout.scale_m_s2 * correction
        self.offset = layout.offset_m_s2 * correction
        self.reset()

    def reset(self) -> None:
        self.prev_frame = -1
        self.newest_frame = -1
        self.vals = np.full(4096, np.nan)
        self.have = np.zeros(4096, bool)
        self.clip = np.zeros(4096, bool)
        self.last_raw, self.run = None, 0
        self.counters = dict(frames=0, lost_frames=0, lost_samples=0, duplicate_frames=0, late_frames=0)

    @property
    def newest_sample(self) -> int:
        return 3 * self.newest_frame + 2

    def _ensure(self, size: int) -> None:
        if size > self.vals.size:
            n = max(size, 2 * self.vals.size)
            for name, fill in (("vals", np.nan), ("have", False), ("clip", False)):
                old = getattr(self, name)
                new = np.full(n, fill, dtype=old.dtype)
                new[:old.size] = old
                setattr(self, name, new)

    def drain(self, items: list, base: int, stuck_samples: int, raise_clipping: bool) -> int:
        """Decode and place payloads ``items`` (arrival order); returns how many were taken."""
        if not items:
            return 0
        d = F.decode_accel(b"".join(items))
        if d.fault.any():
            raise SensorFault(self.role, "sensor_fault bit set in its frames")
        if raise_clipping and d.clipping.any():
            raise SensorClipping(self.role)
        if d.clipping.any():  # a saturated sensor repeats its range value: that is not "stuck"
            self.last_raw, self.run = None, 0
        else:
            self._check_stuck(d.raw.reshape(-1), stuck_samples)
        fr = F.unwrap_seq(d.seq, self.prev_frame)
        self.prev_frame = int(fr[-1])
        f0, n = int(fr[0]), fr.size
        if f0 > self.newest_frame and 3 * f0 >= base and int(fr[-1]) - f0 == n - 1 \
                and (n == 1 or bool(np.all(np.diff(fr) == 1))):
            # the usual case: consecutive frames after all placed ones, none late: the general
            # placement below gives exactly this, with slices instead of sorting and indexing
            i0 = 3 * f0 - base
            self._ensure(i0 + 3 * n)
            self.vals[i0:i0 + 3 * n] = d.raw.reshape(-1) * self.gain + self.offset
            self.have[i0:i0 + 3 * n] = True
            self.clip[i0:i0 + 3 * n] = np.repeat(d.clipping, 3)
            self.counters["frames"] += n
            self.newest_frame = int(fr[-1])
            return len(items)
        uniq, first = np.unique(fr, return_index=True)
        self.counters["duplicate_frames"] += fr.size - uniq.size
        late = 3 * uniq + 2 < base
        self.counters["late_frames"] += int(late.sum())
        keep = first[~late]
        fr, raw, clip = fr[keep], d.raw[keep], d.clipping[keep]
        if fr.size == 0:
            return len(items)
        idx = (3 * fr[:, None] + np.arange(3)).reshape(-1) - base
        ok = idx >= 0
        idx, raw, clip3 = idx[ok], raw.reshape(-1)[ok], np.repeat(clip, 3)[ok]
        self._ensure(int(idx.max()) + 1)
        dup = self.have[idx]
        if dup.any():  # whole frames already there: keep the first copy
            self.counters["duplicate_frames"] += np.unique((idx[dup] + base) // 3).size
            idx, raw, clip3 = idx[~dup], raw[~dup], clip3[~dup]
        self.vals[idx] = raw * self.gain + self.offset
        self.have[idx] = True
        self.clip[idx] = clip3
        self.counters["frames"] += np.unique((idx + base) // 3).size
        self.newest_frame = max(self.newest_frame, int(fr.max()))
        return len(items)

    def _check_stuck(self, flat: np.ndarray, stuck_samples: int) -> None:
        change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
        bounds = np.concatenate(([0], change, [flat.size]))
        lengths = np.diff(bounds)
        if self.last_raw is not None and flat[0] == self.last_raw:
            lengths[0] += self.run
        if lengths.max() >= stuck_samples:
            raise SensorFault(self.role, f"stuck: {int(lengths.max())} consecutive identical samples")
        self.last_raw, self.run = int(flat[-1]), int(lengths[-1])

    def take(self, base: int, n: int) -> tuple[np.ndarray, int, bool]:
        """Remove samples base..base+n-1: (values with NaN for lost, lost count, any clipping)."""
        self._ensure(n)
        vals = self.vals[:n].copy()
        have = self.have[:n]
        lost = n - int(have.sum())
        last_of_frame = (np.arange(base, base + n) % 3) == 2
        self.counters["lost_samples"] += lost
        self.counters["lost_frames"] += int((last_of_frame & ~have).sum())
        clip = bool(self.clip[:n].any())
        self.vals, self.have, self.clip = self.vals[n:], self.have[n:], self.clip[n:]
        self._ensure(4096)
        return vals, lost, clip
