"""evo (the trajectory evaluation tool msotool's TUM files are for), through its Python API."""

from __future__ import annotations

from pathlib import Path


def evo_ape_rmse(ref: Path, est: Path) -> float:
    """evo's APE (translation, no alignment) of two TUM files, as ``evo_ape tum REF EST`` prints it."""
    from evo.core import metrics, sync
    from evo.tools import file_interface

    a = file_interface.read_tum_trajectory_file(str(ref))
    b = file_interface.read_tum_trajectory_file(str(est))
    a, b = sync.associate_trajectories(a, b, max_diff=0.01)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((a, b))
    return float(ape.get_statistic(metrics.StatisticsType.rmse))
