"""A generator of broken and hostile inputs (docs/reliability.md), and a bounded way to run msotool on them.

Every case is built from real recordings written by rosbags' and mcap's writers (``io_helpers``); none is a
stored blob. ``run_bounded`` runs the CLI in a subprocess limited in memory and CPU time by
``resource.setrlimit``, so a case that would exhaust either fails its test instead of the machine.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from io_helpers import HUMBLE, T0_NS, Rec, robot_recs, scan_msg, write

ROOT = Path(__file__).resolve().parents[1]
PEAK_RSS_BYTES = 1 << 30  # what a case may use at most (issue: no case above 1 GB)
ADDRESS_SPACE_BYTES = 4 << 30  # the hard cap: numpy, BLAS and threads reserve more than they use
CPU_SECONDS = 60

HOSTILE_NAMES = (
    "..",
    ".",
    "$\\alpha^2$",  # matplotlib mathtext
    "a: {initial_pose: [0, 0, 0]}",  # YAML in a name
    "x" * 300,  # longer than a file name may be
    "ünï",
    "new\nline",
)
RENAMED = ("../../x", "/abs/dir")  # names that only settings can give (a topic namespace has no '/')


@dataclass(frozen=True)
class Done:
    """What a bounded run did: exit code, output, and its peak resident memory (None if killed)."""

    code: int
    stdout: str
    stderr: str
    peak_rss_bytes: int | None


# the child reports its own peak memory at exit (click's sys.exit runs atexit hooks)
_CHILD = """
import atexit, os, resource, sys
def _rss():
    with open(os.environ["CORPUS_RSS_FILE"], "w") as fh:
        fh.write(str(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024))
