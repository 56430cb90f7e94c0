"""Command-line entry points: argument parsing, progress and exit codes; no algorithms here."""

from __future__ import annotations

import atexit
import contextlib
import functools
import gc
import json
import sys
import time
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import click

from . import __version__
from .errors import InputError, MsoError, UsageError

F = TypeVar("F", bound=Callable[..., Any])

# At exit the interpreter tears its modules down, collecting garbage as it goes: over a run's heap
# (numba, matplotlib, the typestore) that took 0.4-2 s after the last output was written. Frozen, the
# objects are left to their reference counts (atexit handlers still run, files are already closed).
atexit.register(gc.freeze)


def _fail(message: str, code: int) -> None:
    click.echo(f"error: {message}", err=True)
    sys.exit(code)


def handle_errors(func: F) -> F:
    """Turn msotool's exceptions into one ``error:`` line and the contract's exit code."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        debug = bool(click.get_current_context().find_root().obj.get("debug"))
        try:
            return func(*args, **kwargs)
        except MsoError as exc:
            if debug:
                traceback.print_exc()
            _fail(str(exc), exc.exit_code)
        except KeyboardInterrupt:
            _fail("interrupted", 130)
        except Exception as exc:  # a bug: say so, and how to see the traceback
            if debug:
                traceback.print_exc()
            hint = "a bug; rerun with --debug for the traceback"
            _fail(f"internal error: {type(exc).__name__}: {exc} ({hint})", 1)

    return wrapper  # type: ignore[return-value]


class OneLineGroup(click.Group):
    """click's usage errors as one ``error:`` line with exit 2, like msotool's own (no usage block)."""

    def main(self, *args: Any, **kwargs: Any) -> Any:
        kwargs["standalone_mode"] = False
        try:
            rv = super().main(*args, **kwargs)
        except click.exceptions.NoArgsIsHelpError as exc:  # bare `msotool`: the help, as click shows it
            click.echo(exc.format_message(), err=True)
            sys.exit(2)
        except click.UsageError as exc:
            where = exc.ctx.command_path if exc.ctx is not None else "msotool"
            message = " ".join(exc.format_message().split())
            _fail(f"{message} (see {where} --help)", 2)
        except click.ClickException as exc:
            _fail(" ".join(exc.format_message().split()), exc.exit_code)
        except click.Abort:
            _fail("interrupted", 130)
        sys.exit(rv if isinstance(rv, int) else 0)


@click.group(cls=OneLineGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="msotool")
@click.option("-v", "--verbose", count=True, help="More output.")
@click.option("-q", "--quiet", is_flag=True, help="Only errors.")
@click.option("--debug", is_flag=True, help="Show tracebacks.")
@click.pass_context
def main(ctx: click.Context, verbose: int, quiet: bool, debug: bool) -> None:
    """msotool: multi-robot maps from field recordings by the multi-stage optimization method."""
    ctx.obj = {"verbose": verbose, "quiet": quiet, "debug": debug}


def _progress_enabled(ctx: click.Context) -> bool:
    return not ctx.find_root().obj.get("quiet")


def _print_json(data: Any) -> None:
    click.echo(json.dumps(data, indent=2, sort_keys=False))


@main.command()
@click.argument("paths", nargs=-1, required=True)
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@click.pass_context
@handle_errors
def inspect(ctx: click.Context, paths: tuple[str, ...], as_json: bool) -> None:
    """Say what is in recordings: robots, topics, counts, rates, gaps, warnings."""
    from .io.recordings import inspect_paths, resolve_paths

    resolve_paths(list(paths))  # a missing PATH is known before any progress
    with _stage_status(ctx, "reading recordings"):
        report = inspect_paths(list(paths))
    if as_json:
        _print_json(report)
    else:
        from .report.console import print_inspect

        print_inspect(report)


@main.command()
@click.argument("map_yaml", type=click.Path())
@click.option("--reference", "reference", required=True, type=click.Path(), help="Reference map YAML.")
@click.option("--align", is_flag=True, help="Estimate the built map's pose in the reference first.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Override one setting.")
@click.pass_context
@handle_errors
def evaluate(
    ctx: click.Context, map_yaml: str, reference: str, align: bool, as_json: bool, overrides: tuple[str, ...]
) -> None:
    """Score any nav2 map (MAP.yaml) against a reference map: StS, SSIM, coverage, wall precision/recall."""
    from . import config
    from .io.mapfile import load_map
    from .metrics import evaluate_maps

    max_cells = config.for_run([], overrides=list(overrides)).limits.max_cells  # e.g. limits.max_cells=N
    _require_files(map_yaml, reference)
    built_warnings: list[str] = []
    ref_warnings: list[str] = []
    with _stage_status(ctx, "reading maps") as status:
        built = load_map(map_yaml, max_cells, warnings=built_warnings)
        ref = load_map(reference, max_cells, warnings=ref_warnings)
        status("aligning and scoring" if align else "scoring")
        result = evaluate_maps(built, ref, align=align)
    warnings = [f"{map_yaml}: {w}" for w in built_warnings] + [f"{reference}: {w}" for w in ref_warnings]
    result = {"map": map_yaml, "reference_map": reference, **result, "warnings": warnings}
    for w in warnings:
        click.echo(f"warning: {w}", err=True)
    if as_json:
        _print_json(result)
        return
    al = result["alignment"]
    if isinstance(al, dict):
        if al.get("found"):
            x, y, th = al["correction"]
            click.echo(
                f"alignment: moved by x {x:.3f} m, y {y:.3f} m, yaw {th:.4f} rad (StS there {al['sts']:.3f})"
            )
        else:
            click.echo(f"alignment: not found ({al.get('reason')}); scored as placed by the origins")
    metrics: dict[str, float | None] = result["metrics"]  # type: ignore[assignment]
    for key, value in metrics.items():
        click.echo(f"{key:20s} {'null' if value is None else f'{value:.4f}'}")


@main.command()
@click.argument("scenario")
@click.option(
    "-o", "--out", "--output", "out_dir", required=True, type=click.Path(file_okay=False), help="Folder."
)
@click.option("--robots", type=int, default=None, help="Number of robots (default: the scenario's).")
@click.option("--seed", type=int, default=None, help="Random seed (default: the scenario's).")
@click.option("--format", "fmt", type=click.Choice(["mcap", "rosbag2", "rosbag1"]), default="mcap")
@click.option("--duration", "duration_s", type=float, default=None, help="Seconds (default: the scenario's).")
@click.option("--lidar", type=click.Choice(["lds01", "sick", "hokuyo"]), help="Lidar model.")
@click.option(
    "--scan-rate", "scan_rate_hz", type=float, help="Scans per second, 1 to 40 (default: the model's)."
)
@click.option("--log-every-m", type=float, help="Log a scan and its odometry only after this much travel.")
@click.option(
    "--odometry-faults/--no-odometry-faults", "faults", default=None, help="Wheel stalls, yaw glitches."
)
@click.option(
    "--sweep/--no-sweep",
    default=False,
    help="Beams taken one after another as the lidar's head turns, the robot moving (default: at once).",
)
@click.option("--force", is_flag=True, help="Write into an existing, non-empty folder.")
@click.pass_context
@handle_errors
def simulate(
    ctx: click.Context,
    scenario: str,
    out_dir: str,
    robots: int | None,
    seed: int | None,
    fmt: str,
    duration_s: float | None,
    lidar: str | None,
    scan_rate_hz: float | None,
    log_every_m: float | None,
    faults: bool | None,
    sweep: bool,
    force: bool,
) -> None:
    """Simulate a multi-robot session (office3, office5, building7, office, building, rooms, campus)."""

    from .sim.recorder import check_out_dir, write_session
    from .sim.scenario import check_options
    from .sim.scenario import simulate as run_simulation

    quiet = bool(ctx.find_root().obj.get("quiet"))
    t = time.monotonic()
    # every option and OUT checked before the progress starts: a wrong one is the only line printed
    check_options(
        scenario, robots, duration_s, lidar=lidar, scan_rate_hz=scan_rate_hz, log_every_m=log_every_m
    )
    check_out_dir(Path(out_dir), force)
    with _stage_status(ctx, f"simulating {scenario}") as status:
        sess = run_simulation(
            scenario,
            robots=robots,
            seed=seed,
            duration_s=duration_s,
            lidar=lidar,
            scan_rate_hz=scan_rate_hz,
            log_every_m=log_every_m,
            faults=faults,
            sweep=sweep,
        )
        status(f"writing {fmt}")
        paths = write_session(sess, out_dir, fmt=fmt, force=force)
    if not quiet:
        click.echo(
            f"{scenario}: {len(paths)} robots, {sess.duration_s:g} s, seed {sess.seed}, {sess.lidar.name} at "
            f"{sess.lidar.rate_hz:g} Hz, {fmt} -> {out_dir} "
            f"({time.monotonic() - t:.1f} s)",
            err=True,
        )


@main.command()
@click.argument("paths", nargs=-1, required=True)
@click.option("-o", "--out", "out", required=True, type=click.Path(path_type=Path), help="Output folder.")
@click.option("-c", "--config", "config_file", type=click.Path(), help="Settings YAML.")
@click.option("--method", type=click.Choice(["mso", "kipm", "uipm"]), help="Merge method (default: mso).")
@click.option("--initial-poses", type=click.Path(), help="initial_poses.yaml (overrides the session's).")
@click.option("--dropouts", type=click.Path(), help="dropouts.yaml (overrides the session's).")
@click.option("--reference", type=click.Path(), help="Reference map YAML for StS, SSIM, coverage.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Override one setting.")
@click.option("--seed", type=int, help="Random seed.")
@click.option("--force", is_flag=True, help="Replace an existing output folder.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    help="Acquisition processes (default: one per robot up to two per core, else one per core).",
)
@click.option("--no-report", is_flag=True, help="Skip the figures and report.html (report.json is written).")
@click.pass_context
@handle_errors
def run(
    ctx: click.Context,
    paths: tuple[str, ...],
    out: Path,
    config_file: str | None,
    method: str | None,
    initial_poses: str | None,
    dropouts: str | None,
    reference: str | None,
    overrides: tuple[str, ...],
    seed: int | None,
    force: bool,
    as_json: bool,
    workers: int | None,
    no_report: bool,
) -> None:
    """Build the global map of a session's recordings and write maps, trajectories and reports to OUT."""
    from dataclasses import replace

    from . import config, timing
    from .io.mapfile import load_map
    from .io.outdir import check_out
    from .io.recordings import open_session, resolve_paths
    from .io.sidecars import load_dropouts, load_initial_poses
    from .report import FiguresApart, report_dict
    from .workers import start_workers

    clock = timing.Stopwatch(timing.STARTED)  # laps from msotool's import on: they add up to the wall time
    clock.lap("import")
    check_out(out, paths, force=force)  # before any work: a refused OUT costs nothing
    flags = [f"method={method}"] * bool(method) + [f"seed={seed}"] * (seed is not None)
    settings = config.for_run(
        paths, files=[config_file] if config_file else [], overrides=[*overrides, *flags]
    )
    # the files named by options, and whether every PATH exists, before any progress: their errors are
    # known up front and must not wait for the recordings to be read
    resolve_paths(list(paths))
    given: dict[str, Any] = {}
    if dropouts:
        given["network"] = load_dropouts(dropouts)
    if reference:
        said: list[str] = []
        given["reference"] = load_map(reference, settings.limits.max_cells, said)
        given["reference_warnings"] = tuple(f"reference: {Path(reference).name}: {w}" for w in said)
    poses = load_initial_poses(initial_poses) if initial_poses else None
    # the workers' fork server now, once the command is known to go ahead: its imports (acquisition, the
    # kernels, ~3 s) overlap this process's import of the pipeline (~2 s) and reading
    start_workers(workers)
    from . import pipeline

    clock.lap("import")  # the pipeline's import too (the checks above take milliseconds)
    with _stage_status(ctx, "reading recordings") as status:
        session = replace(open_session(list(paths), settings), **given)
        clock.lap("read")
        result = pipeline.run(
            session,
            settings,
            poses,
            progress=status,
            workers=workers,
            clock=clock,
            release_recordings=True,
            # the figures' process started (and matplotlib imported) on the core acquisition leaves idle
            on_idle_core=None if no_report else FiguresApart.start,
        )
        status("writing outputs")
        # figures drawn in a process of their own while this one writes session.mcap and the maps
        result = pipeline.write_run(result, out, force=force, figures=not no_report, clock=clock, apart=True)
    report = report_dict(result)
    if as_json:
        _print_json(report)
    elif not ctx.find_root().obj.get("quiet"):
        _print_run_summary(report, out, ctx.find_root().obj.get("verbose", 0))


