"""Open any recording (MCAP, rosbag2, rosbag1, session folders: README.md, Inputs) into a :class:`Session`.

Reading goes through rosbags' AnyReader. Where rosbags refuses a damaged file, the reader falls back to
scanning it itself: mcap's non-seeking stream reader for a cut-off MCAP, a record scan for a ROS 1 bag
with a missing or broken index. Messages are turned into numpy rows as they are read (``convert.py``);
no decoded message is kept.
"""

from __future__ import annotations

import functools
import itertools
import re
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Settings
from ..errors import InputError
from ..model import (
    Odometry,
    RecordedMap,
    RecordingInfo,
    RobotLog,
    RobotTopics,
    ScanOrigin,
    Scans,
    Session,
    Transform2D,
)
from . import cdr_laserscan, cdr_odometry, convert
from . import topics as tp
from .mcap_recover import StreamState, is_mcap, stream_messages
from .rosbag1_recover import BagFormatError, ScanState, bound_chunks, scan_bag

RECORDING_SUFFIXES = (".mcap", ".bag", ".db3")
SQLITE_MAGIC = b"SQLite format 3\x00"
METADATA_MAX_BYTES = 16 << 20  # a rosbag2 metadata.yaml of many split files and topics is still small
BASE_FRAMES = ("base_link", "base_footprint")


@dataclass
class Target:
    """One recording to read: a file or a rosbag2 directory, and the session folder it came from."""

    path: Path
    format: str  # "mcap" | "rosbag2" | "rosbag1"
    folder: Path | None = None
    bare: tuple[Path, ...] = ()  # a rosbag2 directory without metadata.yaml: its storage files


def _sane_log_ns(log_ns: int) -> bool:
    return convert.MIN_TIME_S * 1e9 <= log_ns < convert.MAX_TIME_S * 1e9


@dataclass
class Collected:
    """Everything read from one recording, per topic, before robots are assigned."""

    types: dict[str, str] = field(default_factory=dict)  # topic -> message type (as written)
    accs: dict[str, convert.Accumulator] = field(default_factory=dict)
    messages: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    warnings: list[str] = field(default_factory=list)
    undecodable: Counter[str] = field(default_factory=Counter)
    bad_time: Counter[str] = field(default_factory=Counter)  # topic -> messages logged before 1970/after 2100
    max_cells: int = convert.MAX_CELLS  # limits.max_cells: the largest OccupancyGrid message kept
    topic_stats: dict[str, list[int]] = field(default_factory=dict)  # topic -> [count, first ns, last ns]
    mcap_files: tuple[Path, ...] = ()  # the MCAP files read with the stream reader, in order
    also: frozenset[str] = frozenset()  # topics the settings give a role: decoded whatever their type

    def wanted(self, types: dict[str, str], complete: bool = True) -> set[str]:
        """The topics of ``types`` to decode (``complete``: ``types`` is every topic of the recording)."""
        return set(tp.wanted_topics(types, complete, self.also))

    def add(self, topic: str, log_ns: int, msg: Any) -> None:
        if not _sane_log_ns(log_ns):
            self.bad_time[topic] += 1
            return
        acc = self.accs.get(topic)
        if acc is None:
            acc = convert.make_accumulator(topic, tp.normalize_type(self.types[topic]), self.max_cells)
            self.accs[topic] = acc
        try:
            acc.add(log_ns, msg)
        except (AttributeError, TypeError, ValueError):  # a message that does not fit its declared type
            self.undecodable[topic] += 1

    def span(self, log_ns: int, topic: str | None = None) -> None:
        if not _sane_log_ns(log_ns):  # one absurd log time must not stretch the session to centuries
            return
        if topic is not None:  # every topic's count and first/last log time, for inspect
            _count(self, topic, log_ns)
        if self.start_ns is None or log_ns < self.start_ns:
            self.start_ns = log_ns
        if self.end_ns is None or log_ns > self.end_ns:
            self.end_ns = log_ns


# ---------------------------------------------------------------------------------------------- paths


def _is_rosbag2_dir(path: Path) -> bool:
    return path.is_dir() and (path / "metadata.yaml").is_file()


def _target_of_file(path: Path, folder: Path | None) -> Target:
    suffix = path.suffix.lower()
    if suffix == ".mcap":
        return Target(path, "mcap", folder)
    if suffix == ".bag":
        return Target(path, "rosbag1", folder)
    if suffix == ".db3":
        return Target(path, "rosbag2", folder)
    raise InputError("not a recording (expected .mcap, .bag, .db3 or a rosbag2 directory)", str(path))


def _bare_storage(path: Path, strict: bool) -> tuple[Path, ...]:
    """The storage files of a rosbag2 directory without metadata.yaml (what a killed recorder leaves).

    ``.db3`` files are rosbag2's alone; ``.mcap`` files count only when named as the recorder names them
    (``<dir>_<n>.mcap``) if ``strict``, since a session folder of bare MCAP files looks the same.
    """
    if not path.is_dir() or (path / "metadata.yaml").exists():
        return ()
    files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in (".db3", ".mcap"))
    if not files or len({p.suffix.lower() for p in files}) > 1:
        return ()
    if files[0].suffix.lower() == ".mcap" and strict:
        pattern = re.compile(re.escape(path.name) + r"(_\d+)?\.mcap", re.IGNORECASE)
        if not all(pattern.fullmatch(p.name) for p in files):
            return ()
    return tuple(files)


SIDECAR_SUFFIXES = (".yaml", ".yml", ".pgm", ".png")  # a session folder's settings, sidecars, reference map


