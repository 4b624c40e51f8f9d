"""boxpush messages as Foxglove messages, for viewers: poses, scans, images, the map, goals.

One call, :meth:`Deriver.derive` ``(key, msg) -> [Derived]``, turns one decoded boxpush message
(with the Zenoh key it came on) into Foxglove messages on derived topics. Only the goal
outlines need anything from earlier messages (the size of a goal's box, from the map), which a
:class:`Deriver` keeps; every other output is a function of the one message. ``images=False``
skips camera frames (JPEG encoding is the only costly step).

Topics (``<id>`` a robot id; every stamp the message's sim time, the Foxglove timestamp too):

================================  =====================  =======================================
topic                             Foxglove schema        from
================================  =====================  =======================================
``/robots/<id>/pose``             ``foxglove.PoseInFrame``  RobotPose: base pose, frame ``map``
``/robots/<id>/covariance``       ``foxglove.SceneUpdate``  RobotPose: position ellipse, ``map``
``/robots/<id>/scan``             ``foxglove.LaserScan``    Scan, frame ``<id>/laser``
``/robots/<id>/camera``           ``foxglove.CompressedImage``  CameraFrame, JPEG, ``<id>/camera``
``/map/boxes``                    ``foxglove.SceneUpdate``  BoxMap (every box), FusedBox (one)
``/goals``                        ``foxglove.SceneUpdate``  Goal, GoalStatus
``/truth``                        ``foxglove.SceneUpdate``  Truth: true boxes (faces coloured),
                                                            robots
``/tf``                           ``foxglove.FrameTransform``  ``map`` -> ``<id>/base``
                                                            (RobotPose), ``<id>/base`` ->
                                                            ``<id>/laser`` / ``<id>/camera``
                                                            (the mounts in Scan, CameraFrame)
================================  =====================  =======================================

Drawing conventions (map frame, metres; z up, 0 on the floor):

* an ellipse is the :data:`ELLIPSE_CONFIDENCE` (95 %) region of a position covariance ``P``
  (2x2, x and y): semi-axes ``k * sqrt(eigenvalues of P)`` with ``k**2`` the chi-square
  quantile of 2 degrees of freedom, a closed line loop just above the floor;
* a map box is a cube of its reported ``size`` (length along its x, width along its y) and
  :data:`BOX_HEIGHT_M` tall, coloured by its track state; a box without a size (0 x 0) is a small
  marker cube; a text above it gives its id, state and the faces seen. ``heading_known`` adds an
  arrow along the box's +x. Entity ids are ``box/<box_id>``;
* a true box has its four faces coloured as ``TruthBox.faces`` says (+x, +y, -x, -y; ``none``:
  unlabelled); a true robot is a cylinder of its radius;
* a goal (entity ``goal/<goal_id>``) is its position tolerance as a circle, its heading as a
  line, the box's outline at the target when the map gave the box's size, and a text with its
  state. A cancelling Goal adds nothing (its GoalStatus says ``cancelled``);
* a scan's misses (a range at or beyond ``range_max_m``) are sent as +inf, which Foxglove does
  not draw.

Pure: no I/O, no Zenoh. Tests: tests/recording/test_derive.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from foxglove import messages as fm

from protocol import keys
from protocol import messages as m

ELLIPSE_CONFIDENCE = 0.95
ELLIPSE_K = math.sqrt(-2.0 * math.log(1.0 - ELLIPSE_CONFIDENCE))  # chi2(2) quantile, sqrt
ELLIPSE_POINTS = 32
BOX_HEIGHT_M = 0.5  # boxpush boxes' default height; the map does not carry heights
UNSIZED_BOX_M = 0.2
FACE_SLAB_M = 0.02
JPEG_QUALITY = 85
MAP_BOXES, GOALS, TRUTH, TF = "/map/boxes", "/goals", "/truth", "/tf"

STATE_COLOURS = {"confirmed": (0.1, 0.6, 0.9, 0.8), "tentative": (0.9, 0.7, 0.1, 0.6),
                 "stale": (0.5, 0.5, 0.5, 0.5)}
GOAL_COLOURS = {"pending": (0.9, 0.7, 0.1, 1.0), "assigned": (0.2, 0.6, 1.0, 1.0),
                "pushing": (0.2, 0.4, 1.0, 1.0), "delivered": (0.1, 0.8, 0.2, 1.0),
                "failed": (0.9, 0.1, 0.1, 1.0), "cancelled": (0.5, 0.5, 0.5, 1.0),
                "requested": (0.8, 0.8, 0.8, 1.0)}
FACE_COLOURS = {"red": (0.9, 0.1, 0.1, 1.0), "green": (0.1, 0.7, 0.2, 1.0),
                "blue": (0.1, 0.3, 0.9, 1.0), "yellow": (0.95, 0.85, 0.1, 1.0),
                "orange": (1.0, 0.5, 0.0, 1.0), "magenta": (0.9, 0.1, 0.8, 1.0),
                "cyan": (0.1, 0.8, 0.9, 1.0), "white": (1.0, 1.0, 1.0, 1.0),
                "black": (0.05, 0.05, 0.05, 1.0)}
UNKNOWN_FACE = (0.7, 0.7, 0.7, 1.0)
BODY = (0.75, 0.6, 0.45, 0.9)  # a true box's cardboard
ROBOT = (0.3, 0.3, 0.3, 0.9)
ELLIPSE = (1.0, 0.4, 0.0, 1.0)


@dataclass(frozen=True)
class Derived:
    """One Foxglove message for ``topic``; ``log_time_ns`` is the source message's sim time."""

    topic: str
    message: Any  # a foxglove.messages class instance (PoseInFrame, LaserScan, ...)
    log_time_ns: int


