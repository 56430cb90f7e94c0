"""merging stage: frames, evidence accumulation, MLIF (paper §3.4) and the KIPM/UIPM baselines."""

from .baselines import kipm, max_merge, uipm
from .evidence import EvidenceMap, map_growth
from .frames import frame_errors, resolve_frames
from .geometry import WorldBox, box_of, place_grid, union_box
from .mlif import apply_mlif

__all__ = [
    "EvidenceMap",
    "WorldBox",
    "apply_mlif",
    "box_of",
    "frame_errors",
    "kipm",
    "map_growth",
    "max_merge",
    "place_grid",
    "resolve_frames",
    "uipm",
    "union_box",
]
