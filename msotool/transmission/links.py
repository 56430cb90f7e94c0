"""Links: when each robot can exchange messages, and how long a message takes.

A robot is *alive* from its join to its failure and *up* while alive and its link is not down. Down periods
come from ``dropouts.yaml`` (``NetworkEvents.outages``) and from gaps in a robot's recorded stream longer
than the heartbeat timeout (or than as many of its own message intervals, for a robot that records
slowly). All intervals are half-open ``[start, end)`` in seconds from the session start.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from ..config import TransmissionSettings
from ..errors import InputError
from ..model import NetworkEvents

_EMPTY = np.zeros((0, 2), dtype=np.float64)
# a recording that ends this close to the session end has not failed, it just stopped with the others
END_TOLERANCE_S = 1e-6


def merge_intervals(intervals: np.ndarray) -> np.ndarray:
    """Union of ``[start, end)`` intervals ([K, 2]) as sorted, disjoint intervals; empty ones dropped."""
    iv = np.asarray(intervals, dtype=np.float64).reshape(-1, 2)
    iv = iv[iv[:, 1] > iv[:, 0]]
    if iv.shape[0] == 0:
        return _EMPTY.copy()
    iv = iv[np.argsort(iv[:, 0], kind="stable")]
    # an interval starts a new group when it begins after every earlier one has ended
    ends_so_far = np.maximum.accumulate(iv[:, 1])
    new_group = np.concatenate([[True], iv[1:, 0] > ends_so_far[:-1]])
    group = np.cumsum(new_group) - 1
    starts = iv[new_group, 0]
    ends = np.zeros(starts.shape[0])
    np.maximum.at(ends, group, iv[:, 1])
    return np.column_stack([starts, ends])


def stream_gaps(times_s: np.ndarray, timeout_s: float) -> np.ndarray:
    """``[start, end)`` gaps between consecutive message times longer than ``timeout_s`` ([K, 2])."""
    t = np.sort(np.asarray(times_s, dtype=np.float64).ravel())
    if t.size < 2:
        return _EMPTY.copy()
    gap = np.diff(t) > timeout_s
    return np.column_stack([t[:-1][gap], t[1:][gap]])


def silence_s(times_s: np.ndarray, settings: TransmissionSettings) -> float:
    """How long a robot's recording must hold no message for the gap to count as a link outage: the
    heartbeat timeout, or as many of the recording's own message intervals (its median) as the timeout
    holds DSCT periods, whichever is longer. A robot that records every 5 s (a log kept by distance, as
    the Radish seattle log is) is not silent after 3 s: it has missed no message of its own. With the
    timeout alone, its three robots were down 95 % of the time and 1 of 24 windows reached a master."""
    t = np.unique(np.asarray(times_s, dtype=np.float64).ravel())
    if t.size < 2:
        return float(settings.heartbeat_timeout_s)
    beats = settings.heartbeat_timeout_s / settings.period_s
    return float(max(settings.heartbeat_timeout_s, beats * float(np.median(np.diff(t)))))


@dataclass(frozen=True)
class Links:
    """Every robot's life and link state over the session, plus the message delay model."""

    join_s: dict[str, float]
    fail_s: dict[str, float]  # math.inf: never fails
    down_s: dict[str, np.ndarray]  # [K, 2] disjoint sorted [start, end) link outages
    end_s: float  # session end
    latency_s: float = 0.0
    bandwidth_bps: float | None = None
    failure_source: dict[str, str] = field(default_factory=dict)  # "dropouts" | "recording_end"

    @property
    def robots(self) -> list[str]:
        return list(self.join_s)

    def alive(self, robot: str, t_s: float) -> bool:
        """Joined and not yet failed at ``t_s``."""
        return self.join_s[robot] <= t_s < self.fail_s[robot]

    def up(self, robot: str, t_s: float) -> bool:
        """Alive with a working link at ``t_s``: the robot can send and receive."""
        if not self.alive(robot, t_s):
            return False
        d = self.down_s[robot]
        if d.shape[0] == 0:
            return True
        i = int(np.searchsorted(d[:, 0], t_s, side="right")) - 1
        return not (i >= 0 and t_s < d[i, 1])

    def up_at(self, robot: str, t_s: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`up` over an array of times."""
        t = np.asarray(t_s, dtype=np.float64)
        ok = (t >= self.join_s[robot]) & (t < self.fail_s[robot])
        d = self.down_s[robot]
        if d.shape[0]:
            i = np.searchsorted(d[:, 0], t, side="right") - 1
            inside = (i >= 0) & (t < d[np.maximum(i, 0), 1])
            ok &= ~inside
        return ok

    def up_intervals(self, robot: str) -> np.ndarray:
        """``[start, end)`` intervals ([K, 2]) in which the robot is up, clipped to the session."""
        lo, hi = max(self.join_s[robot], 0.0), min(self.fail_s[robot], self.end_s)
        if hi <= lo:
            return _EMPTY.copy()
        d = self.down_s[robot]
        d = d[(d[:, 1] > lo) & (d[:, 0] < hi)]
        edges = np.concatenate([[lo], np.clip(d.ravel(), lo, hi), [hi]]).reshape(-1, 2)
        return edges[edges[:, 1] > edges[:, 0]]

    def transfer_s(self, nbytes: int) -> float:
        """Time the sender's link is busy putting ``nbytes`` on the air (0 with unlimited bandwidth)."""
        if self.bandwidth_bps is None or self.bandwidth_bps <= 0:
            return 0.0
        return 8.0 * nbytes / self.bandwidth_bps


class SenderQueues:
    """Per-sender FIFO over a link of limited bandwidth: a message that does not fit waits its turn."""

    def __init__(self, links: Links) -> None:
        self._links = links
        self._busy_until: dict[str, float] = {}

    def arrival_s(self, sender: str, t_s: float, nbytes: int) -> float:
        """When a message handed to the sender's link at ``t_s`` reaches the receiver."""
        start = max(t_s, self._busy_until.get(sender, -math.inf))
        done = start + self._links.transfer_s(nbytes)
        self._busy_until[sender] = done
        return done + self._links.latency_s


def build_links(
    network: NetworkEvents | None,
    spans_s: Mapping[str, tuple[float, float]],
    settings: TransmissionSettings,
    *,
    end_s: float | None = None,
    message_times_s: Mapping[str, np.ndarray] | None = None,
) -> Links:
    """Links of the robots of ``spans_s`` (robot -> (first, last) message time, s from session start).

    ``network`` (dropouts.yaml) gives outages, failures and joins; a robot's join defaults to its first
    message and a recording that ends before the session does is a failure at its last message unless
    ``network`` gives that robot's failure. ``message_times_s`` (optional, per robot) adds the gaps longer
    than :func:`silence_s` (the heartbeat timeout, longer for a robot that records slowly) as outages.
    Events about robots not in ``spans_s`` are ignored.
    """
    net = network or NetworkEvents()
    session_end = float(end_s) if end_s is not None else max((s[1] for s in spans_s.values()), default=0.0)
    join: dict[str, float] = {}
    fail: dict[str, float] = {}
    source: dict[str, str] = {}
    down: dict[str, np.ndarray] = {}
    for robot, (first, last) in spans_s.items():
        join[robot] = float(net.joins.get(robot, first))
        if robot in net.failures:
            fail[robot], source[robot] = float(net.failures[robot]), "dropouts"
        elif last < session_end - END_TOLERANCE_S:
            fail[robot], source[robot] = float(last), "recording_end"
        else:
            fail[robot] = math.inf
        rows = []
        for o in net.outages:
            if o.robot != robot:
                continue
            if not (math.isfinite(o.start_s) and math.isfinite(o.end_s)) or o.end_s < o.start_s:
                raise InputError(
                    f"dropouts: outage of {robot} ends before it starts ({o.start_s}, {o.end_s})"
                )
            rows.append((o.start_s, o.end_s))
        iv = np.asarray(rows, dtype=np.float64).reshape(-1, 2)
        if message_times_s is not None and robot in message_times_s:
            times = message_times_s[robot]
            iv = np.vstack([iv, stream_gaps(times, silence_s(times, settings))])
        down[robot] = merge_intervals(iv)
    return Links(
        join_s=join,
        fail_s=fail,
        down_s=down,
        end_s=session_end,
        latency_s=float(settings.latency_s),
        bandwidth_bps=settings.bandwidth_bps,
        failure_source=source,
    )
