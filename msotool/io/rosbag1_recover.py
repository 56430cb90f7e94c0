"""Read a ROS 1 bag (v2.0) by scanning its records, as ``rosbag reindex`` does, ignoring the index.

Used where rosbags' indexed reader refuses a bag: a bag cut by a power loss (no index at all), or one whose
index is malformed (the 2010 demo bag declares 20-byte index entries that are 12 bytes long).

A chunk never decompresses beyond the uncompressed size its header declares, itself capped at
``MAX_CHUNK_BYTES`` (a bz2 bomb of a few kB would otherwise expand to GBs): :func:`bound_chunks` puts the same
bound on rosbags' indexed reader.
"""

from __future__ import annotations

import bz2
import functools
import mmap
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

MAGIC = b"#ROSBAG V2.0\n"
OP_MSG_DATA = 0x02
OP_INDEX_DATA = b"\x04"
OP_CHUNK = 0x05
OP_CONNECTION = 0x07
MAX_CHUNK_BYTES = 512 << 20  # a chunk declaring more than this uncompressed is taken as damaged


class BagFormatError(ValueError):
    """Not a ROS 1 v2.0 bag."""


@dataclass
class BagConnection:
    conn_id: int
    topic: str
    msgtype: str  # as written (ROS 1 spelling: pkg/Type)
    msgdef: str
    md5sum: str


@dataclass
class ScanState:
    """What the scan found: connections, where it stopped and why."""

    connections: dict[int, BagConnection] = field(default_factory=dict)
    messages: int = 0
    truncated_at: int | None = None  # byte offset of the first incomplete record
    skipped_chunks: int = 0
    bad_records: int = 0  # records whose header lacks a field or holds a malformed one
    size: int = 0


def _fields(header: bytes) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    pos = 0
    while pos + 4 <= len(header):
        (n,) = struct.unpack_from("<I", header, pos)
        pos += 4
        item = header[pos : pos + n]
        pos += n
        key, _, value = item.partition(b"=")
        out[key.decode("ascii", "replace")] = value
    return out


def _records(
    buf: bytes | memoryview | mmap.mmap, start: int, partial_ok: bool = False
) -> Iterator[tuple[int, dict[str, bytes], memoryview, int]]:
    """(offset, header fields, data, end offset) of every complete record; stops at the first incomplete.

    With ``partial_ok`` the incomplete last record is yielded too, with end offset -1.
    """
    view = memoryview(buf)
    pos, n = start, len(view)
    while pos + 4 <= n:
        (hlen,) = struct.unpack_from("<I", view, pos)
        if pos + 8 + hlen > n:
            return
        header = bytes(view[pos + 4 : pos + 4 + hlen])
        (dlen,) = struct.unpack_from("<I", view, pos + 4 + hlen)
        fields = _fields(header)
        if (
            fields.get("op") == OP_INDEX_DATA
            and fields.get("ver") == b"\x01\x00\x00\x00"
            and "count" in fields
        ):
            # v1 index entries are 12 bytes (time + offset); trust the count over a wrong declared length
            dlen = 12 * struct.unpack("<I", fields["count"])[0]
        dstart = pos + 8 + hlen
        if dstart + dlen > n:
            if partial_ok:
                # a record cut by the end of the file: hand out what is there (an uncompressed chunk's
                # leading messages are still whole)
                yield pos, fields, view[dstart:n], -1
            return
        yield pos, fields, view[dstart : dstart + dlen], dstart + dlen
        pos = dstart + dlen


def decompress(kind: str, data: bytes | memoryview, size: int) -> bytes:
    """A chunk's records, never more than the ``size`` its header declares; ValueError where it would be."""
    if size > MAX_CHUNK_BYTES:
        raise ValueError(f"chunk declares {size} bytes")
    if kind == "none":
        return bytes(data)
    if kind == "bz2":
        out = _bz2(data, size + 1)
    elif kind == "lz4":
        import lz4.frame  # optional dependency: only lz4-compressed bags need it

        out = bytes(lz4.frame.LZ4FrameDecompressor().decompress(bytes(data), max_length=size + 1))
    else:
        raise ValueError(f"unknown chunk compression {kind!r}")
    if len(out) > size:
        raise ValueError(f"chunk decompresses beyond its declared {size} bytes")
    return out


def _bz2(data: bytes | memoryview, limit: int) -> bytes:
    """bz2 data (possibly several concatenated streams, as bz2.decompress accepts) up to ``limit`` bytes."""
    out = bytearray()
    rest = bytes(data)
    while rest and len(out) < limit:
        dec = bz2.BZ2Decompressor()
        out += dec.decompress(rest, max_length=limit - len(out))
        if not dec.eof:
            if dec.needs_input:
                raise ValueError("bz2 chunk cut short")
            break  # the limit is reached
        rest = dec.unused_data
    return bytes(out)


