"""Each robot's localisation states over a run (fleet/localisation_log.py), in the fleet's report
and progress line (fleet/observer.py)."""

from __future__ import annotations

import numpy as np
import pytest

from fleet.localisation_log import LocalisationLog
from fleet.observer import Observer
from protocol import messages as m


def test_each_state_holds_until_the_next_pose():
    log = LocalisationLog()
    for t, s in [(0.0, "tracking"), (1.0, "tracking"), (2.5, "lost"), (3.0, "relocalising"),
                 (3.2, "tracking"), (4.0, "lost"), (4.5, "lost")]:
        log.add(t, "r1", s)
    r = log.report("r1")
    assert r["localisation"] == "lost"
    assert r["localisation_time_s"] == pytest.approx(
        {"tracking": 2.5 + 0.8, "lost": 0.5 + 0.5, "relocalising": 0.2})
    assert list(r["localisation_time_s"]) == ["tracking", "lost", "relocalising"]  # wire order
    assert r["lost_count"] == 2  # went into lost twice; staying lost is not a new loss


def test_duplicates_and_reorders_add_nothing_and_a_restart_starts_a_new_timeline():
    log = LocalisationLog()
    log.add(10.0, "r1", "tracking")
    log.add(11.0, "r1", "tracking")
    log.add(10.5, "r1", "lost")  # late: older than the newest pose
    log.add(11.0, "r1", "lost")  # a repeat of the newest stamp
    assert log.report("r1") == {"localisation": "tracking",
                                "localisation_time_s": {"tracking": 1.0}, "lost_count": 0}
    log.add(0.1, "r1", "dead_reckoning")  # the world restarted
    log.add(0.6, "r1", "dead_reckoning")
    r = log.report("r1")
    assert r["localisation_time_s"] == pytest.approx({"dead_reckoning": 0.5, "tracking": 1.0})


def test_a_robot_without_poses_and_the_robots_to_call_out():
    log = LocalisationLog()
    assert log.report("r9") == {"localisation": None, "localisation_time_s": {},
                                "lost_count": 0}
    log.add(0.0, "r1", "tracking")
    log.add(0.0, "r2", "dead_reckoning")
    assert log.unsettled() == {}
    log.add(0.0, "r3", "lost")
    log.add(0.0, "r4", "ambiguous")
    log.add(0.0, "r5", "lost")
    assert log.unsettled() == {"lost": 2, "ambiguous": 1}
    assert log.report("r3")["localisation_time_s"] == {"lost": 0.0}  # seen, for no time yet


def pose(t, rid, state, cov=np.diag([1e-4, 4e-4, 1e-4])):
    return m.RobotPose(stamp=t, seq=int(t * 10), source=rid, robot_id=rid,
                       pose=m.PoseCov.from_arrays([1.0, 2.0, 0.0], cov), localisation=state)


def test_the_fleet_report_and_progress_line_carry_the_states(observer):
    obs = observer
    for k in range(21):  # 2 s of poses at 10 Hz: r1 tracks, r2 is lost for the last 0.5 s
        t = 0.1 * k
        obs._on_pose(pose(t, "r1", "tracking"), "")
        obs._on_pose(pose(t, "r2", "tracking" if t < 1.45 else "lost"), "")
    obs._on_pose(pose(1.5, "r2", "tracking"), "")  # a late one changes nothing
    rep = obs.report(["r1", "r2", "r3"])["robots"]
    assert rep["r1"]["localisation"] == "tracking" and rep["r1"]["lost_count"] == 0
    assert rep["r1"]["localisation_time_s"] == pytest.approx({"tracking": 2.0})
    assert rep["r2"]["localisation"] == "lost" and rep["r2"]["lost_count"] == 1
    assert rep["r2"]["localisation_time_s"] == pytest.approx({"tracking": 1.5, "lost": 0.5})
    assert rep["r3"]["localisation"] is None  # no pose heard
    assert obs.last_pose["r2"].stamp == pytest.approx(2.0)
    assert obs.last_pose["r2"].localisation == "lost"
    line = obs.progress_line()
    assert "  lost 1  " in line and "tracking" not in line
    text = Observer.report_text(obs.report(["r1", "r2"]))
    assert "r1=tracking (tracking 2.0 s), r2=lost (tracking 1.5 s, lost 0.5 s; lost 1x)" in text
    obs._on_pose(pose(2.1, "r2", "tracking"), "")
    assert "lost" not in obs.progress_line()