@main.command()
@click.argument("sweep", type=click.Path())
@click.option("-o", "--out", "out", required=True, type=click.Path(path_type=Path), help="Output folder.")
@click.option("--workers", type=int, default=2, show_default=True, help="LocalCluster worker processes.")
@click.option("--scheduler", metavar="ADDRESS", help="An existing Dask scheduler, e.g. tcp://host:8786.")
@click.option("--resume/--no-resume", default=True, show_default=True, help="Skip runs already complete.")
@click.option("--no-report", is_flag=True, help="Skip each run's figures and report.html (numbers only).")
@click.pass_context
@handle_errors
def batch(
    ctx: click.Context,
    sweep: str,
    out: Path,
    workers: int,
    scheduler: str | None,
    resume: bool,
    no_report: bool,
) -> None:
    """Sweep settings over many recordings (SWEEP.yaml) on a Dask cluster; compare them in summary.*."""
    from .batch import expand, load_sweep, run_sweep

    if workers < 1:
        raise UsageError("--workers must be at least 1")
    sw = load_sweep(sweep)  # the sweep's and its runs' settings errors before the progress bar
    expand(sw.recordings, sw.settings, sw.grids)
    with _batch_progress(ctx) as progress:
        rows = run_sweep(
            sweep,
            out,
            workers=workers,
            scheduler=scheduler,
            resume=resume,
            report=not no_report,
            progress=progress,
        )
    failed = [r for r in rows if r["status"] != "ok"]
    if not ctx.find_root().obj.get("quiet"):
        click.echo(
            f"{len(rows)} runs, {len(failed)} failed: {out}/summary.html, {out}/summary.md, {out}/results.csv"
        )
    if failed:
        bug = any(str(r.get("error", "")).startswith("internal error") for r in failed)
        _fail(
            f"{out / 'results.csv'}: {len(failed)} of {len(rows)} runs failed (errors in summary.md)",
            1 if bug else 3,
        )


