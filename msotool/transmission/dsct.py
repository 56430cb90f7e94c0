"""DSCT (paper §3.3, Table 2, Fig. 4) replayed as a discrete-event simulation over the session's timeline.

A star network: explorers send their current local window to the master every ``period_s``; the master
merges what arrives (through the :class:`~msotool.model.MapMerger` it is handed) and broadcasts the global
map, with the robot list, every ``broadcast_period_s``. The three rows of Table 2:

1. *explorer joins*: a message from a robot not on the list is its join request; the master adds its
   number and address, the master and the least number of the others stay as they are;
2. *explorer exits*: after ``heartbeat_timeout_s`` without a message from an explorer, the master removes it
   and tells the others (the list rides on the next broadcast);
3. *master exits*: once every live explorer has heard nothing from the master for the timeout, the
   least-numbered live robot becomes master, inheriting the last global map *it* received (a broadcast
   snapshot, or an empty map); the others reconnect to it. *Live* means alive with its link up; a robot
   that comes back later (even a lower-numbered one, even the old master) joins as an explorer (row 1).

Nothing is known before a timeout expires. A robot knows its own link state: while its link is down it
neither sends, receives, nor blames others for the silence, and its timers restart when the link returns.
The network's state (master, list) is held once, as the robots agree on it after each timeout.

Topologies: ``dsct``; ``static`` (the same star without failover: map building stops with its master);
``ideal`` (every window of a live robot delivered at its own time, no loss: the upper bound).

Counting: ``sent`` are windows put on a link (a robot whose link is down sends nothing; a window that is no
newer than the last one it sent is replaced by a heartbeat, which is not counted); each sent window is
either ``delivered`` or ``dropped`` (reason ``sender_down``, ``receiver_down``, ``not_master`` or
``session_end``). ``bytes_full_maps`` is what the same messages would have cost as whole maps. Bandwidth
applies to the explorers' links (windows and heartbeats, FIFO per sender); broadcasts only take the latency.
The coverage timeline is the known cells of the current master's map after each merge and at each
master change (a new master may start below its predecessor), closed by a point at the session end.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..config import TransmissionSettings
from ..errors import SettingsError
from ..model import (
    EventKind,
    MapMerger,
    MasterChange,
    NetworkEvents,
    RobotAt,
    TransmissionEvent,
    TransmissionSummary,
    Window,
)
from .links import Links, SenderQueues, build_links

_EPS = 1e-9
# same-time order: state changes, then arrivals (a message beats the timer it refreshes), then timers,
# then the periodic sends and broadcasts
_LINK, _ARRIVE, _BCAST_ARRIVE, _TIMER, _TICK, _BCAST = range(6)


@dataclass(frozen=True)
class RobotEntry:
    """One row of the master's robot list (Fig. 4): number and address."""

    name: str
    number: int
    address: str


@dataclass(frozen=True)
class Replay:
    """What the transmission stage hands on: the summary, the master's final map, the merged windows."""

    summary: TransmissionSummary
    global_map: MapMerger
    delivered: tuple[Window, ...]


def robot_address(number: int) -> str:
    """The (synthetic) address of a robot in the replayed network."""
    return f"10.0.0.{number + 1}"


def check_settings(settings: TransmissionSettings) -> None:
    """Reject timing settings under which the protocol would declare live robots gone."""
    if settings.topology not in ("dsct", "static", "ideal"):
        raise SettingsError(f"transmission.topology: unknown topology {settings.topology!r}")
    for key in ("period_s", "broadcast_period_s", "heartbeat_timeout_s"):
        if not getattr(settings, key) > 0:
            raise SettingsError(f"transmission.{key}: must be positive")
    if settings.latency_s < 0 or settings.startup_s < 0:
        raise SettingsError("transmission.latency_s and startup_s must not be negative")
    if settings.bandwidth_bps is not None and settings.bandwidth_bps <= 0:
        raise SettingsError("transmission.bandwidth_bps: must be positive (or null for unlimited)")
    slowest = max(settings.period_s, settings.broadcast_period_s) + settings.latency_s
    if settings.heartbeat_timeout_s <= slowest:
        raise SettingsError(
            f"transmission.heartbeat_timeout_s ({settings.heartbeat_timeout_s}) must exceed the longest "
            f"message period plus latency ({slowest:g}), or live robots would time out"
        )


