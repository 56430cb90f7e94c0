"""The data that flows between the stages: small frozen dataclasses over numpy arrays.

Conventions used everywhere in msotool:

- times: ``stamps`` are ``header.stamp`` in float64 seconds (absolute, as recorded); ``log_ns`` are the
  recording's log times in int64 nanoseconds, kept for ordering and delivery;
- poses are planar ``(x m, y m, yaw rad)``; yaw is wrapped to [-pi, pi);
- a :class:`Grid` follows nav_msgs/OccupancyGrid: int8 cells, -1 unknown, 0..100 occupancy in percent,
  row 0 is the row at the origin's y (the *bottom* of a picture), ``origin`` is the pose of the lower-left
  corner of cell (0, 0).
"""

from __future__ import annotations

import weakref
import zlib
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Protocol, TypedDict

import numpy as np

from . import se2
from .se2 import Pose2D

if TYPE_CHECKING:  # config builds on model (topic overrides); the settings come from it at run time
    from .config import Settings

UNKNOWN = -1
FREE = 0
OCCUPIED = 100
# Trinary classes of a cell (nav2 map_io: free_thresh 0.196 → ≤ 25 %, occupied_thresh 0.65 → ≥ 65 %);
# the one definition every module uses.
FREE_MAX_PCT = 25
OCCUPIED_MIN_PCT = 65
UNPLACED = "unplaced"  # Frame.source of a robot that could not be placed

# the planar pose and angle wrapping live in se2; named here too as every stage imports them from model
wrap_angle = se2.wrap


@dataclass(frozen=True)
class Grid:
    """An occupancy grid (nav_msgs/OccupancyGrid semantics)."""

    cells: np.ndarray  # int8 [height, width]
    resolution: float  # m per cell
    origin: Pose2D = (0.0, 0.0, 0.0)  # pose of the lower-left corner of cell (0, 0)

    @property
    def height(self) -> int:
        return int(self.cells.shape[0])

    @property
    def width(self) -> int:
        return int(self.cells.shape[1])

    @property
    def known_cells(self) -> int:
        return int(np.count_nonzero(self.cells >= 0))

    def world_to_cell(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) integer indices of world points (origin yaw is honoured); may be out of bounds."""
        ox, oy, oyaw = self.origin
        dx, dy = np.asarray(x) - ox, np.asarray(y) - oy
        c, s = np.cos(-oyaw), np.sin(-oyaw)
        lx, ly = c * dx - s * dy, s * dx + c * dy
        return (
            np.floor(ly / self.resolution).astype(np.int64),
            np.floor(lx / self.resolution).astype(np.int64),
        )


@dataclass(frozen=True)
class Scans:
    """LaserScan messages of one topic, as arrays. Beams per REP 117 (+inf: no return; NaN: no info)."""

    stamps: np.ndarray  # float64 [N] s
    log_ns: np.ndarray  # int64 [N]
    ranges: np.ndarray  # float32 [N, beams]
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    frame_id: str = ""
    # time between beams (LaserScan.time_increment; 0.0: unknown, or taken at once), the sweep's shape
    time_increment_s: float = 0.0
    # each scan's place among its topic's usable messages, as read (None: not read from a recording)
    arrival: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.stamps.shape[0])

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.ranges.shape[1])


@dataclass(frozen=True)
class Odometry:
    """nav_msgs/Odometry messages of one topic, as arrays (planar part only)."""

    stamps: np.ndarray  # float64 [N] s
    log_ns: np.ndarray  # int64 [N]
    x: np.ndarray  # float64 [N] m
    y: np.ndarray
    yaw: np.ndarray  # rad
    vx: np.ndarray  # m/s, body frame
    wz: np.ndarray  # rad/s
    pose_cov: np.ndarray  # float64 [N, 3, 3] over (x, y, yaw)
    twist_cov: np.ndarray  # float64 [N, 2, 2] over (vx, wz)
    frame_id: str = ""
    child_frame_id: str = ""

    def __len__(self) -> int:
        return int(self.stamps.shape[0])

    def trajectory(self) -> Trajectory:
        return Trajectory(self.stamps, self.x, self.y, self.yaw)


@dataclass(frozen=True)
class Trajectory:
    """A planar trajectory: stamps (s) and poses."""

    stamps: np.ndarray  # float64 [N]
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray

    def __len__(self) -> int:
        return int(self.stamps.shape[0])

    @property
    def xy(self) -> np.ndarray:
        return np.column_stack([self.x, self.y])

    @property
    def poses(self) -> np.ndarray:
        """The poses as one array [N, 3] of (x, y, yaw)."""
        return np.column_stack([self.x, self.y, self.yaw])

    def in_frame(self, pose: Pose2D) -> Trajectory:
        """This trajectory, given in a frame at ``pose``, expressed in that frame's parent (the world)."""
        p = se2.compose(np.asarray(pose, dtype=np.float64), self.poses)
        return Trajectory(self.stamps, p[:, 0], p[:, 1], p[:, 2])

    def path_length_m(self) -> float:
        if len(self) < 2:
            return 0.0
        return float(np.sum(np.hypot(np.diff(self.x), np.diff(self.y))))


