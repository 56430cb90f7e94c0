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