def numbering(order: Sequence[str], robots: Sequence[str]) -> list[str]:
    """Robots in DSCT number order: ``order`` first (names not in ``robots`` skipped), the rest sorted."""
    present = set(robots)
    seen: set[str] = set()
    out = []
    for r in order:
        if r in present and r not in seen:
            out.append(r)
            seen.add(r)
    return out + sorted(present - seen)


class _Windows:
    """Each robot's windows, found by time: the current window is the latest with ``t_s`` ≤ now."""

    def __init__(self, windows: Mapping[str, Sequence[Window]]) -> None:
        self._w = {r: tuple(ws) for r, ws in windows.items()}
        self._t = {r: np.array([w.t_s for w in ws], dtype=np.float64) for r, ws in self._w.items()}

    def current(self, robot: str, t_s: float) -> Window | None:
        t = self._t.get(robot)
        if t is None or t.size == 0:
            return None
        i = int(np.searchsorted(t, t_s + _EPS, side="right")) - 1
        return self._w[robot][i] if i >= 0 else None

    def all(self, robot: str) -> tuple[Window, ...]:
        return self._w.get(robot, ())


@dataclass
class _Message:
    sender: str
    dest: str
    sent_s: float
    window: Window | None  # None: a heartbeat


@dataclass
class _State:
    master: str | None = None
    members: dict[str, RobotEntry] = field(default_factory=dict)
    master_map: MapMerger | None = None
    dirty: bool = True  # merged since the last snapshot
    snapshot: MapMerger | None = None
    snapshot_id: int = 0
    snapshot_cells: int = 0
    heard_by_master: dict[str, float] = field(default_factory=dict)  # explorer -> last message time
    heard_master: dict[str, float] = field(default_factory=dict)  # robot -> last broadcast time
    held: dict[str, tuple[MapMerger, int | str]] = field(default_factory=dict)  # last map received, its id
    last_sent: dict[str, float] = field(default_factory=dict)  # robot -> t_s of the last window sent/merged


