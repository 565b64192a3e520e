"""Opening a recording read-only, also one whose writer died or is still writing.

Plain read-only first; a file HDF5 marks as still open for writing (a live or killed SWMR
writer) is opened with SWMR read, after checking that it is not truncated, and with HDF5's
metadata read attempts limited: its SWMR reader skips the end-of-file check and then retries
damaged metadata for minutes (measured: 90 s and more on a truncated copy).
Parts that still cannot be read are salvaged (``read_table``, ``read_raw``, ``salvage``): the
rest of the file is returned, and the damage is noted.
"""
from __future__ import annotations

import ctypes
import os
import time
import warnings
from pathlib import Path
from typing import Any

import h5py
import numpy as np


class RecordingError(Exception):
    """Not a wbvlab recording, unreadable, or of a newer format version. One line."""

    user_error = True


def open_h5(path: str | Path) -> h5py.File:
    """Open read-only. A file still (or last) open for SWMR writing, which plain read-only
    refuses, is opened with SWMR read, after checking it is not truncated (HDF5's SWMR reader
    skips that check and then retries damaged metadata for minutes)."""
    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"{p}: no such recording file")
    try:
        return h5py.File(p, "r")
    except OSError as exc:
        reason = _first_line(exc)
        # a live writer extending the file: HDF5 may find it shorter than its superblock says
        # before it looks at the writer's mark (seen following a sweep on a busy host)
        if "already open for write" not in str(exc) and not (
                "truncated file" in str(exc) and _marked_open_for_write(p)):
            raise RecordingError(f"{p}: not a readable HDF5 file ({reason})") from None
    _refuse_truncated(p)
    try:
        return _open_swmr(p)
    except OSError as exc:
        raise RecordingError(f"{p}: not a readable HDF5 file ({_first_line(exc)})") from None


def _first_line(exc: BaseException) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def _marked_open_for_write(p: Path) -> bool:
    """The superblock (v2/v3) says a writer has the file open (its consistency flags: bit 0
    open for write, bit 2 SWMR write): a live writer, or one that died."""
    with open(p, "rb") as fh:
        head = fh.read(12)
    return (head[:8] == b"\x89HDF\r\n\x1a\n" and len(head) == 12 and head[8] in (2, 3)
            and bool(head[11] & 0x5))


def _refuse_truncated(p: Path, attempts: int = 5) -> None:
    """RecordingError if the file is shorter than the end-of-file its superblock (v2/v3, the
    only ones SWMR writes) records; retried briefly, as a live writer may be extending it."""
    for attempt in range(attempts):
        with open(p, "rb") as fh:
            head = fh.read(64)
            size = os.fstat(fh.fileno()).st_size
        if head[:8] != b"\x89HDF\r\n\x1a\n" or head[8] not in (2, 3):
            return                                  # other layouts: left to HDF5 itself
        o = head[9]
        stored_eof = int.from_bytes(head[12 + 2 * o:12 + 3 * o], "little")
        if size >= stored_eof:
            return
        time.sleep(0.02 * (attempt + 1))
    raise RecordingError(f"{p}: truncated file ({size} of {stored_eof} bytes); an incomplete "
                         "copy? copy it again from the original")


_READ_ATTEMPTS = 16         # SWMR metadata read attempts (HDF5's default 100 waits for minutes)


def _open_swmr(p: Path) -> h5py.File:
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    _limit_read_attempts(fapl)
    fid = h5py.h5f.open(os.fsencode(p), h5py.h5f.ACC_RDONLY | h5py.h5f.ACC_SWMR_READ, fapl=fapl)
    return h5py.File(fid)


def _limit_read_attempts(fapl: Any) -> None:
    """H5Pset_metadata_read_attempts through ctypes (h5py does not expose it), on the very
    libhdf5 this process has loaded for h5py (found in /proc/self/maps, else h5py's bundled
    copy); silently skipped where that library cannot be found."""
    global _set_attempts
    if _set_attempts is None:
        _set_attempts = False
        try:
            fn = ctypes.CDLL(_loaded_libhdf5()).H5Pset_metadata_read_attempts
            fn.argtypes, fn.restype = [ctypes.c_int64, ctypes.c_uint], ctypes.c_int
            _set_attempts = fn
        except (OSError, AttributeError, TypeError):
            pass
    if _set_attempts:
        _set_attempts(fapl.id, _READ_ATTEMPTS)


def _loaded_libhdf5() -> str:
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                path = line.split()[-1] if line.strip() else ""
                name = os.path.basename(path)
                if name.startswith("libhdf5") and "_hl" not in name and ".so" in name:
                    return path
    except OSError:
        pass
    libs = sorted((Path(h5py.__file__).resolve().parent.parent / "h5py.libs").glob("libhdf5-*.so*"))
    if libs:
        return str(libs[0])
    raise OSError("libhdf5 of h5py not found")


_set_attempts: Any = None


def read_table(f: h5py.File, name: str, dtype: np.dtype, damaged: list[str]) -> np.ndarray:
    """The written rows of a table; if it cannot be read whole (damaged on disk), the rows that
    can be read one by one, and a note in ``damaged``."""
    if name not in f:
        return np.zeros(0, dtype=dtype)
    ds = f[name]
    try:
        rows = ds[:]
    except (OSError, RuntimeError, ValueError) as exc:
        good = []
        for i in range(ds.shape[0]):
            try:
                good.append(ds[i])
            except (OSError, RuntimeError, ValueError):
                continue
        rows = np.array(good, dtype=ds.dtype) if good else np.zeros(0, dtype=ds.dtype)
        damaged.append(f"/{name}: {len(good)} of {ds.shape[0]} rows readable "
                       f"({_first_line(exc)})")
    return rows[rows["seq"] > 0]


def salvage(damaged: list[str], what: str, default: Any, read: Any) -> Any:
    try:
        return read()
    except (OSError, RuntimeError, ValueError, KeyError, TypeError) as exc:
        damaged.append(f"{what}: unreadable ({_first_line(exc)})")
        return default


def read_raw(ds: h5py.Dataset, n: int, damaged: list[str]) -> np.ndarray:
    """ds[:n]; chunks that cannot be read (damaged on disk) become NaN, noted in ``damaged``."""
    try:
        return ds[:n]
    except (OSError, RuntimeError, ValueError):
        out = np.full(n, np.nan, dtype=ds.dtype)
        step = ds.chunks[0] if ds.chunks else 4096
        bad = 0
        for k in range(0, n, step):
            try:
                out[k:k + step] = ds[k:min(k + step, n)]
            except (OSError, RuntimeError, ValueError):
                bad += min(step, n - k)
        damaged.append(f"{ds.name}: {bad} of {n} samples unreadable (NaN)")
        warnings.warn(f"{ds.file.filename}: {damaged[-1]}", stacklevel=4)
        return out