class PackedGrid:
    """An occupancy grid kept deflated until it is used.

    A recorded SLAM map is mostly unknown and free cells, so it packs to a few percent of its cells; a run
    that maps from the scans never unpacks it, and workers receive it packed. Unpacking gives a read-only
    array, the same one as long as any user still holds it (so maps that share packed cells share it).
    """

    __slots__ = ("_cells", "data", "origin", "resolution", "shape")

    def __init__(self, data: bytes, shape: tuple[int, int], resolution: float, origin: Pose2D) -> None:
        self.data = data  # zlib of the int8 cells, row-major
        self.shape = shape
        self.resolution = resolution
        self.origin = origin
        self._cells: weakref.ref[np.ndarray] | None = None

    @staticmethod
    def pack(cells: np.ndarray) -> bytes:
        """The packed form of int8 cells (zlib level 1: the cells are runs, more effort gains little)."""
        return zlib.compress(np.ascontiguousarray(cells, dtype=np.int8).tobytes(), 1)

    @property
    def size(self) -> int:
        return self.shape[0] * self.shape[1]

    def unpack(self) -> Grid:
        cells = self._cells() if self._cells is not None else None
        if cells is None:
            cells = np.frombuffer(zlib.decompress(self.data), dtype=np.int8).reshape(self.shape)
            self._cells = weakref.ref(cells)
        return Grid(cells, self.resolution, self.origin)

    def __getstate__(self) -> tuple[bytes, tuple[int, int], float, Pose2D]:
        return self.data, self.shape, self.resolution, self.origin

    def __setstate__(self, state: tuple[bytes, tuple[int, int], float, Pose2D]) -> None:
        self.data, self.shape, self.resolution, self.origin = state
        self._cells = None


@dataclass(frozen=True)
class RecordedMap:
    """One nav_msgs/OccupancyGrid message of a robot's own SLAM map, whole or packed."""

    stamp: float
    log_ns: int
    map: Grid | PackedGrid

    @property
    def grid(self) -> Grid:
        """The map as a Grid (unpacked here when it was kept packed)."""
        return self.map if isinstance(self.map, Grid) else self.map.unpack()

    @property
    def size(self) -> int:
        """Its number of cells, without unpacking it."""
        return self.map.size if isinstance(self.map, PackedGrid) else int(self.map.cells.size)


@dataclass(frozen=True)
class Transform2D:
    """A planar transform parent -> child, e.g. from /tf_static. ``flipped``: the child is upside down (its
    z axis points down), so its angle ``a`` lies at ``yaw - a`` in the parent's plane, not ``yaw + a``."""

    parent: str
    child: str
    x: float
    y: float
    yaw: float
    flipped: bool = False


@dataclass(frozen=True)
class RobotTopics:
    """The topics found for one robot (None where absent)."""

    scan: str | None = None
    odom: str | None = None
    map: str | None = None
    ground_truth: str | None = None
    laser_odom: str | None = None


@dataclass(frozen=True)
class ScanOrigin:
    """Where a robot's scans can be read again, one at a time: its recording's MCAP files and topic."""

    files: tuple[str, ...]  # in the order they were read
    topic: str
    arrival: np.ndarray  # int64 [N] ascending: each kept scan's place among the topic's usable scans
    log_ns: np.ndarray  # int64 [N]: their log times, to check that the files are still those read
    beams: int


