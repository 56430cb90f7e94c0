"""Transmission stage: links, the three rows of the paper's Table 2, topologies, accounting."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from transmission_helpers import SetMap, windows_for

from msotool.config import TransmissionSettings
from msotool.errors import InputError, SettingsError
from msotool.model import LinkOutage, NetworkEvents
from msotool.transmission import (
    SenderQueues,
    build_links,
    merge_intervals,
    numbering,
    replay,
    silence_s,
    stream_gaps,
)

ROBOTS = ["r0", "r1", "r2"]
S = TransmissionSettings()  # period 1 s, broadcasts every 2 s, timeout 3 s, latency 0.05 s


def run(net: NetworkEvents | None, end_s: float = 30.0, spans=None, settings=S, robots=ROBOTS):
    spans = spans or {r: (0.0, end_s) for r in robots}
    return replay(windows_for(robots, end_s), net, spans, robots, settings, SetMap)


def kinds(rep, kind: str) -> list[dict]:
    """The events of one kind, as their events.jsonl rows."""
    return [e.row() for e in rep.summary.events if e.kind == kind]


def master_at(rep, t_s: float) -> str | None:
    current = None
    for e in kinds(rep, "master_change"):
        if e["t_s"] <= t_s:
            current = e["to"]
    return current


# --- links --------------------------------------------------------------------------------------------


def test_merge_intervals_unions_overlaps_and_drops_empty() -> None:
    got = merge_intervals(np.array([[5, 7], [1, 3], [2, 4], [6, 6.5], [9, 9], [4, 4.5]]))
    assert got.tolist() == [[1, 4.5], [5, 7]]


def test_stream_gaps_only_longer_than_timeout() -> None:
    t = np.array([0.0, 0.5, 1.0, 5.0, 5.2, 9.0])
    assert stream_gaps(t, 3.0).tolist() == [[1.0, 5.0], [5.2, 9.0]]
    assert stream_gaps(t, 4.0).tolist() == []


def test_links_joins_failures_and_recording_end() -> None:
    spans = {"a": (0.0, 30.0), "b": (2.0, 20.0), "c": (0.0, 25.0)}
    net = NetworkEvents(
        outages=(LinkOutage("a", 10.0, 12.0), LinkOutage("a", 11.0, 14.0)),
        failures={"c": 27.0},  # the file says otherwise than c's recording end
        joins={"a": 1.0},
    )
    links = build_links(net, spans, S)
    assert links.join_s == {"a": 1.0, "b": 2.0, "c": 0.0}
    assert links.fail_s["a"] == math.inf
    assert links.fail_s["b"] == 20.0 and links.failure_source["b"] == "recording_end"
    assert links.fail_s["c"] == 27.0 and links.failure_source["c"] == "dropouts"
    assert links.down_s["a"].tolist() == [[10.0, 14.0]]
    assert not links.up("a", 0.5) and links.up("a", 9.99) and not links.up("a", 10.0)
    assert not links.up("a", 13.99) and links.up("a", 14.0)
    t = np.linspace(0, 30, 301)
    assert np.array_equal(links.up_at("a", t), [links.up("a", x) for x in t])
    assert links.up_intervals("a").tolist() == [[1.0, 10.0], [14.0, 30.0]]
    assert links.up_intervals("b").tolist() == [[2.0, 20.0]]


def test_links_stream_gaps_become_outages() -> None:
    times = {"a": np.array([0.0, 1.0, 2.0, 8.0, 9.0, 10.0])}
    links = build_links(None, {"a": (0.0, 10.0)}, S, message_times_s=times)
    assert links.down_s["a"].tolist() == [[2.0, 8.0]]


def test_a_robot_recording_slowly_is_silent_only_after_missing_its_own_messages() -> None:
    """The timeout holds three DSCT periods (3 s at 1 s); a robot recording every 5 s is silent after
    three of its own intervals, 15 s, not after 3 s; a fast recording keeps the timeout."""
    slow = np.concatenate([np.arange(0.0, 50.0, 5.0), np.arange(70.0, 100.0, 5.0)])  # a 25 s pause
    links = build_links(None, {"a": (0.0, 95.0)}, S, message_times_s={"a": slow})
    assert silence_s(slow, S) == pytest.approx(15.0)
    assert links.down_s["a"].tolist() == [[45.0, 70.0]]
    fast = np.concatenate([np.arange(0.0, 10.0, 0.05), np.arange(14.0, 20.0, 0.05)])
    assert silence_s(fast, S) == S.heartbeat_timeout_s
    down = build_links(None, {"a": (0.0, 20.0)}, S, message_times_s={"a": fast}).down_s["a"]
    assert down.shape == (1, 2) and down[0, 1] == pytest.approx(14.0)


def test_links_reject_outage_ending_before_it_starts() -> None:
    with pytest.raises(InputError, match="ends before it starts"):
        build_links(NetworkEvents(outages=(LinkOutage("a", 5.0, 4.0),)), {"a": (0.0, 9.0)}, S)


def test_sender_queue_is_fifo_under_bandwidth() -> None:
    links = build_links(None, {"a": (0.0, 9.0)}, replace(S, bandwidth_bps=8000.0, latency_s=0.1))
    q = SenderQueues(links)
    # 1000 bytes take 1 s at 8 kbit/s: the second message waits for the first
    assert q.arrival_s("a", 0.0, 1000) == pytest.approx(1.1)
    assert q.arrival_s("a", 0.5, 1000) == pytest.approx(2.1)
    assert q.arrival_s("a", 5.0, 500) == pytest.approx(5.6)
    assert q.arrival_s("b", 0.5, 0) == pytest.approx(0.6)  # another sender's link is not busy


def test_bandwidth_delays_windows_in_replay() -> None:
    s = replace(S, bandwidth_bps=1000.0)  # a 100-byte window takes 0.8 s
    rep = run(None, end_s=10.0, settings=s)
    delays = [e["t_s"] - e["sent_s"] for e in kinds(rep, "deliver")]
    assert delays and all(d == pytest.approx(0.8 + s.latency_s) for d in delays)


def test_numbering_order_then_sorted_rest() -> None:
    assert numbering(["c", "x", "a"], ["a", "b", "c", "d"]) == ["c", "a", "b", "d"]


def test_settings_that_would_time_out_live_robots_are_rejected() -> None:
    with pytest.raises(SettingsError, match="heartbeat_timeout_s"):
        run(None, settings=replace(S, heartbeat_timeout_s=2.0))
    with pytest.raises(SettingsError, match="period_s"):
        run(None, settings=replace(S, period_s=0.0))


# --- Table 2 row 1: an exploration robot enters the network --------------------------------------------


def test_explorer_joins_master_unchanged() -> None:
    spans = {"r0": (0.0, 30.0), "r1": (0.0, 30.0), "r2": (10.0, 30.0)}  # r2's recording starts late
    rep = run(None, spans=spans)
    joins = {j["robot"]: j["t_s"] for j in rep.summary.joins}
    assert set(joins) == set(ROBOTS)
    assert joins["r2"] == pytest.approx(10.0 + S.latency_s)  # its first message is the request
    assert rep.summary.master_changes == ()
    assert master_at(rep, 30.0) == "r0"
    j = next(e for e in kinds(rep, "join") if e["robot"] == "r2")
    assert (j["number"], j["address"], j["master"]) == (2, "10.0.0.3", "r0")
    assert all(e["t_s"] >= 10.0 for e in kinds(rep, "send") if e["robot"] == "r2")
    assert any(e["robot"] == "r2" for e in kinds(rep, "deliver"))
    later = [b for b in kinds(rep, "broadcast") if b["t_s"] > joins["r2"]]
    assert later and all(b["members"] == ROBOTS for b in later)
    before = [b for b in kinds(rep, "broadcast") if b["t_s"] < joins["r2"]]
    assert before and all("r2" not in b["members"] for b in before)


def test_join_time_from_dropouts_overrides_recording_start() -> None:
    rep = run(NetworkEvents(joins={"r2": 12.0}))
    sends = [e["t_s"] for e in kinds(rep, "send") if e["robot"] == "r2"]
    assert min(sends) == pytest.approx(12.0)


# --- Table 2 row 2: an exploration robot exits the network ----------------------------------------------


def test_explorer_exits_after_timeout_and_others_are_told() -> None:
    rep = run(NetworkEvents(failures={"r2": 10.5}))
    exits = kinds(rep, "exit")
    assert [e["robot"] for e in exits] == ["r2"]
    last_heard = max(e["t_s"] for e in kinds(rep, "deliver") if e["robot"] == "r2")
    assert exits[0]["t_s"] == pytest.approx(last_heard + S.heartbeat_timeout_s)  # not a moment earlier
    assert exits[0]["least_number"] == 1 and exits[0]["master"] == "r0"
    assert rep.summary.master_changes == ()
    assert all(e["t_s"] < 10.5 for e in kinds(rep, "send") if e["robot"] == "r2")
    told = [b for b in kinds(rep, "broadcast") if b["t_s"] > exits[0]["t_s"]]
    assert told and all(b["members"] == ["r0", "r1"] for b in told)
    unaware = [b for b in kinds(rep, "broadcast") if 10.5 < b["t_s"] < exits[0]["t_s"]]
    assert unaware and all("r2" in b["members"] for b in unaware)


def test_recording_end_is_a_failure_unless_the_file_says_otherwise() -> None:
    spans = {"r0": (0.0, 30.0), "r1": (0.0, 30.0), "r2": (0.0, 12.0)}
    ended = run(None, spans=spans)
    assert [e["robot"] for e in kinds(ended, "exit")] == ["r2"]
    assert max(e["t_s"] for e in kinds(ended, "send") if e["robot"] == "r2") < 12.0
    told = run(NetworkEvents(failures={"r2": 20.0}), spans=spans)
    assert max(e["t_s"] for e in kinds(told, "send") if e["robot"] == "r2") == pytest.approx(20.0 - 1.0)


def test_short_outage_is_not_an_exit_long_one_is_exit_then_join() -> None:
    short = run(NetworkEvents(outages=(LinkOutage("r2", 10.2, 11.9),)))
    assert kinds(short, "exit") == []
    drops = kinds(short, "drop")
    assert drops == []  # r2 simply does not send while down
    long = run(NetworkEvents(outages=(LinkOutage("r2", 10.2, 16.0),)))
    assert [e["robot"] for e in kinds(long, "exit")] == ["r2"]
    assert [j["robot"] for j in long.summary.joins].count("r2") == 2
    rejoin = [j["t_s"] for j in long.summary.joins if j["robot"] == "r2"][-1]
    assert rejoin == pytest.approx(16.0 + S.latency_s)


def test_outages_are_logged_for_the_timeline_in_time_order() -> None:
    for topology in ("dsct", "static", "ideal"):
        net = NetworkEvents(outages=(LinkOutage("r2", 10.2, 16.0), LinkOutage("r1", 20.0, 40.0)))
        rep = run(net, settings=replace(S, topology=topology))
        down = [(e["t_s"], e["robot"]) for e in kinds(rep, "link_down")]
        up = [(e["t_s"], e["robot"]) for e in kinds(rep, "link_up")]
        assert down == [(10.2, "r2"), (20.0, "r1")], topology
        assert up == [(16.0, "r2")], topology  # r1's outage lasts past the session's end
        times = [e.t_s for e in rep.summary.events]
        assert times == sorted(times), topology


# --- Table 2 row 3: the master exits the network --------------------------------------------------------


def test_master_exits_least_numbered_takes_over_and_others_reconnect() -> None:
    rep = run(NetworkEvents(failures={"r0": 10.5}))
    (mc,) = rep.summary.master_changes
    last_bcast = max(b["t_s"] for b in kinds(rep, "broadcast") if b["robot"] == "r0")
    assert (mc["from"], mc["to"]) == ("r0", "r1")
    assert mc["t_s"] == pytest.approx(last_bcast + S.heartbeat_timeout_s)
    assert {"t_s": mc["t_s"], "robot": "r0"} in rep.summary.exits
    after = [e for e in kinds(rep, "deliver") if e["t_s"] > mc["t_s"]]
    assert after and all(e["to"] == "r1" and e["robot"] == "r2" for e in after)
    assert all(e["t_s"] < 10.5 for e in kinds(rep, "send") if e["robot"] == "r0")


def test_new_master_inherits_the_map_it_received_not_the_old_masters_latest() -> None:
    # r1 misses the broadcast at 8 s (its link is down 7-9.5 s); the master dies at 10 s
    net = NetworkEvents(outages=(LinkOutage("r1", 7.0, 9.5),), failures={"r0": 10.0})
    rep = run(net)
    (mc,) = rep.summary.master_changes
    assert mc["to"] == "r1"
    ev = next(e for e in kinds(rep, "master_change") if e["from"] == "r0")
    got_r1 = [b for b in kinds(rep, "broadcast") if "r1" in b["to"] and b["t_s"] <= mc["t_s"]]
    got_r2 = [b for b in kinds(rep, "broadcast") if "r2" in b["to"] and b["t_s"] <= mc["t_s"]]
    assert ev["inherited_snapshot"] == got_r1[-1]["snapshot"]
    assert ev["inherited_cells"] == got_r1[-1]["known_cells"] < got_r2[-1]["known_cells"]
    # the new master's final map is that snapshot plus what it merged itself afterwards
    final = rep.global_map.items  # type: ignore[attr-defined]
    after = {(e["robot"], e["window_t_s"]) for e in kinds(rep, "deliver") if e["t_s"] >= mc["t_s"]}
    own = {("r1", float(t)) for t in range(math.ceil(mc["t_s"]), 31)} | {("r1", math.floor(mc["t_s"]))}
    inherited = final - after - own
    assert len(inherited) == ev["inherited_cells"]
    old_latest = {(e["robot"], e["window_t_s"]) for e in kinds(rep, "deliver") if e["to"] == "r0"}
    assert ("r2", 8.0) in old_latest and ("r2", 8.0) not in final  # merged by r0 after r1's snapshot


def test_master_alone_failing_leaves_next_robot_to_take_over_on_its_own() -> None:
    spans = {"r0": (0.0, 30.0), "r1": (15.0, 30.0)}
    rep = run(NetworkEvents(failures={"r0": 10.0}), spans=spans, robots=["r0", "r1"])
    (mc,) = rep.summary.master_changes
    assert mc["to"] == "r1" and mc["t_s"] == pytest.approx(15.0 + S.heartbeat_timeout_s)
    ev = next(e for e in kinds(rep, "master_change") if e["from"] == "r0")
    assert ev["inherited_snapshot"] is None and ev["inherited_cells"] == 0


# --- topologies -------------------------------------------------------------------------------------------


def coverage_at(rep, t: np.ndarray) -> np.ndarray:
    ct, ck = rep.summary.coverage_t_s, rep.summary.coverage_cells
    i = np.searchsorted(ct, t, side="right") - 1
    return np.where(i >= 0, ck[np.maximum(i, 0)], 0)


def test_master_failure_dsct_keeps_building_static_stops_ideal_bounds_both() -> None:
    net = NetworkEvents(outages=(LinkOutage("r2", 20.0, 23.0),), failures={"r0": 12.0})
    reps = {
        topo: run(net, end_s=40.0, settings=replace(S, topology=topo)) for topo in ("dsct", "static", "ideal")
    }
    fail = 12.0
    t = np.linspace(0.0, 40.0, 801)
    cov = {k: coverage_at(r, t) for k, r in reps.items()}
    after = t > fail + S.latency_s
    failover = reps["dsct"].summary.master_changes[0]["t_s"]
    assert cov["dsct"][-1] > cov["dsct"][t <= failover].max()  # keeps gaining after the failure
    assert cov["static"][after].max() == cov["static"][after].min()  # stops
    assert reps["static"].summary.master_changes == ()
    assert np.all(cov["ideal"] >= cov["dsct"]) and np.all(cov["ideal"] >= cov["static"])
    assert cov["ideal"][-1] > cov["dsct"][-1] > cov["static"][-1]
    assert (
        reps["ideal"].summary.dropped == 0 and reps["ideal"].summary.sent == reps["ideal"].summary.delivered
    )


def test_no_failure_dsct_and_static_agree() -> None:
    a = run(None, settings=replace(S, topology="dsct"))
    b = run(None, settings=replace(S, topology="static"))
    assert a.summary.events == b.summary.events


# --- accounting, copies, determinism -----------------------------------------------------------------------


def test_counts_bytes_and_delivered_windows_agree_with_events() -> None:
    rep = run(NetworkEvents(outages=(LinkOutage("r0", 5.0, 6.5),), failures={"r2": 20.0}))
    s = rep.summary
    sends, delivers, drops = kinds(rep, "send"), kinds(rep, "deliver"), kinds(rep, "drop")
    assert (s.sent, s.delivered, s.dropped) == (len(sends), len(delivers), len(drops))
    assert s.sent == s.delivered + s.dropped and s.dropped > 0
    assert s.bytes_sent == 100 * s.sent
    windows = windows_for(ROBOTS, 30.0)
    full = sum(windows[e["robot"]][round(e["window_t_s"])].full_map_nbytes for e in sends)
    assert s.bytes_full_maps == full > s.bytes_sent
    assert len(rep.delivered) == rep.global_map.known_cells() == s.coverage_cells[-1]
    assert np.all(np.diff(s.coverage_t_s) >= 0)
    t = [e.t_s for e in s.events]
    assert t == sorted(t)


def test_one_snapshot_per_broadcast_shared_by_all_receivers() -> None:
    rep = run(None, end_s=20.0)
    bcasts = kinds(rep, "broadcast")
    assert all(len(b["to"]) == 2 for b in bcasts[1:])
    snaps = [b["snapshot"] for b in bcasts]
    assert len(set(snaps)) == len(snaps) <= 20 // 2 + 2  # one copy per broadcast, not per receiver


def test_replay_is_deterministic() -> None:
    net = NetworkEvents(outages=(LinkOutage("r1", 3.0, 9.0),), failures={"r0": 14.0})
    a, b = run(net), run(net)
    assert json.dumps([e.row() for e in a.summary.events]) == json.dumps([e.row() for e in b.summary.events])
    assert np.array_equal(a.summary.coverage_cells, b.summary.coverage_cells)


# --- with the merging stage's real global map -------------------------------------------------------------


def moving_windows(robots: list[str], end_s: float) -> dict[str, tuple]:
    """Each robot reveals a new 1 m × 1 m patch of its own strip every second (grids in its map frame)."""
    from msotool.model import Grid, Window

    cells = np.zeros((10, 10), dtype=np.int8)
    cells[0] = 100
    return {
        r: tuple(
            Window(
                r, float(k), Grid(cells, 0.1, (0.5 * k, 0.0, 0.0)), (0.5 * k, 0.5, 0.0), 150, 150 * (k + 1)
            )
            for k in range(int(end_s) + 1)
        )
        for r in robots
    }


def test_topologies_with_evidence_map() -> None:
    from msotool.merging import EvidenceMap

    frames = {r: (0.0, 2.0 * i, 0.0) for i, r in enumerate(ROBOTS)}
    net = NetworkEvents(failures={"r0": 15.0})
    spans = {r: (0.0, 40.0) for r in ROBOTS}
    reps = {
        topo: replay(
            moving_windows(ROBOTS, 40.0), net, spans, ROBOTS, replace(S, topology=topo),
            lambda: EvidenceMap(0.1, frames),
        )
        for topo in ("dsct", "static", "ideal")
    }  # fmt: skip
    final = {k: int(r.global_map.known_cells()) for k, r in reps.items()}
    assert final["ideal"] >= final["dsct"] > final["static"] > 0
    mc = next(e for e in kinds(reps["dsct"], "master_change") if e["from"] == "r0")
    got = [b for b in kinds(reps["dsct"], "broadcast") if "r1" in b["to"] and b["t_s"] <= mc["t_s"]]
    assert mc["inherited_cells"] == got[-1]["known_cells"] > 0
    cov = reps["dsct"].summary
    assert cov.coverage_cells[-1] > cov.coverage_cells[cov.coverage_t_s <= mc["t_s"]].max()
    static = reps["static"].summary
    assert static.coverage_cells[static.coverage_t_s > 15.0].max() == final["static"]


# --- start-up, heartbeats, static star, stream gaps -----------------------------------------------------


def test_initial_master_is_least_numbered_of_the_robots_present_at_the_start() -> None:
    spans = {"r0": (0.4, 30.0), "r1": (0.0, 30.0), "r2": (0.0, 30.0)}
    rep = run(None, spans=spans)
    assert master_at(rep, 0.0) == "r0"  # r0 starts recording within startup_s: it is still the master
    late = run(None, spans={**spans, "r0": (5.0, 30.0)})
    assert master_at(late, 30.0) == "r1"  # r0 arrives later: it joins, the master stays
    assert late.summary.master_changes == ()
    assert any(j["robot"] == "r0" and j["t_s"] >= 5.0 for j in late.summary.joins)


def test_heartbeats_keep_a_robot_without_new_windows_on_the_list() -> None:
    w = windows_for(ROBOTS, 30.0)
    w["r2"] = w["r2"][:5]  # r2 stops producing windows at 4 s but stays alive and linked
    rep = replay(w, None, {r: (0.0, 30.0) for r in ROBOTS}, ROBOTS, S, SetMap)
    assert kinds(rep, "exit") == []
    assert max(e["t_s"] for e in kinds(rep, "send") if e["robot"] == "r2") == 4.0


def test_static_master_outage_keeps_its_role() -> None:
    net = NetworkEvents(outages=(LinkOutage("r0", 10.0, 16.0),))
    static = run(net, settings=replace(S, topology="static"))
    assert static.summary.master_changes == () and kinds(static, "exit") == []
    assert any(e["t_s"] > 16.0 and e["to"] == "r0" for e in kinds(static, "deliver"))
    dsct = run(net)
    (mc,) = dsct.summary.master_changes
    assert mc["to"] == "r1"
    assert any(j["robot"] == "r0" and j["t_s"] >= 16.0 for j in dsct.summary.joins)  # back as an explorer
    assert master_at(dsct, 30.0) == "r1"


def test_gaps_in_a_recorded_stream_are_outages() -> None:
    times = {r: np.arange(0.0, 30.0, 0.2) for r in ROBOTS}
    times["r2"] = times["r2"][(times["r2"] < 8.0) | (times["r2"] > 14.0)]
    spans = {r: (0.0, 30.0) for r in ROBOTS}
    rep = replay(windows_for(ROBOTS, 30.0), None, spans, ROBOTS, S, SetMap, message_times_s=times)
    sends = [e["t_s"] for e in kinds(rep, "send") if e["robot"] == "r2"]
    assert not any(8.0 <= t < 14.0 for t in sends)
    assert [e["robot"] for e in kinds(rep, "exit")] == ["r2"]


def test_empty_session_replays_to_an_empty_map() -> None:
    rep = replay({}, None, {}, [], S, SetMap)
    assert rep.global_map.known_cells() == 0 and rep.summary.events == () and rep.delivered == ()