def _run_label(row: dict[str, Any]) -> str:
    name = str(row.get("recording", "")).rstrip("/").split("/")[-1]
    return f"{name} {row.get('key', '')}"


@contextlib.contextmanager
def _batch_progress(ctx: click.Context) -> Iterator[Callable[[dict[str, int], dict[str, Any] | None], None]]:
    """A sweep's progress on stderr: a bar on a terminal, else one timestamped line per finished run."""
    if ctx.find_root().obj.get("quiet"):
        yield lambda _c, _r: None
        return
    if not sys.stderr.isatty():

        def line(counts: dict[str, int], row: dict[str, Any] | None) -> None:
            finished = counts["done"] + counts["failed"] + counts["skipped"]
            what = "start" if row is None else f"{_run_label(row)} {row['status']}"
            stamp = time.strftime("%H:%M:%S")
            click.echo(
                f"{stamp} batch {finished}/{counts['total']}: done {counts['done']}, "
                f"failed {counts['failed']}, skipped {counts['skipped']} ({what})",
                err=True,
            )

        yield line
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=Console(stderr=True)) as bar:
        task = bar.add_task("runs", total=None)

        def update(counts: dict[str, int], row: dict[str, Any] | None) -> None:
            finished = counts["done"] + counts["failed"] + counts["skipped"]
            text = f"done {counts['done']} · failed {counts['failed']} · skipped {counts['skipped']}"
            bar.update(task, total=counts["total"], completed=finished, description=text)

        yield update


