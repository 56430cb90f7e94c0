"""Settings: one frozen tree with defaults for everything, loaded from YAML and ``--set`` overrides.

Unknown keys are an error naming the key and the nearest valid one. :func:`settings_hash` is a stable
hash of the whole tree, recorded in every report and used to key batch runs.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import types
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from . import yamlsafe
from .errors import SettingsError
from .model import RobotTopics as TopicOverrides

SESSION_FILE = "msotool.yaml"  # a session folder's own settings, under every other layer but the defaults


@dataclass(frozen=True)
class ScanMatchSettings:
    """Laser odometry: each scan against a local map of the last scans (correlative search, then ICP)."""

    max_correspondence_m: float = 0.3
    min_inliers: int = 25
    min_inlier_ratio: float = 0.2
    keyframe_distance_m: float = 0.1
    keyframe_angle_rad: float = 0.05
    failure_std_m: float = 10.0  # std assigned to a failed match: a large covariance, not a wrong pose
    std_xy_m: float = 0.002  # floor of a match's std (added to the ICP covariance)
    std_yaw_rad: float = 0.001
    covariance_scale: float = 10.0  # the ICP covariance sigma^2 H^-1 is this much too confident
    match_range_max_m: float = 50.0  # returns farther than this are not used for matching
    degenerate_std_m: float = 0.1  # a direction predicted less precise than this keeps the prediction's
    degenerate_ratio: float = 0.05  # ... and so does one measured by less than this share of the inliers
    match_noise_m: float = 0.02  # floor of the residual std in a match's covariance
    # scan-to-submap laser odometry
    local_map_scans: int = 30  # the local map holds the points of this many scans ...
    voxel_m: float = 0.1  # ... one per voxel of this side
    field_sigma_m: float = 0.1  # width of the likelihood field's peaks
    carve_margin_m: float | None = 0.15  # a local-map point a newer beam passed this far beyond is removed
    # (plus a beam spacing, more at grazing incidence): moving objects leave no trail (None: never)
    search_linear_m: float = 0.3  # half-width of the correlative search around the predicted pose ...
    search_angular_rad: float = 0.1
    search_motion_fraction: float = 0.3  # ... plus this share of the predicted motion
    max_speed_m_s: float = 2.0  # a wheel increment faster than this is a glitch, not a motion
    max_turn_rate_rad_s: float = 2.0
    max_unmatched_scans: int = 3  # after this many failed matches in a row, the robot is put at the guess
    glitch_search: bool = True  # a match that does not fit is searched again over every turn (see docs)
    refine_tolerance: float = 0.02  # ICP's pose is taken if the likelihood field scores it this close to
    # the correlative match's (as a share of it); lower, it slid into another minimum
    # a rotating lidar's sweep moved to one pose by the wheels' motion (where the recording gives the time
    # between beams) ...
    deskew: bool = True
    # ... its beams taken in this order: told from the data (auto), as time_increment's sign says, or reversed
    beam_order: Literal["auto", "as_recorded", "reversed"] = "auto"


@dataclass(frozen=True)
class EkfSettings:
    """EKF over the pose and its clone at the last scan: predict from the wheels, correct with the laser."""

    process_std_xy_m: float = 0.02
    process_std_yaw_rad: float = 0.02
    odom_std_v: float = 0.5  # m/s: the least noise assumed of the wheels (more where the message says so)
    odom_std_w: float = 1.0  # rad/s
    gate_chi2: float = 100.0  # Mahalanobis gate on one laser match (10 sigma: a wrong match, not noise)
    consistency_scans: int = 20  # the window over which laser and wheels must agree ...
    consistency_chi2: float = 1000.0  # ... to within this sum of squared Mahalanobis distances
    calibrate_odometry: bool = False  # fit wheel scale and yaw model online against laser odometry
    calibration_memory_s: float = 30.0  # forgetting time constant of that fit
    adaptive_noise: bool = False  # wheel noise measured against laser odometry, not odom_std_*


@dataclass(frozen=True)
class MappingSettings:
    """Log-odds occupancy mapping."""

    logodds_hit: float = 0.85
    logodds_miss: float = -0.4
    logodds_min: float = -2.0
    logodds_max: float = 3.5
    occupied_above: float = 0.65  # probability
    free_below: float = 0.25
    no_return_clear_m: float | None = 3.0  # a no-return beam clears this far (None: to range_max)


@dataclass(frozen=True)
class LoopClosureSettings:
    """Loop closure on each robot's own trajectory: a pose graph over its fused poses (beyond the paper)."""

    enabled: bool = True  # off: the paper's acquisition (wheels and laser odometry only)
    node_spacing_m: float = 0.5  # a pose-graph node every this much travel ...
    node_spacing_rad: float = 0.35  # ... or this much turn
    node_scans_m: float = 1.0  # a node's points: the scans within this much travel of it
    submap_m: float = 4.0  # a loop candidate's map: the scans within this much travel of it
    min_path_m: float = 10.0  # loops are sought between poses at least this far apart along the path
    odometry_std_m_per_m: float = 0.03  # the fused odometry's drift, per √m travelled (the search spans 3 σ)
    drift_yaw_rad_per_m: float = 0.005  # ... and its yaw drift, per √m
    max_search_m: float = 3.0  # the search's half-width at most (at least the scan matcher's own window)
    max_search_rad: float = 0.35
    min_score: float = 0.5  # mean likelihood a loop match's points must reach on the candidate's field


