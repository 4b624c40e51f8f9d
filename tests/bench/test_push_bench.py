"""``boxpush bench push``: one run of the kill case in process (a pusher killed the moment it is
seen pushing: its box re-assigned, the goals still delivered), and the table's verdicts."""

from __future__ import annotations

import json
import subprocess
import sys

from bench import push
from support import REPO


def test_a_killed_pusher_leaves_its_box_to_another_and_the_goals_are_delivered():
    # Seed 1 (in process: the same run on any machine): r3 is killed pushing b3 at 14.85 s,
    # b3 is finished by another robot, and so are b1, b2 and b4 (the >= 90 % target).
    r = push.run_inprocess(push.CASES["kill"], seed=1)
    assert len(r["killed"]) == 1, r["killed"]
    victim, at = r["killed"][0]["robot_id"], r["killed"][0]["at_s"]
    goals = {g["goal_id"]: g for g in r["goals"]}
    mine = goals["g-b3"]
    assert mine["delivered"] and mine["time_s"] > at, (victim, mine)
    assert mine["error_m"] <= 0.05 and mine["heading_error_deg"] <= 5.0, mine
    assert r["delivered_fraction"] >= 0.9, r["goals"]
    assert r["contacts"]["robot_robot"] == 0, r["contact_events"]
    assert all(e["kind"] != "robot_robot" for e in r["contact_events"])
    s = push.summarise(push.CASES["kill"], [r])
    assert s["pass"]["robot_robot"]
    assert s["tick_ms"]["n"] > 1000 and s["tick_ms"]["p95"] is not None
    assert "kill" in push.table([s])


def test_the_survivor_finishes_a_box_its_dying_team_mate_rolled_on_unseen():
    # kill-two, seed 2: r1 is killed 0.6 s into its push and rolls on 0.19 m with b1 before its
    # drive times out. The map kept the box where the push left it; the survivor's tracker
    # took the box up again only once the map's updates stopped clearing its corner fits, and
    # the wreck, left at its last pose, had a gap at the face it was flush with, into which
    # the planner turned the box (it jammed: "the way to the box has been blocked for 30 s").
    case = push.CASES["kill-two"]
    sc = case.scenario()
    assert [r.robot_id for r in sc.robots] == ["r1", "r2"]
    assert [g.goal_id for g in sc.goals] == ["g-b1"] and [b.box_id for b in sc.boxes] == ["b1"]
    r = push.run_inprocess(case, seed=2)
    assert [k["robot_id"] for k in r["killed"]] == ["r1"]
    (g,) = r["goals"]
    assert g["delivered"] and g["error_m"] <= 0.05 and g["heading_error_deg"] <= 5.0, g
    assert r["contact_events"] == [], r["contact_events"]


def test_bad_cases_are_refused_with_the_list():
    out = subprocess.run([sys.executable, "-m", "fleet.cli", "bench", "push", "--cases", "nope"],
                         capture_output=True, text=True, cwd=REPO, timeout=60)
    assert out.returncode == 2 and "unknown nope" in out.stderr and "default" in out.stderr


def test_a_bad_kill_delay_is_refused():
    out = subprocess.run([sys.executable, "-m", "fleet.cli", "bench", "push", "--cases", "kill",
                          "--kill-after", "-1"], capture_output=True, text=True, cwd=REPO,
                         timeout=60)
    assert out.returncode == 2 and "--kill-after -1.0: must be" in out.stderr


def test_summaries_count_goals_contacts_and_targets():
    run = {"goals": [{"goal_id": "g1", "delivered": True, "time_s": 50.0},
                     {"goal_id": "g2", "delivered": False, "time_s": None, "reason": "no path"}],
           "contacts": {"robot_robot": 1, "robot_wall": 0, "box_obstacle": 2},
           "tick_s": [0.001] * 99 + [0.5], "force_n": [20.0, 30.0], "wall_s": 1.0}
    s = push.summarise(push.CASES["default"], [run])
    assert s["delivered_fraction"] == 0.5 and s["time_to_deliver_s"]["median"] == 50.0
    assert s["contacts"] == {"robot_robot": 1, "robot_wall": 0, "box_obstacle": 2}
    assert s["pass"] == {"delivered": False, "robot_robot": False, "tick": True}
    assert s["failed"] == ["g2: no path"]
    json.dumps(s)


def test_a_real_process_run_without_ticks_keeps_the_table_in_columns():
    # --processes measures no task ticks or forces: their columns show "-", right-aligned.
    run = {"goals": [{"goal_id": "g1", "delivered": True, "time_s": 50.0}],
           "contacts": {"robot_robot": 0, "robot_wall": 0, "box_obstacle": 0},
           "tick_s": [], "force_n": [], "wall_s": 1.0}
    header, row = push.table([push.summarise(push.CASES["heavy"], [run])]).splitlines()[:2]
    assert row.index("delivered:") == header.index("targets")
    assert row.split()[-7:-3] == ["-", "-", "-", "-"]
    assert row.split()[-1] == "tick:-"  # not measured, so neither passed nor failed
