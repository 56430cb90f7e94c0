"""Command-line entry points: argument parsing, progress and exit codes; no algorithms here."""

from __future__ import annotations

import contextlib
import functools
import json
import sys
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import click

from . import __version__
from .errors import MsoError, UsageError

F = TypeVar("F", bound=Callable[..., Any])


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


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="msotool")
@click.option("-v", "--verbose", count=True, help="More output.")
@click.option("-q", "--quiet", is_flag=True, help="Only errors.")
@click.option("--debug", is_flag=True, help="Show tracebacks.")
@click.pass_context
def main(ctx: click.Context, verbose: int, quiet: bool, debug: bool) -> None:
    """msotool: multi-robot maps from field recordings by the multi-stage optimization method."""
    ctx.obj = {"verbose": verbose, "quiet": quiet, "debug": debug}


def _progress_enabled(ctx: click.Context) -> bool:
    return not ctx.find_root().obj.get("quiet") and sys.stderr.isatty()


def _print_json(data: Any) -> None:
    click.echo(json.dumps(data, indent=2, sort_keys=False))


@main.command()
@click.argument("paths", nargs=-1, required=True)
@click.option("--json", "as_json", is_flag=True, help="Print JSON (DESIGN.md §3).")
@click.pass_context
@handle_errors
def inspect(ctx: click.Context, paths: tuple[str, ...], as_json: bool) -> None:
    """Say what is in recordings: robots, topics, counts, rates, gaps, warnings."""
    from .io.recordings import inspect_paths

    report = inspect_paths(list(paths))
    if as_json:
        _print_json(report)
    else:
        from .report.console import print_inspect

        print_inspect(report)


def _session_settings_files(paths: tuple[str, ...]) -> list[str]:
    """A session folder's ``msotool.yaml`` (used unless flags override its keys)."""
    return [str(Path(p) / "msotool.yaml") for p in paths if (Path(p) / "msotool.yaml").is_file()]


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
) -> None:
    """Build the global map of a session's recordings and write maps, trajectories and reports to OUT."""
    from dataclasses import replace

    from . import config, pipeline
    from .io.mapfile import load_map
    from .io.recordings import open_session
    from .io.sidecars import load_dropouts, load_initial_poses
    from .report import report_dict

    if out.exists() and not force:
        raise UsageError("output folder exists (use --force to replace it)", str(out))
    files = _session_settings_files(paths) + ([config_file] if config_file else [])
    flags = [f"method={method}"] * bool(method) + [f"seed={seed}"] * (seed is not None)
    settings = config.load(files, list(overrides) + flags)
    with _stage_status(ctx, "reading recordings") as status:
        session = open_session(list(paths), settings)
        if dropouts:
            session = replace(session, network=load_dropouts(dropouts))
        if reference:
            session = replace(session, reference=load_map(reference))
        poses = load_initial_poses(initial_poses) if initial_poses else None
        result = pipeline.run(session, settings, poses, progress=status)
        status("writing outputs")
        pipeline.write_run(result, out, force=force)
    report = report_dict(result)
    if as_json:
        _print_json(report)
    elif not ctx.find_root().obj.get("quiet"):
        _print_run_summary(report, out)


@main.command()
@click.argument("sweep", type=click.Path())
@click.option("-o", "--out", "out", required=True, type=click.Path(path_type=Path), help="Output folder.")
@click.option("--workers", type=int, default=2, show_default=True, help="LocalCluster worker processes.")
@click.option("--scheduler", metavar="ADDRESS", help="An existing Dask scheduler, e.g. tcp://host:8786.")
@click.option("--resume/--no-resume", default=True, show_default=True, help="Skip runs already complete.")
@click.pass_context
@handle_errors
def batch(
    ctx: click.Context, sweep: str, out: Path, workers: int, scheduler: str | None, resume: bool
) -> None:
    """Sweep settings over many recordings (SWEEP.yaml, DESIGN.md §7) on a Dask cluster."""
    from .batch import run_sweep

    if workers < 1:
        raise UsageError("--workers must be at least 1")
    rows = run_sweep(sweep, out, workers=workers, scheduler=scheduler, resume=resume)
    failed = sum(r["status"] != "ok" for r in rows)
    if not ctx.find_root().obj.get("quiet"):
        click.echo(f"{len(rows)} runs, {failed} failed: {out}/results.csv, {out}/summary.md")


@contextlib.contextmanager
def _stage_status(ctx: click.Context, first: str) -> Iterator[Callable[[str], None]]:
    """A spinner on stderr naming the current stage (only when stderr is a terminal)."""
    if not _progress_enabled(ctx):
        yield lambda _stage: None
        return
    from rich.console import Console

    console = Console(stderr=True)
    with console.status(first) as status:
        yield lambda stage: status.update(stage)


def _print_run_summary(report: dict[str, Any], out: Path) -> None:
    m = report.get("metrics", {})
    shown = ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in m.items())
    click.echo(f"wrote {out}/ ({report.get('method')}): {shown}")
    for w in report.get("warnings", [])[:10]:
        click.echo(f"warning: {w}", err=True)


if __name__ == "__main__":  # pragma: no cover
    main()

__all__ = ["UsageError", "main"]
