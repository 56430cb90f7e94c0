"""Read an MCAP file front to back with mcap's non-seeking stream reader, surviving a cut-off end.

rosbags needs the summary section at the end of the file; a recording cut by a power loss has none.
The stream reader yields every complete record up to the cut, which is every message of every
complete chunk.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader


@dataclass
class StreamState:
    """What the stream read found, and whether (and where) it stopped early."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: int = 0
    complete: bool = False  # the footer was reached
    error: str | None = None
    size: int = 0


MAGIC = b"\x89MCAP0\r\n"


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


def stream_messages(path: str | Path, state: StreamState) -> Iterator[tuple[Channel, Schema | None, Message]]:
    """Yield (channel, schema, message) of every complete message in file order."""
    state.size = Path(path).stat().st_size
    with open(path, "rb") as fh:
        reader = StreamReader(fh, skip_magic=False, validate_crcs=False, record_size_limit=2**31)
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    channel = state.channels.get(record.channel_id)
                    if channel is None:
                        continue
                    state.messages += 1
                    yield channel, state.schemas.get(channel.schema_id), record
                elif isinstance(record, Channel):
                    state.channels[record.id] = record
                elif isinstance(record, Schema):
                    state.schemas[record.id] = record
            state.complete = True
        except Exception as exc:
            state.error = f"{type(exc).__name__}: {exc}"