@main.command("settings")
@click.argument("paths", nargs=-1)
@click.option("-c", "--config", "config_file", type=click.Path(), help="Settings YAML.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Override one setting.")
@click.option("--schema", is_flag=True, help="Print the JSON Schema of a settings file instead.")
@click.pass_context
@handle_errors
def settings_cmd(
    ctx: click.Context,
    paths: tuple[str, ...],
    config_file: str | None,
    overrides: tuple[str, ...],
    schema: bool,
) -> None:
    """Print the settings `msotool run PATH... -c F --set ...` would use (YAML), checked; or --schema."""
    from . import config

    if schema:
        _print_json(config.json_schema())
        return
    resolved = config.for_run(paths, files=[config_file] if config_file else [], overrides=overrides)
    click.echo(f"# settings_hash: {config.settings_hash(resolved)}")
    click.echo(config.to_yaml(resolved), nl=False)


@main.command()
@click.argument("maps", nargs=-1, required=True, metavar="[NAME=]MAP.yaml...")
@click.option("-o", "--out", "out", required=True, type=click.Path(path_type=Path), help="Output folder.")
@click.option(
    "--initial-poses", type=click.Path(), help="initial_poses.yaml, or m-explore's init_pose_* parameters."
)
@click.option("--estimate", is_flag=True, help="Estimate the maps' frames (the default without poses).")
@click.option("--method", type=click.Choice(["mso", "kipm", "uipm"]), help="Merge method (default: mso).")
@click.option("-c", "--config", "config_file", type=click.Path(), help="Settings YAML.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Override one setting.")
@click.option("--force", is_flag=True, help="Replace an existing output folder.")
@click.pass_context
@handle_errors
def merge(
    ctx: click.Context,
    maps: tuple[str, ...],
    out: Path,
    initial_poses: str | None,
    estimate: bool,
    method: str | None,
    config_file: str | None,
    overrides: tuple[str, ...],
    force: bool,
) -> None:
    """Merge saved nav2 maps (as m-explore's from_map_server): known frames or estimated ones."""
    from . import config
    from .tools.merge import merge_files, named_maps

    if initial_poses and estimate:
        raise UsageError("--initial-poses and --estimate exclude each other")
    if method == "kipm" and not initial_poses:
        raise UsageError("--method kipm needs --initial-poses")
    flags = [f"method={method}"] * bool(method)
    settings = config.for_run([], files=[config_file] if config_file else [], overrides=[*overrides, *flags])
    _require_files(*named_maps(list(maps)).values(), *([initial_poses] if initial_poses else []))
    with _stage_status(ctx, "merging maps"):
        merged = merge_files(list(maps), out, settings, initial_poses, force)
    if not ctx.find_root().obj.get("quiet"):
        placed = sum(f.placed for f in merged.frames.values())
        click.echo(
            f"wrote {out}/ ({settings.method}): {placed} of {plural(len(merged.frames), 'map')} placed, "
            f"{merged.grid.known_cells} known cells"
        )


