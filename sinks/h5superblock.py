"""The end of an HDF5 file whose writer could not write any more (a full disk, a file-size
limit): :func:`declare_end` rewrites the superblock in place so that the file says where it
really ends and that no writer has it open.

Why: HDF5 allocates file space before it writes it. When the disk fills, the superblock on disk
may already record an end of file beyond the bytes that reached the disk, and HDF5 then refuses
the whole file ("truncated file: eof = 1200000, ..., stored_eof = 1206733"), although everything
flushed before the failure is there. The writer knows that the tail was never written (an
incomplete *copy* of a good file is another matter: :mod:`sinks.h5open` refuses that), so it may
say so. Rewriting the superblock needs no new disk space: its 48 bytes (version 2 or 3, 8-byte
addresses) are overwritten where they are, with the checksum HDF5 uses for metadata (Bob
Jenkins' lookup3 ``hashlittle``, initial value 0; HDF5's ``H5_checksum_lookup3``).

Superblock versions 2/3 (HDF5 file format specification, "Superblock Format Version 2 and 3"):
signature (8 bytes), version, size of offsets (O), size of lengths, file consistency flags
(bit 0: open for writing, bit 2: open for SWMR writing), base address, superblock extension
address, end-of-file address, root group object header address (O bytes each, little-endian),
checksum (4 bytes) of everything before it.
"""
from __future__ import annotations

import os
from pathlib import Path

SIGNATURE = b"\x89HDF\r\n\x1a\n"
_M = 0xFFFFFFFF


def lookup3(data: bytes, initval: int = 0) -> int:
    """Bob Jenkins' lookup3 ``hashlittle`` (32 bits), as HDF5 checksums its metadata."""
    n = len(data)
    a = b = c = (0xDEADBEEF + n + initval) & _M

    def rot(x: int, k: int) -> int:
        return ((x << k) | (x >> (32 - k))) & _M

    def word(i: int) -> int:
        return int.from_bytes(data[i:i + 4].ljust(4, b"\0"), "little")

    i = 0
    while n - i > 12:
        a, b, c = (a + word(i)) & _M, (b + word(i + 4)) & _M, (c + word(i + 8)) & _M
        a = (a - c) & _M; a ^= rot(c, 4); c = (c + b) & _M
        b = (b - a) & _M; b ^= rot(a, 6); a = (a + c) & _M
        c = (c - b) & _M; c ^= rot(b, 8); b = (b + a) & _M
        a = (a - c) & _M; a ^= rot(c, 16); c = (c + b) & _M
        b = (b - a) & _M; b ^= rot(a, 19); a = (a + c) & _M
        c = (c - b) & _M; c ^= rot(b, 4); b = (b + a) & _M
        i += 12
    if n - i == 0:
        return c
    a, b, c = (a + word(i)) & _M, (b + word(i + 4)) & _M, (c + word(i + 8)) & _M
    c ^= b; c = (c - rot(b, 14)) & _M
    a ^= c; a = (a - rot(c, 11)) & _M
    b ^= a; b = (b - rot(a, 25)) & _M
    c ^= b; c = (c - rot(b, 16)) & _M
    a ^= c; a = (a - rot(c, 4)) & _M
    b ^= a; b = (b - rot(a, 14)) & _M
    c ^= b; c = (c - rot(b, 24)) & _M
    return c


def declare_end(path: str | Path) -> bool:
    """Set the superblock's end-of-file address to the file's size (where it records more) and
    clear its "open for writing" flags; True if the superblock was rewritten. Only for a file
    whose writer has stopped writing; files of other superblock versions are left alone."""
    fd = os.open(path, os.O_RDWR)
    try:
        head = os.pread(fd, 64, 0)
        if head[:8] != SIGNATURE or len(head) < 12 or head[8] not in (2, 3):
            return False
        o = head[9]
        end = 12 + 4 * o
        if len(head) < end + 4 or int.from_bytes(head[end:end + 4], "little") != lookup3(head[:end]):
            return False                        # not a superblock we understand: leave it
        size = os.fstat(fd).st_size
        eof_at = 12 + 2 * o
        stored = int.from_bytes(head[eof_at:eof_at + o], "little")
        block = bytearray(head[:end])
        block[11] = 0                           # no writer has the file open any more
        if stored > size:
            block[eof_at:eof_at + o] = size.to_bytes(o, "little")
        if bytes(block) == head[:end]:
            return False
        os.pwrite(fd, bytes(block) + lookup3(bytes(block)).to_bytes(4, "little"), 0)
        os.fsync(fd)
        return True
    finally:
        os.close(fd)
