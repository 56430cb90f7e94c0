"""Console tables: what ``msotool inspect`` prints without ``--json``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

_ROLES = ("scan", "odom", "ground_truth", "laser_odom", "map")


def _duration(start_ns: int, end_ns: int) -> str:
    return f"{(end_ns - start_ns) * 1e-9:.1f} s" if end_ns >= start_ns else "-"


def recordings_table(report: dict[str, Any]) -> Table:
    """One row per recording: path, format, messages, duration, robots."""
    table = Table(title="Recordings", title_justify="left")
    table.add_column("path", overflow="fold")
    table.add_column("format")
    table.add_column("messages", justify="right")
    table.add_column("duration", justify="right", no_wrap=True)
    table.add_column("robots", overflow="fold")
    for rec in report.get("recordings", []):
        table.add_row(
            str(rec["path"]),
            str(rec["format"]),
            str(rec["messages"]),
            _duration(int(rec["start_ns"]), int(rec["end_ns"])),
            ", ".join(rec["robots"]),
        )
    return table


def topics_table(report: dict[str, Any]) -> Table:
    """Every topic of every recording, as ``ros2 bag info`` lists them: type, messages, rate."""
    table = Table(title="Topics", title_justify="left")
    several = len(report.get("recordings", [])) > 1
    if several:
        table.add_column("recording", overflow="fold")
    for name, justify in (("topic", "left"), ("type", "left"), ("messages", "right"), ("rate Hz", "right")):
        table.add_column(name, justify=justify, overflow="fold")  # type: ignore[arg-type]
    for rec in report.get("recordings", []):
        for t in rec.get("topics", []):
            rate = "-" if t["rate_hz"] is None else f"{t['rate_hz']:.2f}"
            row = [t["topic"], t["type"], str(t["messages"]), rate]
            table.add_row(*([Path(rec["path"]).name] if several else []), *row)
    return table


def robots_table(report: dict[str, Any]) -> Table:
    """One row per robot and topic role: topic, message count, rate; duration on the robot's first row."""
    table = Table(title="Robots", title_justify="left")
    table.add_column("robot", style="bold", overflow="fold")
    table.add_column("role", no_wrap=True)
    table.add_column("topic", overflow="fold")
    table.add_column("messages", justify="right")
    table.add_column("rate Hz", justify="right", no_wrap=True)
    table.add_column("duration", justify="right", no_wrap=True)
    for name, robot in report.get("robots", {}).items():
        topics = robot.get("topics", {})
        roles = [r for r in _ROLES if topics.get(r)]
        for i, role in enumerate(roles):
            rate = robot.get("rate_hz", {}).get(role)
            table.add_row(
                name if i == 0 else "",
                role,
                str(topics[role]),
                str(robot.get("counts", {}).get(role, 0)),
                f"{rate:.2f}" if rate is not None else "-",
                f"{robot.get('duration_s', 0.0):.1f} s" if i == 0 else "",
                end_section=i == len(roles) - 1,
            )
    return table


def notes(report: dict[str, Any]) -> list[str]:
    """Plain lines: each recording's warnings, each robot's gaps and warning counts."""
    lines = []
    for rec in report.get("recordings", []):
        for w in rec.get("warnings", []):
            lines.append(f"[yellow]warning[/yellow] {rec['path']}: {w}")
    for name, robot in report.get("robots", {}).items():
        gaps = robot.get("gaps", [])
        if gaps:
            shown = ", ".join(
                f"{g['topic']} {g['duration_s']:.1f} s at t={g['start_s']:.1f} s" for g in gaps[:5]
            )
            more = f" and {len(gaps) - 5} more" if len(gaps) > 5 else ""
            lines.append(f"[bold]{name}[/bold] gaps: {shown}{more}")
        else:
            lines.append(f"[bold]{name}[/bold] gaps: none")
        tree = robot.get("tf_static", [])
        lines.append(f"[bold]{name}[/bold] tf_static: {', '.join(tree) if tree else 'none'}")
        warn = robot.get("warnings", {})
        if warn:
            lines.append(
                f"[bold]{name}[/bold] [yellow]warnings[/yellow]: "
                + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in warn.items())
            )
    return lines


def print_inspect(report: dict[str, Any], console: Console | None = None) -> None:
    """Print the ``inspect`` report (``inspect --json``'s dict) as rich tables and notes on stdout."""
    console = console or Console(soft_wrap=False)
    console.print(recordings_table(report))
    console.print(topics_table(report))
    console.print(robots_table(report))
    for line in notes(report):
        console.print(line, highlight=False)
