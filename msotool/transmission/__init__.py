"""Transmission stage (paper §3.3): DSCT replayed over the session's links.

Public API: :func:`replay` (→ :class:`Replay`), :func:`build_links` (→ :class:`Links`).
"""

from .dsct import Replay, RobotEntry, check_settings, numbering, replay, robot_address
from .links import Links, SenderQueues, build_links, merge_intervals, silence_s, stream_gaps

__all__ = [
    "Links",
    "Replay",
    "RobotEntry",
    "SenderQueues",
    "build_links",
    "check_settings",
    "merge_intervals",
    "numbering",
    "replay",
    "robot_address",
    "silence_s",
    "stream_gaps",
]