def recording_files(path: Path) -> list[Path]:
    """The files a recording or session folder is made of (its hash covers these, sorted).

    A file itself; a rosbag2 directory's metadata.yaml and the storage files it names, or its bare storage
    files; a session folder's recordings' files and its sidecars. Never the rest of a folder: a stray file
    there (a core dump, a sparse disk image) is not part of the recording.
    """
    if not path.is_dir():
        return [path]
    if bare := _bare_storage(path, strict=False):
        return list(bare)
    if (path / "metadata.yaml").is_file():
        try:
            named = _rosbag2_metadata(path).get("relative_file_paths") or []
            files = {path / Path(str(p)).name for p in named}
        except (InputError, TypeError, AttributeError):
            files = set()
        return [path / "metadata.yaml", *sorted(f for f in files if f.is_file())]
    found = [p for p in path.iterdir() if p.is_file() and p.suffix.lower() in SIDECAR_SUFFIXES]
    try:
        for target in _folder_targets(path, str(path)):
            found += recording_files(target.path)
    except InputError:
        pass
    return sorted(set(found))


def _regular(path: Path, raw: str) -> None:
    """Refuse devices, FIFOs and sockets: reading one would block or never end."""
    if not (path.is_file() or path.is_dir()):
        raise InputError("not a regular file or folder (a device, FIFO or socket)", raw)


MAX_DEPTH = 8  # subfolders searched this deep for recordings (a symlink loop ends here too)


def _folder_targets(path: Path, raw: str) -> list[Target]:
    """The recordings a session folder holds, searched recursively (files, rosbag2 directories with or
    without metadata); hidden folders (``.git``, msotool's ``.partial``) are skipped."""
    found = _search(path, path, MAX_DEPTH)
    if not found:
        raise InputError("no recording found (expected .mcap, .bag, .db3 files or rosbag2 directories)", raw)
    return found


def _search(path: Path, folder: Path, depth: int) -> list[Target]:
    """The recordings under ``path``, each of the session folder ``folder`` (the PATH given)."""
    found = []
    for child in sorted(path.iterdir()):
        if child.is_dir() and child.name.startswith("."):
            continue
        if _is_rosbag2_dir(child):
            found.append(Target(child, "rosbag2", folder))
        elif bare := _bare_storage(child, strict=False):
            found.append(Target(child, "rosbag2", folder, bare))
        elif child.is_file() and child.suffix.lower() == ".db3":
            found.append(Target(child, "rosbag2", folder, (child,)))
        elif child.is_file() and child.suffix.lower() in RECORDING_SUFFIXES:
            found.append(_target_of_file(child, folder))
        elif child.is_dir() and depth > 0:
            found += _search(child, folder, depth - 1)
    return found


def resolve_paths(paths: list[str]) -> list[Target]:
    """Expand PATHs into recordings; session folders contribute each recording they hold."""
    if not paths:
        raise InputError("no PATH given")
    targets = [t for raw in paths for t in _targets_of(raw)]
    unique: dict[Path, Target] = {}
    for t in targets:
        unique.setdefault(t.path.resolve(), t)
    return list(unique.values())


def _targets_of(raw: str) -> list[Target]:
    """The recordings one PATH names: a rosbag2 folder (or its metadata.yaml or .db3), a file, a session."""
    path = Path(raw)
    if not path.exists():
        raise InputError("no such file or directory", raw)
    _regular(path, raw)
    if path.is_file() and path.name == "metadata.yaml":
        path = path.parent
    if _is_rosbag2_dir(path):
        return [Target(path, "rosbag2", None)]
    if bare := _bare_storage(path, strict=True):
        return [Target(path, "rosbag2", None, bare)]
    if not path.is_file():
        return _folder_targets(path, raw)
    if path.suffix.lower() == ".db3" and _is_rosbag2_dir(path.parent):
        return [Target(path.parent, "rosbag2", None)]
    if path.suffix.lower() == ".db3":
        return [Target(path, "rosbag2", None, (path,))]
    return [_target_of_file(path, None)]


# ---------------------------------------------------------------------------------------------- reading


def _typestore(name: str) -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if name == "ros1" else Stores.ROS2_HUMBLE)


def _check_file(target: Target) -> None:
    """Refuse files that are empty or not of their suffix's format, with a one-line reason."""
    path = target.path
    files = [path] if path.is_file() else []
    for f in files:
        size = f.stat().st_size
        if size == 0:
            raise InputError("empty file", str(f))
        with open(f, "rb") as fh:
            head = fh.read(16)
        suffix = f.suffix.lower()
        if suffix == ".mcap" and not is_mcap(f):
            raise InputError("not an MCAP file (bad magic bytes)", str(f))
        if suffix == ".bag" and not head.startswith(b"#ROSBAG V2.0"):
            raise InputError("not a ROS 1 bag v2.0 (bad magic bytes)", str(f))
        if suffix == ".db3" and not head.startswith(SQLITE_MAGIC):
            raise InputError("not a rosbag2 SQLite file (bad magic bytes)", str(f))


def _read_anyreader(target: Target, out: Collected) -> None:
    """Read through rosbags' AnyReader; raises whatever rosbags raises on a damaged file."""
    from rosbags.highlevel import AnyReader

    default = _typestore("ros1" if target.format == "rosbag1" else "ros2")
    with AnyReader([target.path], default_typestore=default) as reader:
        if target.format == "rosbag1":
            for sub in reader.readers:  # rosbags decompresses chunks unbounded: a bz2 bomb's GBs
                bound_chunks(sub)
        for conn in reader.connections:
            out.types.setdefault(conn.topic, conn.msgtype)
        wanted = out.wanted(out.types)
        conns = [c for c in reader.connections if c.topic in wanted]
        sane = _reader_span(reader, out)
        if not conns:
            return
        for conn, log_ns, raw in reader.messages():  # every topic, for inspect's counts and rates
            if not sane:
                out.span(log_ns)
            _count(out, conn.topic, log_ns)
            if conn.topic not in wanted:
                continue
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception:
                out.undecodable[conn.topic] += 1
                continue
            out.add(conn.topic, log_ns, msg)


def _reader_span(reader: Any, out: Collected) -> bool:
    """The message count and time span a reader's index gives; False (and no span) if that span is absurd:
    then the span is that of the sane messages read."""
    out.messages = int(reader.message_count)
    if out.messages:
        out.start_ns, out.end_ns = int(reader.start_time), int(reader.end_time)
        # rosbags' end_time is one past the last message; keep the last message's time
        if out.end_ns > out.start_ns:
            out.end_ns -= 1
    sane = out.start_ns is None or (_sane_log_ns(out.start_ns) and _sane_log_ns(out.end_ns or 0))
    if not sane:
        out.start_ns = out.end_ns = None
    return sane


