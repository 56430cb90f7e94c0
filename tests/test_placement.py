"""Joint placement of robots without start poses (merging.placement: joint) on hand-built floor plans."""

from __future__ import annotations

import math

from merging_helpers import RES, crop_world, identical_rooms, masked, office_plan, robot_map, twin_rooms

from msotool.config import MergingSettings
from msotool.merging import frame_errors, resolve_frames
from msotool.merging.confidence import FEATURES, calibrated
from msotool.merging.crosscheck import cross_check
from msotool.merging.frames import verify
from msotool.merging.geometry import place_grid
from msotool.merging.joint import pair_edges, place_jointly
from msotool.model import Frame, Grid, Pose2D
from msotool.se2 import between, invert

# the confidence is calibrated on simulated LDS-01 maps, not on these noise-free hand-built ones: the
# searches and checks are tested here with the confidence rule off (min_confidence 0)
JOINT = MergingSettings(frames="estimated", placement="joint", min_confidence=0.0)
SEQUENTIAL = MergingSettings(frames="estimated", placement="sequential", min_confidence=0.0)


def errors(grids: dict[str, Grid], truth: dict[str, Pose2D], settings: MergingSettings) -> dict:
    """Frames by ``settings`` and their errors relative to the anchor (the robot at the identity)."""
    fr = resolve_frames(grids, {}, settings)
    anchor = next(r for r, f in fr.items() if f.placed and f.pose == (0.0, 0.0, 0.0))
    return {"frames": fr, "anchor": anchor, "errors": frame_errors(fr, truth, anchor)}


def test_joint_placement_places_a_consistent_triangle_of_robots() -> None:
    plan = office_plan()
    truth = {"a": (1.0, 1.0, 0.0), "b": (8.5, 6.3, math.radians(90)), "c": (12.0, 2.0, math.radians(-37))}
    grids = {
        "a": robot_map(plan, truth["a"], 0.4, 0.4, 9.5, 11.6),
        "b": robot_map(plan, truth["b"], 5.0, 4.0, 15.6, 11.6),
        "c": robot_map(plan, truth["c"], 6.0, 0.4, 15.6, 8.0),
    }
    edges = pair_edges(grids, JOINT)
    for a, b in (("a", "b"), ("a", "c"), ("b", "c")):  # every pair overlaps: a cycle of three matches
        rel = between(truth[a], truth[b])
        best = edges[(a, b)][0].pose
        assert math.hypot(best[0] - rel[0], best[1] - rel[1]) < 0.1
    out = errors(grids, truth, JOINT)
    assert all(f.source == "estimated" for f in out["frames"].values())
    for r, (e_m, e_deg) in out["errors"].items():
        assert e_m < 0.1 and e_deg < 2.0, r


def twin_room_robots() -> tuple[dict[str, Grid], dict[str, Pose2D]]:
    """b mapped the left twin and the hall over it, a the right twin and the hall's right end, c the hall.

    a and b match best with b's twin over a's twin (9 m off); only c, which saw the hall over both, can
    tell: b's pillar and open hall would lie on c's wall over the right twin.
    """
    plan = twin_rooms()
    truth = {"a": (9.0, 0.5, 0.3), "b": (0.5, 0.5, -0.5), "c": (1.0, 4.0, 0.0)}
    a_world = masked(
        crop_world(plan, 9.0, 0.5, 13.5, 7.5),
        lambda x, y: (y <= 4.3) | (x >= 12.4) | ((y > 5.0) & (x > 10.8)),
    )
    grids = {
        "a": place_grid(a_world, invert(truth["a"]), RES),
        "b": robot_map(plan, truth["b"], 0.4, 0.4, 3.6, 6.0),
        "c": robot_map(plan, truth["c"], 0.4, 3.4, 13.6, 7.6),
    }
    return grids, truth


def test_a_look_alike_pair_match_that_no_third_robot_confirms_loses() -> None:
    grids, truth = twin_room_robots()
    # the pair a-b alone: its best match is the look-alike, b's twin over a's
    best_ab = pair_edges({"a": grids["a"], "b": grids["b"]}, JOINT)[("a", "b")][0].pose
    rel = between(truth["a"], truth["b"])
    assert math.hypot(best_ab[0] - rel[0], best_ab[1] - rel[1]) > 5.0
    # one robot at a time follows it: b is placed 9 m off, silently
    seq = errors(grids, truth, SEQUENTIAL)
    assert seq["anchor"] == "c" and seq["frames"]["b"].placed and seq["errors"]["b"][0] > 5.0
    # jointly, c's hall contradicts it: b is placed where it was, and nothing is placed wrongly
    out = errors(grids, truth, JOINT)
    assert out["anchor"] == "c"
    assert out["frames"]["b"].source == "estimated"
    for r, (e_m, e_deg) in out["errors"].items():
        assert e_m < 0.1 and e_deg < 2.0, r


