"""The MIT CSAIL log split into three robots, as the classic-datasets docs do it, for tests on real data."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from msotool.cli import main

CSAIL_DIR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "mit_csail"
CSAIL_SEGMENTS = "0:0.42,0.30:0.72,0.60:1.0"  # the stretches of the run each robot recorded


def csail_split_session(tmp: Path) -> Path:
    """The CSAIL log converted with its corrected poses and split into r0, r1, r2 under ``tmp``; skips
    where ``../shared`` is absent (a user's clone)."""
    if not CSAIL_DIR.is_dir():
        pytest.skip("../shared/data/real/mit_csail is absent (a user's clone): no real CSAIL log to test on")
    whole, split = tmp / "csail.mcap", tmp / "split"
    clf, truth = CSAIL_DIR / "mit-csail.clf", CSAIL_DIR / "csail.corrected.log"
    r = CliRunner().invoke(main, ["convert", "carmen", str(clf), "--truth", str(truth), "-o", str(whole)])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["split", str(whole), "--segments", CSAIL_SEGMENTS, "-o", str(split)])
    assert r.exit_code == 0, r.output
    return split