def _count(out: Collected, topic: str, log_ns: int) -> None:
    """Count one message of ``topic`` (its log time sane), without touching the recording's span."""
    if _sane_log_ns(log_ns):
        st = out.topic_stats.setdefault(topic, [0, log_ns, log_ns])
        st[0] += 1
        st[1], st[2] = min(st[1], log_ns), max(st[2], log_ns)


class _Decoder:
    """Deserializes raw messages with types taken from the file's own definitions, else a typestore."""

    def __init__(self, ros1: bool) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = ros1
        self.store = get_typestore(Stores.EMPTY)
        self.fallback = _typestore("ros1" if ros1 else "ros2")
        self.registered: dict[str, Any] = {}
        # Odometry and LaserScan of the standard definitions, decoded straight from their CDR bytes
        self.fast: dict[str, Any] = {}

    def register(self, msgtype: str, msgdef: str) -> None:
        if msgtype in self.registered:
            return
        store = self.fallback
        if msgdef.strip():
            try:
                types = dict(_types_from_msg(msgdef, msgtype))
                # pre-2011 ROS 1 bags define the header as roslib/Header; "Header" means std_msgs/Header
                if "roslib/msg/Header" in types:
                    types.setdefault("std_msgs/msg/Header", types["roslib/msg/Header"])
                self.store.register(types)
                store = self.store
            except Exception:
                store = self.fallback
        self.registered[msgtype] = store
        fast = _FAST_DECODERS.get(msgtype)
        if not self.ros1 and fast is not None and _same_definition(store, self.fallback, msgtype):
            self.fast[msgtype] = fast(self.fallback)

    def decode(self, raw: Any, msgtype: str) -> Any:
        if (fast := self.fast.get(msgtype)) is not None and (msg := fast.decode(raw)) is not None:
            return msg
        store = self.registered.get(msgtype, self.fallback)
        try:
            return store.deserialize_ros1(raw, msgtype) if self.ros1 else store.deserialize_cdr(raw, msgtype)
        except Exception:
            if store is self.fallback:
                raise
            # the file's own definition is unusable (e.g. refers to a type it does not define)
            self.registered[msgtype] = self.fallback
            return self.decode(raw, msgtype)


@functools.lru_cache(maxsize=256)
def _types_from_msg(msgdef: str, msgtype: str) -> Any:
    """rosbags' parse of a definition (the same text each time a file is read: parsed once; not to be
    changed in place)."""
    from rosbags.typesys import get_types_from_msg

    return get_types_from_msg(msgdef, msgtype)


_FAST_DECODERS: dict[str, Any] = {
    cdr_odometry.TYPE: cdr_odometry.OdometryDecoder,
    cdr_laserscan.TYPE: cdr_laserscan.LaserScanDecoder,
}


def _same_definition(store: Any, other: Any, msgtype: str) -> bool:
    """Whether two typestores define ``msgtype`` alike (its ROS 1 md5 covers every nested field)."""
    try:
        return bool(store.generate_msgdef(msgtype)[1] == other.generate_msgdef(msgtype)[1])
    except Exception:  # a definition that refers to a type it does not define
        return False


def _ros2_type(msgtype: str) -> str:
    """``pkg/Type`` → ``pkg/msg/Type`` (rosbags' type names)."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


def _read_mcap_stream(path: Path, out: Collected) -> StreamState:
    """Read an MCAP front to back with mcap's stream reader (survives a cut-off end)."""
    state = StreamState()
    for topic, log_ns, msg in _mcap_messages(path, out, state):
        out.add(topic, log_ns, msg)
    for channel in state.channels.values():  # channels without a message still name their topics
        schema = state.schemas.get(channel.schema_id)
        out.types.setdefault(channel.topic, _ros2_type(schema.name) if schema is not None else "")
    return state


def _mcap_messages(
    path: Path, out: Collected, state: StreamState, only: str | None = None
) -> Iterator[tuple[str, int, Any]]:
    """An MCAP's wanted messages, decoded, in file order; the counts and span into ``out``. ``only``: a
    read again of that topic alone (the counts and span are the first read's: not counted again). Every
    wanted type is registered as it comes whatever ``only``, so that a topic is decoded with the same
    types on every read."""
    decoders: dict[bool, _Decoder] = {}
    wanted_cache: dict[int, bool] = {}
    for channel, schema, message in stream_messages(path, state):
        if only is None:
            out.messages += 1
            out.span(int(message.log_time), channel.topic)
        cid = channel.id
        if cid not in wanted_cache:
            msgtype = _ros2_type(schema.name) if schema is not None else ""
            out.types.setdefault(channel.topic, msgtype)
            wanted_cache[cid] = bool(msgtype) and channel.topic in _mcap_wanted(
                out, state, channel.topic, msgtype
            )
            if wanted_cache[cid] and schema is not None:
                ros1 = channel.message_encoding == "ros1"
                dec = decoders.setdefault(ros1, _Decoder(ros1))
                dec.register(
                    msgtype, schema.data.decode(errors="replace") if schema.encoding.endswith("msg") else ""
                )
        if only is not None and channel.topic != only:
            state.ignored.add(cid)  # registered as it came: its later messages are not even parsed
            continue
        if not wanted_cache[cid] or schema is None:
            continue
        dec = decoders[channel.message_encoding == "ros1"]
        msgtype = _ros2_type(schema.name)
        try:
            msg = dec.decode(message.data, msgtype)
        except Exception:
            out.undecodable[channel.topic] += 1
            continue
        yield channel.topic, int(message.log_time), msg


def _mcap_wanted(out: Collected, state: StreamState, topic: str, msgtype: str) -> set[str]:
    """What to decode of an MCAP, judged on every channel its summary lists (the stream's channels so far
    where it has none: then it cannot be told whether a robot lacks wheels, and every /tf is decoded)."""
    if not state.summary:
        return out.wanted({topic: msgtype}, complete=False)
    types = {topic: msgtype}
    for ch in state.channels.values():
        schema = state.schemas.get(ch.schema_id)
        types.setdefault(ch.topic, _ros2_type(schema.name) if schema is not None else "")
    return out.wanted(types)


