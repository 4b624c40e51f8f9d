"""Small message builders for the viewer's tests."""

from __future__ import annotations

import math

import numpy as np

from protocol import messages as m


def pose_msg(rid="r1", stamp=1.0, x=1.0, y=2.0, theta=0.5, P=None, seq=0,
             localisation="tracking") -> m.RobotPose:
    P = np.diag([0.04, 0.01, 0.0025]) if P is None else P
    return m.RobotPose(stamp=stamp, seq=seq, source=rid, robot_id=rid,
                       pose=m.PoseCov.from_arrays([x, y, theta], P), localisation=localisation)


def fused(bid="m1", stamp=1.0, x=3.0, y=2.0, theta=0.0, state="confirmed", seq=0,
          faces=("red",), heading_known=True, size=(1.0, 0.5)) -> m.FusedBox:
    return m.FusedBox(stamp=stamp, seq=seq, source="coordinator", box_id=bid,
                      pose=m.PoseCov.from_arrays([x, y, theta], np.diag([1e-4, 4e-4, 1e-3])),
                      state=state, robots=("r1",), n_observations=3, faces=faces,
                      heading_known=heading_known,
                      size=m.BoxSize(box_type="std", length_m=size[0], width_m=size[1]))


def box_map(boxes, stamp=1.0, seq=0, alive=(), gone=()) -> m.BoxMap:
    return m.BoxMap(stamp=stamp, seq=seq, source="coordinator", boxes=tuple(boxes),
                    robots_alive=tuple(alive), robots_gone=tuple(gone))


def scan_msg(rid="r1", stamp=1.0, ranges=(1.0, 8.0, 2.0), mount=(0.1, 0.0, 0.0)) -> m.Scan:
    n = len(ranges)
    return m.Scan(stamp=stamp, seq=0, source="world", robot_id=rid, frame_id=f"{rid}/laser",
                  mount=m.Pose2D(x=mount[0], y=mount[1], theta=mount[2]),
                  angle_min_rad=-math.pi / 2, angle_max_rad=math.pi / 2,
                  angle_increment_rad=math.pi / (n - 1), range_min_m=0.05, range_max_m=8.0,
                  ranges=np.asarray(ranges, np.float32))


def camera_msg(rid="r1", stamp=1.0, w=320, h=240) -> m.CameraFrame:
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : w // 2] = (0, 0, 255)  # left half red (BGR)
    return m.CameraFrame(stamp=stamp, seq=0, source="world", robot_id=rid,
                         frame_id=f"{rid}/camera", mount=m.Pose2D(x=0.12, y=0.0, theta=0.0),
                         mount_height_m=0.35, width=w, height=h, fx=277.0, fy=277.0,
                         cx=w / 2, cy=h / 2, image=img)
