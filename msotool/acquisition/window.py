"""Windowing: the robot's grid cropped around its fused pose at a transmission tick, and message sizes."""

from __future__ import annotations

import math

import numpy as np

from ..model import Grid, PackedGrid, Pose2D, Scans, Window

# nav_msgs/OccupancyGrid as CDR with frame_id "map": encapsulation 4, header 16, MapMetaData 80
# (load time 8, resolution 4, width 4, height 4, padding 4, origin pose 56), data length 4
OCCUPANCY_GRID_OVERHEAD_BYTES = 104

USEFUL_RANGE_PERCENTILE = 95.0  # the useful range: this percentile of the valid returns' ranges
FALLBACK_WINDOW_M = 6.0  # ``auto`` without a valid return to measure (a recorded /map only)
# ``auto`` windows are at most this many cells a side: 262 kB as an OccupancyGrid message, 2.1 Mbit/s per
# robot at one window a second, so that a team of five shares one 802.11n link; 25.6 m at 0.05 m cells
MAX_AUTO_WINDOW_CELLS = 512
_SAMPLED_SCANS = 1000  # the range percentile from at most about this many scans (evenly spaced)


def occupancy_grid_nbytes(grid: Grid) -> int:
    """Size of ``grid`` serialised as a nav_msgs/OccupancyGrid message."""
    return OCCUPANCY_GRID_OVERHEAD_BYTES + int(grid.cells.size)


def window_side_m(setting: float | str, scans: Scans | None, resolution_m: float) -> float:
    """The side of a robot's windows: the setting's number, or (``auto``) twice its lidar's useful range.

    The useful range is the 95th percentile of the ranges of its valid returns (in [range_min,
    range_max], what mapping draws), so that a window around the robot holds what one scan added to its
    map but the rare far return. The side is rounded to whole metres (a few more scans do not change
    every message's size) and capped at ``MAX_AUTO_WINDOW_CELLS`` cells: an 80 m SICK would otherwise
    send 160 m windows.
    """
    if not isinstance(setting, str):
        return float(setting)
    side = FALLBACK_WINDOW_M
    if scans is not None and len(scans):
        rows = scans.ranges[:: max(1, len(scans) // _SAMPLED_SCANS)]
        valid = rows[(rows >= scans.range_min) & (rows <= scans.range_max)]  # False for NaN and ±inf
        if valid.size:
            useful = float(np.percentile(valid, USEFUL_RANGE_PERCENTILE))
            side = float(max(1, math.floor(2.0 * useful + 0.5)))
    return min(side, MAX_AUTO_WINDOW_CELLS * resolution_m)


def make_window(robot: str, t_s: float, window: Grid, pose: Pose2D, full_cells: int) -> Window:
    """A Window with its own size and the size the whole map (``full_cells`` cells) would have had; its
    grid kept packed (a robot-hour of windows at 1 Hz is 53 MB unpacked, most of it unknown cells)."""
    return Window(
        robot=robot,
        t_s=float(t_s),
        grid=PackedGrid(PackedGrid.pack(window.cells), window.cells.shape, window.resolution, window.origin),
        pose=(float(pose[0]), float(pose[1]), float(pose[2])),
        nbytes=occupancy_grid_nbytes(window),
        full_map_nbytes=OCCUPANCY_GRID_OVERHEAD_BYTES + int(full_cells),
    )
