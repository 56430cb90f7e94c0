"""``msotool merge``: saved nav2 maps (MAP.yaml) merged into one, as m-explore's ``from_map_server`` does.

There are no recordings, so there are no trajectories and no transmission: each map is one robot's, its
frame known (``--initial-poses``: msotool's ``initial_poses.yaml`` or m-explore's ``init_pose_*``
parameters) or estimated (``--estimate``), then merged by the method of ``settings.method``: ``mso`` lays
every map into the evidence counts and applies MLIF's layers that need no path (voting and smoothing;
connectivity and path clearing need trajectories), ``kipm`` and ``uipm`` as in ``msotool run``.

A tool, not a stage: it reads maps through :mod:`msotool.io` and calls the merging stage.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from ..config import Settings
from ..errors import UsageError
from ..io.atomic import write_text
from ..io.mapfile import load_map, save_map
from ..io.outdir import check_out, replace_dir
from ..io.sidecars import is_mexplore_params, load_initial_poses, load_mexplore_params
from ..merging import EvidenceMap, apply_mlif, kipm, resolve_frames, uipm
from ..model import Frame, Grid, LayerChange, Pose2D


@dataclass(frozen=True)
class Merged:
    """What ``merge`` made: the merged map, each map's frame and what each MLIF layer changed."""

    grid: Grid
    frames: dict[str, Frame]
    layers: tuple[LayerChange, ...]
    world_frame: str


def named_maps(args: Sequence[str]) -> dict[str, str]:
    """``[NAME=]MAP.yaml`` arguments as {robot: path}: a bare path is named by its file's stem, or, when
    stems repeat (``robots/tb3_0/map.yaml``, ``robots/tb3_1/map.yaml``), by its folder's name."""
    pairs: list[tuple[str | None, str]] = []
    for a in args:
        name, sep, path = a.partition("=")
        pairs.append((name, path) if sep and name and not Path(a).exists() else (None, a))
    stems = [Path(p).stem for n, p in pairs if n is None]
    by_folder = len(set(stems)) < len(stems)
    out: dict[str, str] = {}
    for given, path in pairs:
        name = given or (Path(path).resolve().parent.name if by_folder else Path(path).stem)
        if name in out:
            raise UsageError(f"two maps named {name!r}: name them as NAME=MAP.yaml", path)
        out[name] = path
    return out


def load_poses(path: str) -> tuple[dict[str, Pose2D], bool, str]:
    """Initial poses from either format: (poses, whether they are to be used, the world frame's name)."""
    if is_mexplore_params(path):
        poses, known, world = load_mexplore_params(path)
        return poses, known, world or "world"
    return load_initial_poses(path), True, "map"


def merge_grids(grids: Mapping[str, Grid], known: Mapping[str, Pose2D], settings: Settings) -> Merged:
    """Merge maps whose frames are ``known`` (or, with ``settings.merging.frames``, estimated)."""
    if settings.method == "uipm":
        grid, frames = uipm(grids, settings.merging, known=known, seed=settings.seed)
        return Merged(grid, frames, (), "map")
    frames = resolve_frames(grids, known, settings.merging)
    placed = {n: f.pose for n, f in frames.items() if f.placed}
    if settings.method == "kipm":
        return Merged(kipm(grids, frames), frames, (), "map")
    evidence = EvidenceMap(min(g.resolution for g in grids.values()), placed)
    for name in sorted(placed):
        evidence.merge_grid(name, grids[name])
    layers = replace(settings.merging.layers, connectivity=False, path_clearing=False)  # no paths
    grid, changes = apply_mlif(evidence, {}, layers)
    return Merged(grid, frames, changes, "map")


def merge_files(
    maps: Sequence[str], out: str | Path, settings: Settings, poses_file: str | None, force: bool
) -> Merged:
    """``msotool merge``: read the maps (and poses), merge them, write OUT (map, frames.yaml, merge.json)."""
    from ..pipeline import frames_yaml

    paths = named_maps(maps)
    out = check_out(out, [*paths.values(), *([poses_file] if poses_file else [])], force=force)
    grids = {n: load_map(p, settings.limits.max_cells) for n, p in paths.items()}
    known: dict[str, Pose2D] = {}
    world = "map"
    if poses_file:
        poses, use, world = load_poses(poses_file)
        missing = sorted(set(grids) - set(poses))
        if use and missing:
            given = ", ".join(sorted(poses))
            raise UsageError(f"no initial pose for {', '.join(missing)} (poses for {given})", poses_file)
        known = {n: poses[n] for n in grids if use}
    frames_mode: Literal["known", "estimated"] = "known" if known else "estimated"
    settings = replace(settings, merging=replace(settings.merging, frames=frames_mode))
    merged = replace(merge_grids(grids, known, settings), world_frame=world)

    def build(tmp: Path) -> None:
        save_map(merged.grid, tmp / "map.yaml")
        write_text(tmp / "frames.yaml", frames_yaml(merged.frames))
        summary = {
            "method": settings.method,
            "world_frame": merged.world_frame,
            "maps": {n: paths[n] for n in sorted(paths)},
            "frames": {
                n: {
                    "source": f.source,
                    "pose": list(f.pose),
                    "confidence": f.confidence,
                    **({"reason": f.reason} if f.reason else {}),
                }
                for n, f in sorted(merged.frames.items())
            },
            "layers": {c.name: c.cells_changed for c in merged.layers},
            "known_cells": merged.grid.known_cells,
        }
        write_text(tmp / "merge.json", json.dumps(summary, indent=2) + "\n")

    replace_dir(out, build)
    return merged
