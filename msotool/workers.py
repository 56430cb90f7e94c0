"""The acquisition workers' processes: how many, and their fork server, startable before the pipeline is
imported (this module imports nothing of msotool's), so that the server's imports overlap the main
process's own (the pipeline, ~2 s) as well as reading the recordings."""

from __future__ import annotations

import multiprocessing
import multiprocessing.context
import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

    from .acquisition import Acquired
    from .config import AcquisitionSettings
    from .model import RobotLog

# what every worker needs loaded: the acquisition stage, its compiled kernels (acquisition.kernels names
# them) and loop closure's GTSAM (imported where a graph is built); a worker forked from the server
# inherits them all
PRELOAD = ["msotool.acquisition", "msotool.acquisition._compiled", "gtsam"]


def usable_cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


OVERSUBSCRIBE = 2  # robots per core up to which every robot gets a process of its own


def default_workers(robots: int, cores: int | None = None) -> int:
    """Acquisition processes by default: one per robot up to ``OVERSUBSCRIBE`` robots per core this
    process may use, else one per core. Whole robots are the unit of work, so three robots of one size on
    two cores, one per core, leave a core idle for a robot's length; a process each, the cores are shared
    among them and all end together (office3: the acquisition lap 4.48 -> 4.24 s). Beyond two per core
    the tail is a small share of the run and each process would only add its memory; on one core there
    is nothing to share."""
    cores = usable_cores() if cores is None else cores
    return max(1, robots if cores > 1 and robots <= OVERSUBSCRIBE * cores else cores)


def one_thread() -> None:
    """Worker start: one OpenCV thread each, so that N workers use N cores, not N × cores."""
    import cv2

    cv2.setNumThreads(1)


def acquire_robot(log: RobotLog, settings: AcquisitionSettings, ticks: np.ndarray, t0_s: float) -> Acquired:
    """:func:`msotool.acquisition.acquire`, imported on the call: the main process of a run with workers
    never needs the acquisition code before their results come back (a worker has it preloaded)."""
    from .acquisition import acquire

    return acquire(log, settings, ticks, t0_s)


def workers_context() -> multiprocessing.context.BaseContext:
    ctx = multiprocessing.get_context("forkserver")
    # the workers' code, the compiled kernels included (this process loads them only if it acquires too)
    ctx.set_forkserver_preload(PRELOAD)
    return ctx


def start_workers(workers: int | None = None) -> None:
    """Start the acquisition workers' fork server now, so that it imports acquisition and the kernels
    (~3 s) on another core while this process imports the pipeline and reads the recordings; nothing
    with one worker or one core."""
    if (workers is None or workers > 1) and default_workers(2) > 1:
        from multiprocessing import forkserver

        workers_context()
        forkserver.ensure_running()
