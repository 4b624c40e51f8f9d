"""The dispatcher's pure core: resolve and refuse, team size, optimal assignment, tasks, progress,
impatience, persistence. Closed-form scenarios in sim time; no zenoh."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np

from coordinator.dispatch import DispatchParams, Dispatcher
from protocol import messages as msgs

LOADS = {"small": 6.0, "big": 20.0}


def box(bid, x, y, th=0.0, state="confirmed", kind="small", L=0.4, W=0.3, known=True, cov=None):
    return msgs.FusedBox(stamp=0.0, seq=1, source="coordinator", box_id=bid,
                         pose=msgs.PoseCov.from_arrays([x, y, th],
                                                       np.eye(3) * 1e-4 if cov is None else cov),
                         state=state, heading_known=known,
                         size=msgs.BoxSize(box_type=kind, length_m=L, width_m=W))


def goal(gid, x=5.0, y=5.0, th=0.0, box_id="", near=(), cancel=False, **kw):
    return msgs.Goal(stamp=0.0, seq=1, source="user", goal_id=gid, box_id=box_id,
                     near=tuple(near), pose=msgs.Pose2D(x=x, y=y, theta=th), cancel=cancel, **kw)


def prog(rid, t, phase="idle", ready=True, gid="", bid="", reason="", force=10.0, loads=LOADS):
    return msgs.TaskProgress(stamp=t, seq=1, source=rid, robot_id=rid, goal_id=gid, box_id=bid,
                             phase=phase, reason=reason, push_force_n=force,
                             box_loads_n=dict(loads), ready=ready)


def rpose(rid, t, x, y, loc="tracking"):
    return msgs.RobotPose(stamp=t, seq=1, source=rid, robot_id=rid,
                          pose=msgs.PoseCov.from_arrays([x, y, 0.0], np.eye(3) * 1e-4),
                          localisation=loc)


class World:
    """A dispatcher with robots at fixed places that report every tick."""

    def __init__(self, robots: dict[str, tuple[float, float]], boxes=(), params=None):
        self.d = Dispatcher(params or DispatchParams())
        self.at = dict(robots)
        self.phase = {r: ("idle", True, "", "") for r in robots}  # phase, ready, goal, reason
        self.silent: set[str] = set()
        self.loc = {r: "tracking" for r in robots}
        self.map = list(boxes)
        self.d.boxes(self.map, 0.0)
        self.t = 0.0
        self.tasks: dict[str, msgs.Task] = {}
        self.status: dict[str, msgs.GoalStatus] = {}

    def set(self, rid, phase, ready=False, gid=None, reason=""):
        g = gid if gid is not None else self.tasks[rid].goal_id
        self.phase[rid] = (phase, ready, g, reason)

    def step(self, dt=0.5, n=1):
        out = []
        for _ in range(n):
            self.t += dt
            for r in sorted(self.at):
                if r in self.silent:
                    continue
                ph, ready, g, why = self.phase[r]
                self.d.progress(prog(r, self.t, ph, ready, g, reason=why))
                self.d.robot_pose(rpose(r, self.t, *self.at[r], loc=self.loc[r]))
            self.d.boxes(self.map, self.t)
            tasks, sts = self.d.tick(self.t)
            for t in tasks:
                self.tasks[t.robot_id] = t
            for s in sts:
                self.status[s.goal_id] = s
            out.append((tasks, sts))
        return out

    def goal(self, g):
        self.d.goal(g, self.t)

    def team(self, gid):
        return self.status[gid].robots

    def accept(self):
        """Every robot with a task reports approach (busy, not ready)."""
        for r, t in self.tasks.items():
            if t.goal_id:
                self.set(r, "approach")
            else:
                self.phase[r] = ("idle", True, "", "")


# --- resolve and refuse ----------------------------------------------------------------------


def test_unknown_box_waits_then_fails_after_the_grace():
    w = World({"r1": (0, 0)})
    w.goal(goal("g1", box_id="m9"))
    w.step()
    assert w.status["g1"].state == "pending"
    assert w.status["g1"].reason == "no box 'm9' in the map"
    w.step(dt=1.0, n=18)
    assert w.status["g1"].state == "pending"
    w.step(dt=1.0, n=2)
    assert w.status["g1"].state == "failed"
    assert w.status["g1"].reason == "no box 'm9' in the map after 20 s"


def test_box_arriving_in_the_map_within_the_grace_is_used():
    w = World({"r1": (0, 0)})
    w.goal(goal("g1", box_id="m1"))
    w.step(n=4)
    w.map = [box("m1", 1, 0)]
    w.step()
    assert w.status["g1"].state == "assigned" and w.status["g1"].box_id == "m1"
    assert w.tasks["r1"].goal_id == "g1" and w.tasks["r1"].go


def test_near_takes_the_nearest_confirmed_box_and_refuses_when_none():
    w = World({"r1": (0, 0)}, [box("m1", 3.3, 2.0), box("m2", 3.1, 2.0),
                              box("m3", 3.0, 2.05, state="tentative")])
    w.goal(goal("g1", near=(3.0, 2.0)))
    w.goal(goal("g2", near=(3.0, 5.0), x=8.0))
    w.step()
    assert w.status["g1"].box_id == "m2"
    w.step(dt=1.0, n=280)  # a box named by where it is may not be found yet: 300 s of grace
    assert w.status["g2"].state == "pending"
    w.step(dt=1.0, n=20)
    assert w.status["g2"].state == "failed"
    assert w.status["g2"].reason == "no box within 0.5 m of (3, 5) after 300 s"


def test_a_target_overlapping_another_box_fails_at_once():
    w = World({"r1": (0, 0)}, [box("m1", 1, 0), box("m2", 4, 4)])
    w.goal(goal("g1", box_id="m1", x=4.2, y=4.1))
    s = w.d.statuses()[0]
    assert s.state == "failed" and "overlaps box m2" in s.reason
    w.goal(goal("g2", box_id="m1", x=4.0, y=4.4))  # 0.3 wide boxes: 0.4 apart clear
    assert w.d.statuses()[1].state == "pending"


def test_never_two_goals_on_one_box():
    w = World({"r1": (0, 0), "r2": (1, 1)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1"))
    w.goal(goal("g2", near=(1.0, 0.1), x=7.0))
    w.step()
    assert w.status["g2"].state == "failed" and w.status["g2"].reason == "m1 already has goal g1"
    assert w.status["g1"].state == "assigned"


def test_a_target_overlapping_another_goals_target_fails():
    w = World({"r1": (0, 0)}, [box("m1", 1, 0), box("m2", 2, 0)])
    w.goal(goal("g1", box_id="m1", x=5.0, y=5.0))
    w.goal(goal("g2", box_id="m2", x=5.1, y=5.1))
    s = w.d.statuses()[1]
    assert s.state == "failed" and s.reason == "target (5.1, 5.1) overlaps the target of goal g1"


def test_cancelling_an_unknown_goal_is_recorded():
    w = World({"r1": (0, 0)})
    w.goal(goal("g7", cancel=True))
    w.step()
    assert w.status["g7"].state == "cancelled"


def test_cancel_stands_the_team_down():
    w = World({"r1": (0, 0)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1"))
    w.step()
    assert w.tasks["r1"].goal_id == "g1"
    w.accept()
    w.step()
    w.goal(goal("g1", cancel=True))
    w.step()
    assert w.status["g1"].state == "cancelled" and w.status["g1"].robots == ()
    assert w.tasks["r1"].goal_id == "" and w.tasks["r1"].robot_id == "r1"


def test_a_goal_with_the_same_id_re_plans():
    w = World({"r1": (0, 0)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1", x=5.0))
    w.step()
    w.accept()
    w.step()
    w.goal(goal("g1", box_id="m1", x=6.0))
    tasks, _ = w.step()[0]
    (t,) = [t for t in tasks if t.robot_id == "r1"]
    assert t.goal_id == "g1" and t.target.x == 6.0
    assert w.status["g1"].state == "assigned"


def test_a_goal_replaced_with_another_box_moves_the_team():
    w = World({"r1": (0, 0)}, [box("m1", 1, 0), box("m2", -1, 0)])
    w.goal(goal("g1", box_id="m1"))
    w.step()
    w.accept()
    w.step()
    w.goal(goal("g1", box_id="m2"))
    w.step()
    assert w.tasks["r1"].goal_id == "g1" and w.tasks["r1"].box_id == "m2"
    assert w.status["g1"].box_id == "m2" and w.status["g1"].robots == ("r1",)


def test_a_robot_still_reporting_a_goal_it_lost_is_stood_down_again():
    w = World({"r1": (0, 0)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1"))
    w.step()
    w.accept()
    w.goal(goal("g1", cancel=True))
    w.step()
    assert w.tasks["r1"].goal_id == ""
    resent = [t for tasks, _ in w.step(dt=0.5, n=4) for t in tasks]  # it missed the stand-down
    assert [t.goal_id for t in resent] == [""]
    w.phase["r1"] = ("idle", True, "", "")
    assert not [t for tasks, _ in w.step(dt=0.5, n=8) for t in tasks]


# --- team size and assignment ----------------------------------------------------------------


def test_team_size_from_loads_and_forces():
    w = World({f"r{i}": (i, 0) for i in range(1, 5)},
              [box("m1", 1, 1), box("m2", 3, 3, kind="big"), box("m3", 5, 5, kind="odd")])
    w.goal(goal("g1", box_id="m1", x=1, y=8))
    w.goal(goal("g2", box_id="m2", x=3, y=8))
    w.goal(goal("g3", box_id="m3", x=8, y=1))
    w.step()
    # 6 / (0.8 x 10) -> 1; 20 / 8 -> 3; an unknown kind takes the largest load known -> 3
    assert [w.status[g].needs_robots for g in ("g1", "g2", "g3")] == [1, 3, 3]
    # 4 robots: g1 (1) and one of the 3-robot goals start; the other waits
    started = [g for g in ("g1", "g2", "g3") if w.status[g].state == "assigned"]
    assert "g1" in started and len(started) == 2
    waiting = [g for g in ("g2", "g3") if g not in started][0]
    assert w.status[waiting].reason.startswith("waiting for 3 free robots")


def test_assignment_minimises_total_distance_and_is_deterministic():
    def run():
        w = World({"rb": (0, 0), "ra": (10, 0)}, [box("m1", 9, 0), box("m2", 1, 0)])
        w.goal(goal("g1", box_id="m1", x=9, y=5))
        w.goal(goal("g2", box_id="m2", x=1, y=5))
        tasks, sts = w.step()[0]
        return [(t.robot_id, t.goal_id, t.team, t.slot, t.go) for t in tasks], \
            [(s.goal_id, s.robots) for s in sts]
    a = run()
    assert a == run()
    assert ("ra", "g1", ("ra",), 0, True) in a[0] and ("rb", "g2", ("rb",), 0, True) in a[0]


def test_a_goal_that_cannot_be_filled_gives_its_robots_to_others():
    w = World({"r1": (3, 0), "r2": (0, 10)}, [box("big", 3, 0.5, kind="big"), box("m1", 0, 9)])
    w.goal(goal("g1", box_id="big", x=3, y=5))   # needs 3: only 2 robots
    w.goal(goal("g2", box_id="m1", x=5, y=9))
    w.step()
    assert w.status["g1"].state == "pending"
    assert w.status["g1"].reason == "waiting for 3 free robots (2 free)"
    assert w.status["g2"].robots == ("r2",)  # the nearer one; r1 stays free
    assert "r1" not in w.tasks


def test_team_waits_for_every_member_then_goes():
    w = World({"r2": (0, 0), "r1": (1, 0), "r3": (9, 9)},
              [box("m1", 0.5, 1, kind="mid")])
    w.d.progress(prog("r9", 0.0, ready=False, loads={"mid": 12.0}))  # a robot that knows "mid"
    w.goal(goal("g1", box_id="m1", x=0.5, y=6))
    w.step()
    assert w.status["g1"].needs_robots == 2 and w.status["g1"].robots == ("r1", "r2")
    t1, t2 = w.tasks["r1"], w.tasks["r2"]
    assert (t1.team, t1.slot, t2.slot) == (("r1", "r2"), 0, 1)
    assert not t1.go and not t2.go
    w.accept()
    w.set("r1", "wait")
    w.step()
    assert not w.tasks["r1"].go
    w.set("r2", "wait")
    tasks, _ = w.step()[0]
    assert {t.robot_id for t in tasks} == {"r1", "r2"} and all(t.go for t in tasks)
    w.set("r1", "push")
    w.step()
    assert w.status["g1"].state == "pushing"


def test_tasks_are_refreshed_every_2_s_and_re_sent_when_the_box_moves():
    w = World({"r1": (0, 0)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1"))
    w.step(dt=0.5)
    w.accept()
    sent = [bool([t for t in tasks if t.robot_id == "r1"]) for tasks, _ in w.step(dt=0.5, n=8)]
    assert sent == [False, False, False, True, False, False, False, True]
    w.map = [box("m1", 1.02, 0)]
    assert not w.step()[0][0]  # 2 cm: not a move
    w.map = [box("m1", 1.1, 0)]
    (t,) = w.step()[0][0]
    assert math.isclose(t.box_pose.x, 1.1)
    seqs = [t.seq for t in w.step(dt=2.0, n=3) for t in t[0]]
    assert seqs == sorted(seqs) and len(set(seqs)) == 3


# --- progress -> goal state ------------------------------------------------------------------


def test_delivered_needs_the_map_inside_the_tolerance_and_a_done():
    w = World({"r1": (0, 0)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1", x=3.0, y=0.0, tolerance_m=0.05, tolerance_deg=5.0))
    w.step()
    assert math.isclose(w.status["g1"].error_m, 2.0)
    w.accept()
    w.set("r1", "push")
    w.step()
    assert w.status["g1"].state == "pushing"
    w.set("r1", "done")
    w.step()
    assert w.status["g1"].state == "pushing"  # the map does not agree yet
    w.map = [box("m1", 2.97, 0.0, th=0.05)]
    w.step()
    s = w.status["g1"]
    assert s.state == "delivered" and s.delivered_s == w.t and s.robots == ()
    assert s.error_m < 0.05 and math.isclose(s.heading_error_deg, math.degrees(0.05))
    assert w.tasks["r1"].goal_id == ""


def test_delivered_needs_a_map_covariance_that_can_tell():
    # Heavy seed 2: the map's box, fed by pushers whose poses had slipped, was 2.3 cm from the
    # target with a 4.9 cm deviation along the push; the truth was 8 cm off, yet delivered.
    w = World({"r1": (0, 0)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1", x=3.0, y=0.0, tolerance_m=0.05, tolerance_deg=5.0))
    w.step()
    w.accept()
    w.set("r1", "done")
    w.map = [box("m1", 2.98, 0.0, cov=np.diag([0.018, 0.049, 0.01]) ** 2)]
    w.step()
    assert w.status["g1"].state != "delivered"
    w.map = [box("m1", 2.98, 0.0, cov=np.diag([0.005, 0.02, 0.04]) ** 2)]  # heading 2.3 deg
    w.step()
    assert w.status["g1"].state == "delivered"


def test_a_member_done_while_the_map_disagrees_stands_the_team_down():
    # Done by its own estimate, not by the map's (a member's estimate off, or a team mate
    # still at work waiting for a go that needs the done one): after reform_s the team is
    # stood down without blame, and the goal is given again once robots report ready, from
    # the map's pose of the box.
    w = World({"r1": (0, 0)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1", x=3.0, y=0.0))
    w.step()
    w.accept()
    w.set("r1", "push")
    w.step()
    w.set("r1", "done")
    w.map = [box("m1", 2.9, 0.0)]
    w.step(n=19)
    assert w.status["g1"].state == "pushing" and w.tasks["r1"].goal_id == "g1"
    w.step(n=2)
    s = w.status["g1"]
    assert s.state == "pending" and s.robots == ()
    assert any(e.startswith("g1: team stood down: r1 done but the map has m1 0.100 m")
               for e in w.d.events)
    assert w.tasks["r1"].goal_id == ""
    w.phase["r1"] = ("idle", True, "", "")
    w.step(n=2)
    t = w.tasks["r1"]
    assert t.goal_id == "g1" and math.isclose(t.box_pose.x, 2.9)
    assert w.d.goals["g1"].attempts == 0


def test_heading_ambiguous_by_pi_when_the_map_does_not_know_it():
    w = World({"r1": (0, 0)}, [box("m1", 3.0, 0.0, th=math.pi - 0.01, known=False)])
    w.goal(goal("g1", box_id="m1", x=3.0, y=0.0))
    w.step()
    assert w.status["g1"].heading_error_deg < 1.0


# --- impatience ------------------------------------------------------------------------------


def test_a_silent_member_is_dropped_barred_and_replaced():
    w = World({"r1": (0, 0), "r2": (5, 0)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1"))
    w.step()
    assert w.team("g1") == ("r1",)
    w.accept()
    w.silent.add("r1")
    w.step(dt=0.5, n=6)
    assert w.team("g1") == ("r1",)
    w.step(dt=0.5, n=1)  # 3.5 s silent
    assert w.team("g1") == ("r2",) and w.status["g1"].state == "assigned"
    assert w.d.goals["g1"].barred["r1"] == w.t + 60.0
    w.silent.clear()
    w.phase["r2"] = ("failed", False, "g1", "wheel fault")
    w.phase["r1"] = ("idle", True, "", "")
    w.step()
    # r1 barred, r2 failed: a bar hands the goal to others, and there are none left, so it
    # is lifted rather than holding the goal for 60 s; the attempts stay counted.
    assert w.team("g1") == ("r1",) and w.d.goals["g1"].barred == {}
    assert w.d.goals["g1"].attempts == 2
    assert any("bar on r1, r2 lifted" in e for e in w.d.events)


def test_a_bar_holds_while_another_robot_could_take_the_goal():
    w = World({"r1": (0, 0), "r2": (5, 0), "r3": (9, 0)}, [box("m1", 1, 0), box("m2", 9, 3)])
    w.goal(goal("g1", box_id="m1"))
    w.goal(goal("g2", x=9.0, y=6.0, box_id="m2"))
    w.step()
    assert w.team("g1") == ("r1",) and w.team("g2") == ("r3",)
    w.accept()
    w.set("r1", "failed", reason="the way to the box has been blocked for 30 s")
    w.step()
    assert w.team("g1") == ("r2",)
    w.accept()
    w.set("r2", "failed", reason="the way to the box has been blocked for 30 s")
    w.phase["r1"] = ("idle", True, "", "")
    w.step()
    # r3, busy on g2, may take g1 once it is free: the bars on r1 and r2 stay
    assert w.status["g1"].state == "pending" and set(w.d.goals["g1"].barred) == {"r1", "r2"}


def test_stalled_lost_and_gone_members_and_the_attempt_limit():
    p = DispatchParams(bar_s=1000.0)
    w = World({"r1": (0, 0), "r2": (2, 0), "r3": (4, 0), "r4": (6, 0)}, [box("m1", 1, 0)], p)
    w.goal(goal("g1", box_id="m1"))
    w.step()
    assert w.team("g1") == ("r1",)
    w.accept()
    w.set("r1", "stalled", reason="box does not move")
    w.step()
    assert w.team("g1") == ("r2", "r3")  # a lone stall grows the team to 2
    assert w.d.goals["g1"].reasons == ["r1 stalled: box does not move"]
    w.phase["r1"] = ("idle", True, "", "")
    w.accept()
    w.loc["r2"] = "lost"
    w.step(dt=1.0, n=9)  # lost for 8 s: not yet
    assert w.team("g1") == ("r2", "r3")
    w.step(dt=1.0)
    assert w.team("g1") == ("r3", "r4") and "r2 lost for" in w.d.goals["g1"].reasons[-1]
    w.accept()
    w.silent.add("r4")
    w.d.robot_gone("r4", w.t)
    w.step()
    # A robot that died is a fault of the fleet, not an attempt of the goal: it goes on, with
    # the others (r1's and r2's bars lifted: only r3 was left unbarred, and it needs two).
    g = w.d.goals["g1"]
    assert g.attempts == 2 and "r4 left" in g.reasons[-1], g.reasons
    assert w.status["g1"].state == "assigned" and "r4" not in w.team("g1")
    w.accept()
    w.step(dt=1.0)
    w.set(w.team("g1")[0], "failed", reason="no contact")
    w.step()
    s = w.status["g1"]
    assert s.state == "failed" and s.reason.startswith("gave up after 3 attempts")
    assert "r4 left" in s.reason and w.tasks["r3"].goal_id == ""


def test_a_member_that_never_takes_its_task_is_dropped():
    w = World({"r1": (0, 0), "r2": (3, 0)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1"))
    w.step()
    assert w.team("g1") == ("r1",)
    w.phase["r1"] = ("idle", False, "", "")  # it keeps saying idle: it never read the task
    w.step(dt=1.0, n=5)
    assert w.team("g1") == ("r1",)
    w.step(dt=1.0)
    assert w.team("g1") == ("r2",) and "r1 has not taken the task" in w.d.goals["g1"].reasons[0]


def test_a_box_beyond_the_largest_team_fails():
    w = World({"r1": (0, 0)}, [box("m1", 1, 0, kind="big")], DispatchParams(max_team=2))
    w.goal(goal("g1", box_id="m1"))
    w.step()
    assert w.status["g1"].state == "failed"
    assert w.status["g1"].reason == "m1 needs 3 robots; a team has at most 2"


def test_no_path_fails_the_goal_with_the_robots_reason():
    w = World({"r1": (0, 0)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1"))
    w.step()
    w.set("r1", "failed", reason="no path to the contact point")
    w.step()
    s = w.status["g1"]
    assert s.state == "failed" and s.reason == "no path to the contact point"
    assert w.tasks["r1"].goal_id == ""


def test_resize_when_the_load_is_learned_after_the_assignment():
    w = World({"r1": (0, 0), "r2": (2, 0)}, [box("m1", 1, 0, kind="mid")])
    w.d.progress(prog("r1", 0.0, loads={}))
    w.d.progress(prog("r2", 0.0, loads={}))
    w.goal(goal("g1", box_id="m1"))
    d = w.d
    d.robot_pose(rpose("r1", 0.0, 0, 0))
    d.robot_pose(rpose("r2", 0.0, 2, 0))
    d.boxes(w.map, 0.0)
    tasks, sts = d.tick(0.0)
    assert [t.robot_id for t in tasks] == ["r1"] and sts[0].needs_robots == 1
    # a robot now says a "mid" box takes 12 N: two robots; r1 stalls alone
    d.progress(prog("r1", 0.5, "stalled", ready=False, gid="g1", loads={"mid": 12.0}))
    d.progress(prog("r2", 0.5, loads={"mid": 12.0}))
    tasks, sts = d.tick(0.5)
    assert sts[0].needs_robots == 2 and d.goals["g1"].barred == {}
    assert d.goals["g1"].attempts == 0


def test_reports_from_before_the_team_settled_do_not_count():
    w = World({"r1": (0, 0)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1"))
    w.step()
    formed = w.t
    # a stall the robot reports before it has read its task
    w.d.progress(prog("r1", formed + 0.2, "stalled", ready=False, gid="g1"))
    w.d.tick(formed + 0.2)
    assert w.d.statuses()[0].robots == ("r1",) and w.d.goals["g1"].attempts == 0


def test_a_restarted_world_clock_keeps_teams_and_grace():
    w = World({"r1": (0, 0)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1"))
    w.goal(goal("g2", box_id="m9"))
    w.step()
    w.accept()
    w.step(dt=1.0, n=100)
    assert w.status["g1"].robots == ("r1",) and w.status["g2"].state == "failed"
    w.goal(goal("g3", box_id="m8"))
    w.t = 0.0  # the world restarts at 0
    w.step(dt=1.0, n=10)
    assert w.status["g1"].robots == ("r1",) and w.status["g1"].state == "assigned"
    assert w.status["g3"].state == "pending"  # 10 s of its 20 s grace
    assert any("sim clock went back" in e for e in w.d.drain_events())


# --- robustness and persistence --------------------------------------------------------------


def test_bad_input_never_raises():
    d = Dispatcher()
    d.progress(None)
    d.robot_pose(object())
    d.boxes([None], 1.0)
    d.goal(None, 1.0)
    assert d.tick(2.0) == ([], []) and d.errors == 4


def test_goals_survive_a_restart():
    w = World({"r1": (0, 0), "r2": (5, 0)}, [box("m1", 1, 0), box("m2", 5, 1)])
    w.goal(goal("g1", box_id="m1"))
    w.goal(goal("g2", box_id="m9"))
    w.step()
    w.accept()
    w.silent.add("r2")
    w.step()
    doc = json.loads(json.dumps(w.d.to_doc()))
    d2 = Dispatcher.from_doc(doc)
    assert [s.state for s in d2.statuses()] == ["assigned", "pending"]
    assert d2.statuses()[0].robots == ("r1",)
    w.d = d2
    w.step()
    assert w.status["g1"].robots == ("r1",) and w.tasks["r1"].goal_id == "g1"
    w.step(dt=1.0, n=20)
    assert w.status["g2"].state == "failed"


def test_the_same_inputs_in_another_order_give_the_same_tasks():
    def run(order):
        d = Dispatcher()
        robots = {"r1": (0, 0), "r2": (0, 0), "r3": (4, 0), "r4": (4, 0)}  # ties on purpose
        boxes = [box("m1", 2, 1), box("m2", 2, -1, kind="mid")]
        for rid in (sorted(robots) if order else sorted(robots, reverse=True)):
            d.progress(prog(rid, 1.0, loads={"small": 6.0, "mid": 12.0}))
            d.robot_pose(rpose(rid, 1.0, *robots[rid]))
        d.boxes(boxes if order else boxes[::-1], 1.0)
        for g in ([goal("g1", box_id="m1", y=6), goal("g2", box_id="m2", y=-6)][::1 if order
                                                                                  else -1]):
            d.goal(g, 1.0)
        tasks, _ = d.tick(1.0)
        return sorted((t.robot_id, t.goal_id, t.team, t.slot, t.go) for t in tasks)
    a = run(True)
    assert a == run(False) and len(a) == 3


def test_rotated_footprints_overlap_only_when_they_do():
    w = World({"r1": (0, 0)}, [box("m1", 0, 0), box("m2", 3, 3, L=1.0, W=0.2)])
    # a 0.4 x 0.3 box at 45 deg, its centre 0.33 m from m2's along m2's long axis: overlaps
    w.goal(goal("g1", box_id="m1", x=3.33, y=3.0, th=math.pi / 4))
    assert w.d.statuses()[0].state == "failed"
    # the same beside m2's thin side, 0.4 m off its axis: clear (half-diagonal 0.25 + 0.1)
    w.goal(goal("g2", box_id="m1", x=3.0, y=3.4, th=math.pi / 4))
    assert w.d.statuses()[1].state == "pending"


def test_a_box_the_map_renamed_keeps_its_goal_and_team():
    # The map merged two tracks of the pushed box and kept the other id: the goal follows it.
    w = World({"r1": (0, 0)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1"))
    w.step()
    assert w.status["g1"].state == "assigned" and w.tasks["r1"].box_id == "m1"
    w.map = [box("m7", 1.1, 0.05)]
    w.step()
    assert w.status["g1"].box_id == "m7" and w.status["g1"].state != "failed"
    assert w.tasks["r1"].goal_id == "g1" and w.tasks["r1"].box_id == "m7"


def test_a_goal_with_a_heading_waits_for_the_map_to_know_the_boxs_heading():
    w = World({"r1": (0, 0)}, [box("m1", 1, 0, known=False)])
    w.goal(goal("g1", box_id="m1"))
    w.step(n=3)
    assert w.status["g1"].state == "pending" and "heading" in w.status["g1"].reason
    w.map = [box("m1", 1, 0)]
    w.step()
    assert w.status["g1"].state == "assigned"


def test_a_robot_that_left_beside_the_box_is_an_obstacle_in_the_next_task():
    w = World({"r1": (0, 0), "r2": (5, 5)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1"))
    w.step()
    (pusher,) = w.status["g1"].robots
    other = "r2" if pusher == "r1" else "r1"
    assert w.tasks[pusher].avoid == ()
    w.accept()
    w.silent.add(pusher)
    w.d.robot_gone(pusher, w.t)
    w.step(n=3)
    t = w.tasks[other]
    assert t.goal_id == "g1" and len(t.avoid) == 1
    assert (t.avoid[0].x, t.avoid[0].y) == w.at[pusher]


def test_a_team_grown_by_a_stall_beyond_the_fleet_tries_again_with_what_there_is():
    # The lone robot stalls (the box was blocked, say): the team would grow to two, but there
    # is no second robot, so the goal goes back to the one there is instead of waiting forever.
    w = World({"r1": (0, 0)}, [box("m1", 1, 0)])
    w.goal(goal("g1", box_id="m1"))
    w.step()
    assert w.team("g1") == ("r1",)
    w.accept()
    w.step(n=2)
    w.set("r1", "stalled", reason="the box moved 0.000 m")
    w.step(n=2)
    w.phase["r1"] = ("idle", True, "", "")
    w.step(dt=1.0, n=2)  # its bar lifted at once: no other robot could take the goal
    assert w.status["g1"].state == "assigned", w.status["g1"].reason
    assert w.team("g1") == ("r1",) and w.status["g1"].needs_robots == 1


def test_a_team_goal_that_waited_long_holds_the_robots_that_come_free():
    """Without the hold, the 3-robot goal would wait for good while one-robot goals take each
    robot that comes free."""
    w = World({"r1": (0, 0), "r2": (1, 0), "r3": (2, 0)},
              [box("m1", 0, 1), box("big", 5, 5, kind="big"), box("m3", 1, 1), box("m4", 2, 1)])
    starve = w.d.params.starve_s
    w.goal(goal("g1", box_id="m1", x=0, y=8))
    w.goal(goal("g2", box_id="big", x=5, y=8))  # needs 3
    w.step()
    w.accept()
    assert w.status["g1"].state == "assigned" and w.status["g2"].state == "pending"
    w.goal(goal("g3", box_id="m3", x=3, y=8))  # young g2: g3 may take a free robot
    w.step()
    w.accept()
    assert w.status["g3"].state == "assigned"
    w.step(n=int(starve / 0.5))
    w.goal(goal("g4", box_id="m4", x=7, y=8))  # g2 has waited starve_s: g4 waits behind it
    w.step()
    assert w.status["g4"].state == "pending"
    assert w.status["g4"].reason == "waiting behind g2, which needs 3 robots"
    free = [r for r in w.at if not w.tasks.get(r) or not w.tasks[r].goal_id]
    assert len(free) == 1  # the free robot is held, not given to g4
    for gid in ("g1", "g3"):  # the small goals end: their robots come free
        w.goal(goal(gid, cancel=True))
    w.step()
    w.accept()
    w.step()
    assert w.status["g2"].state == "assigned", (w.status["g2"].reason, w.tasks, w.phase)
    assert len(w.status["g2"].robots) == 3
    assert w.status["g4"].state == "pending"


def test_a_team_goal_the_fleet_cannot_fill_holds_nobody():
    w = World({"r1": (0, 0), "r2": (1, 0)}, [box("big", 5, 5, kind="big"), box("m1", 0, 1)])
    w.goal(goal("g1", box_id="big", x=5, y=8))  # needs 3 of 2
    w.step(n=int(w.d.params.starve_s / 0.5) + 2)
    w.goal(goal("g2", box_id="m1", x=0, y=8))
    w.step()
    assert w.status["g2"].state == "assigned"


# --- looking for a box the map does not have -------------------------------------------------


def seen_twice(bid, x, y):
    """A box the robots have measured twice but not yet confirmed: a goal near it resolves."""
    return replace(box(bid, x, y, state="tentative"), n_observations=2)


def test_a_box_named_by_where_it_is_and_not_found_gets_the_nearest_free_robot_sent_to_look():
    w = World({"r1": (0, 0), "r2": (6, 4.5), "r3": (9, 9)})
    w.goal(goal("g1", near=(6.0, 6.0), x=3.0, y=3.0))
    w.step(n=19)  # 9.5 s: the robots exploring may find it yet
    assert not any(t.goal_id for t in w.tasks.values())
    w.step(n=2)
    t = w.tasks["r2"]
    assert t.look and t.goal_id == "g1" and t.box_id == "" and t.team == ("r2",)
    assert (t.box_pose.x, t.box_pose.y) == (6.0, 6.0) and (t.target.x, t.target.y) == (3.0, 3.0)
    assert [r for r, task in w.tasks.items() if task.goal_id] == ["r2"]
    s = w.status["g1"]
    assert s.state == "pending" and s.robots == ()
    assert s.reason == "no box within 0.5 m of (6, 6); r2 looks for it"
    w.set("r2", "look")
    w.step(n=20)
    assert w.tasks["r2"].look and w.status["g1"].state == "pending"
    # found (two observations): the looker pushes it at once, without first reporting ready
    w.map = [seen_twice("m1", 6.1, 6.0)]
    w.step()
    t = w.tasks["r2"]
    assert not t.look and t.box_id == "m1" and t.goal_id == "g1" and t.team == ("r2",)
    assert w.status["g1"].state == "assigned" and w.status["g1"].robots == ("r2",)
    assert "g1: m1 found while r2 looked" in w.d.drain_events()


def test_a_goal_naming_a_map_id_or_a_box_already_mapped_sends_no_look():
    w = World({"r1": (0, 0)}, [box("m1", 2, 2)])
    w.goal(goal("g1", box_id="m9"))
    w.goal(goal("g2", near=(2.0, 2.0), x=6.0, y=6.0, tolerance_deg=180.0))
    w.step()
    w.accept()
    w.step(dt=1.0, n=15)
    assert not any(t.look for t in w.tasks.values())
    assert w.tasks["r1"].goal_id == "g2" and w.tasks["r1"].box_id == "m1"


def test_a_look_that_fails_or_runs_out_goes_to_another_robot_then_round_again():
    p = DispatchParams()
    w = World({"r1": (5, 5), "r2": (0, 0)})
    w.goal(goal("g1", near=(6.0, 6.0), x=3.0, y=3.0))
    w.step(dt=1.0, n=11)
    assert w.tasks["r1"].look
    w.set("r1", "failed", reason="no place to look from within 1.3 m of (6, 6)")
    w.step()
    assert not w.tasks["r1"].goal_id  # stood down
    assert w.tasks["r2"].look and w.tasks["r2"].goal_id == "g1"  # the one that has not looked
    assert any("look ended: r1 failed: no place to look from" in e for e in w.d.drain_events())
    w.phase["r1"] = ("idle", True, "", "")
    w.set("r2", "look")
    w.step(dt=1.0, n=int(p.look_s) - 1)
    assert w.tasks["r2"].look
    w.step(dt=1.0, n=2)  # r2 has looked for look_s: every free robot has looked, r1 is nearest
    assert w.tasks["r1"].look and not w.tasks["r2"].goal_id
    assert w.status["g1"].state == "pending"


def test_a_looker_that_leaves_or_never_takes_the_look_is_replaced():
    w = World({"r1": (5, 5), "r2": (4, 2), "r3": (9, 0)})
    w.goal(goal("g1", near=(6.0, 6.0), x=3.0, y=3.0))
    w.step(dt=1.0, n=11)
    assert w.tasks["r1"].look
    w.silent.add("r1")
    w.d.robot_gone("r1", w.t)
    w.step()
    assert w.tasks["r2"].look  # r2 (4.5 m from the place) before r3 (6.7 m)
    w.step(dt=1.0, n=6)  # r2 keeps reporting idle: it has not taken the look
    assert w.tasks["r3"].look and not w.tasks["r2"].goal_id


def test_a_look_survives_a_restart():
    w = World({"r1": (5, 5), "r2": (0, 0)})
    w.goal(goal("g1", near=(6.0, 6.0), x=3.0, y=3.0))
    w.step(dt=1.0, n=11)
    w.set("r1", "look")
    w.step()
    d2 = Dispatcher.from_doc(json.loads(json.dumps(w.d.to_doc())))
    w.d = d2
    w.step()
    assert w.tasks["r1"].look and w.tasks["r1"].goal_id == "g1"
    assert [r for r, task in w.tasks.items() if task.goal_id] == ["r1"]