class _Sim:
    def __init__(
        self,
        robots: list[str],
        windows: _Windows,
        links: Links,
        settings: TransmissionSettings,
        new_map: Callable[[], MapMerger],
    ) -> None:
        self.robots = robots
        self.number = {r: i for i, r in enumerate(robots)}
        self.windows = windows
        self.links = links
        self.s = settings
        self.new_map = new_map
        self.failover = settings.topology == "dsct"
        self.queues = SenderQueues(links)
        self.heap: list[tuple[float, int, int, int, str, Any]] = []
        self.seq = 0
        self.events: list[TransmissionEvent] = []
        self.st = _State()
        self.sent = self.delivered_n = self.dropped = self.bytes_sent = self.bytes_full = 0
        self.master_changes: list[MasterChange] = []
        self.joins: list[RobotAt] = []
        self.exits: list[RobotAt] = []
        self.cov_t: list[float] = [0.0]
        self.cov_k: list[int] = [0]
        self.delivered: list[Window] = []
        self.last_broadcast: tuple[str, float] | None = None

    # --- plumbing ------------------------------------------------------------------------------------
    def push(self, t_s: float, prio: int, robot: str | None, kind: str, payload: Any = None) -> None:
        num = self.number[robot] if robot is not None else -1
        # simulated time runs on a nanosecond lattice so the logged times are the times that were decided on
        heapq.heappush(self.heap, (round(t_s, 9), prio, num, self.seq, kind, payload))
        self.seq += 1

    def log(self, t_s: float, kind: EventKind, robot: str | None, **details: object) -> None:
        self.events.append(TransmissionEvent(round(float(t_s), 9), kind, robot, details))

    def entry(self, r: str) -> RobotEntry:
        return RobotEntry(r, self.number[r], robot_address(self.number[r]))

    def record_coverage(self, t_s: float) -> None:
        m = self.st.master_map
        self.cov_t.append(float(t_s))
        self.cov_k.append(int(m.known_cells()) if m is not None else 0)

    def current(self, r: str, t_s: float) -> Window | None:
        """The robot's current window; one from before it joined the network is not its to send."""
        w = self.windows.current(r, t_s)
        return w if w is not None and w.t_s >= self.links.join_s[r] - _EPS else None

    def ensure_map(self) -> MapMerger:
        if self.st.master_map is None:
            self.st.master_map = self.new_map()
        return self.st.master_map

    # --- protocol --------------------------------------------------------------------------------------
    def add_member(self, r: str, t_s: float) -> None:
        e = self.entry(r)
        self.st.members[r] = e
        self.log(t_s, EventKind.JOIN, r, number=e.number, address=e.address, master=self.st.master)
        self.joins.append({"t_s": round(float(t_s), 9), "robot": r})

    def remove_member(self, r: str, t_s: float, reason: str, last_heard_s: float | None) -> None:
        self.st.members.pop(r, None)
        self.st.heard_by_master.pop(r, None)
        least = min((self.number[m] for m in self.st.members if m != self.st.master), default=None)
        self.log(
            t_s,
            EventKind.EXIT,
            r,
            reason=reason,
            master=self.st.master,
            last_heard_s=None if last_heard_s is None else round(last_heard_s, 9),
            least_number=least,
        )
        self.exits.append({"t_s": round(float(t_s), 9), "robot": r})

    def hear_explorer(self, r: str, t_s: float) -> None:
        self.st.heard_by_master[r] = t_s
        self.push(t_s + self.s.heartbeat_timeout_s, _TIMER, r, "explorer_timeout", t_s)

    def hear_master(self, r: str, t_s: float) -> None:
        self.st.heard_master[r] = t_s
        self.push(t_s + self.s.heartbeat_timeout_s, _TIMER, r, "master_timeout", t_s)

    def merge(self, w: Window, t_s: float) -> None:
        self.ensure_map().merge(w)
        self.st.dirty = True
        self.delivered.append(w)
        self.record_coverage(t_s)

    def merge_own(self, t_s: float) -> None:
        """The master's own window goes into its map without a network hop."""
        m = self.st.master
        if m is None or not self.links.alive(m, t_s):
            return
        w = self.current(m, t_s)
        if w is not None and self.st.last_sent.get(m) != w.t_s:
            self.st.last_sent[m] = w.t_s
            self.merge(w, t_s)

    def on_up(self, r: str, t_s: float) -> None:
        st = self.st
        self.hear_master(r, t_s)  # a robot back on the network restarts its timers
        if r != st.master:
            return
        if r not in st.members:
            self.add_member(r, t_s)
        for e in list(st.members):
            if e != r:
                self.hear_explorer(e, t_s)
        self.broadcast(t_s)  # announce itself at once: silence while down must not add up

    def on_tick(self, t_s: float) -> None:
        st = self.st
        self.merge_own(t_s)
        if st.master is None:
            return
        for r in self.robots:
            if r != st.master and self.links.up(r, t_s):
                self.send(r, t_s)

    def send(self, r: str, t_s: float) -> None:
        dest = self.st.master
        assert dest is not None
        w = self.current(r, t_s)
        if w is None or self.st.last_sent.get(r) == w.t_s:
            # nothing new: a heartbeat keeps the robot on the list
            arrive = self.queues.arrival_s(r, t_s, 0)
            self.push(arrive, _ARRIVE, r, "arrive", _Message(r, dest, t_s, None))
            return
        self.st.last_sent[r] = w.t_s
        self.sent += 1
        self.bytes_sent += int(w.nbytes)
        self.bytes_full += int(w.full_map_nbytes)
        self.log(t_s, EventKind.SEND, r, to=dest, bytes=int(w.nbytes), window_t_s=round(w.t_s, 9))
        arrive = self.queues.arrival_s(r, t_s, int(w.nbytes))
        self.push(arrive, _ARRIVE, r, "arrive", _Message(r, dest, t_s, w))

    def drop(self, msg: _Message, t_s: float, reason: str) -> None:
        assert msg.window is not None
        self.dropped += 1
        self.log(
            t_s,
            EventKind.DROP,
            msg.sender,
            to=msg.dest,
            reason=reason,
            window_t_s=round(msg.window.t_s, 9),
            sent_s=round(msg.sent_s, 9),
        )

    def on_arrive(self, msg: _Message, t_s: float) -> None:
        st = self.st
        if not self.links.up(msg.sender, t_s):
            reason = "sender_down"
        elif not self.links.up(msg.dest, t_s):
            reason = "receiver_down"
        elif msg.dest != st.master:
            reason = "not_master"
        else:
            reason = ""
        if reason:
            if msg.window is not None:
                self.drop(msg, t_s, reason)
            return
        if msg.sender not in st.members:
            self.add_member(msg.sender, t_s)  # a message from an unlisted robot is its join request
        self.hear_explorer(msg.sender, t_s)
        if msg.window is not None:
            self.delivered_n += 1
            self.log(
                t_s,
                EventKind.DELIVER,
                msg.sender,
                to=msg.dest,
                bytes=int(msg.window.nbytes),
                window_t_s=round(msg.window.t_s, 9),
                sent_s=round(msg.sent_s, 9),
            )
            self.merge(msg.window, t_s)

    def broadcast(self, t_s: float) -> None:
        st = self.st
        m = st.master
        if m is None or not self.links.up(m, t_s) or self.last_broadcast == (m, t_s):
            return
        self.last_broadcast = (m, t_s)
        arrive = t_s + self.links.latency_s
        if not any(r != m and self.links.up(r, arrive) for r in self.robots):
            return  # nobody would hear it: no snapshot needed
        if st.snapshot is None or st.dirty:
            # one snapshot shared by every receiver, and by later broadcasts while nothing changes
            st.snapshot = self.ensure_map().copy()
            st.snapshot_id += 1
            st.snapshot_cells = int(st.snapshot.known_cells())
            st.dirty = False
        payload = (m, st.snapshot, st.snapshot_id, st.snapshot_cells, t_s)
        self.push(arrive, _BCAST_ARRIVE, m, "bcast_arrive", payload)

    def on_bcast_arrive(self, payload: tuple[str, MapMerger, int, int, float], t_s: float) -> None:
        m, snap, sid, cells, sent_s = payload
        st = self.st
        if st.master != m or not self.links.up(m, t_s):
            return
        to = [r for r in self.robots if r != m and self.links.up(r, t_s)]
        if not to:
            return
        for r in to:
            st.held[r] = (snap, sid)
            self.hear_master(r, t_s)
        self.log(
            t_s,
            EventKind.BROADCAST,
            m,
            to=to,
            snapshot=sid,
            known_cells=cells,
            sent_s=round(sent_s, 9),
            members=[e.name for e in sorted(st.members.values(), key=lambda e: e.number)],
        )

    def on_explorer_timeout(self, r: str, stamp: float, t_s: float) -> None:
        st = self.st
        m = st.master
        if m is None or r == m or r not in st.members or st.heard_by_master.get(r) != stamp:
            return
        if not self.links.up(m, t_s):
            return  # the master knows its own link is down; it restarts its timers when it is back
        self.remove_member(r, t_s, "timeout", stamp)

    def check_master(self, t_s: float) -> None:
        """Master exit: every live explorer has heard nothing from the master for the timeout."""
        st = self.st
        if not self.failover or st.master is None:
            return
        voters = [r for r in self.robots if r != st.master and self.links.up(r, t_s)]
        if not voters:
            return
        timeout = self.s.heartbeat_timeout_s
        # a robot whose timer has not started yet (it came up at this very moment) has not waited at all
        if any(t_s - st.heard_master.get(r, t_s) < timeout - _EPS for r in voters):
            return
        self.elect(voters[0], t_s)

    def elect(self, new: str, t_s: float) -> None:
        st = self.st
        old = st.master
        assert old is not None
        held = st.held.get(new)
        last_heard = st.heard_master.get(new)
        # the old master keeps its own map: if it comes back and is chosen again, that is what it holds
        if st.master_map is not None:
            st.held[old] = (st.master_map, "own")
        st.master = new
        if old in st.members:
            self.remove_member(old, t_s, "master_timeout", last_heard)
        st.master_map = held[0].copy() if held is not None else self.new_map()
        st.dirty, st.snapshot = True, None
        inherited_cells = int(st.master_map.known_cells())
        self.master_changes.append({"t_s": round(float(t_s), 9), "from": old, "to": new})
        self.log(
            t_s,
            EventKind.MASTER_CHANGE,
            new,
            **{"from": old, "to": new},
            inherited_snapshot=held[1] if held is not None else None,
            inherited_cells=inherited_cells,
        )
        if new not in st.members:
            self.add_member(new, t_s)
        st.last_sent.pop(new, None)  # its own current window goes straight into its map
        self.record_coverage(t_s)
        for r in self.robots:
            if r != new and self.links.up(r, t_s):
                self.hear_master(r, t_s)  # the others reconnect to the new master
        for e in list(st.members):
            if e != new:
                self.hear_explorer(e, t_s)
        self.merge_own(t_s)
        self.broadcast(t_s)

    # --- run -------------------------------------------------------------------------------------------
    def run(self) -> None:
        """Schedule the links, ticks and broadcasts, play them to the session end, then drain the air."""
        if not self.robots:
            return
        self.schedule()
        end = self.links.end_s
        while self.heap and self.heap[0][0] <= end + _EPS:
            t, _prio, num, _seq, kind, payload = heapq.heappop(self.heap)
            self.dispatch(kind, self.robots[num] if num >= 0 else None, payload, t)
        self.drain(end)

    def schedule(self) -> None:
        """The first master, every link change of the recordings, every tick and broadcast time."""
        links, s = self.links, self.s
        end = links.end_s
        m0 = self.st.master = initial_master(self.robots, links, s.startup_s)
        first = min(links.join_s[r] for r in self.robots)
        self.log(max(first, 0.0), EventKind.MASTER_CHANGE, m0, **{"from": None, "to": m0}, reason="initial")
        for r in self.robots:
            for a, b in links.up_intervals(r):
                self.push(float(a), _LINK, r, "up")
                if b < end:
                    self.push(float(b), _LINK, r, "down")
        for k in range(math.floor(end / s.period_s + _EPS) + 1):
            self.push(k * s.period_s, _TICK, None, "tick")
        for k in range(math.floor(end / s.broadcast_period_s + _EPS) + 1):
            self.push(k * s.broadcast_period_s, _BCAST, None, "bcast")

    def dispatch(self, kind: str, robot: str | None, payload: Any, t: float) -> None:
        """One event off the queue, to its handler."""
        if kind == "up":
            assert robot is not None
            self.on_up(robot, t)
        elif kind == "down":
            assert robot is not None
            self.st.heard_master.pop(robot, None)  # its timers restart when it is back
            self.check_master(t)
        elif kind == "arrive":
            self.on_arrive(payload, t)
        elif kind == "bcast_arrive":
            self.on_bcast_arrive(payload, t)
        elif kind == "explorer_timeout":
            assert robot is not None
            self.on_explorer_timeout(robot, payload, t)
        elif kind == "master_timeout":
            self.on_master_timeout(robot, payload, t)
        elif kind == "tick":
            self.on_tick(t)
        elif kind == "bcast":
            self.broadcast(t)

    def on_master_timeout(self, robot: str | None, stamp: float, t_s: float) -> None:
        if self.st.heard_master.get(robot or "") == stamp:  # else it heard the master since
            self.check_master(t_s)

    def drain(self, end: float) -> None:
        """Messages already in the air land if they make it within one latency of the end; later never."""
        horizon = end + self.links.latency_s
        while self.heap and self.heap[0][0] <= horizon + _EPS:
            t, _prio, _num, _seq, kind, payload = heapq.heappop(self.heap)
            if kind == "arrive":
                self.on_arrive(payload, t)
        for _t, _p, _n, _q, kind, payload in sorted(self.heap):
            if kind == "arrive" and payload.window is not None:
                self.drop(payload, horizon, "session_end")
        self.record_coverage(max(end, self.cov_t[-1]))


