"""Hour-long sessions in bounded memory: a robot's recording is dropped once acquired, and session.mcap
reads its scans again from the recording, one at a time, giving the same bytes."""

from __future__ import annotations

import gc
import weakref
from pathlib import Path

import numpy as np
import pytest
from corpus import chunked_mcap, session, tiny_robot
from io_helpers import SCAN_T, T0_NS, Rec, ranges_for, scan_msg, write
from mcap.reader import make_reader

from msotool import pipeline
from msotool.config import Settings
from msotool.errors import InputError
from msotool.io.export import session_mcap_bytes
from msotool.io.recordings import open_session, reread_scans


def _odd_scans(ns: str) -> list[Rec]:
    """A robot whose scan topic has what the reader drops: an empty scan (not a usable one), a stamp far
    from the others (usable, then dropped) and a repeated stamp (the second dropped)."""
    recs = [r for r in tiny_robot(ns, scans=30) if r.topic != f"/{ns}/scan"]
    scan_ns = [T0_NS + 1_000_000 + i * 100_000_000 for i in range(30)]
    stamps = list(scan_ns)
    stamps[7] = T0_NS + 10**9 * 86_400 * 400  # a year off
    stamps[12] = stamps[11]
    for i, (t, stamp) in enumerate(zip(scan_ns, stamps, strict=True)):
        ranges = np.zeros(0, np.float32) if i == 3 else ranges_for(i, 90)
        recs.append(Rec(f"/{ns}/scan", SCAN_T, t, scan_msg(stamp, ranges, frame=f"{ns}/laser")))
    return recs


def test_scans_read_again_are_those_read_first(tmp_path: Path) -> None:
    write(tmp_path / "r0.mcap", "mcap", _odd_scans("r0"))
    log = open_session([str(tmp_path / "r0.mcap")]).robots["r0"]
    assert log.scans is not None and log.scan_origin is not None
    assert len(log.scans) == 27  # 30 less the empty, the far and the repeated
    assert log.warnings["scan_empty_dropped"] == 1 and log.warnings["scan_stamp_far_dropped"] == 1
    again = list(reread_scans(log.scan_origin))
    assert np.stack(again).tobytes() == log.scans.ranges.tobytes()  # NaN and inf beams included


def test_scans_read_again_from_many_chunks_one_damaged_are_those_read_first(tmp_path: Path) -> None:
    """A second read parses only the scan topic's messages once each channel is known (other channels'
    records are only checked), and gives the first read's scans, damaged chunks' lost alike."""
    from msotool.io.mcap_recover import StreamState
    from msotool.io.recordings import Collected, _mcap_messages

    path = tmp_path / "r0.mcap"
    offsets = chunked_mcap(path, tiny_robot("r0", scans=60), compression="none")
    data = bytearray(path.read_bytes())
    for at in offsets[3:7]:  # four chunks' records: their CRCs no longer match
        data[at + 9 + 60] ^= 0xFF
    path.write_bytes(bytes(data))
    log = open_session([str(path)]).robots["r0"]
    assert log.scans is not None and log.scan_origin is not None and 0 < len(log.scans) < 60
    again = list(reread_scans(log.scan_origin))
    assert np.stack(again).tobytes() == log.scans.ranges.tobytes()
    state = StreamState()
    scans = list(_mcap_messages(path, Collected(), state, only="/r0/scan"))
    assert len(scans) == len(log.scans)  # tiny_robot's scans are all usable
    assert state.damaged_chunks == 4
    full = StreamState()
    assert len(list(_mcap_messages(path, Collected(), full))) > len(scans)
    # the other topics' messages parsed only until their channels were registered (the first chunk)
    assert state.messages - len(scans) < 10 < full.messages - len(scans)


def test_scans_read_again_from_a_changed_recording_are_refused(tmp_path: Path) -> None:
    path = write(tmp_path / "r0.mcap", "mcap", tiny_robot("r0", scans=20))
    origin = open_session([str(path)]).robots["r0"].scan_origin
    assert origin is not None
    write(path, "mcap", tiny_robot("r0", scans=15))  # five scans fewer
    with pytest.raises(InputError, match="changed during the run"):
        list(reread_scans(origin))


def test_scans_of_a_format_read_whole_are_kept_in_memory(tmp_path: Path) -> None:
    path = write(tmp_path / "r0", "rosbag2", tiny_robot("r0"))  # SQLite, read through rosbags
    log = open_session([str(path)]).robots["r0"]
    assert log.scans is not None and log.scan_origin is None
    playback = pipeline.keep(log, 0).scans
    assert playback is not None and playback.ranges is log.scans.ranges


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return session(tmp_path_factory.mktemp("mem") / "sess")


def _scan_messages(data: bytes) -> dict[str, int]:
    import io

    counts: dict[str, int] = {}
    for _schema, channel, _message in make_reader(io.BytesIO(data)).iter_messages():
        if channel.topic.endswith("/scan"):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def test_run_drops_each_recording_once_acquired_and_session_mcap_keeps_every_scan(folder: Path) -> None:
    settings = Settings()
    kept = pipeline.run(open_session([str(folder)], settings), settings, workers=1)
    sess = open_session([str(folder)], settings)
    scans = {n: weakref.ref(log.scans) for n, log in sess.robots.items() if log.scans is not None}
    released = pipeline.run(sess, settings, workers=1, release_recordings=True)
    gc.collect()
    assert sorted(scans) == ["r0", "r1"]
    assert all(ref() is None for ref in scans.values()), "a robot's scans outlived its acquisition"
    assert all(log.odom is None and log.scans is None for log in sess.robots.values())
    data = session_mcap_bytes(released)
    assert data == session_mcap_bytes(kept)  # read again from the recordings: the same bytes
    assert _scan_messages(data) == {"/r0/scan": 20, "/r1/scan": 20}
    assert released.robots["r0"].scan_log is not None and released.robots["r0"].scan_log.ranges is None


def test_a_recording_handed_to_a_worker_is_let_go_once_pickled(folder: Path) -> None:
    import pickle

    log = open_session([str(folder)]).robots["r0"]
    handoff = pipeline._Handoff(log)
    scans = weakref.ref(log.scans) if log.scans is not None else None
    sent = pickle.loads(pickle.dumps(handoff))
    assert type(sent) is type(log) and sent.scans is not None and log.scans is not None
    assert sent.scans.ranges.tobytes() == log.scans.ranges.tobytes() and sent.odom is not None
    del log
    gc.collect()
    assert scans is not None and scans() is None  # only the worker's copy is left
    with pytest.raises(RuntimeError):
        pickle.dumps(handoff)


def test_workers_given_the_recordings_make_the_serial_run_bytes(folder: Path) -> None:
    settings = Settings()
    serial = pipeline.run(open_session([str(folder)], settings), settings, workers=1)
    sess = open_session([str(folder)], settings)
    parallel = pipeline.run(sess, settings, workers=2, release_recordings=True)
    assert all(log.scans is None for log in sess.robots.values())
    assert session_mcap_bytes(parallel) == session_mcap_bytes(serial)
