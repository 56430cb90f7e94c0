"""The compiled inner loops of laser odometry (numba, in ``_compiled``), loaded where they are first used.

numba and the compiled code cost a process about 100 MB and half a second to load. The main process of a
run whose acquisition workers do all the matching never calls a kernel, so it never loads them: this
module only names them, and the first use of one imports ``_compiled``. The workers' fork server imports
``_compiled`` ahead (``pipeline.py``), so every worker inherits the loaded code.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ._compiled import (
        beam_normals,
        field_score,
        grid_index,
        icp_iterations,
        nearest,
        point_to_line,
        residual_moments,
        search_bounds,
        search_refine,
    )

__all__ = [
    "beam_normals",
    "field_score",
    "grid_index",
    "icp_iterations",
    "nearest",
    "point_to_line",
    "residual_moments",
    "search_bounds",
    "search_refine",
]

COMPILED = f"{__package__}._compiled"  # the module the kernels live in, for a process to load ahead


def __getattr__(name: str) -> Any:
    """A kernel of ``_compiled`` (imported now, on the first use of any); kept here for the next use."""
    if name.startswith("__"):  # introspection (copy, pickle, pytest) must not load numba
        raise AttributeError(name)
    value = getattr(importlib.import_module(COMPILED), name)
    globals()[name] = value
    return value