def _read_bag_scan(path: Path, out: Collected) -> ScanState:
    """Read a ROS 1 bag by scanning its records (no index needed)."""
    state = ScanState()
    dec = _Decoder(ros1=True)
    known: dict[int, str | None] = {}
    for conn, log_ns, raw in scan_bag(path, state):
        out.messages += 1
        out.span(log_ns, conn.topic)
        if conn.conn_id not in known:
            msgtype = _ros2_type(conn.msgtype)
            out.types.setdefault(conn.topic, msgtype)
            ok = conn.topic in out.wanted({conn.topic: msgtype}, complete=False)
            known[conn.conn_id] = msgtype if ok else None
            if ok:
                dec.register(msgtype, conn.msgdef)
        msgtype_or_none = known[conn.conn_id]
        if msgtype_or_none is None:
            continue
        try:
            msg = dec.decode(raw, msgtype_or_none)
        except Exception:
            out.undecodable[conn.topic] += 1
            continue
        out.add(conn.topic, log_ns, msg)
    # connections seen after the last message (the index section) still name topics
    for conn in state.connections.values():
        out.types.setdefault(conn.topic, _ros2_type(conn.msgtype))
    return state


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _rosbag2_metadata(path: Path) -> dict[str, Any]:
    """A rosbag2 directory's metadata, read by the bounded loader before rosbags reads it (alias bombs)."""
    from .. import yamlsafe

    try:
        doc = yamlsafe.load_file(path / "metadata.yaml", max_bytes=METADATA_MAX_BYTES)
    except yamlsafe.YamlError as exc:
        raise InputError(f"metadata.yaml: {exc}", str(path)) from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise InputError("metadata.yaml: no rosbag2_bagfile_information mapping", str(path))
    return info


def _rosbag2_mcap_files(path: Path) -> list[Path]:
    meta = _rosbag2_metadata(path)
    try:
        if meta.get("storage_identifier") != "mcap":
            return []
        return [path / Path(p).name for p in meta.get("relative_file_paths", [])]
    except Exception:
        return sorted(path.glob("*.mcap"))


class NothingReadable(InputError):
    """A recording that holds no readable message at all (left out of a session with other recordings)."""


def read_recording(
    target: Target, max_cells: int = convert.MAX_CELLS, also: frozenset[str] = frozenset()
) -> Collected:
    """Read one recording into per-topic arrays, recovering what a damaged file still holds.

    ``max_cells`` (``limits.max_cells``) bounds each OccupancyGrid message kept; ``also``: topics the
    settings give a role, decoded whatever discovery would decode.
    """
    _check_file(target)
    path = target.path
    blank = partial(Collected, max_cells=max_cells, also=also)
    if target.bare:
        return _read_bare(path, list(target.bare), blank)
    if target.format == "mcap":
        return _read_mcaps(path, [path], blank)
    if target.format == "rosbag2" and (mcaps := _rosbag2_mcap_files(path)):
        return _read_mcaps(path, mcaps, blank)
    out = blank()
    try:
        _read_anyreader(target, out)
        return out
    except InputError:
        raise
    except Exception as exc:
        first_error = exc
    if target.format != "rosbag1":
        raise InputError(f"cannot read recording ({_reason(first_error)})", str(path))
    return _recover_rosbag1(path, first_error, blank)


def _recover_rosbag1(path: Path, first_error: Exception, blank: Callable[..., Collected]) -> Collected:
    """A ROS 1 bag whose indexed read failed, read again by scanning its records and chunks."""
    out = blank()
    try:
        state = _read_bag_scan(path, out)
    except BagFormatError as exc:
        raise InputError(str(exc), str(path)) from None
    msg = f"indexed read failed ({_reason(first_error)}): recovered {state.messages} messages"
    msg += " by scanning chunks"
    if state.truncated_at is not None:
        msg += f", file truncated at byte {state.size} (incomplete from byte {state.truncated_at})"
    if state.skipped_chunks:
        msg += f", {state.skipped_chunks} damaged chunks skipped"
    if state.bad_records:
        msg += f", {state.bad_records} records with a damaged header skipped"
    out.warnings.append(msg)
    if state.messages == 0:
        raise NothingReadable(f"no readable message ({_reason(first_error)})", str(path))
    return out


def _read_bare(path: Path, files: list[Path], blank: Callable[..., Collected]) -> Collected:
    """A rosbag2 recording without metadata.yaml, read from its storage files (as ``ros2 bag reindex``)."""
    if files[0].suffix.lower() == ".mcap":
        out = _read_mcaps(path, files, blank)
    else:
        out = blank()
        for f in files:
            _read_sqlite(f, out)
    what = "file" if len(files) == 1 else f"{len(files)} files"
    if path.is_dir():
        out.warnings.insert(
            0, f"no metadata.yaml (a recording not closed?): read its storage {what} directly"
        )
    return out


def _read_sqlite(path: Path, out: Collected) -> None:
    """One rosbag2 SQLite storage file, read from its tables (no metadata.yaml needed)."""
    import sqlite3

    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            _read_sqlite_tables(con, out)
        finally:
            con.close()
    except sqlite3.Error as exc:
        raise InputError(f"not a readable rosbag2 SQLite file ({exc})", str(path)) from None


def _read_sqlite_tables(con: Any, out: Collected) -> None:
    tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    topics = {tid: (name, mtype) for tid, name, mtype in con.execute("SELECT id, name, type FROM topics")}
    dec = _Decoder(ros1=False)
    if "message_definitions" in tables:
        rows = con.execute("SELECT topic_type, encoding, encoded_message_definition FROM message_definitions")
        for mtype, enc, text in rows:
            dec.register(mtype, text if enc == "ros2msg" else "")
    for name, mtype in topics.values():
        out.types.setdefault(name, mtype)
    wanted = out.wanted(dict(topics.values()))
    for tid, log_ns, raw in con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp"):
        out.messages += 1
        name, mtype = topics.get(tid, ("", ""))
        out.span(int(log_ns), name)
        if name not in wanted:
            continue
        try:
            msg = dec.decode(raw, mtype)
        except Exception:
            out.undecodable[name] += 1
            continue
        out.add(name, int(log_ns), msg)