@dataclass(frozen=True)
class ScanPlayback:
    """A robot's scans as session.mcap plays them back: stamps and geometry here, ranges one at a time.

    ``ranges`` holds them all in memory; otherwise ``rows()`` yields each scan's, in order (read again
    from the recording: they are the largest part of a recording, kept no longer than acquisition).
    """

    stamps: np.ndarray  # float64 [N] s, ascending
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    frame_id: str
    ranges: np.ndarray | None = None  # float32 [N, beams]
    rows: Callable[[], Iterable[np.ndarray]] | None = None

    def __len__(self) -> int:
        return int(self.stamps.shape[0])


@dataclass(frozen=True)
class RobotLog:
    """Everything msotool uses of one robot's recording, already converted to arrays."""

    name: str
    topics: RobotTopics
    scans: Scans | None = None
    odom: Odometry | None = None
    ground_truth: Odometry | None = None
    laser_odom: Odometry | None = None
    maps: tuple[RecordedMap, ...] = ()
    static_tf: tuple[Transform2D, ...] = ()
    scan_origin: ScanOrigin | None = None  # where ``scans`` can be read again (None: nowhere)
    start_ns: int = 0  # first log time of any of this robot's messages
    end_ns: int = 0  # last log time
    warnings: Counter[str] = field(default_factory=Counter)


@dataclass(frozen=True)
class RecordingInfo:
    """One input recording (file or rosbag2 directory)."""

    path: str
    format: str  # "mcap" | "rosbag2" | "rosbag1"
    start_ns: int
    end_ns: int
    messages: int
    robots: tuple[str, ...]
    warnings: tuple[str, ...] = ()
    topics: tuple[tuple[str, str, int, int, int], ...] = ()  # (topic, type, messages, first ns, last ns)


@dataclass(frozen=True)
class LinkOutage:
    robot: str
    start_s: float  # seconds from session start
    end_s: float


@dataclass(frozen=True)
class NetworkEvents:
    """What the network did (dropouts.yaml): times in seconds from the session start."""

    outages: tuple[LinkOutage, ...] = ()
    failures: dict[str, float] = field(default_factory=dict)  # robot -> time it left for good
    joins: dict[str, float] = field(default_factory=dict)  # robot -> time it entered


@dataclass(frozen=True)
class Session:
    """A whole multi-robot session: recordings, robots and the sidecars found next to them."""

    recordings: tuple[RecordingInfo, ...]
    robots: dict[str, RobotLog]
    start_ns: int  # earliest log time of all recordings: t = 0 of dropouts.yaml
    end_ns: int
    initial_poses: dict[str, Pose2D] | None = None
    network: NetworkEvents | None = None
    reference: Grid | None = None
    settings_file: str | None = None  # a session folder's msotool.yaml
    reference_warnings: tuple[str, ...] = ()  # what loading the reference map found odd (run's warnings)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9


@dataclass(frozen=True)
class Window:
    """A local map a robot sends: its grid cropped around its pose at one transmission tick."""

    robot: str
    t_s: float  # seconds from session start
    grid: Grid | PackedGrid  # in the robot's own map frame (packed: a session holds one per robot and tick)
    pose: Pose2D  # the robot's fused pose in its map frame at t_s
    nbytes: int  # size of the window as a message
    full_map_nbytes: int  # size the robot's whole map would have had at t_s

    def unpacked(self) -> Grid:
        """The window's grid, unpacked if it is kept packed."""
        return self.grid.unpack() if isinstance(self.grid, PackedGrid) else self.grid


class MapMerger(Protocol):
    """What the transmission stage needs of the master's global map (implemented by merging)."""

    def merge(self, window: Window) -> None:
        """Fold one delivered window into the global map."""

    def copy(self) -> MapMerger:
        """An independent snapshot (what a broadcast hands to the other robots)."""

    def known_cells(self) -> int:
        """Number of cells of the global map that are known."""


@dataclass(frozen=True)
class Frame:
    """A robot's map frame in the world: where its map's (0, 0, 0) lies."""

    pose: Pose2D
    source: str  # "known" | "estimated" | "refined" | "unplaced"
    # 1.0 for known poses; estimated by MSO: P(within 0.1 m / 2°); refined: ω; UIPM: m-explore's confidence
    confidence: float
    reason: str = field(default="", compare=False)  # why an unplaced robot could not be placed, if known

    @classmethod
    def unplaced(cls, confidence: float = 0.0, reason: str = "") -> Frame:
        """The frame of a robot that could not be placed in the world (it is left out of the map)."""
        return cls(se2.IDENTITY, UNPLACED, confidence, reason)

    @property
    def placed(self) -> bool:
        return self.source != UNPLACED