def test_joint_placement_reports_a_robot_in_one_of_identical_rooms_unplaced_with_the_reason() -> None:
    plan = identical_rooms(4)
    grids = {
        "a": robot_map(plan, (0.0, 0.0, 0.0), 0.3, 0.3, 12.8, 6.2),  # the whole row
        "b": robot_map(plan, (4.5, 1.5, 0.4), 3.4, 2.6, 6.6, 6.2),  # one room, like every other
        "c": robot_map(plan, (7.0, 3.0, -1.2), 6.4, 2.6, 9.6, 6.2),  # another one
    }
    res = place_jointly(grids, "a", (0.0, 0.0, 0.0), JOINT)
    assert set(res.placed) == {"a"}
    for r in ("b", "c"):
        assert res.reasons[r].startswith("ambiguous: a placement > 1 m away keeps"), res.reasons[r]
    fr = resolve_frames(grids, {}, JOINT)
    assert fr["b"].source == fr["c"].source == "unplaced" and "ambiguous" in fr["b"].reason


def test_a_robot_placed_one_room_over_is_unplaced_by_the_check_against_all_the_others() -> None:
    # a row of identical rooms: a mapped rooms 0-1, b rooms 1-2, c rooms 2-3; c sits one room left, right
    # over b's rooms, where its map fits the maps placed before it perfectly (nothing contradicts it)
    plan = identical_rooms(4)
    truth = {"a": (0.0, 0.0, 0.0), "b": (3.5, 1.0, 0.3), "c": (6.5, 1.5, -0.4)}
    grids = {
        "a": robot_map(plan, truth["a"], 0.3, 0.3, 6.7, 6.2),
        "b": robot_map(plan, truth["b"], 3.3, 0.3, 9.7, 6.2),
        "c": robot_map(plan, truth["c"], 6.3, 0.3, 12.8, 6.2),
    }
    wrong_c = (3.5, 1.5, -0.4)
    frames = {
        "a": Frame((0.0, 0.0, 0.0), "estimated", 1.0),
        "b": Frame(truth["b"], "estimated", 0.98),
        "c": Frame(wrong_c, "estimated", 0.98),
    }
    assert verify(grids["c"], grids["b"], between(truth["b"], wrong_c)).wall_fit > 0.9  # a perfect fit
    out = cross_check(grids, frames, "a", SEQUENTIAL)
    assert not out["c"].placed and "ambiguous against the others" in out["c"].reason, out["c"]
    # the anchor's own rooms fit the others' rooms one over as well: nothing of this row is placed
    assert not out["b"].placed and out["b"].reason
    assert out["a"].placed


def test_the_check_against_the_others_keeps_and_refines_a_consistent_placement() -> None:
    plan = office_plan()
    truth = {"a": (1.0, 1.0, 0.0), "b": (8.5, 6.3, math.radians(90)), "c": (12.0, 2.0, math.radians(-37))}
    grids = {
        "a": robot_map(plan, truth["a"], 0.4, 0.4, 9.5, 11.6),
        "b": robot_map(plan, truth["b"], 5.0, 4.0, 15.6, 11.6),
        "c": robot_map(plan, truth["c"], 6.0, 0.4, 15.6, 8.0),
    }
    rel = {r: between(truth["a"], p) for r, p in truth.items()}
    off = (rel["c"][0] + 0.12, rel["c"][1] - 0.08, rel["c"][2] + math.radians(0.8))  # a refinement away
    frames = {
        "a": Frame((0.0, 0.0, 0.0), "estimated", 1.0),
        "b": Frame(rel["b"], "estimated", 0.97),
        "c": Frame(off, "estimated", 0.9),
    }
    found: dict[str, tuple[float, ...]] = {}
    out = cross_check(grids, frames, "a", SEQUENTIAL, found)
    assert all(f.placed for f in out.values()), out
    errs = frame_errors(out, truth, "a")
    assert errs["c"][0] < 0.05 and errs["c"][1] < 0.5, errs
    # the confidence is the calibrated model's, of the features the check measured (c moved ~0.15 m)
    assert set(found) == {"b", "c"}
    assert 0.1 < found["c"][FEATURES.index("moved_m")] < 0.2, found["c"]
    for r in ("b", "c"):
        assert out[r].confidence == round(calibrated(found[r]), 4)
