"""HDF5Sink: writes a session's records to one HDF5 file while the sweep runs.

Layout and guarantees: ``docs/recording-format.md`` (names and types in :mod:`sinks.layout`).

Durability: the file is created on the SessionStarted record with every group, dataset and
attribute it will ever have, then switched to SWMR mode (single writer, multiple readers). From
then on the writer only appends rows to resizable datasets and rewrites attributes in place,
and calls ``flush()`` after every StepResult, Event, ExposureSummary and SessionEnded and
after every raw write. A ``kill -9`` at any moment therefore leaves a file that opens (with
``swmr=True``, or after ``h5clear -s``) and holds every step whose ``handle()`` had returned.

Text attributes are variable-length UTF-8 (they read back as ``str`` with plain h5py). The three
rewritten at the end (``end_reason``, ``ended_utc``, ``status``) live in HDF5's global heap,
which SWMR does not order against the attribute: a kill inside their rewrite can leave the one
being rewritten unreadable (measured: 2 of 200 kills landing inside such rewrites; nothing else
in the file was touched). So the ``/end`` row, fixed-size and SWMR-safe, is written and flushed
first and is the crash-safe copy; :mod:`sinks.reader` falls back to it. Wall-clock times are
written in the one form of :func:`sinks.layout.utc_text` (``2026-12-14T14:00:00Z``).

Acquisition path: ``handle(RawBlock)`` only copies the two arrays into a buffer; the buffer is
written (and flushed) once it holds ``raw_flush_s`` of rig time (and at least ``raw_min_wall_s``
of wall time has passed since the last raw write, which only matters above ``--speed 5``: it
bounds the flush overhead of fast simulated sweeps), and always, in a flush of its own, before
every other record, so raw samples are on disk no later than the step that refers to them.

Nothing is created before SessionStarted: records that arrive earlier are kept and written then,
and a sink closed without a session leaves no file.
"""
from __future__ import annotations

import os
import re
import warnings
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from protocols.records import (STATUSES, Event, ExposureSummary, RawBlock, RecordingFault,
                               SessionEnded, SessionStarted, StepResult)
from sinks import layout as L
from sinks.h5superblock import declare_end
from sinks.h5tree import write_attrs, write_columns, write_tree


#: HDF5 file-format bounds: SWMR needs 1.10 structures; capping at 1.10 keeps the files readable
#: by HDF5 1.10-1.14 tools (h5dump, MATLAB, Debian's hdf5-tools), which refuse "latest" (2.0).
LIBVER = ("v110", "v110")


class RecordingExistsError(FileExistsError):
    """The output file exists already; a recording is never overwritten."""

    user_error = True


