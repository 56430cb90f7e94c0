"""Session-folder sidecars (README.md, Inputs): ``initial_poses.yaml`` and ``dropouts.yaml``.

Both are validated on load; any problem is an :class:`InputError` naming the file and the entry.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from .. import yamlsafe
from ..errors import InputError
from ..model import LinkOutage, NetworkEvents, Pose2D
from .atomic import write_text


def _load_yaml(path: str | Path) -> Any:
    p = Path(path)
    if not p.exists():
        raise InputError("no such file", str(p))
    try:
        return yamlsafe.load_file(p)
    except yamlsafe.YamlError as exc:
        raise InputError(str(exc), str(p)) from None


def _number(value: Any, what: str, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise InputError(f"{what}: expected a finite number, got {value!r}", path)
    return float(value)


def _robot(value: Any, what: str, path: str) -> str:
    if not isinstance(value, str) or not value:
        raise InputError(f"{what}: expected a robot name, got {value!r}", path)
    return value


def load_initial_poses(path: str | Path) -> dict[str, Pose2D]:
    """``robots: {name: {initial_pose: [x, y, yaw]}}`` → {name: (x m, y m, yaw rad)}."""
    p = str(path)
    doc = _load_yaml(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("robots"), dict):
        raise InputError("expected a mapping 'robots: {name: {initial_pose: [x, y, yaw]}}'", p)
    unknown = sorted(set(doc) - {"robots"})
    if unknown:
        raise InputError(f"unknown key {unknown[0]!r} (expected 'robots')", p)
    poses: dict[str, Pose2D] = {}
    for name, entry in doc["robots"].items():
        what = f"robots.{name}"
        if not isinstance(entry, dict) or "initial_pose" not in entry:
            raise InputError(f"{what}: expected {{initial_pose: [x, y, yaw]}}", p)
        pose = entry["initial_pose"]
        if not isinstance(pose, (list, tuple)) or len(pose) != 3:
            raise InputError(f"{what}.initial_pose: expected [x, y, yaw], got {pose!r}", p)
        x, y, yaw = (_number(v, f"{what}.initial_pose", p) for v in pose)
        poses[str(name)] = (x, y, yaw)
    return poses


def save_initial_poses(path: str | Path, poses: dict[str, Pose2D]) -> None:
    """Write poses in ``initial_poses.yaml`` format (flow-style lists, sorted by robot)."""
    lines = ["robots:"]
    for name in sorted(poses):
        x, y, yaw = (float(v) for v in poses[name])
        lines.append(f"  {name}: {{initial_pose: [{x!r}, {y!r}, {yaw!r}]}}")
    write_text(Path(path), "\n".join(lines) + "\n")


def _entries(doc: dict[str, Any], key: str, path: str) -> list[dict[str, Any]]:
    items = doc.get(key) or []
    if not isinstance(items, list):
        raise InputError(f"{key}: expected a list", path)
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise InputError(f"{key}[{i}]: expected a mapping, got {item!r}", path)
    return items


def _check_keys(item: dict[str, Any], allowed: set[str], what: str, path: str) -> None:
    missing = sorted(allowed - set(item))
    extra = sorted(set(item) - allowed)
    if missing:
        raise InputError(f"{what}: missing {missing[0]!r}", path)
    if extra:
        raise InputError(f"{what}: unknown key {extra[0]!r}", path)


def load_dropouts(path: str | Path) -> NetworkEvents:
    """``links`` / ``failures`` / ``joins`` (seconds from the session start) → :class:`NetworkEvents`."""
    p = str(path)
    doc = _load_yaml(path)
    if doc is None:
        return NetworkEvents()
    if not isinstance(doc, dict):
        raise InputError("expected a mapping with 'links', 'failures', 'joins'", p)
    unknown = sorted(set(doc) - {"links", "failures", "joins"})
    if unknown:
        raise InputError(f"unknown key {unknown[0]!r} (expected links, failures, joins)", p)
    outages = []
    for i, item in enumerate(_entries(doc, "links", p)):
        what = f"links[{i}]"
        _check_keys(item, {"robot", "start", "end"}, what, p)
        start = _number(item["start"], f"{what}.start", p)
        end = _number(item["end"], f"{what}.end", p)
        if end < start or start < 0:
            raise InputError(f"{what}: need 0 <= start <= end, got start {start}, end {end}", p)
        outages.append(LinkOutage(_robot(item["robot"], f"{what}.robot", p), start, end))
    events: dict[str, dict[str, float]] = {"failures": {}, "joins": {}}
    for key in ("failures", "joins"):
        for i, item in enumerate(_entries(doc, key, p)):
            what = f"{key}[{i}]"
            _check_keys(item, {"robot", "at"}, what, p)
            robot = _robot(item["robot"], f"{what}.robot", p)
            at = _number(item["at"], f"{what}.at", p)
            if at < 0:
                raise InputError(f"{what}.at: must be >= 0, got {at}", p)
            if robot in events[key]:
                raise InputError(f"{what}: robot {robot} listed twice", p)
            events[key][robot] = at
    outages.sort(key=lambda o: (o.start_s, o.robot))
    return NetworkEvents(outages=tuple(outages), failures=events["failures"], joins=events["joins"])


def save_dropouts(path: str | Path, events: NetworkEvents) -> None:
    """Write :class:`NetworkEvents` in ``dropouts.yaml`` format."""
    lines = ["links:"] if events.outages else ["links: []"]
    for o in events.outages:
        lines.append(f"  - {{robot: {o.robot}, start: {float(o.start_s)!r}, end: {float(o.end_s)!r}}}")
    for key, table in (("failures", events.failures), ("joins", events.joins)):
        if not table:
            lines.append(f"{key}: []")
            continue
        lines.append(f"{key}:")
        for robot in sorted(table):
            lines.append(f"  - {{robot: {robot}, at: {float(table[robot])!r}}}")
    write_text(Path(path), "\n".join(lines) + "\n")


def _flatten(doc: Any, prefix: str = "") -> dict[str, Any]:
    """A nested parameter mapping as ``a/b/c`` keys (ROS 2's ``ros__parameters`` levels dropped)."""
    if not isinstance(doc, dict):
        return {prefix: doc}
    out: dict[str, Any] = {}
    for k, v in doc.items():
        key = prefix if str(k) == "ros__parameters" else f"{prefix}/{str(k).strip('/')}".strip("/")
        out.update(_flatten(v, key))
    return out


def is_mexplore_params(path: str | Path) -> bool:
    """Whether a YAML file holds m-explore map_merge parameters (``.../map_merge/init_pose_x``)."""
    doc = _load_yaml(path)
    return isinstance(doc, dict) and any(k.endswith("/init_pose_x") for k in _flatten(doc))


def load_mexplore_params(path: str | Path) -> tuple[dict[str, Pose2D], bool, str | None]:
    """m-explore's map_merge parameters, as ``rosparam dump`` (ROS 1) or a ROS 2 params file has them:
    ``/<robot>/map_merge/init_pose_{x,y,yaw}`` per robot, ``known_init_poses`` and ``world_frame``.

    Returns (poses by robot namespace, known_init_poses (default true), world_frame or None).
    """
    p = str(path)
    flat = _flatten(_load_yaml(path))
    poses: dict[str, Pose2D] = {}
    for key in sorted(flat):
        if not key.endswith("/map_merge/init_pose_x"):
            continue
        stem = key.removesuffix("init_pose_x")
        robot = stem.removesuffix("/map_merge/").split("/")[-1]
        values = []
        for axis in ("x", "y", "yaw"):
            value = flat.get(stem + f"init_pose_{axis}", 0.0 if axis == "yaw" else None)
            if value is None:
                raise InputError(f"{stem}init_pose_{axis}: missing", p)
            values.append(_number(value, f"{stem}init_pose_{axis}", p))
        poses[robot] = (values[0], values[1], values[2])
    if not poses:
        raise InputError("no <robot>/map_merge/init_pose_x parameter", p)
    known = next((v for k, v in flat.items() if k.split("/")[-1] == "known_init_poses"), True)
    world = next((v for k, v in flat.items() if k.split("/")[-1] == "world_frame"), None)
    if not isinstance(known, bool):
        raise InputError(f"known_init_poses: expected true or false, got {known!r}", p)
    return poses, known, None if world is None else str(world).lstrip("/")
