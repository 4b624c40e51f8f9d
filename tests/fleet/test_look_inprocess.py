"""A goal that names its box by where it is, for a box the robots have not measured there: the
dispatcher sends a robot to look (robots/look.py), which finds it and then pushes it. The box
is the dense world's b08, labelled on its two end faces only (scenarios/dense_push.toml). With
no look, one robot, r5, exploring near it measured it twice in 300 s but never twice within the
minute the map keeps a box seen once, so the map never had it and the goal failed when its
300 s of find grace ran out."""

from __future__ import annotations

import pytest

from fleet import inprocess
from world_sim.scenario import load
from support import REPO

GOAL = "g-b08"


@pytest.fixture(scope="module")
def run():
    sc = load(REPO / "scenarios" / "dense_push.toml")
    goals = tuple(g for g in sc.goals if g.goal_id == GOAL)
    sc = sc.replace(robots=tuple(r for r in sc.robots if r.robot_id == "r5"),
                    boxes=tuple(b for b in sc.boxes if b.box_id == "b08"), goals=goals, seed=1)
    reasons: list[str] = []
    phases: list[str] = []

    def stop_when(res):
        st = res.goal_status.get(GOAL)
        if st is not None and (not reasons or reasons[-1] != st.reason):
            reasons.append(st.reason)
        ph = res.cores["r5"].tasks.phase
        if not phases or phases[-1] != ph:
            phases.append(ph)
        return st is not None and st.state in ("delivered", "failed")

    res = inprocess.run(sc, duration_s=200.0, coordinator=True, stop_when=stop_when)
    return res, reasons, phases


def test_the_robot_sent_to_look_finds_the_box_and_delivers_it(run):
    res, _, _ = run
    st = res.goal_status[GOAL]
    assert st.state == "delivered", (st.state, st.reason)
    (row,) = res.goal_report()["goals"]
    assert row["delivered"] and row["error_m"] <= 0.05 and row["heading_error_deg"] <= 5.0, row
    assert row["time_s"] <= 160.0, row  # 103 s here; the find grace alone is 300 s


def test_the_goal_said_who_looked_and_the_robot_looked_before_it_pushed(run):
    res, reasons, phases = run
    assert "no box within 0.5 m of (8.5, 8.5); r5 looks for it" in reasons
    assert phases[:3] == ["idle", "look", "approach"], phases
    assert "push" in phases
    assert res.cores["r5"].counters["observations"] >= 2  # two faces: the map has the box


def test_nothing_touched_what_it_should_not(run):
    res, _, _ = run
    assert res.contact_counter.summary() == {"robot_robot": 0, "robot_wall": 0,
                                             "box_obstacle": 0}