def initial_master(robots: Sequence[str], links: Links, startup_s: float) -> str:
    """The least-numbered robot of those that join within ``startup_s`` of the first one."""
    first = min(links.join_s[r] for r in robots)
    return next(r for r in robots if links.join_s[r] <= first + startup_s + _EPS)


def _ideal(
    robots: list[str],
    windows: _Windows,
    links: Links,
    settings: TransmissionSettings,
    new_map: Callable[[], MapMerger],
) -> tuple[MapMerger, list[Window], list[TransmissionEvent], list[float], list[int]]:
    """Every window of a live robot merged at its own time, nothing lost."""
    number = {r: i for i, r in enumerate(robots)}
    ws = [w for r in robots for w in windows.all(r) if links.alive(r, w.t_s)]
    ws.sort(key=lambda w: (w.t_s, number[w.robot]))
    gmap = new_map()
    master = initial_master(robots, links, settings.startup_s) if robots else None
    events: list[TransmissionEvent] = []
    if master is not None:
        initial = {"from": None, "to": master, "reason": "initial"}
        events.append(TransmissionEvent(0.0, EventKind.MASTER_CHANGE, master, initial))
    cov_t, cov_k = [0.0], [0]
    for w in ws:
        gmap.merge(w)
        t = round(float(w.t_s), 9)
        if w.robot != master:
            base = {"to": master, "bytes": int(w.nbytes), "window_t_s": t}
            events.append(TransmissionEvent(t, EventKind.SEND, w.robot, base))
            events.append(TransmissionEvent(t, EventKind.DELIVER, w.robot, {**base, "sent_s": t}))
        cov_t.append(float(w.t_s))
        cov_k.append(int(gmap.known_cells()))
    return gmap, ws, events, cov_t, cov_k


