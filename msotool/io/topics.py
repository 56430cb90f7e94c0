"""Robot discovery and topic roles (README.md, Inputs): pure functions over (topic, message type) pairs."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from ..errors import InputError
from ..model import RobotTopics

SCAN = "sensor_msgs/LaserScan"
ODOM = "nav_msgs/Odometry"
GRID = "nav_msgs/OccupancyGrid"
TF = "tf2_msgs/TFMessage"

GROUND_TRUTH_NAMES = ("ground_truth", "odom_gt", "base_pose_ground_truth", "groundtruth", "gt")
LASER_ODOM_NAMES = ("laser_odom", "odom_rf2o", "scan_odom", "rf2o", "icp_odom")
ROLES = ("scan", "odom", "map", "ground_truth", "laser_odom")


def normalize_type(msgtype: str) -> str:
    """ROS 2 ``sensor_msgs/msg/LaserScan`` and ROS 1 ``sensor_msgs/LaserScan`` → ``sensor_msgs/LaserScan``."""
    parts = [p for p in msgtype.strip().split("/") if p]
    if len(parts) == 3 and parts[1] == "msg":
        parts = [parts[0], parts[2]]
    return "/".join(parts)


def split_namespace(topic: str) -> tuple[str | None, str]:
    """``/tb3_0/scan`` → (``tb3_0``, ``scan``); ``/scan`` → (None, ``scan``)."""
    parts = [p for p in topic.split("/") if p]
    if len(parts) < 2:
        return None, "/".join(parts)
    return parts[0], "/".join(parts[1:])


def is_static_tf(topic: str) -> bool:
    return split_namespace(topic)[1] == "tf_static"


def _odom_kind(leaf: str) -> str:
    """Which Odometry role a topic name suggests: ground truth, laser odometry, or wheel odometry."""
    flat = leaf.replace("/", "_").lower()
    tokens = set(flat.split("_"))
    if any(name in flat for name in GROUND_TRUTH_NAMES[:4]) or "gt" in tokens:
        return "ground_truth"
    if any(name in flat for name in LASER_ODOM_NAMES):
        return "laser_odom"
    return "odom"


def _prefer(candidates: list[str], best_leaf: str) -> str:
    """Pick one topic: the one whose leaf is exactly ``best_leaf``, else the shortest name."""
    exact = [t for t in candidates if split_namespace(t)[1] == best_leaf or t.strip("/") == best_leaf]
    pool = exact or candidates
    return sorted(pool, key=lambda t: (len(t), t))[0]


@dataclass
class Discovery:
    """The robots found in one recording: robot → topics; plus the static-tf topics each robot may use, and
    the /tf topics (its own namespace's first) that may hold the wheel odometry of a robot without one."""

    robots: dict[str, RobotTopics]
    static_tf: dict[str, list[str]] = field(default_factory=dict)
    tf: dict[str, list[str]] = field(default_factory=dict)


Overrides = Mapping[str, Mapping[str, str | None]]


def discover(
    topics: Mapping[str, str],
    stem: str,
    overrides: Overrides | None = None,
    path: str | None = None,
) -> Discovery:
    """Find robots and their topics.

    ``topics`` maps topic → message type (either ROS spelling). Topics with a namespace belong to the robot
    of that namespace; un-namespaced ones to a robot named ``stem``. A namespace is a robot only if it has a
    LaserScan or Odometry topic. ``overrides`` (robot → role → topic) win over any guess.
    """
    by_robot, tf_by_ns = _group(topics, stem)
    robots = {robot: _choose(roles) for robot, roles in by_robot.items() if _has_motion_data(roles)}
    _apply_overrides(robots, tf_by_ns, topics, stem, overrides or {}, path)
    robots = _drop_claimed(robots, overrides or {})
    static_tf = {robot: tf_by_ns.get(robot, []) + tf_by_ns.get(None, []) for robot in robots}
    tf = {robot: _dynamic_tf(topics, namespace_of(t)) for robot, t in robots.items() if not t.odom}
    return Discovery(robots=robots, static_tf=static_tf, tf=tf)


def namespace_of(topics: RobotTopics) -> str | None:
    """The namespace of a robot's topics (its first role's that has one), None for un-namespaced topics."""
    return next((ns for _role, t in roles_of(topics) if (ns := split_namespace(t)[0]) is not None), None)


def is_dynamic_tf(topic: str, msgtype: str) -> bool:
    return normalize_type(msgtype) == TF and not is_static_tf(topic)


def _dynamic_tf(topics: Mapping[str, str], ns: str | None) -> list[str]:
    """The /tf topics a robot of namespace ``ns`` may take its wheels from: its own (``/ns/tf``), then /tf."""
    found = [t for t, typ in topics.items() if is_dynamic_tf(t, typ)]
    own = [t for t in found if ns is not None and split_namespace(t)[0] == ns]
    bare = [t for t in found if split_namespace(t)[0] is None]
    return sorted(own) + sorted(bare)


def _group(
    topics: Mapping[str, str], stem: str
) -> tuple[dict[str, dict[str, list[str]]], dict[str | None, list[str]]]:
    """Every candidate topic by robot and role, and the static-tf topics by namespace."""
    by_robot: dict[str, dict[str, list[str]]] = {}
    tf_by_ns: dict[str | None, list[str]] = {}
    for topic, msgtype in topics.items():
        kind = normalize_type(msgtype)
        ns, leaf = split_namespace(topic)
        if kind == TF:
            if is_static_tf(topic):
                tf_by_ns.setdefault(ns, []).append(topic)
            continue
        if kind not in (SCAN, ODOM, GRID):
            continue
        robot = ns if ns is not None else stem
        roles = by_robot.setdefault(robot, {r: [] for r in ROLES})
        if kind == SCAN:
            roles["scan"].append(topic)
        elif kind == GRID:
            roles["map"].append(topic)
        else:
            roles[_odom_kind(leaf)].append(topic)
    return by_robot, tf_by_ns


def _has_motion_data(roles: Mapping[str, list[str] | str | None]) -> bool:
    """Scans or odometry: a namespace holding only a map server or a ground-truth publisher is no robot."""
    return bool(roles["scan"] or roles["odom"] or roles["laser_odom"])


def _choose(roles: Mapping[str, list[str]]) -> RobotTopics:
    """One topic per role, the best-named of the candidates."""
    return RobotTopics(**{role: _prefer(roles[role], role) if roles[role] else None for role in ROLES})


def _check_override(robot: str, role: str, topic: str, topics: Mapping[str, str], path: str | None) -> None:
    """A topic the settings give a role must have that role's message type (the wheels may be a /tf's)."""
    want = {"scan": SCAN, "map": GRID}.get(role, ODOM)
    if role == "odom" and is_dynamic_tf(topic, topics[topic]):
        return
    if normalize_type(topics[topic]) != want:
        raise InputError(
            f"robots.{robot}.topics.{role}: topic {topic} has type {topics[topic]}, expected {want}", path
        )


def _apply_overrides(
    robots: dict[str, RobotTopics],
    tf_by_ns: dict[str | None, list[str]],
    topics: Mapping[str, str],
    stem: str,
    overrides: Overrides,
    path: str | None,
) -> None:
    """The settings' topics replace the guessed ones (in place); topics of other recordings are skipped."""
    for robot, roles_override in overrides.items():
        given = {k: v for k, v in roles_override.items() if v}
        for role, topic in given.items():
            if topic in topics:  # else the override names a topic of another recording of the session
                _check_override(robot, role, topic, topics, path)
        present = {k: v for k, v in given.items() if v in topics}
        if not present:
            continue
        owners = {(split_namespace(t)[0] or stem) for t in present.values()}
        if robot not in robots and len(owners) == 1:
            (owner,) = owners
            if owner in robots and owner not in overrides:
                # the settings name the robot of these topics differently: take the settings' name
                robots[robot] = robots.pop(owner)
                tf_by_ns.setdefault(robot, tf_by_ns.get(owner, []))
        base = robots.get(robot, RobotTopics())
        robots[robot] = RobotTopics(**{r: present.get(r, getattr(base, r)) for r in ROLES})


def _drop_claimed(robots: dict[str, RobotTopics], overrides: Overrides) -> dict[str, RobotTopics]:
    """A topic the settings give to one robot belongs to no other; a robot left without data is none."""
    claimed = {t: r for r, roles_o in overrides.items() if r in robots for t in roles_o.values() if t}
    kept_robots: dict[str, RobotTopics] = {}
    for robot, chosen in robots.items():
        kept = {
            role: (None if (t := getattr(chosen, role)) and claimed.get(t, robot) != robot else t)
            for role in ROLES
        }
        if _has_motion_data(kept):
            kept_robots[robot] = RobotTopics(**kept)
    return kept_robots


def wanted_topics(topics: Mapping[str, str], complete: bool = True, also: Iterable[str] = ()) -> list[str]:
    """The topics worth decoding: every LaserScan, Odometry and OccupancyGrid topic, static tf, and the
    dynamic /tf topics only where a robot may take its wheels from one (of those, only the odom → base
    transforms are kept): where a namespace has a LaserScan and no wheel Odometry topic, or where the
    settings name the topic (``also``). ``complete``: ``topics`` is every topic of the recording; where it
    cannot be (an MCAP without its summary), every /tf is decoded."""
    tf_wheels = not complete or _wheels_missing(topics)
    extra = set(also)

    def wanted(topic: str, kind: str) -> bool:
        return (
            kind in (SCAN, ODOM, GRID)
            or topic in extra
            or (kind == TF and (is_static_tf(topic) or tf_wheels))
        )

    return [topic for topic, msgtype in topics.items() if wanted(topic, normalize_type(msgtype))]


def _wheels_missing(topics: Mapping[str, str]) -> bool:
    """Whether some namespace has a LaserScan topic and no wheel Odometry topic."""
    scans, wheels = set(), set()
    for topic, msgtype in topics.items():
        ns, leaf = split_namespace(topic)
        kind = normalize_type(msgtype)
        if kind == SCAN:
            scans.add(ns)
        elif kind == ODOM and _odom_kind(leaf) == "odom":
            wheels.add(ns)
    return bool(scans - wheels)


def roles_of(topics: RobotTopics) -> Iterable[tuple[str, str]]:
    """(role, topic) pairs that are set."""
    for role in ROLES:
        topic = getattr(topics, role)
        if topic:
            yield role, topic
