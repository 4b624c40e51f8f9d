"""viewer/state.py: the fleet as the page sees it, on values."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocol import messages as m
from viewer.state import FleetState, title

from view_msgs import box_map, camera_msg, fused, pose_msg, scan_msg


def test_title_names_the_fleet_and_counts():
    assert title("default", 3, 4) == "boxpush default: 3 robots, 4 boxes"
    s = FleetState("lab")
    assert s.title() == "boxpush lab: 0 robots, 0 boxes"


def test_a_robot_pose_gives_its_position_covariance_and_heading_sigma():
    P = np.array([[0.04, 0.01, 0.002], [0.01, 0.09, 0.0], [0.002, 0.0, 0.0025]])
    s = FleetState("default")
    assert s.update(pose_msg("r1", 2.5, 1.25, -0.75, 0.5, P, localisation="lost"))
    [r] = s.snapshot()["robots"]
    assert (r["id"], r["x"], r["y"], r["theta"], r["stamp"]) == ("r1", 1.25, -0.75, 0.5, 2.5)
    assert_allclose(r["cov_xy"], [[0.04, 0.01], [0.01, 0.09]])
    assert r["sigma_theta_rad"] == pytest.approx(0.05)
    assert r["localisation"] == "lost" and r["has_pose"] and not r["gone"]
    assert "behaviour" not in r and "phase" not in r  # not heard yet


def test_status_and_task_give_the_robot_state():
    s = FleetState("default")
    s.update(pose_msg("r2"))
    s.update(m.RobotStatus(stamp=1.0, seq=0, source="r2", robot_id="r2", state="explore",
                           sensors_ok=False, faults=("laser",), lag_s=0.25))
    s.update(m.TaskProgress(stamp=1.0, seq=0, source="r2", robot_id="r2", goal_id="g1",
                            box_id="m3", phase="push", ready=False))
    [r] = s.snapshot()["robots"]
    assert (r["behaviour"], r["sensors_ok"], r["faults"], r["lag_s"]) == ("explore", False,
                                                                          ["laser"], 0.25)
    assert (r["phase"], r["goal_id"], r["box_id"]) == ("push", "g1", "m3")


def test_robots_without_a_pose_or_gone_are_not_counted():
    s = FleetState("default")
    for rid in ("r1", "r2", "r3"):
        s.update(pose_msg(rid))
    s.update(m.RobotStatus(stamp=1.0, seq=0, source="r4", robot_id="r4", state="idle"))
    assert s.title() == "boxpush default: 3 robots, 0 boxes"
    s.update(box_map([fused("m1")], stamp=2.0, alive=("r1", "r3"), gone=("r2",)))
    assert s.title() == "boxpush default: 2 robots, 1 boxes"
    gone = {r["id"]: r["gone"] for r in s.snapshot()["robots"]}
    assert gone == {"r1": False, "r2": True, "r3": False, "r4": False}
    s.update(box_map([fused("m1")], stamp=3.0, alive=("r1", "r2", "r3")))  # r2 is back
    assert s.title() == "boxpush default: 3 robots, 1 boxes"


def test_a_map_box_has_pose_size_covariance_state_and_faces():
    s = FleetState("default")
    s.update(fused("m7", 4.0, 3.5, 1.5, 0.25, "tentative", faces=("red", "green"),
                   heading_known=False, size=(1.2, 0.6)))
    [b] = s.snapshot()["boxes"]
    assert (b["id"], b["x"], b["y"], b["theta"], b["state"]) == ("m7", 3.5, 1.5, 0.25, "tentative")
    assert (b["length_m"], b["width_m"], b["box_type"]) == (1.2, 0.6, "std")
    assert b["faces"] == ["red", "green"] and b["heading_known"] is False
    assert_allclose(b["cov_xy"], [[1e-4, 0.0], [0.0, 4e-4]])
    assert b["sigma_theta_rad"] == pytest.approx(math.sqrt(1e-3))
    assert b["robots"] == ["r1"] and b["n_observations"] == 3


def test_the_newer_of_map_and_box_messages_wins():
    s = FleetState("default")
    s.update(box_map([fused("m1", 1.0, x=3.0), fused("m2", 1.0, x=5.0)], stamp=1.0))
    assert [b["id"] for b in s.snapshot()["boxes"]] == ["m1", "m2"]
    assert s.update(fused("m1", 2.0, x=3.1))  # a box update newer than the map
    assert not s.update(fused("m1", 1.5, x=9.0))  # an older one changes nothing
    assert s.snapshot()["boxes"][0]["x"] == 3.1
    s.update(fused("m3", 2.5, x=7.0))  # a new box, after the map
    # The next map (stamp 2.2) still has m1's older pose and no m3 yet; m2 was retired.
    assert s.update(box_map([fused("m1", 1.0, x=3.0)], stamp=2.2))
    boxes = {b["id"]: b for b in s.snapshot()["boxes"]}
    assert set(boxes) == {"m1", "m3"} and boxes["m1"]["x"] == 3.1
    assert not s.update(box_map([], stamp=2.0))  # a map older than the last one is ignored
    assert s.title() == "boxpush default: 0 robots, 2 boxes"
    assert s.remove_box("m3") and not s.remove_box("m3")
    assert [b["id"] for b in s.snapshot()["boxes"]] == ["m1"]


def test_boxes_are_listed_in_id_order_with_counts_by_state():
    s = FleetState("default")
    s.update(box_map([fused("m10"), fused("m2", state="tentative"), fused("m1", state="stale")]))
    snap = s.snapshot()
    assert [b["id"] for b in snap["boxes"]] == ["m1", "m2", "m10"]
    c = snap["counts"]
    assert (c["boxes"], c["confirmed"], c["tentative"], c["stale"]) == (3, 1, 1, 1)


def test_goals_take_the_target_from_the_goal_then_the_status():
    s = FleetState("default")
    s.update(m.Goal(stamp=0.0, seq=0, source="user", goal_id="g1", near=(3.0, 2.0),
                    pose=m.Pose2D(x=5.5, y=2.0, theta=0.0), tolerance_m=0.1))
    [g] = s.snapshot()["goals"]
    assert (g["id"], g["state"], g["x"], g["y"], g["tolerance_m"]) == ("g1", "put", 5.5, 2.0, 0.1)
    s.update(m.GoalStatus(stamp=3.0, seq=0, source="coordinator", goal_id="g1", state="pushing",
                          box_id="m1", pose=m.Pose2D(x=5.5, y=2.0, theta=0.0), tolerance_m=0.1,
                          robots=("r1", "r2"), error_m=1.25))
    [g] = s.snapshot()["goals"]
    assert (g["state"], g["box_id"], g["robots"], g["error_m"]) == ("pushing", "m1",
                                                                    ["r1", "r2"], 1.25)
    assert not s.update(m.Goal(stamp=4.0, seq=1, source="user", goal_id="g1", cancel=True,
                               box_id="m1", pose=m.Pose2D(x=0.0, y=0.0, theta=0.0)))
    assert s.snapshot()["goals"][0]["x"] == 5.5
    s.update(m.GoalStatus(stamp=9.0, seq=1, source="coordinator", goal_id="g1",
                          state="delivered", box_id="m1", pose=m.Pose2D(x=5.5, y=2.0, theta=0.0),
                          delivered_s=9.0))
    assert s.snapshot()["counts"]["delivered"] == 1


def test_version_grows_only_on_changes_a_snapshot_shows():
    s = FleetState("default")
    v0 = s.version
    s.update(pose_msg("r1"))
    assert s.version == v0 + 1
    s.update(scan_msg("r1"))  # the first scan flips has_scan
    s.update(camera_msg("r1"))  # the first frame flips has_camera
    v = s.version
    assert v == v0 + 3
    s.update(scan_msg("r1", stamp=2.0))
    s.update(camera_msg("r1", stamp=2.0))
    s.update(m.SensorAck(stamp=2.0, seq=0, source="r1", robot_id="r1"))  # not shown
    assert s.version == v
    s.update(m.Clock(stamp=0.5, seq=0, source="world", realtime_factor=1.0))
    assert s.snapshot()["sim_time_s"] == 0.5 and s.version == v + 1
    snap = s.snapshot()
    assert snap["counts"]["messages"] == 7
    assert snap["counts"]["messages_by_schema"]["boxpush.Scan"] == 2


def test_a_snapshot_is_json_and_carries_no_scan_or_image():
    s = FleetState("default")
    s.update(pose_msg("r1"))
    s.update(scan_msg("r1"))
    s.update(camera_msg("r1"))
    s.note_rejected("boxpush.RobotPose")
    text = json.dumps(s.snapshot())
    assert "ranges" not in text and "image" not in text
    snap = json.loads(text)
    assert snap["robots"][0]["has_scan"] and snap["robots"][0]["has_camera"]
    assert snap["counts"]["rejected"] == 1
    assert snap["counts"]["rejected_by_kind"] == {"boxpush.RobotPose": 1}
    frame = s.camera("r1")
    assert frame.image.shape == (240, 320, 3) and s.camera("r2") is None


def test_scan_points_are_placed_in_the_map_by_the_pose_nearest_the_scan():
    s = FleetState("default")
    assert s.scan_points("r1") is None
    s.update(scan_msg("r1", stamp=2.0, ranges=(1.0, 8.0, 2.0)))
    assert s.scan_points("r1") is None  # no pose yet
    s.update(pose_msg("r1", stamp=1.0, x=0.0, y=0.0, theta=0.0))
    s.update(pose_msg("r1", stamp=2.02, x=1.0, y=2.0, theta=math.pi / 2))
    s.update(pose_msg("r1", stamp=2.5, x=9.0, y=9.0, theta=0.0))
    out = s.scan_points("r1")
    assert out["pose_stamp"] == 2.02 and out["stamp"] == 2.0
    # Laser at base (0.1, 0): in the map (1, 2.1), facing +y. Beams at -90, 0 and +90 deg;
    # the middle one is a miss (range_max_m).
    assert_allclose(out["laser_pose"], [1.0, 2.1, math.pi / 2], atol=1e-4)
    assert_allclose(out["points"], [[2.0, 2.1], [-1.0, 2.1]], atol=1e-3)
    assert out["ranges"] == [1.0, 8.0, 2.0]
    assert_allclose(out["angles"], [-math.pi / 2, 0.0, math.pi / 2], atol=1e-5)
    json.dumps(out)
