"""Property-based tests of the DSCT replay over random dropout schedules (hypothesis)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from transmission_helpers import SetMap, windows_for

from msotool.config import TransmissionSettings
from msotool.model import LinkOutage, NetworkEvents
from msotool.transmission import Links, build_links, replay

END_S = 40.0


@st.composite
def schedules(
    draw: st.DrawFn,
) -> tuple[list[str], dict[str, tuple[float, float]], NetworkEvents, TransmissionSettings]:
    n = draw(st.integers(2, 4))
    robots = [f"r{i}" for i in range(n)]
    times = st.floats(0.0, END_S, allow_nan=False).map(lambda x: round(x, 2))
    spans = {}
    for r in robots:
        start = draw(st.one_of(st.just(0.0), times.filter(lambda x: x < END_S - 5)))
        end = draw(st.one_of(st.just(END_S), times.filter(lambda x, s=start: x > s)))
        spans[r] = (start, end)
    spans[robots[0]] = (0.0, spans[robots[0]][1])  # the session starts with someone
    if all(e < END_S for _s, e in spans.values()):
        spans[robots[-1]] = (spans[robots[-1]][0], END_S)
    outages = []
    for _ in range(draw(st.integers(0, 5))):
        r = draw(st.sampled_from(robots))
        a = draw(times)
        outages.append(LinkOutage(r, a, round(a + draw(st.floats(0.2, 8.0)), 2)))
    failed = draw(st.lists(st.sampled_from(robots), unique=True, max_size=n - 1))
    failures = {r: draw(times) for r in failed}
    tx = TransmissionSettings(
        latency_s=draw(st.sampled_from([0.0, 0.05, 0.3])),
        bandwidth_bps=draw(st.sampled_from([None, None, 2000.0])),
    )
    return robots, spans, NetworkEvents(tuple(outages), failures), tx


def replay_all(sched, topology: str = "dsct"):
    robots, spans, net, tx = sched
    tx = replace(tx, topology=topology)
    rep = replay(windows_for(robots, END_S), net, spans, robots, tx, SetMap)
    links = build_links(net, spans, tx)
    return rep, links, tx


def rows(rep) -> list[dict]:
    """A replay's events as their events.jsonl rows."""
    return [e.row() for e in rep.summary.events]


def quiet(links: Links, t: float, q: float) -> bool:
    """No robot changed state (join, failure, link up or down) in [t - q, t]."""
    for r in links.robots:
        edges = [links.join_s[r], links.fail_s[r], *links.down_s[r].ravel()]
        if any(t - q <= e <= t for e in edges):
            return False
    return True


PROPS = settings(
    max_examples=int(__import__("os").environ.get("TX_EXAMPLES", "100")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)


@PROPS
@given(schedules())
def test_no_delivery_while_either_end_is_down_and_failed_robots_stay_silent(sched) -> None:
    for topology in ("dsct", "static"):
        rep, links, _tx = replay_all(sched, topology)
        for e in rows(rep):
            t, r = float(e["t_s"]), str(e["robot"])
            if e["kind"] == "deliver":
                assert links.up(r, t) and links.up(str(e["to"]), t), e
                assert links.up(r, float(e["sent_s"])), e
            elif e["kind"] == "broadcast":
                assert links.up(r, float(e["sent_s"])) and links.up(r, t), e
                assert all(links.up(x, t) for x in e["to"]), e  # type: ignore[attr-defined]
            elif e["kind"] == "send":
                assert t < links.fail_s[r] and links.up(r, t), e  # a failed robot never sends again
        s = rep.summary
        assert s.sent == s.delivered + s.dropped
        t_all = [e.t_s for e in s.events]
        assert t_all == sorted(t_all)


@PROPS
@given(schedules())
def test_after_every_timeout_one_master_the_least_numbered_live_robot(sched) -> None:
    rep, links, tx = replay_all(sched)
    number = {r: i for i, r in enumerate(sched[0])}
    q = 3 * tx.heartbeat_timeout_s + 2 * tx.broadcast_period_s + 2 * tx.latency_s + tx.period_s
    slack = tx.heartbeat_timeout_s + tx.broadcast_period_s + 2 * tx.latency_s
    changes = [e for e in rows(rep) if e["kind"] == "master_change"]
    bcasts = [e for e in rows(rep) if e["kind"] == "broadcast"]
    checked = 0
    for t in np.arange(q, END_S, 0.5):
        if not quiet(links, t, q):
            continue
        live = [r for r in sched[0] if links.up(r, t)]
        if not live:
            continue
        past = [e for e in changes if float(e["t_s"]) <= t]
        master, t_change = str(past[-1]["to"]), float(past[-1]["t_s"])
        assert master in live, (t, master, live)
        # Table 2 row 1: a robot that (re)joins leaves the master unchanged, even with a lower number;
        # every other live robot numbered below the master would have been chosen instead of it
        for r in live:
            if number[r] < number[master]:
                up_since = next(a for a, b in links.up_intervals(r) if a <= t < b)
                assert up_since > t_change - slack, (t, r, master, t_change)
        # exactly one robot acts as master: only it broadcasts
        recent = {
            b["robot"] for b in bcasts if t - tx.broadcast_period_s - tx.latency_s < float(b["t_s"]) <= t
        }
        assert recent <= {master}, (t, recent)
        checked += 1
    event(f"quiescent instants checked: {'some' if checked else 'none'}")


@PROPS
@given(schedules())
def test_new_master_starts_from_the_last_map_it_received(sched) -> None:
    rep, _links, _tx = replay_all(sched)
    held: dict[str, object] = {}
    cells: dict[object, int] = {}
    for e in rows(rep):
        if e["kind"] == "broadcast":
            for r in e["to"]:  # type: ignore[attr-defined]
                held[r] = e["snapshot"]
            cells[e["snapshot"]] = int(e["known_cells"])  # type: ignore[call-overload]
        elif e["kind"] == "master_change" and e["from"] is not None:
            new = str(e["to"])
            assert e["inherited_snapshot"] == held.get(new), e
            if isinstance(held.get(new), int):
                assert e["inherited_cells"] == cells[held[new]]
            elif held.get(new) is None:
                assert e["inherited_cells"] == 0
            held[str(e["from"])] = "own"  # a deposed master keeps its own map


@PROPS
@given(schedules())
def test_ideal_bounds_dsct_and_static(sched) -> None:
    reps = {topo: replay_all(sched, topo)[0] for topo in ("dsct", "static", "ideal")}
    t = np.linspace(0.0, END_S + 1.0, 200)

    def at(rep) -> np.ndarray:
        ct, ck = rep.summary.coverage_t_s, rep.summary.coverage_cells
        i = np.searchsorted(ct, t, side="right") - 1
        return np.where(i >= 0, ck[np.maximum(i, 0)], 0)

    ideal = at(reps["ideal"])
    for topo in ("dsct", "static"):
        assert np.all(ideal >= at(reps[topo])), topo
        assert reps[topo].global_map.items <= reps["ideal"].global_map.items  # type: ignore[attr-defined]
