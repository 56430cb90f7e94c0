"""Windowing: the robot's grid cropped around its fused pose at a transmission tick, and message sizes."""

from __future__ import annotations

from ..model import Grid, Pose2D, Window

# nav_msgs/OccupancyGrid as CDR with frame_id "map": encapsulation 4, header 16, MapMetaData 80
# (load time 8, resolution 4, width 4, height 4, padding 4, origin pose 56), data length 4
OCCUPANCY_GRID_OVERHEAD_BYTES = 104


def occupancy_grid_nbytes(grid: Grid) -> int:
    """Size of ``grid`` serialised as a nav_msgs/OccupancyGrid message."""
    return OCCUPANCY_GRID_OVERHEAD_BYTES + int(grid.cells.size)


def make_window(robot: str, t_s: float, window: Grid, pose: Pose2D, full_cells: int) -> Window:
    """A Window with its own size and the size the whole map (``full_cells`` cells) would have had."""
    return Window(
        robot=robot,
        t_s=float(t_s),
        grid=window,
        pose=(float(pose[0]), float(pose[1]), float(pose[2])),
        nbytes=occupancy_grid_nbytes(window),
        full_map_nbytes=OCCUPANCY_GRID_OVERHEAD_BYTES + int(full_cells),
    )
