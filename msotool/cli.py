"""Command-line entry points: argument parsing, progress and exit codes; no algorithms here."""

from __future__ import annotations

import functools
import json
import sys
import traceback
from collections.abc import Callable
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


if __name__ == "__main__":  # pragma: no cover
    main()

__all__ = ["UsageError", "main"]