def _declared(fh: BinaryIO, pos: int) -> tuple[str, int]:
    """(compression, uncompressed size) from the header of the chunk record at ``pos``."""
    fh.seek(pos)
    (hlen,) = struct.unpack("<I", fh.read(4))
    fields = _fields(fh.read(min(hlen, 4096)))
    (size,) = struct.unpack("<I", fields["size"])
    return fields.get("compression", b"none").decode(errors="replace"), size


def bound_chunks(reader: Any) -> None:
    """Make rosbags' ROS 1 reader decompress each chunk through :func:`decompress` (bounded by its header).

    rosbags decompresses a chunk whole, whatever its header declares. Raises AttributeError where rosbags'
    reader does not look as expected (the caller then reads by scanning, which is bounded too).
    """
    chunks = reader.chunks
    if not isinstance(chunks, dict):
        raise AttributeError("rosbags' reader has no chunk table")
    with open(reader.path, "rb") as fh:
        for pos, chunk in list(chunks.items()):
            kind, size = _declared(fh, pos)
            chunks[pos] = chunk._replace(decompressor=functools.partial(decompress, kind, size=size))


def _add_connection(fields: dict[str, bytes], data: memoryview, state: ScanState) -> None:
    try:
        conn = _connection(fields, data)
    except (KeyError, struct.error, UnicodeDecodeError):  # a damaged connection record: its messages go
        state.bad_records += 1
        return
    state.connections[conn.conn_id] = conn


def _connection(fields: dict[str, bytes], data: memoryview) -> BagConnection:
    conn_fields = _fields(bytes(data))
    topic = (conn_fields.get("topic") or fields.get("topic") or b"").decode()
    return BagConnection(
        conn_id=struct.unpack("<I", fields["conn"])[0],
        topic=topic,
        msgtype=conn_fields.get("type", b"").decode(),
        msgdef=conn_fields.get("message_definition", b"").decode(errors="replace"),
        md5sum=conn_fields.get("md5sum", b"").decode(),
    )


def scan_bag(path: str | Path, state: ScanState) -> Iterator[tuple[BagConnection, int, memoryview]]:
    """Yield (connection, log time ns, raw ROS 1 bytes) of every complete message, in file order.

    Connections are recorded in ``state`` as they appear (they precede their messages in a v2.0 bag).
    """
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        if size < len(MAGIC) or fh.read(len(MAGIC)) != MAGIC:
            raise BagFormatError("not a ROS 1 bag (no '#ROSBAG V2.0' header)")
        # mmap: a multi-GB bag is paged in as it is scanned, never held whole
        data = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    state.size = size
    if data[: len(MAGIC)] != MAGIC:
        raise BagFormatError("not a ROS 1 bag (no '#ROSBAG V2.0' header)")
    end = len(MAGIC)
    for pos, fields, body, rec_end in _records(data, len(MAGIC), partial_ok=True):
        op = fields.get("op", b"\x00")[0]
        if rec_end < 0:
            state.truncated_at = pos
            if op != OP_CHUNK or fields.get("compression", b"none") != b"none":
                break
        else:
            end = rec_end
        if op == OP_CONNECTION:
            _add_connection(fields, body, state)
        elif op == OP_MSG_DATA:
            yield from _message(fields, body, state)
        elif op == OP_CHUNK:
            yield from _chunk_messages(fields, body, rec_end >= 0, state)
    if state.truncated_at is None and end < len(data):
        state.truncated_at = end


def _chunk_messages(
    fields: dict[str, bytes], body: memoryview, complete: bool, state: ScanState
) -> Iterator[tuple[BagConnection, int, memoryview]]:
    """The messages of one chunk record; a chunk that does not decompress, or (when the record is
    ``complete``) does not parse to its end, counts as skipped."""
    try:
        kind = fields.get("compression", b"none").decode()
        (size,) = struct.unpack("<I", fields["size"])
        chunk = decompress(kind, body, size)
    except Exception:
        state.skipped_chunks += 1
        return
    chunk_end = 0
    for _cpos, cfields, cbody, cend in _records(chunk, 0):
        chunk_end = cend
        cop = cfields.get("op", b"\x00")[0]
        if cop == OP_CONNECTION:
            _add_connection(cfields, cbody, state)
        elif cop == OP_MSG_DATA:
            yield from _message(cfields, cbody, state)
    if chunk_end < len(chunk) and complete:
        state.skipped_chunks += 1


def _message(
    fields: dict[str, bytes], body: memoryview, state: ScanState
) -> Iterator[tuple[BagConnection, int, memoryview]]:
    try:
        conn = state.connections.get(struct.unpack("<I", fields["conn"])[0])
        sec, nsec = struct.unpack("<II", fields["time"])
    except (KeyError, struct.error):  # a damaged record header (found by fuzzing): skip the record
        state.bad_records += 1
        return
    if conn is None:
        return
    state.messages += 1
    yield conn, sec * 1_000_000_000 + nsec, body