@main.group()
def convert() -> None:
    """Convert other log formats into ROS 2 MCAP recordings."""


def _noise(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        scale, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"--odom-noise: expected SCALE,YAW_DEG_PER_S, got {text!r}") from None
    return scale, yaw


@convert.command("carmen")
@click.argument("log", type=click.Path())
@click.option("-o", "--out", "out", required=True, type=click.Path(dir_okay=False), help="OUT.mcap")
@click.option("--robot", default="r0", show_default=True, help="Robot name (topic namespace).")
@click.option(
    "--truth", type=click.Path(), help="A corrected log of the same run: its poses as ground truth."
)
@click.option(
    "--poses-as",
    type=click.Choice(["odom", "ground_truth"]),
    default="odom",
    show_default=True,
    help="What the laser lines' pose fields are (ground_truth for SLAM-corrected logs).",
)
@click.option("--odom-noise", metavar="SCALE,YAW_DEG_PER_S", help="Make drifting odometry from the poses.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of --odom-noise.")
@click.option("--max-range", type=float, help="Readings at or above are no-returns (default: detected).")
@click.option(
    "--rate", "rate_hz", type=float, default=1.0, show_default=True, help="Scan rate (Hz) for broken stamps."
)
@click.option("--force", is_flag=True, help="Replace an existing OUT.mcap.")
@click.pass_context
@handle_errors
def convert_carmen(
    ctx: click.Context,
    log: str,
    out: str,
    robot: str,
    truth: str | None,
    poses_as: str,
    odom_noise: str | None,
    seed: int,
    max_range: float | None,
    rate_hz: float,
    force: bool,
) -> None:
    """A CARMEN log (.log, .clf, .gz) as one robot's ROS 2 MCAP recording."""
    from .io.carmen import ConvertOptions, convert_file

    if Path(out).exists() and not force:
        raise UsageError("output exists (use --force to replace it)", out)
    if rate_hz <= 0 or (max_range is not None and max_range <= 0):
        raise UsageError("--rate and --max-range must be positive")
    opts = ConvertOptions(robot, poses_as, max_range, _noise(odom_noise), seed, rate_hz)
    rec, warnings = convert_file(log, out, opts, truth)
    for w in warnings:
        click.echo(f"warning: {w}", err=True)
    if not ctx.find_root().obj.get("quiet"):
        n_odom = len(rec.odom) if rec.odom is not None else 0
        n_gt = len(rec.ground_truth) if rec.ground_truth is not None else 0
        n_scan = sum(len(la.scans) for la in rec.lasers)
        click.echo(f"{out}: {n_scan} scans, {n_odom} odometry, {n_gt} ground-truth poses", err=True)