atexit.register(_rss)
sys.argv = ["msotool", *sys.argv[1:]]
from msotool.cli import main
main()
"""


def _limits() -> None:
    """In the child: cap the address space and the CPU time (a runaway case is killed, not the host)."""
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE_BYTES, ADDRESS_SPACE_BYTES))
    resource.setrlimit(resource.RLIMIT_CPU, (CPU_SECONDS, CPU_SECONDS))


def run_bounded(*args: str, cwd: Path | None = None, timeout_s: float = 120.0) -> Done:
    """``msotool ARGS`` in a subprocess with bounded memory and CPU time (and a wall-clock timeout)."""
    with tempfile.TemporaryDirectory() as tmp:
        rss_file = Path(tmp) / "rss"
        env = {**os.environ, "PYTHONPATH": str(ROOT), "CORPUS_RSS_FILE": str(rss_file)}
        proc = subprocess.run(
            [sys.executable, "-c", _CHILD, *args],
            capture_output=True,
            text=True,
            cwd=cwd,
            env=env,
            timeout=timeout_s,
            preexec_fn=_limits,
        )
        rss = int(rss_file.read_text()) if rss_file.is_file() else None
    return Done(proc.returncode, proc.stdout, proc.stderr, rss)


def tiny_robot(ns: str, scans: int = 20) -> list[Rec]:
    """A few seconds of one robot: enough for a run, small enough for many."""
    return robot_recs(ns, scans=scans, odoms=int(scans * 2.5))


def session(folder: Path, robots: tuple[str, ...] = ("r0", "r1"), fmt: str = "mcap") -> Path:
    """A session folder with one recording per robot (``<name>.mcap``)."""
    folder.mkdir(parents=True, exist_ok=True)
    for r in robots:
        write(folder / f"{r}.mcap", fmt, tiny_robot(r))
    return folder


def hostile_names_session(folder: Path, abs_target: Path) -> list[str]:
    """One recording whose namespaces are hostile names, plus settings renaming two robots to paths.

    Every robot gets a known initial pose (so every one is placed and written to frames.yaml). Returns the
    robot names msotool must report.
    """
    folder.mkdir(parents=True, exist_ok=True)
    recs: list[Rec] = []
    for n in (*HOSTILE_NAMES, "r0", "r1"):
        recs += tiny_robot(n)
    write(folder / "rec.mcap", "mcap", recs)
    renamed = ("../../x", str(abs_target))
    robots: dict[str, dict[str, object]] = {
        n: {"initial_pose": [float(i), 0.0, 0.0]} for i, n in enumerate(HOSTILE_NAMES)
    }
    for i, (new, old) in enumerate(zip(renamed, ("r0", "r1"), strict=True)):
        robots[new] = {
            "topics": {"scan": f"/{old}/scan", "odom": f"/{old}/odom"},
            "initial_pose": [0, i + 1, 0],
        }
    settings = {"merging": {"frames": "known"}, "robots": robots}
    (folder / "msotool.yaml").write_text(yaml.safe_dump(settings, allow_unicode=True), encoding="utf-8")
    return sorted([*HOSTILE_NAMES, *renamed])


def bad_scan_recording(path: Path, field: str, value: float) -> Path:
    """A robot whose 5th scan has ``field`` set to ``value`` (0, NaN, ...); the others are sane."""
    recs = tiny_robot("")
    scans = [r for r in recs if r.topic == "/scan"]
    bad = scans[4]
    msg = scan_msg(bad.log_ns, bad.msg.ranges)
    setattr(msg, field, value)
    recs[recs.index(bad)] = Rec(bad.topic, bad.msgtype, bad.log_ns, msg)
    return write(path, "mcap", recs)


def chunked_mcap(path: Path, recs: list[Rec], chunk_size: int = 2048, compression: str = "zstd") -> list[int]:
    """A bare MCAP of ``recs`` in many small chunks (mcap's writer); returns each chunk record's offset."""
    from mcap.writer import CompressionType, Writer

    recs = sorted(recs, key=lambda r: r.log_ns)
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=chunk_size, compression=CompressionType[compression.upper()])
        w.start("ros2", "corpus")
        channels: dict[str, int] = {}
        for r in recs:
            if r.topic not in channels:
                sid = w.register_schema(r.msgtype, "ros2msg", HUMBLE.generate_msgdef(r.msgtype)[0].encode())
                channels[r.topic] = w.register_channel(r.topic, "cdr", sid)
            data = HUMBLE.serialize_cdr(r.msg, r.msgtype).tobytes()
            w.add_message(channels[r.topic], r.log_ns, data, r.log_ns)
        w.finish()
    return chunk_offsets(path)


def chunk_offsets(path: Path) -> list[int]:
    """Offsets of the top-level chunk records of an MCAP file (by walking its record framing)."""
    data = path.read_bytes()
    pos, out = 8, []
    while pos + 9 <= len(data):
        op = data[pos]
        length = int.from_bytes(data[pos + 1 : pos + 9], "little")
        if op == 0x06:
            out.append(pos)
        if op == 0x02:
            break
        pos += 9 + length
    return out


def files_outside(root: Path, before: dict[Path, float]) -> list[Path]:
    """Files under ``root`` that are new or changed since ``before`` (a snapshot by ``snapshot``)."""
    now = snapshot(root)
    return sorted(p for p, m in now.items() if before.get(p) != m)


def snapshot(root: Path) -> dict[Path, float]:
    """Every file under ``root`` with its modification time."""
    return {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


def bag_bomb(path: Path, kind: str, declare: int | None = None) -> Path:
    """A ROS 1 bag of ``kind`` (bz2 or lz4) chunks whose third chunk is a bomb.

    The bomb's chunk holds its real records followed by GBs of zeros in a few kB of compressed data (bz2:
    4 GiB in concatenated streams; lz4: 256 MiB in one frame). With ``declare`` its header declares that
    uncompressed size instead of the true one.
    """
    import bz2

    import lz4.frame
    from io_helpers import NOETIC
    from rosbags.rosbag1 import Writer as Writer1

    w = Writer1(path)
    w.set_compression(Writer1.CompressionFormat[kind.upper()])
    w.chunk_threshold = 4096
    plain, done = w.compressor, []

    def compressor(data: bytes) -> bytes:
        done.append(1)
        if len(done) != 3:
            return plain(data)
        if kind == "bz2":
            return plain(data) + bz2.compress(bytes(16 << 20), 9) * 256
        return bytes(lz4.frame.compress(data + bytes(256 << 20)))

    w.compressor = compressor
    with w:
        conns: dict[str, Any] = {}
        for r in sorted(robot_recs("", ros1=True, scans=60, odoms=150), key=lambda r: r.log_ns):
            if r.topic not in conns:
                conns[r.topic] = w.add_connection(r.topic, r.msgtype, typestore=NOETIC)
            w.write(conns[r.topic], r.log_ns, NOETIC.serialize_ros1(r.msg, r.msgtype))
    if declare is not None:  # the size field of the third chunk's header, rewritten in place
        from msotool.io.rosbag1_recover import _records

        data = bytearray(path.read_bytes())
        chunks = [pos for pos, f, _b, _e in _records(bytes(data), 13) if f.get("op") == b"\x05"]
        size_at = data.index(b"size=", chunks[2]) + 5
        data[size_at : size_at + 4] = declare.to_bytes(4, "little")
        path.write_bytes(bytes(data))
    return path


def big_png(path: Path, side: int = 20000) -> Path:
    """A valid grey PNG of ``side`` x ``side`` free pixels in a few hundred kB (zlib of zero rows)."""
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    z = zlib.compressobj(9)
    row = b"\x00" + b"\xfe" * side  # filter byte 0, then free (254) pixels
    idat = b"".join(z.compress(row) for _ in range(side)) + z.flush()
    ihdr = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b""))
    return path


def _reference(image: str, make: Callable[[Path], object] | None = None) -> Callable[[Path], list[str]]:
    """A session whose folder holds reference.yaml pointing at ``image`` (built by ``make`` if given)."""

    def build(tmp: Path) -> list[str]:
        sess = session(tmp / "sess", robots=("r0",))
        if make is not None:
            make(sess / image)
        doc = {"image": image, "resolution": 0.05, "origin": [0.0, 0.0, 0.0], "negate": 0}
        doc |= {"occupied_thresh": 0.65, "free_thresh": 0.196}
        (sess / "reference.yaml").write_text(yaml.safe_dump(doc))
        return _run(sess, tmp)

    return build


LAUGHS = "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{c}: &{c} [{', '.join([f'*{p}'] * 10)}]\n" for p, c in zip("abcdefgh", "bcdefghi", strict=True)
)  # "billion laughs": 10**9 leaves from under 400 bytes


@dataclass(frozen=True)
class Case:
    """One corpus case: ``build(tmp)`` makes its inputs and returns msotool's arguments."""

    name: str
    build: Callable[[Path], list[str]]
    code: int  # the exit code msotool must give
    words: str  # what its one line must say (exit != 0), or a warning its output must hold (exit 0)


