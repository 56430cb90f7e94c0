"""``msotool evaluate``: two nav2 maps on disk, placed by their origins or aligned first."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from report_helpers import reference_grid

from msotool.cli import main
from msotool.io.mapfile import save_map
from msotool.model import Grid


def _run(*args: str) -> tuple[int, str]:
    res = CliRunner().invoke(main, list(args))
    # stdout alone on success: stderr carries the progress lines; on failure both, for the message
    return res.exit_code, res.stdout if res.exit_code == 0 else res.output


@pytest.fixture(scope="module")
def maps(tmp_path_factory) -> dict[str, Path]:  # type: ignore[no-untyped-def]
    d = tmp_path_factory.mktemp("evaluate")
    ref = reference_grid()
    save_map(ref, d / "ref.yaml")
    # the same cells, origin moved by (0.4, -0.3) m: a map whose frame is off by that much
    ox, oy, _ = ref.origin
    save_map(Grid(ref.cells, ref.resolution, (ox + 0.4, oy - 0.3, 0.0)), d / "off.yaml")
    # the same world on a grid with another origin (padded by 10 unknown cells left and bottom)
    import numpy as np

    padded = np.pad(ref.cells, ((10, 0), (10, 0)), constant_values=-1)
    save_map(Grid(padded, ref.resolution, (ox - 0.5, oy - 0.5, 0.0)), d / "same.yaml")
    return {"ref": d / "ref.yaml", "off": d / "off.yaml", "same": d / "same.yaml"}


def test_same_world_scores_one(maps: dict[str, Path]) -> None:
    code, out = _run("evaluate", str(maps["same"]), "--reference", str(maps["ref"]), "--json")
    assert code == 0, out
    rep = json.loads(out)
    assert rep["metrics"]["sts"] == pytest.approx(1.0)
    assert rep["metrics"]["ssim"] == pytest.approx(1.0)
    assert rep["metrics"]["coverage"] == 1.0
    assert rep["metrics"]["occupied_precision"] == 1.0 and rep["metrics"]["occupied_recall"] == 1.0
    assert rep["alignment"] is None
    assert rep["built"]["width"] == rep["reference"]["width"] + 10


def test_offset_map_scores_lower_and_align_recovers_it(maps: dict[str, Path]) -> None:
    code, out = _run("evaluate", str(maps["off"]), "--reference", str(maps["ref"]), "--json")
    assert code == 0, out
    placed = json.loads(out)["metrics"]["sts"]
    assert placed < 0.8
    code, out = _run("evaluate", str(maps["off"]), "--reference", str(maps["ref"]), "--json", "--align")
    assert code == 0, out
    rep = json.loads(out)
    assert rep["alignment"]["found"]
    x, y, th = rep["alignment"]["correction"]
    assert (x, y) == (pytest.approx(-0.4, abs=0.05), pytest.approx(0.3, abs=0.05))
    assert abs(th) < 0.02
    assert rep["metrics"]["sts"] > 0.95 > placed


def test_text_output_and_errors(maps: dict[str, Path], tmp_path: Path) -> None:
    code, out = _run("evaluate", str(maps["same"]), "--reference", str(maps["ref"]))
    assert code == 0 and "sts" in out and "1.0000" in out
    code, out = _run("evaluate", str(tmp_path / "missing.yaml"), "--reference", str(maps["ref"]))
    assert code == 3 and out.startswith("error: ") and "missing.yaml" in out
    code, out = _run("evaluate", str(maps["same"]))
    assert code == 2


def test_align_recovers_a_rotated_frame() -> None:
    from msotool.metrics import evaluate_maps

    ref = reference_grid()
    # the same cells, but the map's frame turned by 30° about a point: as if its initial pose were wrong
    rotated = Grid(ref.cells, ref.resolution, (1.0, -2.0, 0.5236))
    as_placed = evaluate_maps(rotated, ref)["metrics"]["sts"]
    out = evaluate_maps(rotated, ref, align=True)
    assert out["alignment"]["found"]
    ox, oy, oyaw = out["alignment"]["origin"]
    assert (ox, oy, oyaw) == (
        pytest.approx(ref.origin[0], abs=0.06),
        pytest.approx(ref.origin[1], abs=0.06),
        pytest.approx(0.0, abs=0.01),
    )
    assert out["metrics"]["sts"] > 0.9 > as_placed


def _trinary_map(folder: Path, name: str, free_thresh: float) -> Path:
    """A real nav2 map as map_saver writes it (254 free, 0 wall, 205 unknown) with the given free_thresh."""
    import numpy as np

    from msotool.io.mapfile import encode_pgm

    px = np.full((40, 60), 205, np.uint8)
    px[5:35, 5:55] = 254
    px[5, 5:55] = px[34, 5:55] = 0
    px[5:35, 5] = px[5:35, 54] = 0
    (folder / f"{name}.pgm").write_bytes(encode_pgm(px))
    (folder / f"{name}.yaml").write_text(
        f"image: {name}.pgm\nmode: trinary\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
        f"occupied_thresh: 0.65\nfree_thresh: {free_thresh}\n"
    )
    return folder / f"{name}.yaml"


def test_a_trinary_map_reading_unknown_pixels_as_free_is_warned_about(tmp_path: Path) -> None:
    loose = _trinary_map(tmp_path, "loose", 0.25)  # map_saver's default: 205 → occ 0.196 < 0.25 → free
    strict = _trinary_map(tmp_path, "strict", 0.196)
    res = CliRunner().invoke(main, ["evaluate", str(loose), "--reference", str(strict), "--json"])
    assert res.exit_code == 0, res.output
    lines = [line for line in res.stderr.splitlines() if line.startswith("warning: ")]
    assert len(lines) == 1 and str(loose) in lines[0]
    assert "900 unknown pixels (205) load as free" in lines[0]  # 40 × 60 pixels, 30 × 50 of them known
    rep = json.loads(res.stdout)
    assert rep["warnings"] == [lines[0].removeprefix("warning: ")]
    assert rep["built"]["unknown_cells"] == 0  # map_io's reading, kept: the warning says what it means
    # the other way round: the reference is the one to warn about
    res = CliRunner().invoke(main, ["evaluate", str(strict), "--reference", str(loose), "--json"])
    assert [w.split(":")[0] for w in json.loads(res.stdout)["warnings"]] == [str(loose)]
    res = CliRunner().invoke(main, ["evaluate", str(strict), "--reference", str(strict), "--json"])
    assert json.loads(res.stdout)["warnings"] == [] and "warning" not in res.stderr


SAMPLES = Path(__file__).resolve().parents[1] / "sample_logs"
TB4 = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "olin_mac_turtlebot4"


def test_align_onto_another_building_is_not_found_and_says_why() -> None:
    """office3's floor plan has no place in building7's: the best placement must not pass for one."""
    args = ["evaluate", str(SAMPLES / "office3" / "reference.yaml")]
    code, out = _run(*args, "--reference", str(SAMPLES / "building7" / "reference.yaml"), "--align", "--json")
    assert code == 0, out
    rep = json.loads(out)
    al = rep["alignment"]
    assert al["found"] is False and al["reason"].startswith("the best placement does not verify: ")
    assert al["best"]["wall_fit"] < 0.5 and "walls lie within a cell of a reference wall" in al["reason"]
    # scored as placed by the origins: the same numbers as without --align
    code, plain = _run(*args, "--reference", str(SAMPLES / "building7" / "reference.yaml"), "--json")
    assert json.loads(plain)["metrics"] == rep["metrics"]
    code, text = _run(*args, "--reference", str(SAMPLES / "building7" / "reference.yaml"), "--align")
    assert "alignment: not found (the best placement does not verify: " in text


def test_align_of_the_turtlebot4_map_onto_the_buildings_slam_map_is_not_found(tmp_path: Path) -> None:
    """The real case: msotool's map of the TurtleBot4 bag against the MAC building's SLAM map (9/23)."""
    if not TB4.is_dir():
        pytest.skip(f"{TB4} is absent (the shared real recordings are not mounted)")
    out = tmp_path / "tb4"
    code, text = _run("run", str(TB4 / "macfirst_floor_take_2"), "-o", str(out))
    assert code == 0, text
    ref = TB4 / "maps" / "mac_1st_floor_9_23.yaml"
    code, text = _run("evaluate", str(out / "map.yaml"), "--reference", str(ref), "--align", "--json")
    assert code == 0, text
    al = json.loads(text)["alignment"]
    assert al["found"] is False, al  # was found: true with StS 0.010 and an origin outside the reference
    assert al["best"]["footprint"] < 0.5 and "known cells fall on the reference's known cells" in al["reason"]


def test_a_sessions_loose_reference_map_is_in_the_runs_warnings(tmp_path: Path) -> None:
    """reference.yaml next to the recordings, saved with map_saver's free_thresh 0.25: the run says so."""
    import shutil

    from msotool.config import Settings
    from msotool.io.recordings import open_session
    from msotool.pipeline import _input_warnings

    session_dir = tmp_path / "office3"
    session_dir.mkdir()
    shutil.copy(SAMPLES / "office3" / "tb3_0.mcap", session_dir)
    shutil.copy(SAMPLES / "office3" / "reference.pgm", session_dir)
    text = (SAMPLES / "office3" / "reference.yaml").read_text()
    (session_dir / "reference.yaml").write_text(text.replace("free_thresh: 0.196", "free_thresh: 0.25"))
    session = open_session([str(session_dir)])
    (line,) = session.reference_warnings
    assert line.startswith("reference: reference.yaml: trinary map: its ") and "load as free" in line
    assert _input_warnings(session, Settings(), None)[line] == 1
    (session_dir / "reference.yaml").write_text(text)
    assert open_session([str(session_dir)]).reference_warnings == ()
