"""nav2 PGM/YAML maps: write → load by map_io's rules → identical cells; the real TurtleBot4 maps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from msotool.errors import InputError
from msotool.io.mapfile import encode_pgm, load_map, save_map
from msotool.model import Grid

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
REAL_MAPS = SHARED / "data" / "real" / "olin_mac_turtlebot4" / "maps"


def _trinary(cells: np.ndarray) -> np.ndarray:
    out = np.full(cells.shape, -1, np.int8)
    out[(cells >= 0) & (cells <= 25)] = 0
    out[cells >= 65] = 100
    return out


def test_round_trip_is_identical_for_trinary_cells(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    cells = rng.choice(np.array([-1, 0, 100], np.int8), size=(37, 53))
    grid = Grid(cells, 0.05, (-1.25, 2.5, 0.0))
    save_map(grid, tmp_path / "map.yaml")
    back = load_map(tmp_path / "map.yaml")
    assert np.array_equal(back.cells, cells)
    assert back.resolution == pytest.approx(0.05)
    assert back.origin == pytest.approx((-1.25, 2.5, 0.0))


def test_save_follows_the_trinary_rule_and_orientation(tmp_path: Path) -> None:
    cells = np.array([[-1, 0, 25, 26], [64, 65, 100, 50]], np.int8)  # row 0 = bottom of the map
    save_map(Grid(cells, 0.1), tmp_path / "m.yaml")
    data = (tmp_path / "m.pgm").read_bytes()
    assert data.startswith(b"P5\n4 2\n255\n")
    px = np.frombuffer(data[-8:], np.uint8).reshape(2, 4)
    # image row 0 is the top: the grid's last row
    assert px.tolist() == [[205, 0, 0, 205], [205, 254, 254, 205]]
    doc = yaml.safe_load((tmp_path / "m.yaml").read_text())
    assert doc["mode"] == "trinary" and doc["negate"] == 0
    assert doc["free_thresh"] == 0.196 and doc["occupied_thresh"] == 0.65
    assert np.array_equal(load_map(tmp_path / "m.yaml").cells, _trinary(cells))


def _write_raw_map(tmp_path: Path, px: np.ndarray, **fields: object) -> Path:
    (tmp_path / "img.pgm").write_bytes(encode_pgm(px))
    doc = {"image": "img.pgm", "resolution": 0.05, "origin": [0, 0, 0], **fields}
    (tmp_path / "img.yaml").write_text(yaml.safe_dump(doc))
    return tmp_path / "img.yaml"


def test_load_thresholds_as_map_io(tmp_path: Path) -> None:
    px = np.array([[254, 205, 0, 128]], np.uint8)
    # default free_thresh 0.25 reads 205 (occ 0.196) as free: the reason msotool writes 0.196
    loose = load_map(_write_raw_map(tmp_path, px, free_thresh=0.25, occupied_thresh=0.65))
    assert loose.cells.tolist() == [[0, 0, 100, -1]]
    strict = load_map(_write_raw_map(tmp_path, px, free_thresh=0.196, occupied_thresh=0.65))
    assert strict.cells.tolist() == [[0, -1, 100, -1]]
    negated = load_map(_write_raw_map(tmp_path, px, negate=1, free_thresh=0.196, occupied_thresh=0.65))
    assert negated.cells.tolist() == [[100, 100, 0, -1]]


def test_load_scale_and_raw_modes(tmp_path: Path) -> None:
    px = np.array([[254, 0, 128, 230]], np.uint8)
    scale = load_map(_write_raw_map(tmp_path, px, mode="scale", free_thresh=0.2, occupied_thresh=0.8))
    occ = 1 - 128 / 255
    expected_mid = int(np.rint((occ - 0.2) / (0.8 - 0.2) * 100))
    assert scale.cells.tolist() == [[0, 100, expected_mid, 0]]
    raw = load_map(_write_raw_map(tmp_path, np.array([[0, 42, 100, 101, 255]], np.uint8), mode="raw"))
    assert raw.cells.tolist() == [[0, 42, 100, -1, -1]]


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        ("image: nope.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n", "cannot read map image"),
        ("resolution: 0.05\norigin: [0, 0, 0]\n", "no 'image'"),
        ("image: x.pgm\nresolution: fast\norigin: [0, 0, 0]\n", "non-numeric"),
        ("[1, 2", "not valid"),
    ],
)
def test_bad_map_files_name_the_problem(tmp_path: Path, content: str, problem: str) -> None:
    (tmp_path / "bad.yaml").write_text(content)
    with pytest.raises(InputError, match=problem):
        load_map(tmp_path / "bad.yaml")


def test_truncated_pgm_is_an_input_error(tmp_path: Path) -> None:
    (tmp_path / "img.pgm").write_bytes(b"P5\n10 10\n255\n" + bytes(20))
    (tmp_path / "m.yaml").write_text("image: img.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(InputError, match="truncated"):
        load_map(tmp_path / "m.yaml")


def test_real_turtlebot4_maps_load_with_their_thresholds() -> None:
    if not REAL_MAPS.is_dir():
        pytest.skip(f"real maps not found at {REAL_MAPS} (a user's clone has no ../shared)")
    final = load_map(REAL_MAPS / "mac_1st_floor_final.yaml")  # free_thresh 0.1: 205 stays unknown
    assert final.resolution == pytest.approx(0.03)
    assert final.origin == pytest.approx((-1.12, -39.4, 0.0))
    assert (final.width, final.height) == (903, 1706)
    counts = {v: int(np.count_nonzero(final.cells == v)) for v in (-1, 0, 100)}
    assert sum(counts.values()) == final.width * final.height
    assert counts[-1] > counts[0] > counts[100] > 1000
    loose = load_map(REAL_MAPS / "mac_1st_floor_9_23.yaml")  # free_thresh 0.25: 205 reads as free
    assert np.count_nonzero(loose.cells == -1) == 0
