"""Stage progress on stderr: rich spinners on a terminal, plain timestamped lines in a log.

A command names its stages as it enters them (``say("acquisition: r0")``). On a terminal each stage is a
rich progress row with its elapsed time; when stderr is a file or a pipe (a CI log) each *finished* stage
is one line ``[HH:MM:SS] command: stage (1.2 s)``. Lines are written when a stage ends, never for one that
failed, so a command failing in its first stage still prints only its one ``error:`` line.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Iterator
from typing import TextIO

Say = Callable[[str], None]
LINE_PREFIX = r"\[\d\d:\d\d:\d\d\] "  # how a progress line starts (a regex, for tools reading logs)


class PlainStages:
    """One timestamped line per finished stage (for logs)."""

    def __init__(self, command: str, stream: TextIO) -> None:
        self.command, self.stream = command, stream
        self.stage: str | None = None
        self.t0 = 0.0

    def __call__(self, stage: str) -> None:
        self.finish()
        self.stage, self.t0 = stage, time.monotonic()

    def finish(self) -> None:
        if self.stage is None:
            return
        clock = time.strftime("%H:%M:%S")
        took = time.monotonic() - self.t0
        print(f"[{clock}] {self.command}: {self.stage} ({took:.1f} s)", file=self.stream, flush=True)
        self.stage = None


@contextlib.contextmanager
def _rich_stages(first: str, stream: TextIO) -> Iterator[Say]:
    from rich.console import Console
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    columns = (SpinnerColumn(finished_text="[green]✓"), TextColumn("{task.description}"), TimeElapsedColumn())
    with Progress(*columns, console=Console(file=stream)) as bars:
        current = [bars.add_task(first, total=1)]

        def say(stage: str) -> None:
            bars.update(current[0], completed=1)
            current[0] = bars.add_task(stage, total=1)

        yield say
        bars.update(current[0], completed=1)


@contextlib.contextmanager
def stages(command: str, first: str, enabled: bool = True, stream: TextIO | None = None) -> Iterator[Say]:
    """Progress of ``command``'s stages, starting with ``first``: rich on a terminal, else plain lines."""
    out = stream or sys.stderr
    if not enabled:
        yield lambda _stage: None
    elif out.isatty():
        with _rich_stages(first, out) as say:
            yield say
    else:
        plain = PlainStages(command, out)
        plain(first)
        yield plain
        plain.finish()  # not reached when the stage raised: a failed stage prints no line