@dataclass(frozen=True)
class AcquisitionSettings:
    resolution_m: float = 0.05
    window_m: float | Literal["auto"] = "auto"  # side of the square local window sent each tick (auto:
    # twice the robot's useful lidar range, acquisition/window.py)
    map_source: Literal["auto", "scans", "recorded"] = "auto"
    laser_odometry: Literal["scanmatch", "recorded"] = "scanmatch"
    scanmatch: ScanMatchSettings = field(default_factory=ScanMatchSettings)
    ekf: EkfSettings = field(default_factory=EkfSettings)
    mapping: MappingSettings = field(default_factory=MappingSettings)
    loop_closure: LoopClosureSettings = field(default_factory=LoopClosureSettings)


@dataclass(frozen=True)
class TransmissionSettings:
    topology: Literal["dsct", "static", "ideal"] = "dsct"
    period_s: float = 1.0  # explorers send their window this often
    broadcast_period_s: float = 2.0  # the master broadcasts the global map this often
    heartbeat_timeout_s: float = 3.0  # silence after which a robot (or the master) is taken as gone
    latency_s: float = 0.05
    bandwidth_bps: float | None = None  # None: unlimited
    startup_s: float = 1.0  # robots joining this soon after the first one form the initial network


@dataclass(frozen=True)
class LayerSettings:
    """MLIF's four layers (paper §3.4, rules 1-4), each switchable."""

    connectivity: bool = True
    path_clearing: bool = True
    voting: bool = True
    smoothing: bool = True
    path_clearing_radius_m: float = 0.15
    smoothing_kernel_cells: int = 3
    smoothing_max_hole_m2: float = 4.0  # smoothing fills unknown holes enclosed by obstacles up to this area


@dataclass(frozen=True)
class MergingSettings:
    frames: Literal["auto", "known", "estimated"] = "auto"  # auto: known where given, else estimated
    estimation_confidence: float = 1.0  # UIPM's acceptance threshold (m-explore's default)
    min_acceptance: float = 0.7  # MSO frame estimation: agr / (agr + dis) needed to place a robot
    min_overlap_cells: int = 400  # MSO frame estimation: cells both maps must know to place a robot
    min_wall_fit: float = 0.6  # MSO frame estimation: share of a robot's walls that must meet placed walls
    hypotheses_per_rotation: int = 3  # translations tried per candidate heading
    refine_hypotheses: int = 8  # best raw hypotheses refined by ICP and verified
    max_ambiguity: float = 0.45  # MSO frame estimation: share of walls a placement > 1 m away may match
    min_confidence: float = 0.0  # MSO frame estimation: P(within 0.1 m / 2°) a robot needs (0: only reported)
    placement: Literal["joint", "sequential"] = "sequential"  # one by one; joint: experimental (issue 20)
    correct_drift: bool = True  # one pose graph over all robots' paths where their maps meet
    refine_known: bool = False  # nudge known frames to fit the maps (within refine_max_m / refine_max_deg)
    refine_max_m: float = 0.5
    refine_max_deg: float = 5.0
    layers: LayerSettings = field(default_factory=LayerSettings)


@dataclass(frozen=True)
class MetricsSettings:
    tegm_fraction: float = 0.99
    rpe_delta_m: float = 1.0
    precision_tolerance_cells: int = 1


@dataclass(frozen=True)
class LimitsSettings:
    """Bounds on what one input may make msotool allocate (docs/reliability.md, Bounds)."""

    max_cells: int = 25_000_000  # cells of one map image or OccupancyGrid message (5000 x 5000)


