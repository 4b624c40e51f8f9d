"""fleet/goal_report.py: every goal against the final truth, in closed-form cases."""

from __future__ import annotations

import math

import pytest

from fleet.goal_report import Target, goal_results, goal_table
from protocol import messages as m
from world_sim import scenario

SC = scenario.loads("""
[[robots]]
id = "r1"
pose = [1.0, 1.0, 0.0]
[[boxes]]
id = "b1"
pose = [2.0, 2.0, 0.0]
[[boxes]]
id = "b2"
pose = [2.0, 5.0, 0.0]
[[boxes]]
id = "b3"
pose = [6.0, 5.0, 0.0]
[[goals]]
box = "b1"
pose = [5.0, 2.0, 1.5708]
[[goals]]
box = "b2"
pose = [4.0, 5.0, 3.1]
tolerance_m = 0.2
tolerance_deg = 10.0
[[goals]]
id = "far"
box = "b3"
pose = [8.0, 6.0, 0.0]
""")


def truth(**poses):
    return m.Truth(stamp=90.0, seq=0, source="world", robots=(), boxes=[
        m.TruthBox(box_id=b, pose=m.Pose2D(x=p[0], y=p[1], theta=p[2]), length_m=1.0,
                   width_m=0.5) for b, p in poses.items()])


FINAL = truth(b1=(5.024, 2.032, 1.5708 + math.radians(3)),  # 4 cm, 3 deg: delivered
              b2=(4.0, 5.15, -3.1),                       # 15 cm; -3.1 vs 3.1 is 4.6 deg
              b3=(7.0, 6.0, 0.0))                         # 1 m short


def test_rows_against_the_final_truth():
    res = goal_results(SC.goals, FINAL, {"g-b1": 61.5, "g-b2": None, "far": 80.0})
    r1, r2, r3 = res["goals"]
    assert (r1["goal_id"], r1["box"], r1["delivered"]) == ("g-b1", "b1", True)
    assert r1["error_m"] == pytest.approx(0.04)
    assert r1["heading_error_deg"] == pytest.approx(3.0)
    assert r1["time_s"] == 61.5
    assert r2["delivered"] is True and r2["time_s"] is None  # delivered, no time reported
    assert r2["error_m"] == pytest.approx(0.15)
    assert r2["heading_error_deg"] == pytest.approx(math.degrees(2 * math.pi - 6.2))
    # reported delivered at 80 s, but the truth at the end is 1 m short: not delivered
    assert (r3["goal_id"], r3["delivered"], r3["time_s"]) == ("far", False, None)
    assert r3["error_m"] == pytest.approx(1.0) and r3["heading_error_deg"] == 0.0
    assert res["delivered_fraction"] == pytest.approx(2 / 3)
    assert set(r1) == {"goal_id", "box", "delivered", "error_m", "heading_error_deg", "time_s"}


def test_each_tolerance_must_hold():
    g = SC.goal("g-b1")
    just_out = truth(b1=(5.0, 2.0 + 0.0501, 1.5708))
    turned = truth(b1=(5.0, 2.0, 1.5708 + math.radians(5.01)))
    edge = truth(b1=(5.0 + 0.05, 2.0, 1.5708 - math.radians(4.99)))
    assert goal_results([g], just_out)["goals"][0]["delivered"] is False
    assert goal_results([g], turned)["goals"][0]["delivered"] is False
    assert goal_results([g], edge)["goals"][0]["delivered"] is True
    # a box the wrong way round is 180 deg off: its faces are labelled
    flipped = truth(b1=(5.0, 2.0, 1.5708 - math.pi))
    assert goal_results([g], flipped)["goals"][0]["heading_error_deg"] == pytest.approx(180.0)


def test_wire_goals_with_their_truth_box_ids():
    goals = [scenario.goal_message(g, SC, seq=i) for i, g in enumerate(SC.goals)]
    assert all(not g.box_id for g in goals)  # named by `near`
    with pytest.raises(ValueError, match="names no truth box"):
        goal_results(goals, FINAL)
    res = goal_results(goals, FINAL, {"g-b1": 61.5},
                       box_ids={"g-b1": "b1", "g-b2": "b2", "far": "b3"})
    assert res == goal_results(SC.goals, FINAL, {"g-b1": 61.5})
    by_id = m.Goal(stamp=0.0, seq=0, source="cli", goal_id="x", box_id="b3",
                   pose=m.Pose2D(x=7.0, y=6.0, theta=0.0))
    assert goal_results([by_id], FINAL)["goals"][0]["delivered"] is True


def test_no_goals_and_bad_input():
    assert goal_results([], FINAL) == {"goals": [], "delivered_fraction": None}
    with pytest.raises(ValueError, match="no box 'b2' in the truth"):
        goal_results(SC.goals, truth(b1=(0, 0, 0), b3=(0, 0, 0)))
    with pytest.raises(ValueError, match="given twice"):
        goal_results([SC.goals[0], SC.goals[0]], FINAL)


def test_target_and_table():
    t = Target.of(SC.goal("far"))
    assert (t.goal_id, t.box_id, t.pose, t.tolerance_m) == ("far", "b3", (8.0, 6.0, 0.0), 0.05)
    text = goal_table(goal_results(SC.goals, FINAL, {"g-b1": 61.5}))
    lines = text.splitlines()
    assert lines[1].split() == ["g-b1", "b1", "yes", "0.040", "3.0", "61.5"]
    assert lines[3].split()[:3] == ["far", "b3", "no"] and lines[3].endswith("-")
    assert lines[-1] == "delivered: 67 %"