def topic_of(robot_id: str, what: str) -> str:
    """``/robots/<id>/<what>`` for what in pose, covariance, scan, camera."""
    return f"/robots/{robot_id}/{what}"


def base_frame(robot_id: str) -> str:
    return f"{robot_id}/base"


# --- pure maths ---------------------------------------------------------------------------


def stamp_ns(stamp_s: float) -> int:
    """Sim seconds -> integer nanoseconds (rounded)."""
    return int(round(stamp_s * 1e9))


def ellipse_axes(P) -> tuple[float, float, float]:
    """The 1-sigma semi-axes ``(major, minor)`` of a position covariance (its upper-left 2x2)
    and the major axis's angle from x (rad), in closed form: the eigenvalues of
    ``[[a, b], [b, c]]`` are ``(a + c) / 2 +- sqrt(((a - c) / 2)^2 + b^2)``, the major axis at
    ``atan2(2 b, a - c) / 2``. Negative eigenvalues (rounding) count as 0."""
    a, b, c = float(P[0][0]), 0.5 * (float(P[0][1]) + float(P[1][0])), float(P[1][1])
    mid, half = 0.5 * (a + c), math.hypot(0.5 * (a - c), b)
    return (math.sqrt(max(mid + half, 0.0)), math.sqrt(max(mid - half, 0.0)),
            0.5 * math.atan2(2.0 * b, a - c))


_CIRCLE = [(math.cos(t), math.sin(t))
           for t in (2.0 * math.pi * i / ELLIPSE_POINTS for i in range(ELLIPSE_POINTS))]


def ellipse_xy(P, k: float = ELLIPSE_K, x0: float = 0.0, y0: float = 0.0) -> list[tuple]:
    """:data:`ELLIPSE_POINTS` points ``(x, y)`` on the ellipse ``d^T P^-1 d = k^2`` about
    ``(x0, y0)`` (``d`` the offset)."""
    a, b, phi = ellipse_axes(P)
    c, s = math.cos(phi), math.sin(phi)
    ka, kb = k * a, k * b
    return [(x0 + c * ka * u - s * kb * v, y0 + s * ka * u + c * kb * v) for u, v in _CIRCLE]


def ellipse_points(P, k: float = ELLIPSE_K) -> np.ndarray:
    """The points of :func:`ellipse_xy` about the origin, as an n x 2 array."""
    return np.array(ellipse_xy(P, k))


def box_corners(x: float, y: float, theta: float, length_m: float, width_m: float) -> np.ndarray:
    """The 4 corners (4 x 2, map) of a box centred at ``(x, y)``, its length along ``theta``."""
    c, s = math.cos(theta), math.sin(theta)
    hl, hw = 0.5 * length_m, 0.5 * width_m
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    return local @ np.array([[c, s], [-s, c]]) + (x, y)


# --- Foxglove building blocks ---------------------------------------------------------------


def _ts(stamp_s: float) -> fm.Timestamp:
    ns = stamp_ns(stamp_s)
    return fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _quat(theta: float) -> fm.Quaternion:
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * theta), w=math.cos(0.5 * theta))


def _pose(x: float, y: float, theta: float, z: float = 0.0) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=x, y=y, z=z), orientation=_quat(theta))


def _colour(rgba) -> fm.Color:
    r, g, b, a = rgba
    return fm.Color(r=r, g=g, b=b, a=a)


