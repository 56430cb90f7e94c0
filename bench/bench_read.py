"""Read speed of msotool's recording reader next to plain rosbags deserialization of the same files.

    python3 bench/bench_read.py [PATH ...]

Default PATHs: the real TurtleBot4 rosbag2 and ROS 1 demo bag (``../shared/data/real``, if present) and
``sample_logs/*``. For each PATH it prints messages/s and MB/s (file bytes over CPU time, best of 5) for:

- ``msotool``: ``open_session`` — read, deserialize the scan/odometry/map/tf_static topics, build arrays;
- ``rosbags same topics``: AnyReader + ``deserialize`` of the same topics, nothing kept;
- ``rosbags all``: AnyReader + ``deserialize`` of every message;
- ``msotool stream`` (MCAP only): the cut-file path (mcap stream reader), forced on an intact file.
"""

from __future__ import annotations

import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from msotool.errors import MsoError
from msotool.io import open_session
from msotool.io.recordings import Collected, _read_mcap_stream, resolve_paths
from msotool.io.topics import wanted_topics
from msotool.model import PackedGrid, Session

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "data" / "real"


def _size(path: Path) -> int:
    return (
        sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
        if path.is_dir()
        else path.stat().st_size
    )


def _best(fn: Callable[[], int], repeats: int = 5) -> tuple[float, int]:
    best, n = float("inf"), 0
    for _ in range(repeats):
        # CPU time of this process: the machine is shared, and wall time mostly measures the neighbours
        t = time.process_time()
        n = fn()
        best = min(best, time.process_time() - t)
    return best, n


def _rosbags(paths: list[Path], only_wanted: bool) -> int:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    n = 0
    for path in paths:
        with AnyReader([path], default_typestore=ts) as reader:
            types = {c.topic: c.msgtype for c in reader.connections}
            keep = set(wanted_topics(types)) if only_wanted else set(types)
            for conn, _t, raw in reader.messages([c for c in reader.connections if c.topic in keep]):
                reader.deserialize(raw, conn.msgtype)
                n += 1
    return n


def _held_bytes(session: Session) -> int:
    """Bytes of the arrays a Session keeps (shared map cells counted once)."""
    seen: set[int] = set()
    total = 0
    for log in session.robots.values():
        arrays = [
            getattr(x, f)
            for x in (log.scans, log.odom, log.ground_truth, log.laser_odom)
            if x is not None
            for f in ("stamps", "log_ns", "ranges", "x", "y", "yaw", "vx", "wz", "pose_cov", "twist_cov")
            if hasattr(x, f)
        ]
        for a in arrays:
            if id(a) not in seen:
                seen.add(id(a))
                total += a.nbytes
        for m in log.maps:  # the recorded maps are kept packed: their packed bytes
            held = m.map.data if isinstance(m.map, PackedGrid) else m.map.cells
            if id(held) not in seen:
                seen.add(id(held))
                total += len(held) if isinstance(held, bytes) else held.nbytes
    return total


def _row(label: str, seconds: float, decoded: int, messages: int, nbytes: int) -> None:
    rate, mbs = messages / seconds, nbytes / seconds / 1e6
    print(f"  {label:22s} {seconds * 1e3:8.1f} ms {rate:9.0f} msg/s {mbs:7.1f} MB/s  ({decoded} decoded)")


def bench(path: Path) -> None:
    targets = resolve_paths([str(path)])
    files = [t.path for t in targets]
    nbytes = sum(_size(f) for f in files)
    print(f"{path}  ({len(files)} recording(s), {nbytes / 1e6:.1f} MB)")
    total = 0

    def ours() -> int:
        nonlocal total
        s = open_session([str(path)])
        total = sum(r.messages for r in s.recordings)
        decoded = 0
        for log in s.robots.values():
            decoded += sum(
                len(x) for x in (log.scans, log.odom, log.ground_truth, log.laser_odom) if x is not None
            )
            decoded += len(log.maps)
        return decoded

    t, n = _best(ours)
    _row("msotool", t, n, total, nbytes)
    try:
        t, n = _best(lambda: _rosbags(files, True))
        _row("rosbags same topics", t, n, total, nbytes)
        t, n = _best(lambda: _rosbags(files, False))
        _row("rosbags all", t, n, total, nbytes)
    except Exception as exc:  # rosbags refuses the file (e.g. the demo bag's index)
        print(f"  rosbags                refuses it: {type(exc).__name__}: {exc}")
    tracemalloc.start()
    s = open_session([str(path)])
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    held = _held_bytes(s)
    span_h = max(s.duration_s, 1e-9) / 3600
    print(
        f"  memory: peak {peak / 1e6:.1f} MB while reading, {held / 1e6:.1f} MB held for {s.duration_s:.0f} s"
        f" of {len(s.robots)} robot(s) (~{held / 1e6 / span_h / max(len(s.robots), 1):.0f} MB per robot-hour)"
    )
    mcaps = [f for f in files if f.suffix == ".mcap"]
    if mcaps:

        def stream() -> int:
            return sum(_read_mcap_stream(f, Collected()).messages for f in mcaps)

        t, n = _best(stream)
        _row("msotool stream (mcap)", t, n, n, sum(_size(f) for f in mcaps))


def main(argv: list[str]) -> None:
    paths = [Path(p) for p in argv]
    if not paths:
        paths = [
            REAL / "olin_mac_turtlebot4" / "macfirst_floor_take_2",
            REAL / "laser_scan_matcher_demo" / "demo.bag",
        ]
        paths = [p for p in paths if p.exists()]
        paths += sorted(p for p in (ROOT / "sample_logs").glob("*") if p.is_dir())
    print("msg/s and MB/s: all messages and bytes of the recording over CPU time (best of 5)")
    for p in paths:
        try:
            bench(p)
        except MsoError as exc:  # e.g. a sample log being rewritten by the simulator meanwhile
            print(f"{p}: skipped ({exc})")


if __name__ == "__main__":
    main(sys.argv[1:])