@dataclass(frozen=True)
class RobotResult:
    """What the run made of one robot."""

    name: str
    ekf: Trajectory  # fused poses, in the robot's map frame
    grid: Grid  # the robot's own map, in its map frame
    frame: Frame
    odom: Trajectory | None = None  # wheel odometry, in the robot's map frame
    laser: Trajectory | None = None  # laser odometry, in the robot's map frame
    ground_truth: Trajectory | None = None  # in the world frame
    scans: int = 0
    warnings: Counter[str] = field(default_factory=Counter)
    scan_log: ScanPlayback | None = None  # the recording's scans, for session.mcap's playback
    static_tf: tuple[Transform2D, ...] = ()  # the recording's static transforms (its base → laser)
    window_m: float | None = None  # the side of the windows it sent (acquisition.window_m, resolved)
    corrected: Trajectory | None = None  # its fused path in the world after the drift correction, if it ran

    @property
    def drift_shift_m(self) -> float | None:
        """How far the drift correction across robots moved its path at most, m (None where it did not
        run)."""
        if self.corrected is None or not self.frame.placed:
            return None
        placed = self.ekf.in_frame(self.frame.pose)
        return float(np.hypot(*(self.corrected.xy - placed.xy).T).max(initial=0.0))


@dataclass(frozen=True)
class LayerChange:
    """What one MLIF layer did."""

    name: str
    cells_changed: int
    changed: np.ndarray  # bool mask over the global grid's cells


class EventKind(StrEnum):
    """What one row of events.jsonl records (its ``kind``); docs/outputs.md lists each kind's fields."""

    JOIN = "join"
    EXIT = "exit"
    SEND = "send"
    DELIVER = "deliver"
    DROP = "drop"
    BROADCAST = "broadcast"
    MASTER_CHANGE = "master_change"
    LINK_DOWN = "link_down"
    LINK_UP = "link_up"


@dataclass(frozen=True)
class TransmissionEvent:
    """One event of the DSCT replay: when, what, which robot, and the fields of its kind."""

    t_s: float  # seconds from session start
    kind: EventKind
    robot: str | None
    details: Mapping[str, object] = field(default_factory=dict)  # e.g. "to", "bytes", "reason"

    def row(self) -> dict[str, object]:
        """The event as its events.jsonl row."""
        return {"t_s": self.t_s, "kind": self.kind.value, "robot": self.robot, **self.details}


# report.json's transmission rows (dicts, as written); "from" is a keyword, hence the functional form
MasterChange = TypedDict("MasterChange", {"t_s": float, "from": str | None, "to": str})


class RobotAt(TypedDict):
    """A robot's join or exit."""

    t_s: float
    robot: str


@dataclass(frozen=True)
class TransmissionSummary:
    """The DSCT replay, as the report needs it."""

    events: tuple[TransmissionEvent, ...]  # in time order
    sent: int
    delivered: int
    dropped: int
    bytes_sent: int
    bytes_full_maps: int
    master_changes: tuple[MasterChange, ...]
    joins: tuple[RobotAt, ...]
    exits: tuple[RobotAt, ...]
    coverage_t_s: np.ndarray  # float64 [K] times from session start
    coverage_cells: np.ndarray  # int64 [K] known cells of the master's global map at those times


@dataclass(frozen=True)
class RunResult:
    """Everything ``msotool run`` produced, before it is written out."""

    method: str
    settings: Settings  # the run's whole settings tree
    settings_hash: str
    inputs: tuple[dict[str, str], ...]  # {"path", "sha256"}
    robots: dict[str, RobotResult]
    global_grid: Grid  # world frame
    transmission: TransmissionSummary
    layers: tuple[LayerChange, ...] = ()
    reference: Grid | None = None
    metrics: dict[str, float | None] = field(default_factory=dict)
    # per robot: ATE and RPE of each trajectory against ground truth ({"ate_m": {source: m}, "rpe_m": ...})
    robot_metrics: dict[str, dict[str, dict[str, float | None]]] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    warnings: Counter[str] = field(default_factory=Counter)
    session_duration_s: float = 0.0
    start_s: float = 0.0  # the session's first log time (s since the epoch): events' t_s count from it
    growth: tuple[tuple[float, PackedGrid], ...] = ()  # (t_s, the merged windows' map then), packed