def _read_mcaps(path: Path, files: list[Path], blank: Callable[..., Collected]) -> Collected:
    """Every MCAP file of a recording, CRC-checked chunk by chunk; damage is skipped and counted."""
    out = blank(mcap_files=tuple(files))
    damage = []
    for file in files:
        if not file.is_file():
            raise InputError(f"storage file {file.name} is missing", str(path))
        stream = _read_mcap_stream(file, out)
        if stream.error:
            raise InputError(f"not an MCAP file ({stream.error})", str(file))
        if stream.damaged_chunks:
            out.warnings.append(
                f"{file.name}: {stream.damaged_chunks} damaged records skipped (CRC, size or decompression)"
            )
            damage.append("damaged records")
        if stream.orphans:
            out.warnings.append(f"{file.name}: {stream.orphans} messages of an undefined channel dropped")
        if stream.damaged_bytes:
            out.warnings.append(f"{file.name}: {stream.damaged_bytes} bytes of broken framing skipped")
        if stream.truncated_at is not None:
            out.warnings.append(
                f"{file.name}: recovered {stream.messages} messages, file truncated at byte {stream.size}"
                f" (incomplete from byte {stream.truncated_at})"
            )
            damage.append("file cut off")
        elif not stream.complete:
            out.warnings.append(f"{file.name}: no footer")
    if out.messages == 0 and damage:
        raise NothingReadable(f"no readable message ({', '.join(damage)})", str(path))
    return out


# ---------------------------------------------------------------------------------------------- robots


def _stem(target: Target) -> str:
    return target.path.name if target.path.is_dir() else target.path.stem


def _overrides(settings: Settings | None) -> dict[str, dict[str, str | None]]:
    if settings is None:
        return {}
    return {name: {r: getattr(rs.topics, r) for r in tp.ROLES} for name, rs in settings.robots.items()}


def _static_tf_for(
    robot: str, robots: list[str], accs: list[convert.Accumulator]
) -> dict[tuple[str, str], tuple[Transform2D, convert.Rigid]]:
    """Static transforms of one robot (planar and 3-D): its own namespace's, and global ones not prefixed
    for another robot."""
    others = [r for r in robots if r != robot]
    out: dict[tuple[str, str], tuple[Transform2D, convert.Rigid]] = {}
    for acc in accs:
        if not isinstance(acc, convert.TfStaticAcc):
            continue
        for key, t in acc.transforms.items():
            prefix = convert.frame_prefix(t.child)
            if prefix is not None and prefix in others:
                continue
            out[key] = (t, acc.rigid[key])
    return out


def _with_mount(
    static: dict[tuple[str, str], tuple[Transform2D, convert.Rigid]],
    scans: Scans | None,
    odom: Odometry | None,
    warnings: Counter[str],
) -> list[Transform2D]:
    """The static transforms, the scans' base → sensor chain composed into one first (a mount tilted off
    level counted: its scans are not of one plane)."""
    planar = [t for t, _r in static.values()]
    if scans is None or not scans.frame_id:
        return planar
    bases = tuple(b for b in ((odom.child_frame_id if odom else ""),) if b) + BASE_FRAMES
    mount = convert.sensor_mount({k: r for k, (_t, r) in static.items()}, scans.frame_id, bases)
    if mount is None:
        return planar
    if mount.tilt_deg > convert.MAX_TILT_DEG:
        tilt = f"{mount.tilt_deg:.0f}"
        warnings[f"scan_mount_{mount.transform.child}_tilted_{tilt}°_from_level:_scans_not_planar"] += 1
    return [mount.transform] + [t for t in planar if t.child != mount.transform.child]


@dataclass
class _Part:
    """One robot's data out of one recording."""

    name: str
    topics: RobotTopics
    scans: Scans | None
    odom: Odometry | None
    ground_truth: Odometry | None
    laser_odom: Odometry | None
    maps: tuple[RecordedMap, ...]
    static_tf: list[Transform2D]
    start_ns: int
    end_ns: int
    warnings: Counter[str]
    scan_origin: ScanOrigin | None = None


def _parts(target: Target, got: Collected, settings: Settings | None) -> list[_Part]:
    found = tp.discover(got.types, _stem(target), _overrides(settings), str(target.path))
    if not found.robots:
        listed = ", ".join(sorted(got.types)) or "none"
        raise InputError(
            f"no sensor_msgs/LaserScan or nav_msgs/Odometry topic (topics: {listed})", str(target.path)
        )
    names = sorted(found.robots)
    parts = []
    cache: dict[str, Any] = {}  # result() once per topic, even if two robots were given the same topic
    for name in names:
        topics = _tf_wheels(found.robots[name], found.tf.get(name, []), got, len(names) == 1)
        warnings: Counter[str] = Counter()
        results, spans = _role_results(topics, got, cache, warnings, len(names) == 1)
        tf_accs = [got.accs[t] for t in found.static_tf.get(name, []) if t in got.accs]
        scans = results.get("scan")
        odom = results.get("odom")
        static = _with_mount(_static_tf_for(name, names, tf_accs), scans, odom, warnings)
        parts.append(
            _Part(
                name=name,
                topics=topics,
                scans=scans,
                odom=odom,
                ground_truth=results.get("ground_truth"),
                laser_odom=results.get("laser_odom"),
                maps=results.get("map") or (),
                static_tf=static,
                start_ns=min(spans) if spans else int(got.start_ns or 0),
                end_ns=max(spans) if spans else int(got.end_ns or 0),
                warnings=warnings,
                scan_origin=_scan_origin(got, topics.scan, scans),
            )
        )
    return parts