@main.command()
@click.argument("recording", type=click.Path())
@click.option("-o", "--out", "out", required=True, type=click.Path(file_okay=False), help="Session folder.")
@click.option("--robots", type=int, default=3, show_default=True, help="Number of stretches (robots).")
@click.option(
    "--overlap", type=float, default=0.3, show_default=True, help="Share of a stretch overlapping the next."
)
@click.option("--segments", metavar="A:B,C:D,...", help="Explicit stretches as fractions of the run.")
@click.option(
    "--map-range", type=float, default=10.0, show_default=True, help="Reference map: clearing range m."
)
@click.option("--force", is_flag=True, help="Replace a folder msotool wrote before.")
@click.pass_context
@handle_errors
def split(
    ctx: click.Context,
    recording: str,
    out: str,
    robots: int,
    overlap: float,
    segments: str | None,
    map_range: float,
    force: bool,
) -> None:
    """One robot's run as a multi-robot session folder with ground truth, ready for `msotool run`."""
    from .tools.split import SplitOptions, even_segments, parse_segments, split_recording

    if map_range <= 0:
        raise UsageError("--map-range must be positive")
    segs = parse_segments(segments) if segments else even_segments(robots, overlap)
    stretches, warnings = split_recording(recording, out, SplitOptions(segs, map_range_m=map_range), force)
    for w in warnings:
        click.echo(f"warning: {w}", err=True)
    if not ctx.find_root().obj.get("quiet"):
        for s in stretches:
            click.echo(
                f"{s.robot}: {s.segment[0]:g}-{s.segment[1]:g} of the run, {s.scans} scans, "
                f"{s.end_s - s.start_s:.1f} s",
                err=True,
            )


def _require_files(*paths: str) -> None:
    """A file an argument names must exist: known up front, so said before any progress (exit 3)."""
    for path in paths:
        if not Path(path).is_file():
            raise InputError("no such file", path)


def _stage_status(ctx: click.Context, first: str) -> contextlib.AbstractContextManager[Callable[[str], None]]:
    """Progress of the command's stages on stderr (rich on a terminal, timestamped lines in a log)."""
    from .progress import stages

    return stages(ctx.info_name or "msotool", first, enabled=_progress_enabled(ctx))


def _print_run_summary(report: dict[str, Any], out: Path, verbose: int) -> None:
    m = report.get("metrics", {})
    # a metric without a value (no reference, no truth) is left out, not printed as "None"
    shown = ", ".join(
        f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in m.items() if v is not None
    )
    click.echo(f"wrote {out}/ ({report.get('method')}): {shown or 'no metrics'}")
    warnings = report.get("warnings", [])
    if verbose:
        for w in warnings:
            click.echo(f"warning: {w}", err=True)
    elif warnings:
        kinds = f"{plural(len(warnings), 'kind')} of {'warning' if len(warnings) == 1 else 'warnings'}"
        click.echo(f"{kinds}, in {out}/report.json (-v lists them)", err=True)


def plural(n: int, noun: str) -> str:
    """``1 kind``, ``2 kinds``: counts in plain English."""
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def _global_option(name: str) -> Callable[[click.Context, click.Parameter, Any], None]:
    """A callback laying a subcommand's -v/-q/--debug onto the root's, so they work after it too."""

    def callback(ctx: click.Context, _param: click.Parameter, value: Any) -> None:
        obj = ctx.find_root().obj
        if obj is not None and value:
            obj[name] = obj.get(name, 0) + value if name == "verbose" else True

    return callback


def _add_global_options(group: click.Group) -> None:
    """Give every subcommand (and nested group) -v/--verbose, -q/--quiet and --debug."""
    for cmd in group.commands.values():
        cmd.params += [
            click.Option(
                ["-v", "--verbose"],
                count=True,
                expose_value=False,
                help="More output.",
                callback=_global_option("verbose"),
            ),
            click.Option(
                ["-q", "--quiet"],
                is_flag=True,
                expose_value=False,
                help="Only errors.",
                callback=_global_option("quiet"),
            ),
            click.Option(
                ["--debug"],
                is_flag=True,
                expose_value=False,
                help="Show tracebacks.",
                callback=_global_option("debug"),
            ),
        ]
        if isinstance(cmd, click.Group):
            _add_global_options(cmd)


_add_global_options(main)

if __name__ == "__main__":  # pragma: no cover
    main()

__all__ = ["UsageError", "main"]