@dataclass(frozen=True)
class RobotSettings:
    number: int | None = None  # DSCT number; default: order of sorted names
    topics: TopicOverrides = field(default_factory=TopicOverrides)  # overrides any guess of the reader
    initial_pose: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Settings:
    method: Literal["mso", "kipm", "uipm"] = "mso"
    seed: int = 0
    acquisition: AcquisitionSettings = field(default_factory=AcquisitionSettings)
    transmission: TransmissionSettings = field(default_factory=TransmissionSettings)
    merging: MergingSettings = field(default_factory=MergingSettings)
    metrics: MetricsSettings = field(default_factory=MetricsSettings)
    limits: LimitsSettings = field(default_factory=LimitsSettings)
    robots: dict[str, RobotSettings] = field(default_factory=dict)


# scalar type -> (accepts the YAML value, what was expected); bool is an int in Python but not here
_SCALARS: dict[type, tuple[Callable[[Any], bool], str]] = {
    bool: (lambda v: isinstance(v, bool), "true or false"),
    int: (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
    float: (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool), "a number"),
    str: (lambda v: isinstance(v, str), "a string"),
}


def _convert(tp: Any, value: Any, key: str) -> Any:
    """Check and convert one YAML value to the annotated type ``tp``."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise SettingsError(f"{key}: expected a mapping, got {value!r}")
        return _build(tp, value, key + ".")  # type: ignore[arg-type]
    if origin in (typing.Union, types.UnionType):
        return _convert_union(typing.get_args(tp), value, key)
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            raise SettingsError(f"{key}: {value!r} is not one of {', '.join(map(str, choices))}")
        return value
    if origin is dict:
        return _convert_dict(typing.get_args(tp)[1], value, key)
    if origin is tuple:
        return _convert_tuple(typing.get_args(tp), value, key)
    if tp in _SCALARS:
        accepts, expected = _SCALARS[tp]
        if not accepts(value):
            raise SettingsError(f"{key}: expected {expected}, got {value!r}")
        return float(value) if tp is float else value
    raise SettingsError(f"{key}: unsupported setting type {tp!r}")  # pragma: no cover


def _convert_dict(vtp: Any, value: Any, key: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise SettingsError(f"{key}: expected a mapping, got {value!r}")
    return {str(k): _convert(vtp, v, f"{key}.{k}") for k, v in value.items()}


def _convert_tuple(args: tuple[Any, ...], value: Any, key: str) -> tuple[Any, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != len(args):
        raise SettingsError(f"{key}: expected a list of {len(args)} values, got {value!r}")
    return tuple(_convert(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))


def _convert_union(args: tuple[Any, ...], value: Any, key: str) -> Any:
    """The first of a union's types that takes the value (None for an optional's None)."""
    if value is None and type(None) in args:
        return None
    errors = []
    for arg in args:
        if arg is type(None):
            continue
        try:
            return _convert(arg, value, key)
        except SettingsError as exc:
            errors.append(str(exc))
    scalars = [_SCALARS[a][1] for a in args if a in _SCALARS]
    words = [str(c) for a in args if typing.get_origin(a) is Literal for c in typing.get_args(a)]
    if scalars and words:
        raise SettingsError(f"{key}: expected {scalars[0]} or {', '.join(words)}, got {value!r}")
    raise SettingsError(errors[0] if errors else f"{key}: invalid value {value!r}")


def _build(cls: type, data: dict[str, Any], prefix: str = "") -> Any:
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for k in data:
        if k not in names:
            near = difflib.get_close_matches(str(k), names, n=1)
            hint = f" (did you mean {prefix}{near[0]}?)" if near else ""
            raise SettingsError(f"unknown setting {prefix}{k}{hint}")
    kwargs = {k: _convert(hints[k], v, prefix + k) for k, v in data.items()}
    return cls(**kwargs)


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def to_dict(settings: Any) -> Any:
    """The settings as plain JSON/YAML data (tuples become lists)."""
    if dataclasses.is_dataclass(settings) and not isinstance(settings, type):
        return {f.name: to_dict(getattr(settings, f.name)) for f in dataclasses.fields(settings)}
    if isinstance(settings, dict):
        return {k: to_dict(v) for k, v in settings.items()}
    if isinstance(settings, (list, tuple)):
        return [to_dict(v) for v in settings]
    return settings


# (low, high, low included, high included) of the settings whose range is narrower than "finite"
RANGES: dict[str, tuple[float, float, bool, bool]] = {
    "seed": (0, 2**32 - 1, True, True),
    "acquisition.resolution_m": (0.005, 10.0, True, True),  # 5 mm cells: 4e8 cells on a 100 m site
    "acquisition.window_m": (0.0, 1000.0, False, True),
    "acquisition.scanmatch.local_map_scans": (1, 10**4, True, True),
    "acquisition.scanmatch.max_unmatched_scans": (0, 10**4, True, True),
    "acquisition.scanmatch.refine_tolerance": (0.0, 1.0, True, True),
    "acquisition.mapping.occupied_above": (0.0, 1.0, False, False),
    "acquisition.mapping.free_below": (0.0, 1.0, False, False),
    "transmission.period_s": (0.01, 3600.0, True, True),
    "transmission.broadcast_period_s": (0.01, 3600.0, True, True),
    "transmission.heartbeat_timeout_s": (0.0, 3600.0, False, True),
    "transmission.latency_s": (0.0, 3600.0, True, True),
    "transmission.bandwidth_bps": (0.0, math.inf, False, False),
    "transmission.startup_s": (0.0, 3600.0, True, True),
    "merging.estimation_confidence": (0.0, 1e6, True, True),
    "merging.min_acceptance": (0.0, 1.0, True, True),
    "merging.min_overlap_cells": (0, 10**9, True, True),
    "merging.min_wall_fit": (0.0, 1.0, True, True),
    "merging.max_ambiguity": (0.0, 1.0, True, True),
    "merging.min_confidence": (0.0, 1.0, True, True),
    "merging.hypotheses_per_rotation": (1, 100, True, True),
    "merging.refine_hypotheses": (1, 100, True, True),
    "merging.layers.path_clearing_radius_m": (0.0, 10.0, True, True),
    "merging.layers.smoothing_kernel_cells": (1, 99, True, True),
    "merging.layers.smoothing_max_hole_m2": (0.0, 1e6, True, True),
    "metrics.tegm_fraction": (0.0, 1.0, False, True),
    "metrics.rpe_delta_m": (0.0, 1e6, False, True),
    "metrics.precision_tolerance_cells": (0, 100, True, True),
    "limits.max_cells": (1, 10**10, True, True),
}


def _range_text(lo: float, hi: float, lo_in: bool, hi_in: bool) -> str:
    return f"must be {'≥' if lo_in else '>'} {lo:g} and {'≤' if hi_in else '<'} {hi:g}"


def check_ranges(data: Any, key: str = "") -> None:
    """Every number finite, and within its range where RANGES gives one (SettingsError naming the key)."""
    if dataclasses.is_dataclass(data) and not isinstance(data, type):
        for f in dataclasses.fields(data):
            check_ranges(getattr(data, f.name), f"{key}.{f.name}" if key else f.name)
    elif isinstance(data, dict):
        for k, v in data.items():
            check_ranges(v, f"{key}.{k}")
    elif isinstance(data, tuple):
        for i, v in enumerate(data):
            check_ranges(v, f"{key}[{i}]")
    elif isinstance(data, (int, float)) and not isinstance(data, bool):
        _check_number(data, key)


def _check_number(value: float, key: str) -> None:
    if not math.isfinite(value):
        raise SettingsError(f"{key}: {value!r} is not a finite number")
    if key in RANGES:
        lo, hi, lo_in, hi_in = RANGES[key]
        if not ((lo <= value if lo_in else lo < value) and (value <= hi if hi_in else value < hi)):
            raise SettingsError(f"{key}: {value!r} is out of range ({_range_text(lo, hi, lo_in, hi_in)})")


def from_dict(data: dict[str, Any] | None) -> Settings:
    """Settings from a (partial) mapping; missing keys take their defaults; ranges checked."""
    settings: Settings = _build(Settings, data or {})
    check_ranges(settings)
    check_numbers(settings)
    return settings


def check_numbers(settings: Settings) -> None:
    """Two robots given one DSCT number would be in line to be master at once: a SettingsError."""
    owner: dict[int, str] = {}
    for name, robot in sorted(settings.robots.items()):
        if robot.number is None:
            continue
        if robot.number in owner:
            raise SettingsError(
                f"robots.{owner[robot.number]}.number and robots.{name}.number are both {robot.number}"
            )
        owner[robot.number] = name


def parse_override(text: str) -> dict[str, Any]:
    """``a.b.c=value`` (value in YAML syntax) as a nested mapping."""
    if "=" not in text:
        raise SettingsError(f"--set {text}: expected key.path=value")
    key, raw = text.split("=", 1)
    parts = [p for p in key.strip().split(".") if p]
    if not parts:
        raise SettingsError(f"--set {text}: empty key")
    try:
        value = yamlsafe.load_text(raw) if raw.strip() else None
    except yamlsafe.YamlError as exc:
        raise SettingsError(f"--set {text}: value is {exc}") from None
    out: dict[str, Any] = {parts[-1]: value}
    for p in reversed(parts[:-1]):
        out = {p: out}
    return out


def load_yaml(path: str) -> dict[str, Any]:
    """A settings file as a mapping (errors name the file)."""
    try:
        data = yamlsafe.load_file(path)
    except yamlsafe.YamlError as exc:
        raise SettingsError(f"settings: {exc}", path) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise SettingsError("settings must be a mapping at the top level", path)
    return data


def load(
    files: list[str] | tuple[str, ...] = (),
    overrides: list[str] | tuple[str, ...] = (),
    base: dict[str, Any] | None = None,
) -> Settings:
    """Defaults, then ``base``, then each file in order, then each ``--set`` override."""
    data: dict[str, Any] = dict(base or {})
    for f in files:
        data = _merge(data, _checked_yaml(f))
    for o in overrides:
        data = _merge(data, parse_override(o))
    return from_dict(data)


def for_run(
    paths: Sequence[str],
    layers: Sequence[dict[str, Any]] = (),
    files: Sequence[str] = (),
    overrides: Sequence[str] = (),
) -> Settings:
    """A run's settings from its PATHs and settings layers, each laid over the ones before: the defaults,
    each session folder's ``msotool.yaml``, ``layers`` (a sweep's settings, then its grid values),
    ``files`` (``-c``), then ``overrides`` (``--set key=value``). ``msotool run`` and ``msotool batch``
    both use it, so a session folder gets the same settings either way."""
    data: dict[str, Any] = {}
    for f in session_files(paths):
        data = _merge(data, _checked_yaml(f))
    for layer in layers:
        data = _merge(data, layer)
    return load(list(files), list(overrides), data)


def session_files(paths: Sequence[str]) -> list[str]:
    """The ``msotool.yaml`` of each PATH that is a session folder holding one, in PATH order."""
    return [str(Path(p) / SESSION_FILE) for p in paths if (Path(p) / SESSION_FILE).is_file()]


def _checked_yaml(path: str) -> dict[str, Any]:
    """A settings file, validated alone so that its errors name it."""
    data = load_yaml(path)
    try:
        from_dict(data)
    except SettingsError as exc:
        if exc.path is None:
            raise SettingsError(exc.message, path) from None
        raise
    return data


def settings_hash(settings: Settings) -> str:
    """A stable sha256 (hex) of the whole settings tree."""
    blob = json.dumps(to_dict(settings), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def _type_schema(tp: Any, key: str) -> dict[str, Any]:
    """The JSON Schema of one annotated settings type (``key`` picks its range from RANGES)."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _class_schema(tp, key + ".")  # type: ignore[arg-type]
    if origin in (typing.Union, types.UnionType):
        return {"anyOf": [_type_schema(a, key) for a in typing.get_args(tp)]}
    if origin is Literal:
        return {"enum": list(typing.get_args(tp))}
    if origin is dict:
        return {"type": "object", "additionalProperties": _type_schema(typing.get_args(tp)[1], key + ".*")}
    if origin is tuple:
        items = [_type_schema(a, key) for a in typing.get_args(tp)]
        return {"type": "array", "prefixItems": items, "minItems": len(items), "maxItems": len(items)}
    if tp is type(None):
        return {"type": "null"}
    out: dict[str, Any] = {
        bool: {"type": "boolean"},
        int: {"type": "integer"},
        float: {"type": "number"},
        str: {"type": "string"},
    }[tp]
    if key in RANGES:
        lo, hi, lo_in, hi_in = RANGES[key]
        out = {**out, ("minimum" if lo_in else "exclusiveMinimum"): lo}
        if math.isfinite(hi):
            out[("maximum" if hi_in else "exclusiveMaximum")] = hi
    return out


def _class_schema(cls: type, prefix: str = "") -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    props: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        sub = _type_schema(hints[f.name], prefix + f.name)
        if not dataclasses.is_dataclass(hints[f.name]):
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc,operator]
            sub = {**sub, "default": to_dict(default)}
        props[f.name] = sub
    schema: dict[str, Any] = {"type": "object", "properties": props, "additionalProperties": False}
    if cls.__doc__ and not cls.__doc__.startswith(cls.__name__ + "("):  # dataclass' generated doc: none
        schema["description"] = cls.__doc__.strip()
    return schema


def json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a settings file, for editors: types, choices, ranges, defaults."""
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "msotool settings",
        **_class_schema(Settings),
    }


def to_yaml(settings: Settings) -> str:
    """The whole settings tree as YAML, in declaration order (a file msotool reads back as the same)."""
    import yaml

    return yaml.safe_dump(to_dict(settings), sort_keys=False, default_flow_style=False, allow_unicode=True)