class HDF5Sink:
    """Sink writing ``path`` (parent folders are created; an existing file is refused).

    ``raw_flush_s``: rig time of raw data buffered before it is written and flushed, s.
    ``raw_min_wall_s``: least wall time between two raw writes, s (see module doc).
    ``chunk_samples``: HDF5 chunk length of the per-sample raw datasets.
    """

    def __init__(self, path: str | Path, *, raw_flush_s: float = 0.5, raw_min_wall_s: float = 0.1,
                 chunk_samples: int = 4096):
        self.path = Path(path)
        self._refuse_existing()
        self.raw_flush_s = float(raw_flush_s)
        self.raw_min_wall_s = float(raw_min_wall_s)
        self._last_raw_wall = 0.0
        self._ds: dict[str, h5py.Dataset] = {}
        self.chunk_samples = int(chunk_samples)
        self._f: h5py.File | None = None
        self._pending: list[Any] = []
        self._raw: list[tuple[int, RawBlock, np.ndarray, np.ndarray]] = []
        self._raw_buffered = 0            # samples in self._raw
        self._raw_rows = 0                # samples written to /raw/*
        self._rows: dict[str, int] = {k: 0 for k in L.TABLES}
        self._seq = 0
        self._flush_at = 1 << 62          # buffered samples that trigger a raw write
        self._rig_time_s = 0.0            # latest rig time seen (for exposure rows)
        self._ended = False
        self._closed = False
        self.flushes = 0                  # count of file flushes (benchmarks, tests)
        self.write_error: str | None = None   # why a write failed (then nothing more is written)

    # -- the Sink interface -------------------------------------------------------------------
    def handle(self, record: Any) -> None:
        """Record ``record``. A write that fails (a full disk, a file-size limit, an I/O error:
        ``OSError``, or HDF5's ``RuntimeError`` naming the OS error) raises
        :class:`protocols.records.RecordingFault` once: the session must stop (data integrity).
        From then on nothing more is written (HDF5's state after a failed write is not to be
        trusted); the file keeps what was flushed before, every step whose ``handle`` returned."""
        if self._closed:                  # a programming error; never break a fault path
            warnings.warn(f"{self.path}: {type(record).__name__} after close() not recorded",
                          RuntimeWarning, stacklevel=2)
            return
        if self.write_error is not None:
            return                        # broken: the fault was raised already
        try:
            self._handle(record)
        except RecordingExistsError:
            raise                         # a user's mistake, before anything was written
        except (OSError, RuntimeError) as exc:
            if isinstance(exc, RuntimeError) and not _is_write_failure(exc):
                raise                     # a programming error keeps its traceback
            self.write_error = _write_failure_text(exc)
            self._detach_from_disk()
            raise RecordingFault(f"{self.path}: cannot write the recording ({self.write_error}); "
                                 f"it holds the {self._rows['steps']} steps completed before"
                                 ) from None

    def _handle(self, record: Any) -> None:
        if isinstance(record, SessionStarted):
            if self._f is not None:
                raise RuntimeError(f"{self.path}: a second SessionStarted for one recording")
            self._open(record)
            pending, self._pending = self._pending, []
            for rec in pending:
                self._dispatch(rec)
            self._flush()
        elif self._f is None:
            self._pending.append(record)
        else:
            self._dispatch(record)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._f is None:
            return                        # no session: no file was created
        if self.write_error is not None:  # broken: close without writing more
            f, self._f = self._f, None
            self._ds = {}
            try:
                f.close()                 # its writes go nowhere (_detach_from_disk)
            except Exception:  # noqa: BLE001 - the disk is full; what was flushed stays
                pass
            try:
                declare_end(self.path)    # the file says where it really ends
            except OSError:
                pass
            return
        try:
            self._write_raw()
            if not self._ended:           # closed after a fault without a SessionEnded record
                self._set_end_attrs("failed", "recording closed before the session ended", "")
            self._flush()
        finally:
            f, self._f = self._f, None
            f.close()

    # -- records --------------------------------------------------------------------------------
    def _dispatch(self, rec: Any) -> None:
        self._seq += 1
        if isinstance(rec, RawBlock):
            feet = np.array(rec.feet_m_s2, dtype=np.float64)
            head = np.array(rec.head_m_s2, dtype=np.float64)
            if feet.shape != head.shape or feet.ndim != 1:
                raise ValueError(f"RawBlock at sample {rec.first_sample}: feet {feet.shape} and "
                                 f"head {head.shape} must be 1-D of equal length")
            self._raw.append((self._seq, rec, feet, head))
            self._raw_buffered += feet.size
            self._rig_time_s = (rec.first_sample + feet.size) / rec.sample_rate_hz
            if (self._raw_buffered >= self._flush_at
                    and time.monotonic() - self._last_raw_wall >= self.raw_min_wall_s):
                self._write_raw()
                self._flush()
            return
        if self._raw:
            # the raw samples a step row refers to reach the file in a flush of their own, before
            # the row: HDF5 does not order the metadata of two datasets within one flush, and a
            # kill -9 inside it once left a step whose last sample was 500 samples past the raw
            # data that could be read back
            self._write_raw()
            self._flush()
        if isinstance(rec, StepResult):
            self._append("steps", (self._seq, *(getattr(rec, n) for n in L.STEP_DTYPE.names[1:])))
            self._f.attrs.modify("steps_completed", self._rows["steps"])
            self._rig_time_s = max(self._rig_time_s, rec.rig_time_s)
        elif isinstance(rec, Event):
            data = L.to_json(rec.data)
            if len(data.encode("utf-8")) > L.DATA_JSON_LEN:     # keep it valid JSON
                data = L.to_json({"_truncated": True, "keys": sorted(map(str, rec.data))})
            self._append("events", (self._seq, rec.rig_time_s, rec.kind, rec.message,
                                    L.utc_text(rec.wall_utc), data))
            self._rig_time_s = max(self._rig_time_s, rec.rig_time_s)
        elif isinstance(rec, ExposureSummary):
            self._append("exposure", (self._seq, self._rig_time_s,
                                      *(getattr(rec, n) for n in L.EXPOSURE_DTYPE.names[2:])))
        elif isinstance(rec, SessionEnded):
            self._end(rec)
        else:
            return                        # a record kind this sink does not know: ignored
        self._flush()

    def _end(self, rec: SessionEnded) -> None:
        status = rec.status if rec.status in STATUSES and rec.status != "running" else "failed"
        reason = rec.reason if status == rec.status else f"{rec.reason} (status {rec.status!r})"
        ex = rec.exposure
        ex_values = [getattr(ex, n[len("exposure_"):]) if ex else np.nan
                     for n in L.END_DTYPE.names[7:]]
        ended_utc = L.utc_text(rec.ended_utc)
        self._append("end", (self._seq, status, reason, rec.rig_time_s, ended_utc,
                             rec.steps_completed, ex is not None, *ex_values))
        self._flush()                     # the crash-safe copy first (see module doc)
        self._set_end_attrs(status, reason, ended_utc)
        self._ended = True

    def _set_end_attrs(self, status: str, reason: str, ended_utc: str) -> None:
        a = self._f.attrs
        a.modify("end_reason", reason)
        a.modify("ended_utc", ended_utc)
        a.modify("status", status)        # last: status says the rest is set

    def _detach_from_disk(self) -> None:
        """After a failed write: point HDF5's file descriptor at /dev/null, so that nothing more
        reaches the file and HDF5 can still close it. HDF5 cannot close a file whose flush
        fails: its ids stay half-open and the interpreter's exit then crashed (segmentation
        fault, measured with RLIMIT_FSIZE). What was written before stays as it is on disk;
        :func:`sinks.h5superblock.declare_end` then makes the file say where it ends."""
        try:
            fd = self._f.id.get_vfd_handle()
        except Exception:  # noqa: BLE001 - a driver without a descriptor: nothing to detach
            return
        if not isinstance(fd, int) or fd < 0:
            return
        null = os.open(os.devnull, os.O_RDWR)
        try:
            os.dup2(null, fd)
        finally:
            os.close(null)

    # -- writing --------------------------------------------------------------------------------
    def _append(self, table: str, row: tuple) -> None:
        ds = self._ds[table]
        n = self._rows[table]
        ds.resize((n + 1,))
        ds[n] = L.encode_row(ds.dtype, row)
        self._rows[table] = n + 1

    def _write_raw(self) -> None:
        if not self._raw:
            return
        # idempotent: the buffer is dropped only once written, so an exception (KeyboardInterrupt
        # between two HDF5 calls, a full disk) leaves it for the next write at the same rows
        blocks = self._raw
        n0 = self._raw_rows
        total = sum(b[2].size for b in blocks)
        per_sample = {
            "feet": np.concatenate([b[2] for b in blocks]),
            "head": np.concatenate([b[3] for b in blocks]),
            "drive_v_peak": np.concatenate([np.full(b[2].size, b[1].drive_v_peak) for b in blocks]),
            "frequency_hz": np.concatenate([np.full(b[2].size, b[1].frequency_hz) for b in blocks]),
        }
        for name, data in per_sample.items():
            ds = self._ds[name]
            ds.resize((n0 + total,))
            ds[n0:] = data
        table = np.zeros(len(blocks), dtype=L.BLOCK_DTYPE)
        row = n0
        for i, (seq, rec, feet, _) in enumerate(blocks):
            table[i] = (seq, rec.first_sample, row, feet.size, rec.lost_samples,
                        rec.drive_v_peak, rec.frequency_hz)
            row += feet.size
        ds = self._ds["raw/blocks"]
        nb = self._rows["raw/blocks"]
        ds.resize((nb + len(blocks),))
        ds[nb:] = table
        if nb == 0:
            self._f["raw"].attrs.modify("first_sample", blocks[0][1].first_sample)
        self._rows["raw/blocks"] = nb + len(blocks)
        self._raw_rows = n0 + total
        self._raw, self._raw_buffered = [], 0
        self._last_raw_wall = time.monotonic()

    def _flush(self) -> None:
        self._f.flush()
        self.flushes += 1

    # -- creating the file ----------------------------------------------------------------------
    def _open(self, s: SessionStarted) -> None:
        """Create the file under a temporary name, lay it out, switch to SWMR, flush, then give
        it its name (a hard link, which refuses to replace a file that appeared meanwhile). A
        kill before that leaves only ``<name>.partial``, never a half-made ``<name>``."""
        self._refuse_existing()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".partial")
        tmp.unlink(missing_ok=True)       # a leftover of a writer killed while creating
        f = h5py.File(tmp, "x", libver=LIBVER)
        try:
            self._create_layout(f, s)
            f.swmr_mode = True
            f.flush()
            _give_name(tmp, self.path, self._refuse_existing)
        except BaseException:
            f.close()
            tmp.unlink(missing_ok=True)
            raise
        tmp.unlink(missing_ok=True)
        self._f = f
        self._ds = {name: f["raw"][name] for name, _, _ in L.RAW_SAMPLE_DATASETS}
        self._ds.update({table: f[table] for table in L.TABLES})
        self._flush_at = max(1, int(round(self.raw_flush_s * s.sample_rate_hz)))

    def _refuse_existing(self) -> None:
        if self.path.exists():
            raise RecordingExistsError(
                f"{self.path}: file exists; a recording is never overwritten (choose another name)")

    def _create_layout(self, f: h5py.File, s: SessionStarted) -> None:
        a = f.attrs
        a["format"] = L.FORMAT
        a["format_version"] = np.int64(L.FORMAT_VERSION)
        a["status"] = "running"
        a["ended_utc"] = ""
        a["end_reason"] = ""
        a["steps_completed"] = np.int64(0)
        for name in ("subject_id", "protocol_name", "software_version", "rig_identity"):
            a[name] = str(getattr(s, name))
        a["started_utc"] = L.utc_text(s.started_utc)
        a["sample_rate_hz"] = float(s.sample_rate_hz)
        a["resumed_from"] = s.resumed_from or ""
        a["first_step_index"] = np.int64(s.first_step_index)
        a["planned_steps"] = np.int64(len(s.plan))
        a["writer"] = f"wbvlab sinks.hdf5 (h5py {h5py.version.version}, HDF5 {h5py.version.hdf5_version})"

        raw = f.create_group("raw")
        raw.attrs["sample_rate_hz"] = float(s.sample_rate_hz)
        raw.attrs["first_sample"] = np.int64(-1)
        for name, dtype, units in L.RAW_SAMPLE_DATASETS:
            ds = raw.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dtype,
                                    chunks=(self.chunk_samples,))
            ds.attrs["sample_rate_hz"] = float(s.sample_rate_hz)
            ds.attrs["units"] = units
        for table, dtype in L.TABLES.items():
            f.create_dataset(table, shape=(0,), maxshape=(None,), dtype=dtype,
                             chunks=(1 if table == "end" else 64,))

        def source(group: str, text: str, **attrs: Any) -> h5py.Group:
            g = f.create_group(group)
            g.create_dataset("source", data=text, dtype=L.VSTR)
            for k, v in attrs.items():
                g.attrs[k] = v
            return g

        source("subject", s.subject_source, subject_id=s.subject_id,
               implausible_accepted_json=L.to_json(list(s.implausible_accepted)))
        model = f["subject"].create_group("model")
        model.create_dataset("parameters_json", data=L.to_json(s.model_parameters), dtype=L.VSTR)
        write_tree(model, s.model_parameters)
        source("protocol", s.protocol_source, name=s.protocol_name)
        rig = source("rig", s.rig_source, identity=s.rig_identity)
        if s.sim_truth is not None:
            rig.create_dataset("sim_truth_json", data=L.to_json(s.sim_truth), dtype=L.VSTR)
        if s.can_bus is not None:
            rig.create_dataset("can_bus_json", data=L.to_json(s.can_bus), dtype=L.VSTR)
            write_attrs(rig.create_group("can_bus"), s.can_bus)
        plan = f.create_group("plan")
        plan.create_dataset("steps_json", data=L.to_json(list(s.plan)), dtype=L.VSTR)
        plan.attrs["n_steps"] = np.int64(len(s.plan))
        write_columns(plan, s.plan)


#: how HDF5 reports an operating-system write failure through h5py: not an OSError but a
#: RuntimeError such as "Unable to synchronously flush file (file write failed: ..., errno = 27,
#: error message = 'File too large', ...)" (measured with RLIMIT_FSIZE: tests/test_disk_full.py)
_HDF5_OS_ERROR = re.compile(r"errno = (\d+), error message = '([^']*)'")


def _is_write_failure(exc: RuntimeError) -> bool:
    text = str(exc)
    return "write failed" in text or _HDF5_OS_ERROR.search(text) is not None


def _write_failure_text(exc: BaseException) -> str:
    """The operating system's words for a failed write ("No space left on device")."""
    if isinstance(exc, OSError):
        return f"{exc.strerror or exc}"
    m = _HDF5_OS_ERROR.search(str(exc))
    return m.group(2) if m else " ".join(str(exc).split())[:200]


def _give_name(tmp: Path, path: Path, refuse: Any) -> None:
    """Name the open file: a hard link never replaces an existing file; where the filesystem has
    no hard links (FAT, some network shares) a rename after a last existence check."""
    try:
        os.link(tmp, path)
    except FileExistsError:
        refuse()
        raise
    except OSError:
        refuse()
        os.rename(tmp, path)

