"""CLI habits: global options after the subcommand, -o/--out everywhere, plain wording, progress lines."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner

from msotool.cli import _print_run_summary, main


def test_global_options_work_after_the_subcommand(tmp_path: Path) -> None:
    after = CliRunner().invoke(main, ["inspect", str(tmp_path / "none.mcap"), "--debug"])
    before = CliRunner().invoke(main, ["--debug", "inspect", str(tmp_path / "none.mcap")])
    plain = CliRunner().invoke(main, ["inspect", str(tmp_path / "none.mcap")])
    assert after.exit_code == before.exit_code == plain.exit_code == 3
    assert "Traceback" in after.output and "Traceback" in before.output
    assert "Traceback" not in plain.output
    loud = CliRunner().invoke(main, ["simulate", "office3", "--duration", "3", "-o", str(tmp_path / "a")])
    quiet = CliRunner().invoke(
        main, ["simulate", "office3", "--duration", "3", "-o", str(tmp_path / "b"), "-q"]
    )
    assert loud.exit_code == quiet.exit_code == 0
    assert "office3: 3 robots" in loud.output and quiet.output == ""
    verbose = CliRunner().invoke(main, ["settings", "-vv", "--set", "seed=1"])
    assert verbose.exit_code == 0 and "seed: 1" in verbose.output


def test_simulate_takes_out_and_keeps_output_as_alias(tmp_path: Path) -> None:
    for flag in ("-o", "--out", "--output"):
        res = CliRunner().invoke(
            main, ["-q", "simulate", "office3", "--duration", "2", flag, str(tmp_path / flag)]
        )
        assert res.exit_code == 0, res.output
        assert sorted(p.name for p in (tmp_path / flag).iterdir() if p.suffix == ".mcap")


def test_run_summary_wording_is_plain(capsys: object) -> None:
    report = {"method": "mso", "metrics": {"sts": 0.5, "occupied_precision": None}, "warnings": ["w"]}
    _print_run_summary(report, Path("OUT"), 0)
    out, err = capsys.readouterr()  # type: ignore[attr-defined]
    assert "None" not in out and "sts 0.5" in out and "occupied_precision" not in out
    assert "1 kind of warning," in err and "kinds" not in err
    _print_run_summary({**report, "warnings": ["a", "b"]}, Path("OUT"), 0)
    assert "2 kinds of warnings" in capsys.readouterr()[1]  # type: ignore[attr-defined]


def test_progress_in_a_log_is_one_timestamped_line_per_finished_stage(tmp_path: Path) -> None:
    import re
    import subprocess
    import sys

    from msotool.progress import LINE_PREFIX

    sim = subprocess.run(
        [
            sys.executable,
            "-m",
            "msotool",
            "simulate",
            "office3",
            "--duration",
            "8",
            "-o",
            str(tmp_path / "s"),
        ],
        capture_output=True,
        text=True,
    )
    assert sim.returncode == 0, sim.stderr
    lines = [ln for ln in sim.stderr.splitlines() if re.match(LINE_PREFIX, ln)]
    assert [ln.split("] ", 1)[1].rsplit(" (", 1)[0] for ln in lines] == [
        "simulate: simulating office3",
        "simulate: writing mcap",
    ]
    run = subprocess.run(
        [sys.executable, "-m", "msotool", "run", str(tmp_path / "s"), "-o", str(tmp_path / "o")],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    stages = [m.group(1) for m in re.finditer(LINE_PREFIX + r"run: (.+) \(\d+\.\d s\)$", run.stderr, re.M)]
    assert stages[:4] == [
        "reading recordings",
        "acquisition: tb3_0",
        "acquisition: tb3_1",
        "acquisition: tb3_2",
    ]
    assert stages[-1] == "writing outputs"
    quiet = subprocess.run(
        [
            sys.executable,
            "-m",
            "msotool",
            "simulate",
            "office3",
            "--duration",
            "2",
            "-o",
            str(tmp_path / "q"),
            "-q",
        ],
        capture_output=True,
        text=True,
    )
    assert quiet.returncode == 0 and quiet.stderr == ""


def test_progress_on_a_terminal_is_rich_and_a_failed_stage_prints_no_line() -> None:
    import io
    import re

    from msotool.progress import LINE_PREFIX, stages

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    log = io.StringIO()
    try:
        with stages("run", "reading recordings", stream=log):
            raise ValueError("bad input")
    except ValueError:
        pass
    assert log.getvalue() == ""
    with stages("run", "a", stream=log) as say:
        say("b")
    assert [ln.split(": ", 1)[1].rsplit(" (", 1)[0] for ln in log.getvalue().splitlines()] == ["a", "b"]
    tty = Tty()
    with stages("run", "a", stream=tty) as say:
        say("b")
    shown = tty.getvalue()
    assert "✓" in shown and "b" in shown and not re.search(LINE_PREFIX, shown)  # rich rows, not log lines
