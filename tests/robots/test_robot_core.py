"""RobotCore on messages built by hand: ordering, time jumps, sensor loss, commands, odometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol import messages as m
from protocol.messages import DEFAULT_FACE_COLOURS
from robots import label_calibration
from robots.behaviour import State
from robots.core import RobotConfig, RobotCore
from robots.odometry import OdometryParams

TPR, R, D = 1024, 0.05, 0.3


@pytest.fixture(scope="module")
def detector():
    return label_calibration.load().detector(DEFAULT_FACE_COLOURS)


def core(detector, **kw):
    cfg = RobotConfig(robot_id="r1", start_pose=(1.0, 2.0, 0.5),
                      odometry=OdometryParams(wheel_separation_m=D, k_left_m=1e-5, k_right_m=1e-5),
                      **kw)
    return RobotCore(cfg, detector)


def enc(t, seq, left, right, rid="r1"):
    return m.Encoders(stamp=t, seq=seq, source="world", robot_id=rid, left_ticks=left,
                      right_ticks=right, ticks_per_rev=TPR, wheel_radius_m=R,
                      wheel_separation_m=D)


def scan(t, seq, r=5.0):
    n = 361
    return m.Scan(stamp=t, seq=seq, source="world", robot_id="r1", frame_id="r1/laser",
                  mount=m.Pose2D(x=0.1, y=0.0, theta=0.0), angle_min_rad=-math.pi / 2,
                  angle_max_rad=math.pi / 2, angle_increment_rad=math.pi / (n - 1),
                  range_min_m=0.05, range_max_m=8.0, ranges=np.full(n, r, np.float32))


def frame(t, seq):
    img = np.full((240, 320, 3), 128, np.uint8)
    return m.CameraFrame(stamp=t, seq=seq, source="world", robot_id="r1", frame_id="r1/camera",
                         mount=m.Pose2D(x=0.12, y=0.0, theta=0.0), mount_height_m=0.35, width=320,
                         height=240, fx=277.1, fy=277.1, cx=160.0, cy=120.0, image=img)


def ticks(dist_m):
    return int(round(dist_m / (2 * math.pi * R) * TPR))


def feed_sensors(c, t, k):
    out = []
    out += c.on_encoders(enc(t, k, ticks(0.01 * k), ticks(0.01 * k)))
    if k % 5 == 0:
        out += c.on_scan(scan(t, k // 5))
        out += c.on_camera(frame(t, k // 5))
    return out


def test_straight_drive_moves_the_pose_along_its_heading(detector):
    c = core(detector)
    for k in range(0, 51):
        c.on_encoders(enc(0.02 * k, k, ticks(0.01 * k), ticks(0.01 * k)))
    d = 0.5
    assert c.pose[0] == pytest.approx(1.0 + d * math.cos(0.5), abs=2e-3)
    assert c.pose[1] == pytest.approx(2.0 + d * math.sin(0.5), abs=2e-3)
    assert c.P[0, 0] > 1e-6  # uncertainty grew with the distance rolled


def test_duplicates_and_out_of_order_samples_are_dropped(detector):
    c = core(detector)
    c.on_encoders(enc(0.02, 1, 0, 0))
    c.on_encoders(enc(0.04, 2, 100, 100))
    pose = c.pose.copy()
    assert c.on_encoders(enc(0.04, 2, 200, 200)) == []  # duplicate seq
    assert c.on_encoders(enc(0.03, 3, 300, 300)) == []  # stamp going back a little
    np.testing.assert_array_equal(c.pose, pose)
    assert c.counters["dropped_stale"] == 2


def test_samples_for_another_robot_are_refused(detector):
    c = core(detector)
    assert c.on_encoders(enc(0.02, 1, 0, 0, rid="r2")) == []
    assert c.counters["wrong_robot"] == 1


def test_world_restart_resets_to_the_start_pose(detector):
    c = core(detector)
    for k in range(200):
        c.on_encoders(enc(0.02 * k + 10.0, k, ticks(0.01 * k), ticks(0.01 * k)))
    assert c.pose[0] > 1.5
    c.on_encoders(enc(0.02, 0, 0, 0))  # a new world: time and seq start again
    assert c.counters["world_restarts"] == 1
    np.testing.assert_allclose(c.pose, [1.0, 2.0, 0.5])
    c.on_encoders(enc(0.04, 1, ticks(0.01), ticks(0.01)))
    assert c.pose[0] == pytest.approx(1.0 + 0.01 * math.cos(0.5), abs=1e-3)


def test_a_restart_told_by_the_edge_resets_even_without_a_jump_back(detector):
    # The old world's backlog dropped by the edge: the robot's last sample can be of the old
    # world's first second, not far enough ahead for the gate to see the restart itself.
    c = core(detector)
    for k in range(40):
        c.on_encoders(enc(0.02 * k + 0.02, k, ticks(0.01 * k), ticks(0.01 * k)))
    c.on_robot_pose(m.RobotPose(stamp=0.7, seq=7, source="r2", robot_id="r2",
                                pose=m.PoseCov.from_arrays(np.array([1.5, 2.0, 0.0]),
                                                           np.eye(3) * 1e-4), linear_m_s=0.2))
    assert set(c.avoidance.neighbours) == {"r2"}
    c.world_restarted(0.02)
    assert c.counters["world_restarts"] == 1 and c.now == 0.02
    assert c.avoidance.neighbours == {}  # nor the old world's neighbours
    np.testing.assert_allclose(c.pose, [1.0, 2.0, 0.5])
    # the new world's first sample (seq 0, ticks from 0) is taken, no interval from the old one
    assert c.on_encoders(enc(0.02, 0, 0, 0))
    assert c.counters["dropped_stale"] == 0
    c.on_encoders(enc(0.04, 1, ticks(0.01), ticks(0.01)))
    assert c.pose[0] == pytest.approx(1.0 + 0.01 * math.cos(0.5), abs=1e-3)
    assert c.pose_at(0.5) is None  # no pose history of the old world


def test_encoder_counter_jump_is_a_glitch_not_a_teleport(detector):
    c = core(detector)
    c.on_encoders(enc(0.02, 1, 0, 0))
    c.on_encoders(enc(0.04, 2, 10**7, 10**7))
    np.testing.assert_allclose(c.pose, [1.0, 2.0, 0.5])
    assert c.counters["encoder_glitches"] == 1


def test_commands_pose_and_status_are_published_with_stamps_and_seqs(detector):
    c = core(detector)
    outs = []
    for k in range(1, 150):
        outs += feed_sensors(c, 0.02 * k, k)
    cmds = [o for o in outs if isinstance(o, m.WheelCommand)]
    poses = [o for o in outs if isinstance(o, m.RobotPose)]
    stats = [o for o in outs if isinstance(o, m.RobotStatus)]
    assert len(cmds) >= 60 and len(poses) >= 25 and len(stats) >= 2
    for kind in (cmds, poses, stats):
        assert [o.seq for o in kind] == list(range(len(kind)))
        assert all(b.stamp >= a.stamp for a, b in zip(kind, kind[1:]))
    # Searching: turning clockwise on the spot.
    assert cmds[-1].left_m_s > 0 > cmds[-1].right_m_s
    assert stats[-1].state == "search" and stats[-1].sensors_ok
    assert stats[-1].counters["scans"] >= 15


def test_a_silent_camera_stops_the_robot_and_shows_in_status(detector):
    c = core(detector, sensor_timeout_s=0.5)
    for k in range(1, 60):
        feed_sensors(c, 0.02 * k, k)
    outs = []
    for k in range(60, 200):  # encoders and scans go on; no more camera frames
        t = 0.02 * k
        outs += c.on_encoders(enc(t, k, ticks(0.01 * k), ticks(0.01 * k)))
        if k % 5 == 0:
            outs += c.on_scan(scan(t, k // 5))
    assert c.behaviour.state is State.STOPPED
    last_cmd = [o for o in outs if isinstance(o, m.WheelCommand)][-1]
    assert (last_cmd.left_m_s, last_cmd.right_m_s) == (0.0, 0.0)
    status = [o for o in outs if isinstance(o, m.RobotStatus)][-1]
    assert not status.sensors_ok and any("camera" in f for f in status.faults)
    for k in range(200, 260):  # the camera is back
        feed_sensors(c, 0.02 * k, k)
    assert c.behaviour.state is State.SEARCH


def test_wheel_commands_respect_the_speed_limit(detector):
    from robots.behaviour import Command

    c = core(detector, max_wheel_speed_m_s=0.2)
    cmd = c._wheel_command(Command(0.5, 2.0))
    assert max(abs(cmd.left_m_s), abs(cmd.right_m_s)) == pytest.approx(0.2)
    assert cmd.right_m_s > cmd.left_m_s  # still turning left


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="start_pose"):
        RobotConfig(robot_id="r1", start_pose=(0.0, float("nan"), 0.0),
                    odometry=OdometryParams(wheel_separation_m=0.3))



def test_silent_encoders_stop_the_robot_and_show_in_status(detector):
    c = core(detector, sensor_timeout_s=0.5)
    for k in range(1, 60):
        feed_sensors(c, 0.02 * k, k)
    outs = []
    for k in range(60, 200, 5):  # scans and frames go on; no more encoder samples
        t = 0.02 * k
        outs += c.on_scan(scan(t, k // 5)) + c.on_camera(frame(t, k // 5))
    assert c.behaviour.state is State.STOPPED
    cmds = [o for o in outs if isinstance(o, m.WheelCommand)]
    assert cmds and (cmds[-1].left_m_s, cmds[-1].right_m_s) == (0.0, 0.0)
    status = [o for o in outs if isinstance(o, m.RobotStatus)][-1]
    assert not status.sensors_ok and any("encoders" in f for f in status.faults)


