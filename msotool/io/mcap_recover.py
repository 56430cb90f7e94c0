"""Read an MCAP file front to back, record by record, checking every chunk's CRC and surviving damage.

rosbags needs the summary section at the end of the file and checks no checksum; a recording cut by a
power loss has no summary, and one with a flipped bit has a chunk whose CRC no longer matches. This
reader frames the records itself (opcode, length, body) over a memory map and parses each body with
mcap's record classes: a chunk that fails its CRC, or does not decompress to the size its header
declares, is skipped and counted, and reading goes on with the next record. Where the framing itself is
broken (a length running past the end, an unknown opcode), it looks for the next chunk whose header is
consistent and goes on from there. Decompression never produces more than the chunk header declares,
and a chunk declaring more than ``MAX_CHUNK_BYTES`` is skipped.
"""

from __future__ import annotations

import mmap
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Chunk, Message, Schema

MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 512 << 20  # a chunk declaring more than this uncompressed is taken as damaged
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_MAX_OPCODE = 0x0F  # the highest opcode of MCAP v0 (DataEnd)
_COMPRESSIONS = ("", "zstd", "lz4")
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_NONE: set[int] = set()  # no channel ignored (never added to)


@dataclass
class StreamState:
    """What the stream read found, and whether (and where) it stopped early or skipped damage."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: int = 0
    complete: bool = False  # the footer was reached
    error: str | None = None
    size: int = 0
    damaged_chunks: int = 0  # chunks skipped: bad CRC, undecompressable or unparsable
    damaged_bytes: int = 0  # bytes skipped looking for the next chunk where the framing was broken
    truncated_at: int | None = None  # where the last, incomplete record starts
    orphans: int = 0  # messages of a channel no readable record defines (its chunk was damaged)
    summary: bool = False  # the summary section was read: ``channels`` holds every channel from the start
    # channel ids whose messages the caller does not want (a second read of one topic, filled as it goes):
    # their records are checked as any (a cut-off one still damages its chunk) but not kept, yielded or
    # counted; a channel record defining the id again takes it off
    ignored: set[int] = field(default_factory=set)


def is_mcap(path: str | Path) -> bool:
    with open(path, "rb") as fh:
        return fh.read(8) == MAGIC


def has_end_magic(path: str | Path) -> bool:
    """True if the file ends with MCAP's closing magic (a cut-off file does not)."""
    with open(path, "rb") as fh:
        fh.seek(0, 2)
        if fh.tell() < 16:
            return False
        fh.seek(-8, 2)
        return fh.read(8) == MAGIC


def _decompress(chunk: Chunk) -> bytes:
    """A chunk's records, no larger than its header declares; raises ValueError on any mismatch."""
    want = int(chunk.uncompressed_size)
    if want > MAX_CHUNK_BYTES:
        raise ValueError(f"chunk declares {want} bytes")
    if chunk.compression == "zstd":
        import zstandard

        reader = zstandard.ZstdDecompressor().stream_reader(BytesIO(chunk.data))
        data = reader.read(want + 1)  # never more than declared (+1 to see a lie), whatever the frame says
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=want + 1)
    elif chunk.compression == "":
        data = bytes(chunk.data)
    else:
        raise ValueError(f"unknown compression {chunk.compression!r}")
    if len(data) != want:
        raise ValueError("chunk size differs from its header")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError("chunk CRC mismatch")
    return data


def _records(data: bytes | memoryview) -> Iterator[tuple[int, memoryview]]:
    """(opcode, body) of each record in ``data``; ValueError where a length runs past the end."""
    view = memoryview(data)
    pos, end = 0, len(view)
    while pos < end:
        if pos + 9 > end:
            raise ValueError("record header cut off")
        opcode = view[pos]
        (length,) = struct.unpack_from("<Q", view, pos + 1)
        if pos + 9 + length > end:
            raise ValueError("record runs past the end")
        yield opcode, view[pos + 9 : pos + 9 + length]
        pos += 9 + length


def _body_stream(body: memoryview) -> ReadDataStream:
    return ReadDataStream(BytesIO(body))


def _chunk_records(body: memoryview, ignored: set[int]) -> list[Schema | Channel | Message]:
    """The schema, channel and message records of one chunk (ValueError and others if it is damaged)."""
    chunk = Chunk.read(_body_stream(body))
    out: list[Schema | Channel | Message] = []
    for opcode, inner in _records(_decompress(chunk)):
        rec = _parse(opcode, inner, ignored)
        if rec is not None:
            out.append(rec)
    return out


def _parse(opcode: int, body: memoryview, ignored: set[int] = _NONE) -> Schema | Channel | Message | None:
    if opcode == _OP_MESSAGE:
        if ignored and len(body) >= _MESSAGE_HEAD.size and body[0] | body[1] << 8 in ignored:
            return None
        return _message(body)
    if opcode == _OP_CHANNEL:
        channel = Channel.read(_body_stream(body))
        ignored.discard(channel.id)
        return channel
    if opcode == _OP_SCHEMA:
        return Schema.read(_body_stream(body))
    return None