def _loop(points, z: float, rgba, thickness: float = 0.02) -> fm.LinePrimitive:
    """A closed line through ``points`` (pairs of floats, or an n x 2 array)."""
    pts = [fm.Point3(x=float(px), y=float(py), z=z) for px, py in points]
    return fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineLoop, pose=_pose(0.0, 0.0, 0.0),
                            thickness=thickness, scale_invariant=False, points=pts,
                            color=_colour(rgba))


def _text(x: float, y: float, z: float, text: str, rgba=(1.0, 1.0, 1.0, 1.0)) -> fm.TextPrimitive:
    return fm.TextPrimitive(pose=_pose(x, y, 0.0, z), billboard=True, font_size=14.0,
                            scale_invariant=True, color=_colour(rgba), text=text)


def _ellipse_line(x: float, y: float, P) -> fm.LinePrimitive:
    return _loop(ellipse_xy(P, ELLIPSE_K, x, y), 0.01, ELLIPSE)


def _transform(stamp: float, parent: str, child: str, x: float, y: float, theta: float,
               z: float = 0.0) -> fm.FrameTransform:
    return fm.FrameTransform(timestamp=_ts(stamp), parent_frame_id=parent, child_frame_id=child,
                             translation=fm.Vector3(x=x, y=y, z=z), rotation=_quat(theta))


# --- per message ----------------------------------------------------------------------------


def robot_pose(msg: m.RobotPose) -> list[Derived]:
    """PoseInFrame on ``/robots/<id>/pose``, the position ellipse, and ``map`` -> base on /tf."""
    t, p, rid = stamp_ns(msg.stamp), msg.pose, msg.robot_id
    pose = fm.PoseInFrame(timestamp=_ts(msg.stamp), frame_id=msg.frame_id,
                          pose=_pose(p.x, p.y, p.theta))
    ent = fm.SceneEntity(timestamp=_ts(msg.stamp), frame_id=msg.frame_id, id=f"{rid}/covariance",
                         lines=[_ellipse_line(p.x, p.y, p.covariance)],
                         metadata=[fm.KeyValuePair(key="localisation", value=msg.localisation)])
    tf = _transform(msg.stamp, msg.frame_id, base_frame(rid), p.x, p.y, p.theta)
    return [Derived(topic_of(rid, "pose"), pose, t),
            Derived(topic_of(rid, "covariance"), fm.SceneUpdate(entities=[ent]), t),
            Derived(TF, tf, t)]


def scan_ranges(msg: m.Scan) -> list[float]:
    """The ranges with misses (at or beyond ``range_max_m``) as +inf."""
    r = msg.ranges.astype(np.float64)
    r[r >= msg.range_max_m] = np.inf
    return r.tolist()


def laser_scan(msg: m.Scan) -> list[Derived]:
    """LaserScan in the laser's frame, and the mount as ``<id>/base`` -> laser on /tf."""
    t = stamp_ns(msg.stamp)
    scan = fm.LaserScan(timestamp=_ts(msg.stamp), frame_id=msg.frame_id, pose=_pose(0, 0, 0),
                        start_angle=msg.angle_min_rad, end_angle=msg.angle_max_rad,
                        ranges=scan_ranges(msg))
    mt = msg.mount
    tf = _transform(msg.stamp, base_frame(msg.robot_id), msg.frame_id, mt.x, mt.y, mt.theta)
    return [Derived(topic_of(msg.robot_id, "scan"), scan, t), Derived(TF, tf, t)]