def _scan_origin(got: Collected, topic: str | None, scans: Scans | None) -> ScanOrigin | None:
    """Where the scans can be read again one by one: an MCAP recording whose scans are kept in the order
    they came, none resampled from another beam count (those are kept in memory instead)."""
    if not got.mcap_files or topic is None or scans is None or scans.arrival is None:
        return None
    acc = got.accs.get(topic)
    if acc is None or acc.warnings.get("beams_changed_resampled"):
        return None
    if len(scans) > 1 and not bool(np.all(np.diff(scans.arrival) > 0)):
        return None
    files = tuple(str(f) for f in got.mcap_files)
    return ScanOrigin(files, topic, scans.arrival, scans.log_ns, int(scans.ranges.shape[1]))


def reread_scans(origin: ScanOrigin) -> Iterator[np.ndarray]:
    """A robot's scans' ranges read again from its recording, one at a time, in order: those
    ``origin`` names, the same as the first read's (InputError if the files changed since)."""
    replay = convert.ScanReplay(origin.topic, origin.arrival, origin.beams)
    scratch = Collected()
    for file in origin.files:
        for _topic, log_ns, msg in _mcap_messages(Path(file), scratch, StreamState(), only=origin.topic):
            if not _sane_log_ns(log_ns):  # as Collected.add
                continue
            before = replay.taken
            try:
                row = replay.take(log_ns, msg)
            except (AttributeError, TypeError, ValueError):
                continue
            if row is None:
                continue
            if int(origin.log_ns[before]) != log_ns:
                raise _changed(origin)
            yield row
    if replay.taken != len(origin.arrival):
        raise _changed(origin)


def _changed(origin: ScanOrigin) -> InputError:
    return InputError("the recording changed during the run: its scans are not those read", origin.files[0])


def _tf_pair(acc: convert.TfAcc, topic: str, topics: RobotTopics, alone: bool) -> convert.OdomAcc | None:
    """The odom → base pair of a /tf topic that is this robot's wheel odometry (``alone``: the robot is
    the recording's only one, so un-prefixed frames of a shared /tf are its)."""
    ns = tp.namespace_of(topics)
    own = alone or (ns is not None and tp.split_namespace(topic)[0] == ns)
    return acc.pair_for(ns, own)


def _tf_wheels(topics: RobotTopics, candidates: list[str], got: Collected, alone: bool) -> RobotTopics:
    """A robot without an Odometry topic takes its wheels from the first of its /tf topics that holds its
    odom → base transforms (an Odometry topic, or the settings' choice, always wins)."""
    if topics.odom:
        return topics
    for topic in candidates:
        acc = got.accs.get(topic)
        if isinstance(acc, convert.TfAcc) and _tf_pair(acc, topic, topics, alone) is not None:
            return replace(topics, odom=topic)
    return topics


def _topic_acc(
    role: str, topic: str, topics: RobotTopics, got: Collected, alone: bool, warnings: Counter[str]
) -> tuple[convert.Accumulator | None, str]:
    """The accumulator of a role's topic and the key its result is cached under (a /tf topic's: its
    chosen odom → base pair's)."""
    acc = got.accs.get(topic)
    if not isinstance(acc, convert.TfAcc):
        return acc, topic
    pair = _tf_pair(acc, topic, topics, alone)
    if pair is None:
        warnings[f"{role}_topic_{topic}_has_no_odom_to_base_transform"] += 1
        return None, topic
    return pair, f"{topic} {pair.frame_id} -> {pair.child_frame_id}"


def _role_results(
    topics: RobotTopics, got: Collected, cache: dict[str, Any], warnings: Counter[str], alone: bool
) -> tuple[dict[str, Any], list[int]]:
    """Each role's decoded arrays (None for a topic with none), the first and last log times of each, and
    the reader's counts of dropped messages into ``warnings`` (a topic's own warnings on its first use)."""
    results: dict[str, Any] = {}
    spans: list[int] = []
    for role, topic in tp.roles_of(topics):
        if got.undecodable.get(topic):
            warnings[f"{role}_undecodable_dropped"] += got.undecodable[topic]
        if got.bad_time.get(topic):
            warnings[f"{role}_log_time_absurd_dropped"] += got.bad_time[topic]
        acc, key = _topic_acc(role, topic, topics, got, alone, warnings)
        if acc is None:
            results[role] = None
            if got.undecodable.get(topic):  # every message of the topic: say so, not just a count
                warnings[f"{role}_topic_{topic}_has_no_decodable_message"] += 1
            continue
        first_use = key not in cache
        if first_use:
            cache[key] = acc.result()  # type: ignore[attr-defined]
        results[role] = cache[key]
        if acc.first_ns is not None and acc.last_ns is not None:
            spans += [acc.first_ns, acc.last_ns]
        for kind, n in acc.warnings.items() if first_use else ():
            warnings[f"{role}_{kind}"] += n
    return results, spans


def _cat_scans(a: Scans | None, b: Scans | None, warnings: Counter[str]) -> Scans | None:
    if a is None or b is None:
        return a if b is None else b
    if a.ranges.shape[1] != b.ranges.shape[1]:
        warnings["scan_beams_changed_dropped"] += len(b)
        return a
    stamps = np.concatenate([a.stamps, b.stamps])
    idx, _back, rep = convert.order_stamps(stamps)
    if rep:
        warnings["scan_stamps_repeated_dropped"] += rep
    return replace(
        a,
        stamps=stamps[idx],
        log_ns=np.concatenate([a.log_ns, b.log_ns])[idx],
        ranges=np.concatenate([a.ranges, b.ranges])[idx],
        arrival=None,  # places in two topics' streams
    )


def _cat_odom(a: Odometry | None, b: Odometry | None, role: str, warnings: Counter[str]) -> Odometry | None:
    if a is None or b is None:
        return a if b is None else b
    stamps = np.concatenate([a.stamps, b.stamps])
    idx, _back, rep = convert.order_stamps(stamps)
    if rep:
        warnings[f"{role}_stamps_repeated_dropped"] += rep

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(a, name), getattr(b, name)])[idx]

    return replace(
        a,
        stamps=stamps[idx],
        log_ns=cat("log_ns"),
        x=cat("x"),
        y=cat("y"),
        yaw=cat("yaw"),
        vx=cat("vx"),
        wz=cat("wz"),
        pose_cov=cat("pose_cov"),
        twist_cov=cat("twist_cov"),
    )


