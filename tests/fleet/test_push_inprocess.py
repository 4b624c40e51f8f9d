"""One goal of scenarios/push.toml pursued in one process: the dispatcher assigns it, a robot
pushes the box there, the map follows the box under one id, nothing touches what it should not."""

from __future__ import annotations

import pytest

from fleet import inprocess
from world_sim.scenario import load
from support import REPO


@pytest.fixture(scope="module")
def run():
    sc = load(REPO / "scenarios" / "push.toml")
    goals = [g for g in sc.goals if g.goal_id == "g-b2"]
    ids_seen: set[str] = set()

    def stop_when(res):
        st = res.goal_status.get("g-b2")
        if st is not None and st.box_id:
            ids_seen.add(st.box_id)
        return st is not None and st.state in ("delivered", "failed")

    res = inprocess.run(sc, duration_s=150.0, coordinator=True, goals=goals, stop_when=stop_when)
    return res, ids_seen


def test_the_box_is_delivered_within_its_tolerance_against_the_truth(run):
    res, _ = run
    st = res.goal_status["g-b2"]
    assert st.state == "delivered", (st.state, st.reason)
    (row,) = res.goal_report()["goals"]
    assert row["delivered"] and row["error_m"] <= 0.05 and row["heading_error_deg"] <= 5.0, row
    assert row["time_s"] is not None and row["time_s"] <= 120.0, row


def test_the_map_follows_the_pushed_box_under_one_id(run):
    res, ids = run
    assert len(ids) == 1, ids
    (box_id,) = ids
    fused = {b.box_id: b for b in res.map.boxes}
    assert box_id in fused  # the same id from start to goal
    b, t = fused[box_id], res.goal_status["g-b2"].pose
    assert abs(b.pose.x - t.x) <= 0.05 and abs(b.pose.y - t.y) <= 0.05
    # No phantom left behind where the box started (the move was tracked, not re-found).
    start = load(REPO / "scenarios" / "push.toml").box("b2").pose
    near_start = [f for f in res.map.boxes
                  if abs(f.pose.x - start[0]) < 0.3 and abs(f.pose.y - start[1]) < 0.3]
    assert near_start == []


def test_no_robot_touched_another_or_a_wall_and_the_box_no_wall(run):
    res, _ = run
    assert res.contact_counter.summary() == {"robot_robot": 0, "robot_wall": 0,
                                             "box_obstacle": 0}


def test_the_pushing_robot_reported_its_phases_and_stood_down(run):
    res, _ = run
    (rid,) = [rid for rid, c in res.cores.items() if c.counters.get("pushed_box_fits", 0)]
    core = res.cores[rid]
    assert core.counters["pushed_box_fits"] >= 100
    assert core.tasks.phase in ("done", "idle")
