"""Foxglove views of boxpush messages, checked on their values (decoded with the protobuf
classes of foxglove-schemas-protobuf, not through the SDK that built them)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from numpy.testing import assert_allclose

from protocol import keys
from protocol import messages as m
from recording import derive as d


def parse(cls, derived: d.Derived):
    out = cls()
    out.ParseFromString(derived.message.encode())
    return out


def by_topic(out: list[d.Derived]) -> dict[str, list[d.Derived]]:
    res: dict[str, list[d.Derived]] = {}
    for x in out:
        res.setdefault(x.topic, []).append(x)
    return res


def yaw(q) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def test_ellipse_axes_are_the_covariance_eigenvalues():
    rng = np.random.default_rng(3)
    for _ in range(20):
        A = rng.normal(size=(2, 2))
        P = A @ A.T + 1e-4 * np.eye(2)
        lo, hi = np.sqrt(np.linalg.eigvalsh(P))
        a, b, phi = d.ellipse_axes(P)
        assert_allclose([a, b], [hi, lo], rtol=1e-9)
        major = np.array([math.cos(phi), math.sin(phi)])
        assert_allclose(P @ major, hi ** 2 * major, atol=1e-9)  # an eigenvector
        pts = d.ellipse_points(P, k=2.0)
        r = np.hypot(pts[:, 0], pts[:, 1])
        assert_allclose([r.max(), r.min()], [2.0 * hi, 2.0 * lo], rtol=1e-9)  # on the axes
        # every point is on x^T P^-1 x = k^2
        q = np.einsum("ij,jk,ik->i", pts, np.linalg.inv(P), pts)
        assert_allclose(q, 4.0, rtol=1e-9)


def test_ellipse_k_is_the_95_percent_region():
    # P(chi2(2) <= k^2) = 1 - exp(-k^2 / 2)
    assert 1.0 - math.exp(-d.ELLIPSE_K ** 2 / 2) == pytest.approx(0.95)


def pose_msg(theta=0.7, P=None):
    P = np.diag([0.04, 0.01, 0.001]) if P is None else P
    return m.RobotPose(stamp=12.25, seq=3, source="r2", robot_id="r2",
                       pose=m.PoseCov(x=1.5, y=-2.0, theta=theta, covariance=P),
                       localisation="tracking")


def test_robot_pose_pose_tf_and_ellipse():
    msg = pose_msg()
    out = by_topic(d.Deriver().derive(keys.pose("default", "r2"), msg))
    assert set(out) == {"/robots/r2/pose", "/robots/r2/covariance", "/tf"}
    assert all(x.log_time_ns == 12_250_000_000 for v in out.values() for x in v)
    p = parse(PoseInFrame, out["/robots/r2/pose"][0])
    assert p.frame_id == "map" and (p.timestamp.seconds, p.timestamp.nanos) == (12, 250_000_000)
    assert (p.pose.position.x, p.pose.position.y) == (1.5, -2.0)
    assert yaw(p.pose.orientation) == pytest.approx(0.7)
    tf = parse(FrameTransform, out["/tf"][0])
    assert (tf.parent_frame_id, tf.child_frame_id) == ("map", "r2/base")
    assert (tf.translation.x, tf.translation.y) == (1.5, -2.0)
    assert yaw(tf.rotation) == pytest.approx(0.7)
    su = parse(SceneUpdate, out["/robots/r2/covariance"][0])
    [ent] = su.entities
    pts = np.array([(q.x, q.y) for q in ent.lines[0].points]) - (1.5, -2.0)
    r = np.hypot(pts[:, 0], pts[:, 1])
    # axis-aligned: semi-axes k * 0.2 along x and k * 0.1 along y
    assert r.max() == pytest.approx(d.ELLIPSE_K * 0.2, rel=1e-6)
    assert r.min() == pytest.approx(d.ELLIPSE_K * 0.1, rel=1e-9)
    assert abs(pts[np.argmax(r), 1]) < 1e-9


def scan_msg():
    ranges = np.array([1.0, 2.0, 8.0, 3.5, 8.0], np.float32)
    return m.Scan(stamp=3.0, seq=1, source="world", robot_id="r1", frame_id="r1/laser",
                  mount=m.Pose2D(x=0.1, y=0.02, theta=0.05), angle_min_rad=-0.5,
                  angle_max_rad=0.5, angle_increment_rad=0.25, range_min_m=0.05,
                  range_max_m=8.0, ranges=ranges)


def test_scan_angles_ranges_and_mount():
    msg = scan_msg()
    out = by_topic(d.Deriver().derive(keys.scan("default", "r1"), msg))
    s = parse(LaserScan, out["/robots/r1/scan"][0])
    assert s.frame_id == "r1/laser"
    assert (s.start_angle, s.end_angle) == (-0.5, 0.5)
    # Foxglove spaces the beams evenly from start to end: the scan's own angles
    n = len(s.ranges)
    assert_allclose(s.start_angle + np.arange(n) * (s.end_angle - s.start_angle) / (n - 1),
                    msg.angles)
    assert list(s.ranges[:2]) == [1.0, 2.0] and s.ranges[3] == 3.5
    assert math.isinf(s.ranges[2]) and math.isinf(s.ranges[4])  # misses are not drawn
    tf = parse(FrameTransform, out["/tf"][0])
    assert (tf.parent_frame_id, tf.child_frame_id) == ("r1/base", "r1/laser")
    assert (tf.translation.x, tf.translation.y) == pytest.approx((0.1, 0.02))
    assert yaw(tf.rotation) == pytest.approx(0.05)


def test_camera_jpeg_decodes_to_the_right_size():
    img = np.zeros((48, 64, 3), np.uint8)
    img[:, 32:] = (0, 0, 255)  # right half red (BGR)
    msg = m.CameraFrame(stamp=2.0, seq=0, source="world", robot_id="r3", frame_id="r3/camera",
                        mount=m.Pose2D(x=0.12, y=0.0, theta=0.0), mount_height_m=0.25, width=64,
                        height=48, fx=50.0, fy=50.0, cx=32.0, cy=24.0, image=img)
    out = by_topic(d.Deriver().derive(keys.camera("default", "r3"), msg))
    c = parse(CompressedImage, out["/robots/r3/camera"][0])
    assert c.format == "jpeg" and c.frame_id == "r3/camera"
    back = cv2.imdecode(np.frombuffer(c.data, np.uint8), cv2.IMREAD_COLOR)
    assert back.shape == (48, 64, 3)
    assert back[24, 50, 2] > 200 and back[24, 50, 0] < 60 and back[24, 10].max() < 40
    tf = parse(FrameTransform, out["/tf"][0])
    assert tf.translation.z == 0.25
    assert d.Deriver(images=False).derive(keys.camera("default", "r3"), msg) == []


def fused(box_id="m7", size=(1.2, 0.6), theta=0.4, state="confirmed", heading=True):
    P = np.diag([0.0009, 0.0004, 0.0001])
    return m.FusedBox(stamp=5.5, seq=2, source="coordinator", box_id=box_id,
                      pose=m.PoseCov(x=3.0, y=4.0, theta=theta, covariance=P), state=state,
                      faces=("red", "blue"), heading_known=heading,
                      size=m.BoxSize(box_type="big", length_m=size[0], width_m=size[1]))


def test_map_box_cube_pose_size_ellipse_and_text():
    out = d.Deriver().derive(keys.map_box("default", "m7"), fused())
    [x] = out
    assert x.topic == "/map/boxes"
    [ent] = parse(SceneUpdate, x).entities
    assert ent.id == "box/m7" and ent.frame_id == "map"
    [cube] = ent.cubes
    assert (cube.pose.position.x, cube.pose.position.y) == (3.0, 4.0)
    assert cube.pose.position.z == pytest.approx(d.BOX_HEIGHT_M / 2)
    assert yaw(cube.pose.orientation) == pytest.approx(0.4)
    assert (cube.size.x, cube.size.y, cube.size.z) == pytest.approx((1.2, 0.6, d.BOX_HEIGHT_M))
    pts = np.array([(q.x, q.y) for q in ent.lines[0].points]) - (3.0, 4.0)
    assert np.hypot(*pts.T).max() == pytest.approx(d.ELLIPSE_K * 0.03, rel=1e-6)
    assert "m7 confirmed (red,blue)" in ent.texts[0].text
    assert len(ent.arrows) == 1  # the heading is known


def test_box_map_replaces_every_box_and_a_delete_removes_one():
    bm = m.BoxMap(stamp=6.0, seq=1, source="coordinator",
                  boxes=(fused("m1"), fused("m2", size=(0.0, 0.0), heading=False)))
    [x] = d.Deriver().derive(keys.map_("default"), bm)
    su = parse(SceneUpdate, x)
    assert [dl.type for dl in su.deletions] == [1]  # ALL
    assert [e.id for e in su.entities] == ["box/m1", "box/m2"]
    assert su.entities[1].cubes[0].size.x == d.UNSIZED_BOX_M  # no size: a marker
    assert "size unknown" in su.entities[1].texts[0].text and not su.entities[1].arrows
    [gone] = d.Deriver().deleted(keys.map_box("default", "m2"), 7.0)
    dl = parse(SceneUpdate, gone).deletions[0]
    assert (dl.type, dl.id) == (0, "box/m2")  # MATCHING_ID
    assert d.Deriver().deleted(keys.pose("default", "r1"), 7.0) == []


def test_truth_faces_coloured_as_the_message_says():
    tb = m.TruthBox(box_id="b8", pose=m.Pose2D(x=1.0, y=1.0, theta=0.0), length_m=1.0,
                    width_m=0.5, faces=("red", "none", "blue", "yellow"))
    truth = m.Truth(stamp=1.0, seq=0, source="world", robots=(), boxes=(tb,))
    [x] = d.Deriver().derive(keys.truth("default"), truth)
    [ent] = parse(SceneUpdate, x).entities
    body, *slabs = ent.cubes
    assert len(slabs) == 3  # "none": no slab on +y
    red, blue, yellow = slabs
    assert red.pose.position.x > 1.5 and red.color.r > 0.8 and red.color.b < 0.2  # +x face
    assert blue.pose.position.x < 0.5 and blue.color.b > 0.8  # -x face
    assert yellow.pose.position.y < 0.75 and yellow.color.g > 0.8  # -y face


def test_goal_target_outline_and_state():
    dv = d.Deriver()
    dv.derive(keys.map_box("default", "m7"), fused())  # the map gives the box's size
    gs = m.GoalStatus(stamp=9.0, seq=0, source="coordinator", goal_id="g1", state="pushing",
                      box_id="m7", pose=m.Pose2D(x=5.0, y=2.0, theta=math.pi / 2),
                      tolerance_m=0.1)
    [x] = dv.derive(keys.goal_status("default", "g1"), gs)
    assert x.topic == "/goals"
    [ent] = parse(SceneUpdate, x).entities
    assert ent.id == "goal/g1" and "g1 pushing (m7)" in ent.texts[0].text
    circle, heading, outline = ent.lines
    r = np.hypot(*(np.array([(q.x, q.y) for q in circle.points]) - (5.0, 2.0)).T)
    assert_allclose(r, 0.1, rtol=1e-9)
    corners = np.array([(q.x, q.y) for q in outline.points])
    assert_allclose(np.sort(np.abs(corners - (5.0, 2.0)), axis=0)[0], [0.3, 0.6], atol=1e-9)
    assert heading.points[1].y > heading.points[0].y  # pointing along +y
    goal = m.Goal(stamp=1.0, seq=0, source="cli", goal_id="g2", box_id="m9",
                  pose=m.Pose2D(x=0.0, y=0.0, theta=0.0))
    [y] = dv.derive(keys.goal("default", "g2"), goal)
    [e2] = parse(SceneUpdate, y).entities
    assert len(e2.lines) == 2 and "requested" in e2.texts[0].text  # size unknown: no outline
    assert dv.derive(keys.goal("default", "g2"), goal.replace(cancel=True)) == []


def test_nothing_for_messages_without_a_view():
    ack = m.SensorAck(stamp=1.0, seq=0, source="r1", robot_id="r1")
    assert d.Deriver().derive(keys.ack("default", "r1"), ack) == []