def _merge_parts(parts: list[_Part]) -> dict[str, RobotLog]:
    """One RobotLog per robot name: a robot's data split over several recordings is joined in time order."""
    merged: dict[str, _Part] = {}
    for p in sorted(parts, key=lambda p: (p.name, p.start_ns)):
        have = merged.get(p.name)
        if have is None:
            merged[p.name] = replace(p, warnings=Counter(p.warnings), static_tf=list(p.static_tf))
            continue
        have.warnings.update(p.warnings)
        # scans joined from two recordings are kept in memory: no one file can give them again
        both = have.scans is not None and p.scans is not None
        have.scan_origin = None if both else have.scan_origin or p.scan_origin
        have.scans = _cat_scans(have.scans, p.scans, have.warnings)
        have.odom = _cat_odom(have.odom, p.odom, "odom", have.warnings)
        have.ground_truth = _cat_odom(have.ground_truth, p.ground_truth, "ground_truth", have.warnings)
        have.laser_odom = _cat_odom(have.laser_odom, p.laser_odom, "laser_odom", have.warnings)
        have.maps = tuple(sorted(have.maps + p.maps, key=lambda m: m.stamp))
        known = {(t.parent, t.child) for t in have.static_tf}
        have.static_tf += [t for t in p.static_tf if (t.parent, t.child) not in known]
        have.topics = RobotTopics(**{r: getattr(have.topics, r) or getattr(p.topics, r) for r in tp.ROLES})
        have.start_ns, have.end_ns = min(have.start_ns, p.start_ns), max(have.end_ns, p.end_ns)
    return {
        name: RobotLog(
            name=name,
            topics=p.topics,
            scans=p.scans,
            odom=p.odom,
            ground_truth=p.ground_truth,
            laser_odom=p.laser_odom,
            maps=p.maps,
            static_tf=tuple(p.static_tf),
            scan_origin=p.scan_origin,
            start_ns=p.start_ns,
            end_ns=p.end_ns,
            warnings=p.warnings,
        )
        for name, p in sorted(merged.items())
    }


def _recording_warnings(got: Collected, parts: list[_Part]) -> tuple[str, ...]:
    lines = list(got.warnings)
    for p in parts:
        for kind, n in sorted(p.warnings.items()):
            lines.append(f"{p.name}: {n} {kind.replace('_', ' ')}")
    return tuple(lines)


@dataclass
class _Read:
    target: Target
    info: RecordingInfo
    parts: list[_Part]


def _read_all(paths: list[str], settings: Settings | None) -> tuple[list[Target], list[_Read]]:
    targets = resolve_paths(paths)
    reads = []
    left_out: list[NothingReadable] = []
    for target in targets:
        try:
            reads.append(_read_one(target, settings))
        except NothingReadable as exc:  # one unreadable recording must not cost the others
            left_out.append(exc)
            warning = f"left out: {exc.message}"
            info = RecordingInfo(str(target.path), target.format, 0, 0, 0, (), (warning,))
            reads.append(_Read(target, info, []))
    if len(left_out) == len(targets):
        raise left_out[0]
    _check_same_robot(reads)
    return targets, reads


def _span(got: Collected, parts: list[_Part]) -> tuple[int, int]:
    """The recording's span: of every message, narrowed to the messages kept where some far ones (a log
    time in 2090 of a bag of 2023, dropped by the accumulators) would stretch it by more than an hour."""
    start, end = int(got.start_ns or 0), int(got.end_ns or 0)
    kept = [
        a.log_ns
        for p in parts
        for a in (p.scans, p.odom, p.ground_truth, p.laser_odom)
        if a is not None and len(a.log_ns)
    ]
    if not kept:
        return start, end
    lo, hi = min(int(k.min()) for k in kept), max(int(k.max()) for k in kept)
    far = int(convert.FAR_STAMP_S * 1e9)
    return (lo if lo - start > far else start), (hi if end - hi > far else end)


def _max_cells(settings: Settings | None) -> int:
    return settings.limits.max_cells if settings is not None else convert.MAX_CELLS


def _read_one(target: Target, settings: Settings | None) -> _Read:
    named = {t for roles in _overrides(settings).values() for t in roles.values() if t}
    got = read_recording(target, _max_cells(settings), frozenset(named))
    parts = _parts(target, got, settings)
    if not any(p.scans is not None or p.odom is not None or p.laser_odom is not None for p in parts):
        lines = "; ".join(_recording_warnings(got, parts))
        detail = f" ({lines})" if lines else ""
        raise NothingReadable(f"no LaserScan or Odometry message could be read{detail}", str(target.path))
    start_ns, end_ns = _span(got, parts)
    info = RecordingInfo(
        path=str(target.path),
        format=target.format,
        start_ns=start_ns,
        end_ns=end_ns,
        messages=int(got.messages),
        robots=tuple(p.name for p in parts),
        warnings=_recording_warnings(got, parts),
        topics=_topic_rows(got),
    )
    return _Read(target, info, parts)


def _topic_rows(got: Collected) -> tuple[tuple[str, str, int, int, int], ...]:
    """Every topic of a recording (those without a message too), as RecordingInfo.topics rows."""
    rows = []
    for topic in sorted(set(got.types) | set(got.topic_stats)):
        n, first, last = got.topic_stats.get(topic, [0, 0, 0])
        rows.append((topic, got.types.get(topic, ""), n, first, last))
    return tuple(rows)