def _sess_with(tmp: Path, sidecar: str, text: str | bytes) -> Path:
    sess = session(tmp / "sess", robots=("r0",))
    data = text.encode() if isinstance(text, str) else text
    (sess / sidecar).write_bytes(data)
    return sess


def _run(sess: Path, tmp: Path, *extra: str) -> list[str]:
    return ["run", str(sess), "-o", str(tmp / "out"), *extra]


def _bag_bomb(tmp: Path) -> list[str]:
    bag = write(tmp / "bag", "rosbag2", tiny_robot(""))
    (bag / "metadata.yaml").write_text(LAUGHS)
    return ["inspect", str(bag)]


def _settings(key: str, value: str) -> Callable[[Path], list[str]]:
    def build(tmp: Path) -> list[str]:
        return _run(session(tmp / "sess", robots=("r0",)), tmp, "--set", f"{key}={value}")

    return build


def _bag(kind: str, declare: int | None = None) -> Callable[[Path], list[str]]:
    return lambda t: ["inspect", "--json", str(bag_bomb(t / "rec.bag", kind, declare))]


def _sparse_extra(tmp: Path) -> list[str]:
    bag = write(tmp / "sess" / "r0", "rosbag2", tiny_robot("r0"))
    with open(bag / "disk.img", "wb") as fh:  # 100 GiB that take no disk: a sparse file
        fh.truncate(100 << 30)
    return _run(tmp / "sess", tmp)