def _message(body: memoryview) -> Message:
    """A message record, as ``Message.read`` reads it (most of a file's records: unpacked in one call)."""
    if len(body) < _MESSAGE_HEAD.size:
        raise ValueError("message record cut off")
    channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(body)
    data = bytes(body[_MESSAGE_HEAD.size :])
    return Message(
        channel_id=channel_id, log_time=log_time, data=data, publish_time=publish_time, sequence=sequence
    )


def _plausible_chunk(mm: mmap.mmap, pos: int) -> bool:
    """True if a chunk record whose header is self-consistent starts at ``pos``."""
    if pos + 9 + 40 > len(mm) or mm[pos] != _OP_CHUNK:
        return False
    (length,) = struct.unpack_from("<Q", mm, pos + 1)
    if pos + 9 + length > len(mm):
        return False
    (clen,) = struct.unpack_from("<I", mm, pos + 9 + 28)
    if clen > 4 or pos + 9 + 32 + clen + 8 > len(mm):
        return False
    comp = bytes(mm[pos + 41 : pos + 41 + clen])
    (rlen,) = struct.unpack_from("<Q", mm, pos + 41 + clen)
    return comp.decode("ascii", "replace") in _COMPRESSIONS and 32 + clen + 8 + rlen == length


def _resync(mm: mmap.mmap, pos: int) -> int | None:
    """The offset of the next plausible chunk after ``pos``, or None."""
    at = pos
    while (at := mm.find(bytes([_OP_CHUNK]), at + 1)) != -1:
        if _plausible_chunk(mm, at):
            return at
    return None


def _summary(mm: mmap.mmap, state: StreamState) -> None:
    """Schemas and channels of the summary section, if the file has an intact footer.

    A channel is defined once, in the chunk of its first message; the summary repeats it, so that the
    messages of later chunks stay readable when that first chunk is damaged.
    """
    size = len(mm)
    foot = size - 8 - 9 - 20
    if foot < 8 or mm[size - 8 :] != MAGIC or mm[foot] != _OP_FOOTER:
        return
    (start,) = struct.unpack_from("<Q", mm, foot + 9)
    if not 8 <= start < foot:
        return
    try:
        for opcode, body in _records(memoryview(mm)[start:foot]):
            if opcode in (_OP_SCHEMA, _OP_CHANNEL):
                rec = _parse(opcode, body)
                if isinstance(rec, Channel):
                    state.channels[rec.id] = rec
                elif isinstance(rec, Schema):
                    state.schemas[rec.id] = rec
    except Exception:  # a damaged summary: the data section's own definitions are used
        return
    state.summary = True


def stream_messages(path: str | Path, state: StreamState) -> Iterator[tuple[Channel, Schema | None, Message]]:
    """Yield (channel, schema, message) of every readable message in file order (damage counted in state)."""
    state.size = Path(path).stat().st_size
    with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        if mm[:8] != MAGIC:
            state.error = "bad magic bytes"
            return
        _summary(mm, state)
        pos = 8
        while pos < len(mm):
            if pos + 9 > len(mm):
                state.truncated_at = pos
                return
            opcode = mm[pos]
            (length,) = struct.unpack_from("<Q", mm, pos + 1)
            if opcode == 0 or opcode > _MAX_OPCODE or pos + 9 + length > len(mm):
                nxt = _resync(mm, pos)
                if nxt is None:  # no intact chunk after: the file ends here (cut off, or damaged)
                    state.truncated_at = pos
                    return
                state.damaged_bytes += nxt - pos
                pos = nxt
                continue
            body = memoryview(mm)[pos + 9 : pos + 9 + length]
            try:
                yield from _emit(opcode, body, state)
            finally:
                body.release()
            if opcode == _OP_FOOTER:
                state.complete = True
                return
            pos += 9 + length


def _emit(
    opcode: int, body: memoryview, state: StreamState
) -> Iterator[tuple[Channel, Schema | None, Message]]:
    """The messages of one top-level record, registering its schemas and channels."""
    try:
        if opcode == _OP_CHUNK:
            recs = _chunk_records(body, state.ignored)
        else:
            recs = [r for r in (_parse(opcode, body, state.ignored),) if r]
    except Exception:  # any damage inside one record (CRC, decompression, parse): skip the record
        state.damaged_chunks += 1
        return
    for rec in recs:
        if isinstance(rec, Message):
            channel = state.channels.get(rec.channel_id)
            if channel is None:
                state.orphans += 1
                continue
            state.messages += 1
            yield channel, state.schemas.get(channel.schema_id), rec
        elif isinstance(rec, Channel):
            state.channels[rec.id] = rec
        elif isinstance(rec, Schema):
            state.schemas[rec.id] = rec