def _check_same_robot(reads: list[_Read]) -> None:
    """Two recordings whose data of one robot overlap in time are two robots, not one split: an error.

    A robot split over consecutive recordings (a bag split by size or time) is joined; the same name on
    recordings that run at the same time is a mistake (a copied namespace, a file given twice).
    """
    spans: dict[str, list[tuple[int, int, str]]] = {}
    for r in reads:
        for p in r.parts:
            spans.setdefault(p.name, []).append((p.start_ns, p.end_ns, r.info.path))
    for name, items in sorted(spans.items()):
        items.sort()
        for (_s0, e0, f0), (s1, _e1, f1) in itertools.pairwise(items):
            if s1 < e0:
                raise InputError(f"robot {name!r} is in two recordings at the same time: {f0} and {f1}", f1)


def _sidecars(folders: list[Path], max_cells: int) -> dict[str, Any]:
    from . import sidecars

    found: dict[str, Any] = {}
    for folder in folders:
        if (p := folder / "initial_poses.yaml").is_file():
            found["initial_poses"] = sidecars.load_initial_poses(p)
        if (p := folder / "dropouts.yaml").is_file():
            found["network"] = sidecars.load_dropouts(p)
        if (p := folder / "reference.yaml").is_file():
            from .mapfile import load_map

            said: list[str] = []
            found["reference"] = load_map(p, max_cells, said)
            found["reference_warnings"] = tuple(f"reference: {p.name}: {w}" for w in said)
        if (p := folder / "msotool.yaml").is_file():
            found["settings_file"] = str(p)
    return found


def open_session(paths: list[str], settings: Settings | None = None) -> Session:
    """Read every recording of the PATHs (files, rosbag2 dirs, session folders) and the folders' sidecars."""
    targets, reads = _read_all(list(paths), settings)
    robots = _merge_parts([p for r in reads for p in r.parts])
    folders = list(dict.fromkeys(t.folder for t in targets if t.folder is not None))
    starts = [r.info.start_ns for r in reads if r.info.messages]
    ends = [r.info.end_ns for r in reads if r.info.messages]
    return Session(
        recordings=tuple(r.info for r in reads),
        robots=robots,
        start_ns=min(starts) if starts else 0,
        end_ns=max(ends) if ends else 0,
        **_sidecars(folders, _max_cells(settings)),
    )


# ---------------------------------------------------------------------------------------------- inspect


def _rate_hz(stamps: np.ndarray) -> float | None:
    if stamps.size < 2 or not stamps[-1] > stamps[0]:
        return None
    return round(float((stamps.size - 1) / (stamps[-1] - stamps[0])), 3)


def _gaps(log_ns: np.ndarray, t0_ns: int, role: str) -> list[dict[str, Any]]:
    """Silences on a topic longer than max(1 s, 5 median periods), session-relative."""
    if log_ns.size < 3:
        return []
    dt = np.diff(log_ns) * 1e-9
    limit = max(1.0, 5.0 * float(np.median(dt)))
    out = []
    for i in np.flatnonzero(dt > limit):
        out.append(
            {
                "topic": role,
                "start_s": round((int(log_ns[i]) - t0_ns) * 1e-9, 3),
                "duration_s": round(float(dt[i]), 3),
            }
        )
    return out


def _topic_rate(n: int, first_ns: int, last_ns: int) -> float | None:
    """Mean message rate (Hz) between a topic's first and last message; None for fewer than two."""
    if n < 2 or last_ns <= first_ns:
        return None
    return round((n - 1) / ((last_ns - first_ns) * 1e-9), 3)


def inspect_session(session: Session) -> dict[str, Any]:
    """``inspect --json`` for an opened session (plus per-robot ``gaps`` and ``warnings``)."""
    recordings = [
        {
            "path": r.path,
            "format": r.format,
            "start_ns": r.start_ns,
            "end_ns": r.end_ns,
            "messages": r.messages,
            "robots": list(r.robots),
            "warnings": list(r.warnings),
            "topics": [
                {"topic": t, "type": typ, "messages": n, "rate_hz": _topic_rate(n, first, last)}
                for t, typ, n, first, last in r.topics
            ],
        }
        for r in session.recordings
    ]
    robots: dict[str, Any] = {}
    types = {t[0]: t[1] for r in session.recordings for t in r.topics}
    for name, log in session.robots.items():
        series: dict[str, Any] = {
            "scan": log.scans,
            "odom": log.odom,
            "ground_truth": log.ground_truth,
            "laser_odom": log.laser_odom,
        }
        counts = {role: len(s) for role, s in series.items() if s is not None}
        if log.topics.map:
            counts["map"] = len(log.maps)
        rates = {
            role: rate
            for role, s in series.items()
            if s is not None and (rate := _rate_hz(s.stamps)) is not None
        }
        if log.maps:
            map_rate = _rate_hz(np.array([m.stamp for m in log.maps]))
            if map_rate is not None:
                rates["map"] = map_rate
        gaps: list[dict[str, Any]] = []
        for role in ("scan", "odom"):
            s = series[role]
            if s is not None:
                gaps += _gaps(np.sort(s.log_ns), session.start_ns, role)
        robots[name] = {
            "topics": {role: getattr(log.topics, role) for role in tp.ROLES},
            "counts": counts,
            "duration_s": round((log.end_ns - log.start_ns) * 1e-9, 3),
            "rate_hz": rates,
            "gaps": gaps,
            "warnings": dict(sorted(log.warnings.items())),
            "tf_static": sorted(
                f"{t.parent} -> {t.child}" + (" (upside down)" if t.flipped else "") for t in log.static_tf
            ),  # the tf tree's fixed part
            "sources": _sources(log, types),
        }
    return {"recordings": recordings, "robots": robots}


def _sources(log: RobotLog, types: dict[str, str]) -> dict[str, str]:
    """Where each role's data comes from, where that is more than its topic: wheels read off a /tf."""
    odom, topic = log.odom, log.topics.odom
    if odom is None or topic is None or not tp.is_dynamic_tf(topic, types.get(topic, "")):
        return {}
    return {"odom": f"{topic}: {odom.frame_id} -> {odom.child_frame_id}"}


def inspect_paths(paths: list[str]) -> dict[str, Any]:
    """``msotool inspect --json``: what the PATHs hold."""
    return inspect_session(open_session(list(paths)))


__all__ = ["inspect_paths", "inspect_session", "open_session", "read_recording", "resolve_paths"]