def _link_events(links: Links, robots: Sequence[str]) -> list[TransmissionEvent]:
    """``link_down``/``link_up`` events of every outage (what the timeline draws; the robots only learn of
    them through silence)."""
    out: list[TransmissionEvent] = []
    for r in robots:
        for start, end in np.asarray(links.down_s.get(r, np.zeros((0, 2)))).reshape(-1, 2):
            out.append(TransmissionEvent(round(float(start), 9), EventKind.LINK_DOWN, r))
            if end < links.end_s:
                out.append(TransmissionEvent(round(float(end), 9), EventKind.LINK_UP, r))
    return sorted(out, key=lambda e: (e.t_s, robots.index(str(e.robot))))


def _with_link_events(
    events: Sequence[TransmissionEvent], outages: list[TransmissionEvent]
) -> list[TransmissionEvent]:
    """``events`` (time-ordered) with the outage events merged in; an outage sorts before what it causes."""
    return list(heapq.merge(outages, events, key=lambda e: e.t_s))


def replay(
    windows: Mapping[str, Sequence[Window]],
    network: NetworkEvents | None,
    spans_s: Mapping[str, tuple[float, float]],
    order: Sequence[str],
    settings: TransmissionSettings,
    new_map: Callable[[], MapMerger],
    *,
    end_s: float | None = None,
    message_times_s: Mapping[str, np.ndarray] | None = None,
) -> Replay:
    """Replay the session's network under ``settings.topology`` and return what reached the master.

    ``windows``: per robot, sorted by ``t_s``; ``spans_s``: per robot (first, last) message time in s
    from the session start (a robot with windows but no span spans its windows); ``order``: DSCT numbering;
    ``end_s``: session end (default: the latest span end); ``message_times_s``: optional per-robot message
    times whose gaps longer than the heartbeat timeout count as link outages.
    """
    check_settings(settings)
    spans = dict(spans_s)
    for r, ws in windows.items():
        if r not in spans and len(ws):
            spans[r] = (float(ws[0].t_s), float(ws[-1].t_s))
    robots = numbering(order, list(spans))
    links = build_links(network, spans, settings, end_s=end_s, message_times_s=message_times_s)
    win = _Windows(windows)
    outages = _link_events(links, robots)
    if settings.topology == "ideal":
        return _ideal_replay(robots, win, links, settings, new_map, outages)
    sim = _Sim(robots, win, links, settings, new_map)
    sim.run()
    summary = TransmissionSummary(
        events=tuple(_with_link_events(sim.events, outages)),
        sent=sim.sent,
        delivered=sim.delivered_n,
        dropped=sim.dropped,
        bytes_sent=sim.bytes_sent,
        bytes_full_maps=sim.bytes_full,
        master_changes=tuple(sim.master_changes),
        joins=tuple(sim.joins),
        exits=tuple(sim.exits),
        coverage_t_s=np.asarray(sim.cov_t, dtype=np.float64),
        coverage_cells=np.asarray(sim.cov_k, dtype=np.int64),
    )
    return Replay(summary, sim.ensure_map(), tuple(sim.delivered))


