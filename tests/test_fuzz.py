"""Fuzzing (docs/reliability.md): the readers and sidecar parsers on mutated bytes of real recordings.

Each target reads a real file (``../shared/data/real/``, ``sample_logs/``) with a few bytes flipped,
overwritten with boundary integers, cut, duplicated or zeroed by hypothesis. The contract: msotool's own error
(``MsoError``: a one-line exit 2 or 3) or a result; any other exception is a bug.

CI runs a few examples per target. ``MSOTOOL_FUZZ_EXAMPLES=N`` runs N per target, and
``MSOTOOL_FUZZ_LOG=file`` records every failure in that file (one JSON line: target, exception, where)
instead of stopping at the first, with a line per target counting the inputs tried: the long run of
docs/reliability.md is ``MSOTOOL_FUZZ_EXAMPLES=100000 MSOTOOL_FUZZ_LOG=fuzz.jsonl pytest tests/test_fuzz.py``
under ``timeout``.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from msotool import config
from msotool.errors import MsoError
from msotool.io import carmen, mapfile, sidecars
from msotool.io.recordings import inspect_session, open_session

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "data" / "real"
SAMPLE = ROOT / "sample_logs" / "office3"
EXAMPLES = int(os.environ.get("MSOTOOL_FUZZ_EXAMPLES", "0"))
LOG = os.environ.get("MSOTOOL_FUZZ_LOG")
BOUNDARY = (0, 1, 0x7F, 0xFF, 0x7FFF_FFFF, 0xFFFF_FFFF, 1 << 63, (1 << 64) - 1)


@st.composite
def mutations(draw: st.DrawFn) -> list[tuple[str, float, int]]:
    """1 to 6 edits, each (kind, where as a fraction of the file, a value)."""
    kinds = st.sampled_from(["flip", "byte", "int32", "int64", "cut", "dup", "zero"])
    edit = st.tuples(kinds, st.floats(0.0, 1.0, exclude_max=True), st.integers(0, 255))
    return draw(st.lists(edit, min_size=1, max_size=6))


def mutate(data: bytes, edits: list[tuple[str, float, int]]) -> bytes:
    """``data`` with ``edits`` applied in order."""
    buf = bytearray(data)
    for kind, where, value in edits:
        pos = int(where * len(buf))
        if kind == "flip" and buf:
            buf[pos] ^= 1 << (value % 8)
        elif kind == "byte" and buf:
            buf[pos] = value
        elif kind in ("int32", "int64"):
            width = 4 if kind == "int32" else 8
            num = BOUNDARY[value % len(BOUNDARY)] & ((1 << (8 * width)) - 1)
            buf[pos : pos + width] = num.to_bytes(width, "little")
        elif kind == "cut":
            del buf[pos:]
        elif kind == "dup":
            buf[pos:pos] = buf[pos : pos + value * 16]
        elif kind == "zero":
            buf[pos : pos + value * 16] = bytes(len(buf[pos : pos + value * 16]))
    return bytes(buf)


def _read_recording(path: Path) -> None:
    inspect_session(open_session([str(path)]))


def _read_carmen(path: Path) -> None:
    carmen.convert_log(carmen.read_log(path), carmen.ConvertOptions())


def _read_settings(path: Path) -> None:
    config.load([str(path)])


def _read_map(path: Path) -> None:
    mapfile.load_map(path)


# target: (source files copied into a fresh folder, the file mutated, the reader given the folder)
Target = tuple[tuple[Path, ...], str, Callable[[Path], None], str]


def _targets(tmp: Path) -> dict[str, Target]:
    olin = REAL / "olin_mac_turtlebot4" / "macfirst_floor_take_2"
    settings_file = tmp / "msotool.yaml"
    settings_file.write_text(yaml.safe_dump(config.to_dict(config.Settings()), sort_keys=False))
    maps = REAL / "olin_mac_turtlebot4" / "maps"
    return {
        "rosbag1": (
            (REAL / "laser_scan_matcher_demo" / "demo.bag",),
            "demo.bag",
            _read_recording,
            "demo.bag",
        ),
        "mcap": ((SAMPLE / "tb3_0.mcap",), "tb3_0.mcap", _read_recording, "tb3_0.mcap"),
        "rosbag2 db3": (tuple(olin.iterdir()), "macfirst_floor_take_2_0.db3", _read_recording, "."),
        "rosbag2 metadata": (tuple(olin.iterdir()), "metadata.yaml", _read_recording, "."),
        "carmen": ((REAL / "mit_csail" / "csail.corrected.log",), "csail.corrected.log", _read_carmen, "x"),
        "initial_poses": (
            (SAMPLE / "initial_poses.yaml",),
            "initial_poses.yaml",
            sidecars.load_initial_poses,
            "x",
        ),
        "dropouts": ((SAMPLE / "dropouts.yaml",), "dropouts.yaml", sidecars.load_dropouts, "x"),
        "settings": ((settings_file,), "msotool.yaml", _read_settings, "x"),
        "map yaml": (
            (maps / "ac112_to_lot_a.yaml", maps / "ac112_to_lot_a.pgm"),
            "ac112_to_lot_a.yaml",
            _read_map,
            "x",
        ),
        "map pgm": ((SAMPLE / "reference.yaml", SAMPLE / "reference.pgm"), "reference.pgm", _read_map, "x"),
    }


NAMES = (
    "rosbag1",
    "mcap",
    "rosbag2 db3",
    "rosbag2 metadata",
    "carmen",
    "initial_poses",
    "dropouts",
    "settings",
    "map yaml",
    "map pgm",
)
SLOW = {"rosbag1", "mcap", "rosbag2 db3", "rosbag2 metadata", "carmen"}


def _record(name: str, exc: BaseException | None, seconds: float) -> None:
    """In a long run: a failure (or an input tried, exc None) as a JSON line of ``MSOTOOL_FUZZ_LOG``."""
    assert LOG is not None
    entry: dict[str, Any] = {"target": name, "s": round(seconds, 3)}
    if exc is not None:
        frame = traceback.extract_tb(exc.__traceback__)[-1]
        entry |= {
            "error": f"{type(exc).__name__}: {str(exc)[:200]}",
            "at": f"{frame.filename}:{frame.lineno}",
        }
    with open(LOG, "a", encoding="utf-8") as fh:
        fh.write(json.dumps(entry) + "\n")


@pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/real/ (the real recordings) is absent")
@pytest.mark.parametrize("name", NAMES)
def test_mutated_inputs_give_a_result_or_msotools_own_error(
    name: str, tmp_path_factory: pytest.TempPathFactory
) -> None:
    base = tmp_path_factory.mktemp("fuzz")
    sources, mutated, reader, arg = _targets(base)[name]
    originals = {p.name: p.read_bytes() for p in sources}
    examples = EXAMPLES or (6 if name in SLOW else 40)

    @settings(
        max_examples=examples,
        deadline=None,  # bounded by the test's timeout instead: the first example pays the imports
        derandomize=not LOG,  # CI: the same inputs every run
        suppress_health_check=list(HealthCheck),
        database=None,
    )
    @given(edits=mutations())
    def check(edits: list[tuple[str, float, int]]) -> None:
        work = base / "in"
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir()
        for fname, data in originals.items():
            (work / fname).write_bytes(mutate(data, edits) if fname == mutated else data)
        target = work if arg == "." else work / (mutated if arg == "x" else arg)
        start = time.monotonic()
        try:
            reader(target)
        except MsoError:
            pass
        except Exception as exc:
            if LOG is None:
                raise
            _record(name, exc, time.monotonic() - start)
        if LOG is not None:
            _record(name, None, time.monotonic() - start)

    check()
