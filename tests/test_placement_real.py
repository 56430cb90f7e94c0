"""The MIT CSAIL log split into three robots: robots without start poses, and their drift corrected against
each other, on a real recording."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from evo_helpers import evo_ape_rmse
from real_helpers import csail_split_session

from msotool.cli import main
from msotool.se2 import between


def _run(session: Path, out: Path, *sets: str) -> dict:
    args = ["run", str(session), "-o", str(out), "--no-report", "-q"]
    for s in sets:
        args += ["--set", s]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    return json.loads((out / "report.json").read_text())


def _poses(path: Path) -> dict[str, tuple[float, float, float]]:
    doc = yaml.safe_load(path.read_text())["robots"]
    return {n: tuple(float(v) for v in d["initial_pose"]) for n, d in doc.items()}  # type: ignore[misc]


@pytest.fixture(scope="module")
def csail(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """The split session and its run with the known start poses (the defaults)."""
    tmp = tmp_path_factory.mktemp("csail")
    session = csail_split_session(tmp)
    return session, _run(session, tmp / "known")


def test_csail_robots_are_placed_from_their_maps_as_well_as_their_maps_allow(
    csail: tuple[Path, dict], tmp_path: Path
) -> None:
    """The split robots' maps disagree by 0.2-0.3 m where they overlap (real odometry, a real lidar): the
    fine look-alike test alone called both estimated robots ambiguous (r2's best fine fit lay 60 m off),
    and the merged map was r1's alone. Placed where the maps' layout is unique, each lands within
    0.5 m / 3° of its true start relative to the anchor, and the merged map is nearly the known one's."""
    session, known = csail
    est = _run(session, tmp_path / "estimated", "merging.frames=estimated")
    truth = _poses(session / "initial_poses.yaml")
    frames = yaml.safe_load((tmp_path / "estimated" / "frames.yaml").read_text())["robots"]
    placed = _poses(tmp_path / "estimated" / "frames.yaml")
    assert sorted(frames) == ["r0", "r1", "r2"], "every robot placed"
    # the anchor keeps its known start (it ties the estimate to the world); the others are estimated
    anchor = next(n for n in placed if np.allclose(placed[n], truth[n], atol=1e-6))
    for n in placed:
        d = between(between(truth[anchor], truth[n]), between(placed[anchor], placed[n]))
        assert math.hypot(d[0], d[1]) < 0.5 and abs(math.degrees(d[2])) < 3.0, (n, d)
    assert est["metrics"]["sts"] >= 0.9 * known["metrics"]["sts"], (est["metrics"], known["metrics"])
    # placed, and said to be imprecise: real maps disagree by more than 0.1 m, and the confidence says so
    for n, f in est["merging"]["frames"].items():
        if f["source"] == "estimated" and f["confidence"] < 0.5:
            said = f"{n}: placed from the maps with confidence {f['confidence']:.2f}"
            assert any(w.startswith(said) for w in est["warnings"]), (said, est["warnings"])
    assert any("placed from the maps with confidence" in w for w in est["warnings"])


def test_csail_robots_drift_is_corrected_where_their_maps_meet(
    csail: tuple[Path, dict], tmp_path: Path
) -> None:
    """Each robot drew the walls where its own drift put it (0.17-0.35 m RMS off in the world): the merged
    map held each wall two or three times. Corrected against each other, the walls meet: fewer of them
    lie off the reference's, more of the reference's are found, and the map is closer to it."""
    session, corrected = csail
    plain = _run(session, tmp_path / "plain", "merging.correct_drift=false")
    c, p = corrected["metrics"], plain["metrics"]
    assert c["sts"] >= p["sts"] + 0.015, (c, p)
    assert c["occupied_precision"] >= p["occupied_precision"] + 0.03, (c, p)
    assert c["occupied_recall"] >= p["occupied_recall"], (c, p)
    assert c["occupied_off_reference"] <= 0.8 * p["occupied_off_reference"], (c, p)
    assert corrected["timings_s"]["drift"] > 0 and "drift" not in plain["timings_s"]
    shifts = {n: r["drift_shift_m"] for n, r in corrected["robots"].items()}
    assert max(shifts.values()) > 0.1 and all(v >= 0 for v in shifts.values()), shifts
    assert all("drift_shift_m" not in r for r in plain["robots"].values())
    # the corrected paths, for evo: every robot closer to the corrected poses of the log than as placed
    for n in ("r0", "r1", "r2"):
        d = session.parent / "known" / "robots" / n
        before, after = (evo_ape_rmse(d / "world_gt.tum", d / f"world_{k}.tum") for k in ("ekf", "corrected"))
        assert after < 0.8 * before, (n, before, after)
        assert not (tmp_path / "plain" / "robots" / n / "world_corrected.tum").exists()
