"""io stage: reading recordings and sidecars, writing maps and exports (the only stage touching files).

Public API: :func:`open_session`, :func:`inspect_paths` (recordings), and the sidecar loaders/savers.
"""

from .recordings import inspect_paths, open_session
from .sidecars import load_dropouts, load_initial_poses, save_dropouts, save_initial_poses

__all__ = [
    "inspect_paths",
    "load_dropouts",
    "load_initial_poses",
    "open_session",
    "save_dropouts",
    "save_initial_poses",
]
