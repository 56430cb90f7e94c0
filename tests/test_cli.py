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