def _ideal_replay(
    robots: list[str],
    win: _Windows,
    links: Links,
    settings: TransmissionSettings,
    new_map: Callable[[], MapMerger],
    outages: list[TransmissionEvent],
) -> Replay:
    """The ``ideal`` topology's replay: every window delivered at once (:func:`_ideal`)."""
    gmap, ws, events, cov_t, cov_k = _ideal(robots, win, links, settings, new_map)
    master = events[0].robot if events else None
    events = _with_link_events(events, outages)
    sent = [w for w in ws if w.robot != master]
    cov_t.append(links.end_s)
    cov_k.append(int(gmap.known_cells()))
    summary = TransmissionSummary(
        events=tuple(events),
        sent=len(sent),
        delivered=len(sent),
        dropped=0,
        bytes_sent=sum(int(w.nbytes) for w in sent),
        bytes_full_maps=sum(int(w.full_map_nbytes) for w in sent),
        master_changes=(),
        joins=tuple({"t_s": round(max(links.join_s[r], 0.0), 9), "robot": r} for r in robots),
        exits=(),
        coverage_t_s=np.asarray(cov_t, dtype=np.float64),
        coverage_cells=np.asarray(cov_k, dtype=np.int64),
    )
    return Replay(summary, gmap, tuple(ws))