CASES: tuple[Case, ...] = (
    Case("rosbag2 folder with a sparse 100 GiB extra file", _sparse_extra, 0, ""),
    Case("reference map of 20000 x 20000 pixels", _reference("big.png", big_png), 3, "limits.max_cells"),
    Case("reference map image /dev/zero", _reference("/dev/zero"), 3, "not a regular file"),
    Case(
        "PGM header of 10^6 x 10^6 pixels",
        _reference("huge.pgm", lambda p: p.write_bytes(b"P5\n1000000 1000000\n255\n" + bytes(100))),
        3,
        "limits.max_cells",
    ),
    Case("bz2 chunk bomb in a ROS 1 bag", _bag("bz2"), 0, "1 damaged chunks skipped"),
    Case("lz4 chunk bomb in a ROS 1 bag", _bag("lz4"), 0, "1 damaged chunks skipped"),
    Case("ROS 1 chunk declaring 4 GiB", _bag("bz2", 0xFFFFFFFF), 0, "chunk declares 4294967295 bytes"),
    *(
        Case(
            f"alias bomb in {f}",
            lambda t, f=f: _run(_sess_with(t, f, LAUGHS), t),
            2 if f == "msotool.yaml" else 3,
            "aliases" if f == "msotool.yaml" else "nodes",
        )
        for f in ("msotool.yaml", "dropouts.yaml", "initial_poses.yaml")
    ),
    Case("alias bomb in rosbag2 metadata.yaml", _bag_bomb, 3, "nodes"),
    Case(
        "binary msotool.yaml", lambda t: _run(_sess_with(t, "msotool.yaml", bytes(range(256))), t), 2, "UTF-8"
    ),
    Case(
        "python tag in msotool.yaml",
        lambda t: _run(_sess_with(t, "msotool.yaml", "seed: !!python/object:os.system [ls]\n"), t),
        2,
        "constructor",
    ),
    Case(
        "YAML syntax error in initial_poses.yaml",
        lambda t: _run(_sess_with(t, "initial_poses.yaml", "robots: {r0: [\n  - : :\n"), t),
        3,
        "not valid YAML at line",
    ),
    Case(
        "--initial-poses /dev/zero",
        lambda t: _run(session(t / "sess", robots=("r0",)), t, "--initial-poses", "/dev/zero"),
        3,
        "not a regular file",
    ),
    Case("recording /dev/null", lambda t: ["inspect", "/dev/null"], 3, "device, FIFO or socket"),
    Case(
        "--method best", lambda t: _run(session(t / "sess", robots=("r0",)), t, "--method", "best"), 2, "best"
    ),
    Case(
        "-o .",
        lambda t: ["run", str(session(t / "sess", robots=("r0",))), "-o", ".", "--force"],
        2,
        "working",
    ),
    *(
        Case(f"--set {k}={v}", _settings(k, v), 2, k)
        for k, v in (
            ("acquisition.resolution_m", "0"),
            ("acquisition.resolution_m", "-1"),
            ("acquisition.resolution_m", ".nan"),
            ("acquisition.resolution_m", "1e-5"),
            ("acquisition.window_m", ".inf"),
            ("metrics.tegm_fraction", "5"),
            ("transmission.period_s", "0.001"),
        )
    ),
)

__all__ = [
    "HOSTILE_NAMES",
    "T0_NS",
    "Done",
    "bad_scan_recording",
    "files_outside",
    "hostile_names_session",
    "run_bounded",
    "session",
    "snapshot",
    "tiny_robot",
]
