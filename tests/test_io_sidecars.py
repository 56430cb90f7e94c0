"""Sidecars: initial_poses.yaml and dropouts.yaml load, save, and refuse bad files naming them."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from msotool.errors import InputError
from msotool.io.sidecars import load_dropouts, load_initial_poses, save_dropouts, save_initial_poses
from msotool.model import LinkOutage, NetworkEvents


def test_initial_poses_design_example_and_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "initial_poses.yaml"
    path.write_text(
        "robots:\n  tb3_0: {initial_pose: [2.0, 4.0, -1.5708]}   # x, y, yaw\n"
        "  tb3_1: {initial_pose: [0, 1, 0]}\n"
    )
    poses = load_initial_poses(path)
    assert poses == {"tb3_0": (2.0, 4.0, -1.5708), "tb3_1": (0.0, 1.0, 0.0)}
    out = tmp_path / "again.yaml"
    save_initial_poses(out, poses)
    assert load_initial_poses(out) == poses
    assert yaml.safe_load(out.read_text())["robots"]["tb3_0"]["initial_pose"] == [2.0, 4.0, -1.5708]


def test_dropouts_design_example_and_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "dropouts.yaml"
    path.write_text(
        "links:\n  - {robot: tb3_1, start: 30.0, end: 45.0}\n"
        "failures:\n  - {robot: tb3_0, at: 60.0}\n"
        "joins:\n  - {robot: tb3_2, at: 12.0}\n"
    )
    events = load_dropouts(path)
    assert events.outages == (LinkOutage("tb3_1", 30.0, 45.0),)
    assert events.failures == {"tb3_0": 60.0} and events.joins == {"tb3_2": 12.0}
    out = tmp_path / "again.yaml"
    save_dropouts(out, events)
    assert load_dropouts(out) == events
    empty = tmp_path / "empty.yaml"
    save_dropouts(empty, NetworkEvents())
    assert load_dropouts(empty) == NetworkEvents()


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("robots: [1, 2]\n", "expected a mapping"),
        ("robots:\n  a: {initial_pose: [1, 2]}\n", "robots.a.initial_pose"),
        ("robots:\n  a: {initial_pose: [1, x, 2]}\n", "finite number"),
        ("robots:\n  a: {initial_pose: [1, .nan, 2]}\n", "finite number"),
        ("robot:\n  a: {initial_pose: [1, 2, 3]}\n", "expected a mapping"),
        ("robots: {a: {initial_pose: [1, 2, 3]}\n", "not valid YAML"),
    ],
)
def test_bad_initial_poses_name_the_file(tmp_path: Path, text: str, problem: str) -> None:
    path = tmp_path / "initial_poses.yaml"
    path.write_text(text)
    with pytest.raises(InputError, match=problem) as err:
        load_initial_poses(path)
    assert err.value.path == str(path)


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("links:\n  - {robot: a, start: 5, end: 2}\n", "start <= end"),
        ("links:\n  - {robot: a, start: 1}\n", "missing 'end'"),
        ("failures:\n  - {robot: a, at: -1}\n", ">= 0"),
        ("failures:\n  - {robot: a, at: 1}\n  - {robot: a, at: 2}\n", "listed twice"),
        ("joins: {robot: a}\n", "expected a list"),
        ("link:\n  - {robot: a, start: 1, end: 2}\n", "unknown key 'link'"),
        ("links:\n  - {robot: 3, start: 1, end: 2}\n", "robot name"),
    ],
)
def test_bad_dropouts_name_the_file(tmp_path: Path, text: str, problem: str) -> None:
    path = tmp_path / "dropouts.yaml"
    path.write_text(text)
    with pytest.raises(InputError, match=problem) as err:
        load_dropouts(path)
    assert err.value.path == str(path)