def jpeg(image: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    """A BGR image (H x W x 3, uint8) as JPEG bytes."""
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(image),
                           [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def camera_image(msg: m.CameraFrame) -> list[Derived]:
    """CompressedImage (JPEG) in the camera's frame; the mount as base -> camera on /tf."""
    t = stamp_ns(msg.stamp)
    img = fm.CompressedImage(timestamp=_ts(msg.stamp), frame_id=msg.frame_id,
                             data=jpeg(msg.image), format="jpeg")
    mt = msg.mount
    tf = _transform(msg.stamp, base_frame(msg.robot_id), msg.frame_id, mt.x, mt.y, mt.theta,
                    msg.mount_height_m)
    return [Derived(topic_of(msg.robot_id, "camera"), img, t), Derived(TF, tf, t)]


def box_entity(b: m.FusedBox) -> fm.SceneEntity:
    """One map box: its cube, covariance ellipse, heading arrow (if known) and id text."""
    p, size = b.pose, b.size
    sized = size.length_m > 0 and size.width_m > 0
    lx, wy = (size.length_m, size.width_m) if sized else (UNSIZED_BOX_M, UNSIZED_BOX_M)
    h = BOX_HEIGHT_M if sized else UNSIZED_BOX_M
    cube = fm.CubePrimitive(pose=_pose(p.x, p.y, p.theta, 0.5 * h),
                            size=fm.Vector3(x=lx, y=wy, z=h),
                            color=_colour(STATE_COLOURS.get(b.state, STATE_COLOURS["stale"])))
    lines = [_ellipse_line(p.x, p.y, p.covariance)]
    arrows = []
    if b.heading_known:
        arrows.append(fm.ArrowPrimitive(pose=_pose(p.x, p.y, p.theta, h + 0.02),
                                        shaft_length=0.6 * lx, shaft_diameter=0.03,
                                        head_length=0.1, head_diameter=0.08,
                                        color=_colour((1.0, 1.0, 1.0, 1.0))))
    faces = ",".join(b.faces) if b.faces else "no face"
    label = f"{b.box_id} {b.state} ({faces})" + ("" if sized else " size unknown")
    return fm.SceneEntity(timestamp=_ts(b.stamp), frame_id=b.frame_id, id=f"box/{b.box_id}",
                          cubes=[cube], lines=lines, arrows=arrows,
                          texts=[_text(p.x, p.y, h + 0.25, label)])


def truth_scene(msg: m.Truth) -> fm.SceneUpdate:
    """Every true box (faces coloured as the message says) and robot, replacing the last."""
    ents = []
    for b in msg.boxes:
        p = b.pose
        cubes = [fm.CubePrimitive(pose=_pose(p.x, p.y, p.theta, 0.5 * BOX_HEIGHT_M),
                                  size=fm.Vector3(x=b.length_m, y=b.width_m, z=BOX_HEIGHT_M),
                                  color=_colour(BODY))]
        cubes += face_slabs(p.x, p.y, p.theta, b.length_m, b.width_m, b.faces)
        ents.append(fm.SceneEntity(timestamp=_ts(msg.stamp), frame_id=msg.frame_id,
                                   id=f"truth/box/{b.box_id}", cubes=cubes,
                                   texts=[_text(p.x, p.y, BOX_HEIGHT_M + 0.25, b.box_id)]))
    for r in msg.robots:
        p = r.pose
        cyl = fm.CylinderPrimitive(pose=_pose(p.x, p.y, p.theta, 0.15),
                                   size=fm.Vector3(x=2 * r.radius_m, y=2 * r.radius_m, z=0.3),
                                   bottom_scale=1.0, top_scale=1.0, color=_colour(ROBOT))
        ents.append(fm.SceneEntity(timestamp=_ts(msg.stamp), frame_id=msg.frame_id,
                                   id=f"truth/robot/{r.robot_id}", cylinders=[cyl]))
    return fm.SceneUpdate(deletions=[_delete_all(msg.stamp)], entities=ents)


def face_slabs(x: float, y: float, theta: float, length_m: float, width_m: float,
               faces) -> list[fm.CubePrimitive]:
    """Thin cubes on the +x, +y, -x, -y faces of a box, in the faces' colours (``none``: no
    slab)."""
    out = []
    c, s = math.cos(theta), math.sin(theta)
    for i, colour in enumerate(faces[:4]):
        if colour == "none":
            continue
        along_x = i % 2 == 0
        sign = 1.0 if i < 2 else -1.0
        off = sign * (0.5 * (length_m if along_x else width_m) + 0.5 * FACE_SLAB_M)
        dx, dy = (off, 0.0) if along_x else (0.0, off)
        size = (fm.Vector3(x=FACE_SLAB_M, y=width_m, z=BOX_HEIGHT_M) if along_x
                else fm.Vector3(x=length_m, y=FACE_SLAB_M, z=BOX_HEIGHT_M))
        out.append(fm.CubePrimitive(pose=_pose(x + c * dx - s * dy, y + s * dx + c * dy, theta,
                                               0.5 * BOX_HEIGHT_M),
                                    size=size, color=_colour(FACE_COLOURS.get(colour, UNKNOWN_FACE))))
    return out


def _delete_all(stamp: float) -> fm.SceneEntityDeletion:
    return fm.SceneEntityDeletion(timestamp=_ts(stamp), type=fm.SceneEntityDeletionType.All, id="")


def box_deletion(box_id: str, stamp: float) -> Derived:
    """A map box retired (a delete on ``map/boxes/<id>``): its entity goes."""
    d = fm.SceneEntityDeletion(timestamp=_ts(stamp), type=fm.SceneEntityDeletionType.MatchingId,
                               id=f"box/{box_id}")
    return Derived(MAP_BOXES, fm.SceneUpdate(deletions=[d]), stamp_ns(stamp))


def goal_entity(goal_id: str, state: str, pose: m.Pose2D, tolerance_m: float, stamp: float,
                size: tuple[float, float] | None, box_id: str = "") -> fm.SceneEntity:
    """A goal's target: tolerance circle, heading line, the box outline if ``size``, text."""
    rgba = GOAL_COLOURS.get(state, GOAL_COLOURS["requested"])
    circle = ellipse_xy(((tolerance_m ** 2, 0.0), (0.0, tolerance_m ** 2)), 1.0, pose.x, pose.y)
    lines = [_loop(circle, 0.01, rgba)]
    ahead = 0.4 if size is None else 0.5 * size[0] + 0.2
    head = (pose.x + ahead * math.cos(pose.theta), pose.y + ahead * math.sin(pose.theta))
    lines.append(fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip,
                                  pose=_pose(0.0, 0.0, 0.0), thickness=0.02,
                                  points=[fm.Point3(x=pose.x, y=pose.y, z=0.01),
                                          fm.Point3(x=head[0], y=head[1], z=0.01)],
                                  color=_colour(rgba)))
    if size is not None:
        lines.append(_loop(box_corners(pose.x, pose.y, pose.theta, *size), 0.01, rgba))
    label = f"{goal_id} {state}" + (f" ({box_id})" if box_id else "")
    return fm.SceneEntity(timestamp=_ts(stamp), frame_id="map", id=f"goal/{goal_id}",
                          lines=lines, texts=[_text(pose.x, pose.y, 0.4, label, rgba)])


class Deriver:
    """Turns decoded boxpush messages into :class:`Derived` Foxglove messages (module doc).

    Keeps the box sizes the map reported (for goal outlines). ``derive(key, msg)``; a Zenoh
    delete on a map box key goes to ``deleted(key, stamp)``."""

    def __init__(self, images: bool = True) -> None:
        self.images = images
        self.box_sizes: dict[str, tuple[float, float]] = {}

    def derive(self, key: str, msg: m.Message) -> list[Derived]:
        t = stamp_ns(msg.stamp)
        if isinstance(msg, m.RobotPose):
            return robot_pose(msg)
        if isinstance(msg, m.Scan):
            return laser_scan(msg)
        if isinstance(msg, m.CameraFrame):
            return camera_image(msg) if self.images else []
        if isinstance(msg, m.FusedBox):
            self._size(msg)
            return [Derived(MAP_BOXES, fm.SceneUpdate(entities=[box_entity(msg)]), t)]
        if isinstance(msg, m.BoxMap):
            for b in msg.boxes:
                self._size(b)
            return [Derived(MAP_BOXES, fm.SceneUpdate(
                deletions=[_delete_all(msg.stamp)], entities=[box_entity(b) for b in msg.boxes]),
                t)]
        if isinstance(msg, m.GoalStatus):
            ent = goal_entity(msg.goal_id, msg.state, msg.pose, msg.tolerance_m, msg.stamp,
                              self.box_sizes.get(msg.box_id), msg.box_id)
            return [Derived(GOALS, fm.SceneUpdate(entities=[ent]), t)]
        if isinstance(msg, m.Goal):
            if msg.cancel:
                return []
            ent = goal_entity(msg.goal_id, "requested", msg.pose, msg.tolerance_m, msg.stamp,
                              self.box_sizes.get(msg.box_id), msg.box_id)
            return [Derived(GOALS, fm.SceneUpdate(entities=[ent]), t)]
        if isinstance(msg, m.Truth):
            return [Derived(TRUTH, truth_scene(msg), t)]
        return []

    def deleted(self, key: str, stamp: float) -> list[Derived]:
        """A Zenoh delete on ``key`` (only a map box's means anything here)."""
        try:
            k = keys.parse(key)
        except keys.KeyError_:
            return []
        if k.kind != "map_box" or k.ident is None:
            return []
        self.box_sizes.pop(k.ident, None)
        return [box_deletion(k.ident, stamp)]

    def _size(self, b: m.FusedBox) -> None:
        if b.size.length_m > 0 and b.size.width_m > 0:
            self.box_sizes[b.box_id] = (b.size.length_m, b.size.width_m)


DERIVED_KINDS = frozenset({"pose", "scan", "camera", "map", "map_box", "goal", "goal_status",
                           "truth"})
"""Key kinds (protocol.keys.parse) whose messages :meth:`Deriver.derive` turns into something:
a recorder decodes only these."""
