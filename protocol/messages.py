"""Every boxpush message, as frozen dataclasses with documented, checked fields.

Each message carries a schema name and version (class attributes ``SCHEMA``, ``VERSION`` and the
versions its decoder accepts, ``ACCEPTS``), a ``stamp`` (simulation seconds: the world's clock,
never wall time), a per-publisher sequence number ``seq`` (for loss and reorder detection), and
its ``source`` (the publisher's id). Messages tied to a frame carry ``frame_id``.

Units are SI; poses are ``(x, y, theta)`` in metres and radians with a 3x3 row-major covariance
(:class:`PoseCov`). Frames follow protocol/frames.py. docs/protocol.md lists every field.

Construction validates (protocol/schema.py): a message that exists is a valid message. Arrays
are read-only numpy arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .frames import as_pose
from .schema import (
    Angle,
    Array,
    Bool,
    Covariance,
    Dict,
    FieldError,
    Float,
    Int,
    List,
    Nested,
    OptionalCovariance,
    PSD_TOL,
    Record,
    Str,
    fld,
)

NAME = Str(name=True, allow_empty=False)
FRAME = Str(max_len=128, allow_empty=False)
DEFAULT_FACE_COLOURS = ("red", "green", "blue", "yellow")  # +x, +y, -x, -y faces
SPEED_LIMIT_M_S = 20.0
MAX_SEQ = 2**63 - 1

# --- nested value types --------------------------------------------------------------------


@dataclass(frozen=True, eq=False, kw_only=True)
class Pose2D(Record):
    """A pose without uncertainty (a sensor mount, a ground-truth pose)."""

    x: float = fld(Float(unit="m"), doc="position x")
    y: float = fld(Float(unit="m"), doc="position y")
    theta: float = fld(Angle(), doc="heading, counter-clockwise from the parent x axis")

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta])

    @classmethod
    def from_array(cls, p) -> "Pose2D":
        x, y, t = as_pose(p)
        return cls(x=x, y=y, theta=t)


@dataclass(frozen=True, eq=False, kw_only=True)
class PoseCov(Record):
    """A pose with its 3x3 covariance over (x, y, theta), row-major on the wire."""

    x: float = fld(Float(unit="m"), doc="position x")
    y: float = fld(Float(unit="m"), doc="position y")
    theta: float = fld(Angle(), doc="heading, counter-clockwise from the parent x axis")
    covariance: np.ndarray = fld(Covariance(), doc="3x3 covariance of (x, y, theta), m^2/rad^2")

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta])

    @classmethod
    def from_arrays(cls, p, P) -> "PoseCov":
        x, y, t = as_pose(p)
        P = np.asarray(P, dtype=np.float64).reshape(3, 3)
        return cls(x=x, y=y, theta=t, covariance=0.5 * (P + P.T))


@dataclass(frozen=True, eq=False, kw_only=True)
class TruthRobot(Record):
    robot_id: str = fld(NAME, doc="robot id")
    pose: Pose2D = fld(Nested(Pose2D), doc="true pose of the robot base in map")
    radius_m: float = fld(Float(0.0, 10.0, "m"), doc="footprint radius")


@dataclass(frozen=True, eq=False, kw_only=True)
class TruthBox(Record):
    box_id: str = fld(NAME, doc="stable box id from the scenario")
    pose: Pose2D = fld(Nested(Pose2D), doc="true pose of the box centre in map (x along length)")
    length_m: float = fld(Float(0.0, 100.0, "m"), doc="size along the box x axis")
    width_m: float = fld(Float(0.0, 100.0, "m"), doc="size along the box y axis")
    faces: tuple[str, ...] = fld(
        List(NAME, max_len=4), default=DEFAULT_FACE_COLOURS, doc="label colours of +x, +y, -x, -y"
    )

    def _check(self) -> None:
        if len(self.faces) != 4:
            raise FieldError("faces", f"needs 4 colours (+x, +y, -x, -y), got {len(self.faces)}")


@dataclass(frozen=True, eq=False, kw_only=True)
class BoxSize(Record):
    """A box's size as a robot's catalogue names it (0 x 0: not reported)."""

    box_type: str = fld(Str(name=True), default="", doc="catalogue entry ('' if none)")
    length_m: float = fld(Float(0.0, unit="m"), default=0.0, doc="size along the box x axis")
    width_m: float = fld(Float(0.0, unit="m"), default=0.0, doc="size along the box y axis")


@dataclass(frozen=True, eq=False, kw_only=True)
class BoxObservation(Record):
    """One box measured by one robot from one scan.

    ``shared_covariance`` (map, over the box's x, y, theta) is the part of ``pose.covariance``
    that this observation's error shares with the same robot's other observations (the robot's
    pose error at the stamp that persists: a range offset, calibration errors, the floor plan's
    own errors); the rest, ``pose.covariance - shared_covariance``, is independent between them
    (the fit, the part of the pose error fresh at this stamp). Empty: not given (the receiver
    then takes the whole robot pose part as shared). It may not exceed the total."""

    pose: PoseCov = fld(Nested(PoseCov), doc="box centre pose in map, covariance propagated")
    shared_covariance: np.ndarray = fld(
        OptionalCovariance(), default=np.zeros((0, 0)),
        doc="the part of pose.covariance shared with the robot's other observations, "
            "m^2/rad^2; the rest is independent between them (empty: not given)")
    relative: PoseCov = fld(Nested(PoseCov), doc="box centre pose in the robot base frame")
    robot_pose: PoseCov = fld(Nested(PoseCov), doc="the robot pose in map used for the transform")
    face: str = fld(Str(name=True), default="", doc="label colour seen ('' if none)")
    n_faces: int = fld(Int(0, 2), default=0, doc="box faces seen by the laser (1 or 2)")
    n_points: int = fld(Int(0, 100_000), default=0, doc="laser points used in the fit")
    residual_m: float = fld(Float(0.0, unit="m"), default=0.0, doc="RMS point-to-model residual")
    method: str = fld(Str(max_len=32), default="", doc="fit method, e.g. 'rect-ml' or 'paper'")
    size: BoxSize = fld(Nested(BoxSize), default=BoxSize(),
                        doc="the kind of box the fit found (none reported: 0 x 0)")

    def _check(self) -> None:
        S = self.shared_covariance
        if not OptionalCovariance.given(S):
            return
        P = self.pose.covariance
        scale = max(1.0, float(np.abs(P).max()), float(np.abs(S).max()))
        low = float(np.linalg.eigvalsh(0.5 * ((P - S) + (P - S).T)).min())
        if low < -PSD_TOL * scale:
            raise FieldError("shared_covariance",
                             f"exceeds pose.covariance (pose.covariance - shared_covariance has "
                             f"the eigenvalue {low:.3g}; it must be positive semi-definite)")

    @property
    def shared(self) -> np.ndarray | None:
        """``shared_covariance`` as a 3x3 array, or None when not given."""
        S = self.shared_covariance
        return S if OptionalCovariance.given(S) else None


@dataclass(frozen=True, eq=False, kw_only=True)
class Message(Record):
    """Header shared by every message."""

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1
    ACCEPTS: ClassVar[tuple[int, ...]] = (1,)

    stamp: float = fld(Float(0.0, unit="s"), doc="simulation time of the data, s")
    seq: int = fld(Int(0, MAX_SEQ), doc="per-publisher sequence number")
    source: str = fld(NAME, doc="id of the publisher")


# --- world ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, kw_only=True)
class Clock(Message):
    """The world's clock: on ``world/clock`` at the scenario's clock rate, and on each robot's
    ``world/robots/<id>/tick`` after every physics step, after that robot's samples of the step:
    a robot that has handled the tick stamped ``t`` has seen every sample up to ``t``."""

    SCHEMA: ClassVar[str] = "boxpush.Clock"
    realtime_factor: float = fld(Float(0.0, unit="1"), doc="target sim/wall speed (0: max)")
    measured_factor: float = fld(Float(0.0, unit="1"), default=0.0, doc="measured sim/wall speed")
    step_s: float = fld(Float(1e-6, 10.0, "s"), default=0.01, doc="physics step")
    pace_lag_s: float = fld(Float(0.0, unit="s"), default=0.0,
                            doc="most sim time the world runs ahead of a paced robot's ack; "
                                "also the delay before a wheel command takes effect")
    paced: tuple[str, ...] = fld(List(NAME, 1000), default=(),
                                 doc="robots the world waits for")
    stalled: tuple[str, ...] = fld(List(NAME, 1000), default=(),
                                   doc="paced robots dropped from pacing after the wall timeout")


@dataclass(frozen=True, eq=False, kw_only=True)
class Encoders(Message):
    SCHEMA: ClassVar[str] = "boxpush.Encoders"
    robot_id: str = fld(NAME, doc="robot id")
    left_ticks: int = fld(Int(-(2**62), 2**62), doc="cumulative left wheel ticks")
    right_ticks: int = fld(Int(-(2**62), 2**62), doc="cumulative right wheel ticks")
    ticks_per_rev: int = fld(Int(1, 10**9), doc="encoder ticks per wheel revolution")
    wheel_radius_m: float = fld(Float(1e-4, 10.0, "m"), doc="nominal wheel radius")
    wheel_separation_m: float = fld(Float(1e-3, 100.0, "m"), doc="nominal wheel separation")


@dataclass(frozen=True, eq=False, kw_only=True)
class Scan(Message):
    """A 2D laser scan; beam i is at ``angle_min_rad + i * angle_increment_rad`` in the laser
    frame (0 straight ahead, counter-clockwise positive). A range of ``range_max_m`` is a miss."""

    SCHEMA: ClassVar[str] = "boxpush.Scan"
    robot_id: str = fld(NAME, doc="robot id")
    frame_id: str = fld(FRAME, doc="laser frame, '<robot>/laser'")
    mount: Pose2D = fld(Nested(Pose2D), doc="laser pose in the robot base frame")
    angle_min_rad: float = fld(Angle(), doc="angle of the first beam")
    angle_max_rad: float = fld(Angle(), doc="angle of the last beam")
    angle_increment_rad: float = fld(Float(1e-6, math.pi, "rad"), doc="angle between beams")
    range_min_m: float = fld(Float(0.0, 1000.0, "m"), doc="shortest measurable range")
    range_max_m: float = fld(Float(0.0, 1000.0, "m"), doc="longest range; misses read this")
    ranges: np.ndarray = fld(
        Array("<f4", (None,), lo=0.0, max_items=100_000), doc="ranges, float32, m"
    )

    def _check(self) -> None:
        if self.angle_max_rad < self.angle_min_rad:
            raise FieldError("angle_max_rad", "is less than angle_min_rad")
        n = round((self.angle_max_rad - self.angle_min_rad) / self.angle_increment_rad) + 1
        if len(self.ranges) != n:
            raise FieldError("ranges", f"has {len(self.ranges)} beams; the geometry gives {n}")
        if self.range_max_m <= self.range_min_m:
            raise FieldError("range_max_m", "must exceed range_min_m")
        if len(self.ranges) and float(self.ranges.max()) > self.range_max_m * (1 + 1e-6):
            raise FieldError("ranges", f"values above range_max_m {self.range_max_m}")

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min_rad + self.angle_increment_rad * np.arange(len(self.ranges))


@dataclass(frozen=True, eq=False, kw_only=True)
class CameraFrame(Message):
    """A pinhole camera image, rows top to bottom, 8-bit BGR, with its intrinsics."""

    SCHEMA: ClassVar[str] = "boxpush.CameraFrame"
    robot_id: str = fld(NAME, doc="robot id")
    frame_id: str = fld(FRAME, doc="camera frame, '<robot>/camera'")
    mount: Pose2D = fld(Nested(Pose2D), doc="camera pose in the robot base frame (optical axis x)")
    mount_height_m: float = fld(Float(0.0, 100.0, "m"), doc="camera height above the floor")
    width: int = fld(Int(1, 8192), doc="image width, px")
    height: int = fld(Int(1, 8192), doc="image height, px")
    encoding: str = fld(Str(choices=("bgr8",)), default="bgr8", doc="pixel layout")
    fx: float = fld(Float(1e-6, unit="px"), doc="focal length x, px")
    fy: float = fld(Float(1e-6, unit="px"), doc="focal length y, px")
    cx: float = fld(Float(unit="px"), doc="principal point x, px")
    cy: float = fld(Float(unit="px"), doc="principal point y, px")
    image: np.ndarray = fld(Array("|u1", (None, None, 3), max_items=8192 * 8192 * 3), doc="HxWx3")

    def _check(self) -> None:
        if self.image.shape != (self.height, self.width, 3):
            raise FieldError(
                "image", f"shape {self.image.shape} is not ({self.height}, {self.width}, 3)"
            )


@dataclass(frozen=True, eq=False, kw_only=True)
class Truth(Message):
    """Ground truth, for evaluation only: robots never read it."""

    SCHEMA: ClassVar[str] = "boxpush.Truth"
    frame_id: str = fld(FRAME, default="map", doc="frame of the poses")
    robots: tuple[TruthRobot, ...] = fld(List(Nested(TruthRobot), 1000), doc="every robot")
    boxes: tuple[TruthBox, ...] = fld(List(Nested(TruthBox), 1000), doc="every box")


@dataclass(frozen=True, eq=False, kw_only=True)
class Teleport(Message):
    """A test-only kidnap: the world puts robot ``robot_id`` at ``pose`` (map), at rest, at the
    first physics step at or after ``at_s`` (one already past: after the next step); its
    encoders do not count the jump. Only a world started with ``--test-commands`` listens; it
    refuses (logs and counts) an unknown robot or a pose not free at that time."""

    SCHEMA: ClassVar[str] = "boxpush.Teleport"
    robot_id: str = fld(NAME, doc="robot to move")
    pose: Pose2D = fld(Nested(Pose2D), doc="where to put its base, map frame")
    at_s: float = fld(Float(0.0, unit="s"), default=0.0,
                      doc="apply right after the first step at or after this sim time "
                          "(past, e.g. 0: after the next step)")


# --- robots --------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, kw_only=True)
class WheelCommand(Message):
    """Wheel rim speeds. ``stamp`` is the sensor time the command was computed for; the world
    applies it at ``stamp + pace_lag_s`` (its Clock says the lag), never earlier."""

    SCHEMA: ClassVar[str] = "boxpush.WheelCommand"
    robot_id: str = fld(NAME, doc="robot id")
    left_m_s: float = fld(Float(-SPEED_LIMIT_M_S, SPEED_LIMIT_M_S, "m/s"), doc="left rim speed")
    right_m_s: float = fld(Float(-SPEED_LIMIT_M_S, SPEED_LIMIT_M_S, "m/s"), doc="right rim speed")


LOCALISATION_STATES = ("dead_reckoning", "tracking", "lost", "relocalising", "ambiguous")
"""How a robot knows its pose (docs/protocol.md, Localisation): ``dead_reckoning`` odometry only
(no floor plan), ``tracking`` matched against the floor plan, ``lost`` the scans no longer fit
the pose, ``relocalising`` a global search's candidate being confirmed, ``ambiguous`` several
poses fit equally well (the one published is the best by the odometry prior, its covariance
says how unsure)."""


@dataclass(frozen=True, eq=False, kw_only=True)
class RobotPose(Message):
    """A robot's estimate of its base pose in ``frame_id``, and how it got it (``localisation``)."""

    SCHEMA: ClassVar[str] = "boxpush.RobotPose"
    robot_id: str = fld(NAME, doc="robot id")
    frame_id: str = fld(FRAME, default="map", doc="frame of the pose")
    pose: PoseCov = fld(Nested(PoseCov), doc="robot base pose and covariance")
    linear_m_s: float = fld(Float(unit="m/s"), default=0.0, doc="forward speed estimate")
    angular_rad_s: float = fld(Float(unit="rad/s"), default=0.0, doc="turn rate estimate")
    localisation: str = fld(Str(choices=LOCALISATION_STATES), default="dead_reckoning",
                            doc="how the robot knows this pose (see Localisation under Payloads)")


@dataclass(frozen=True, eq=False, kw_only=True)
class BoxObservations(Message):
    """The boxes a robot measured in one scan (stamp: the scan's time)."""

    SCHEMA: ClassVar[str] = "boxpush.BoxObservations"
    robot_id: str = fld(NAME, doc="robot id")
    frame_id: str = fld(FRAME, default="map", doc="frame of the global poses")
    observations: tuple[BoxObservation, ...] = fld(
        List(Nested(BoxObservation), 1000), doc="one entry per box measured"
    )


@dataclass(frozen=True, eq=False, kw_only=True)
class RobotStatus(Message):
    SCHEMA: ClassVar[str] = "boxpush.RobotStatus"
    robot_id: str = fld(NAME, doc="robot id")
    state: str = fld(Str(max_len=32, allow_empty=False), doc="behaviour state")
    sensors_ok: bool = fld(Bool(), default=True, doc="every sensor recently heard from")
    counters: dict[str, int] = fld(Dict(Int(0)), default={}, doc="health counters by name")
    latency_s: float = fld(Float(0.0, unit="s"), default=0.0, doc="median processing latency")
    faults: tuple[str, ...] = fld(List(Str(max_len=256), 100), default=(), doc="active faults")
    lag_s: float = fld(Float(0.0, unit="s"), default=0.0,
                       doc="sim time from the newest Clock heard to the newest processed")
    laser_sigma_m: float = fld(Float(0.0, unit="m"), default=0.0,
                               doc="the laser's range noise as the robot now estimates it")


@dataclass(frozen=True, eq=False, kw_only=True)
class SensorAck(Message):
    """A robot's progress: ``stamp`` is the newest world Clock it has fully processed (every
    sample up to it handled, every message it caused published before this ack; 0 before the
    first). The world paces itself on it; the coordinator orders observations by it."""

    SCHEMA: ClassVar[str] = "boxpush.SensorAck"
    robot_id: str = fld(NAME, doc="robot id")
    cmd_seq: int = fld(Int(-1, MAX_SEQ), default=-1,
                       doc="seq of the last WheelCommand published before this ack (-1: none)")
    paced: bool = fld(Bool(), default=True, doc="the world should wait for this robot")


# --- coordinator ---------------------------------------------------------------------------

TRACK_STATES = ("tentative", "confirmed", "stale")


@dataclass(frozen=True, eq=False, kw_only=True)
class FusedBox(Message):
    """One box of the shared map. ``stamp`` is the sim time of the last observation fused."""

    SCHEMA: ClassVar[str] = "boxpush.FusedBox"
    box_id: str = fld(NAME, doc="stable track id")
    frame_id: str = fld(FRAME, default="map", doc="frame of the pose")
    pose: PoseCov = fld(Nested(PoseCov), doc="fused box centre pose and covariance")
    state: str = fld(Str(choices=TRACK_STATES), doc="track life-cycle state")
    robots: tuple[str, ...] = fld(List(NAME, 1000), default=(), doc="robots that contributed")
    n_observations: int = fld(Int(0), default=0, doc="observations fused")
    faces: tuple[str, ...] = fld(List(NAME, 16), default=(), doc="label colours seen")
    heading_known: bool = fld(Bool(), default=False,
                              doc="face colours fixed the heading (else it is ambiguous by pi)")
    size: BoxSize = fld(Nested(BoxSize), default=BoxSize(),
                        doc="the kind of box, as the robots reported it (none: 0 x 0)")


@dataclass(frozen=True, eq=False, kw_only=True)
class BoxMap(Message):
    SCHEMA: ClassVar[str] = "boxpush.BoxMap"
    frame_id: str = fld(FRAME, default="map", doc="frame of the poses")
    boxes: tuple[FusedBox, ...] = fld(List(Nested(FusedBox), 10_000), doc="every track")
    robots_alive: tuple[str, ...] = fld(List(NAME, 1000), default=(), doc="robots alive now")
    robots_gone: tuple[str, ...] = fld(List(NAME, 1000), default=(), doc="robots that left")


# --- goals and pushing ---------------------------------------------------------------------

GOAL_STATES = ("pending", "assigned", "pushing", "delivered", "failed", "cancelled")
"""A goal's progress (docs/protocol.md, Goals): ``pending`` accepted, waiting for robots;
``assigned`` a team is on its way to the box; ``pushing`` the box is moving; ``delivered`` the
map puts the box inside the tolerance; ``failed`` refused or given up (``reason`` says why);
``cancelled`` withdrawn by its owner."""

PUSH_PHASES = ("idle", "look", "approach", "push", "reposition", "wait", "done", "stalled",
               "failed")
"""What a robot does for its task: ``idle`` no task; ``look`` looking for the goal's box round
the place the goal names (a task with ``look``); ``approach`` driving to its contact point;
``push`` in contact, moving the box; ``reposition`` backing off to a new contact; ``wait``
holding for team mates or a robot in the way; ``done`` the box is inside the tolerance as the
robot sees it; ``stalled`` pushing without the box moving; ``failed`` no path (``reason``)."""


@dataclass(frozen=True, eq=False, kw_only=True)
class Goal(Message):
    """A user's request on ``goals/<goal_id>``: move one box to ``pose``. The box is named by its
    map id (``box_id``) or by where it is now (``near``, the map box nearest that point within
    ``near_radius_m``); exactly one of the two. A later Goal with the same id replaces it;
    ``cancel`` withdraws it."""

    SCHEMA: ClassVar[str] = "boxpush.Goal"
    goal_id: str = fld(NAME, doc="goal id, the key chunk")
    box_id: str = fld(Str(name=True), default="", doc="map box id ('' when named by ``near``)")
    near: tuple[float, ...] = fld(List(Float(unit="m"), 2), default=(),
                                  doc="map [x, y] the box is near now (empty when ``box_id``)")
    near_radius_m: float = fld(Float(0.0, 100.0, "m", lo_open=True), default=0.5,
                               doc="how far from ``near`` the box's map centre may be")
    pose: Pose2D = fld(Nested(Pose2D), doc="target pose of the box centre, map frame")
    tolerance_m: float = fld(Float(0.0, 10.0, "m", lo_open=True), default=0.05,
                             doc="delivered when the centre is this close")
    tolerance_deg: float = fld(Float(0.0, 180.0, "deg", lo_open=True), default=5.0,
                               doc="... and the heading this close (degrees)")
    cancel: bool = fld(Bool(), default=False, doc="withdraw the goal of this id")

    def _check(self) -> None:
        if self.cancel:
            return
        if bool(self.box_id) == bool(self.near):
            raise FieldError("box_id", "name the box by exactly one of box_id and near")
        if self.near and len(self.near) != 2:
            raise FieldError("near", f"a point needs two numbers [x, y], got {len(self.near)}")


@dataclass(frozen=True, eq=False, kw_only=True)
class GoalStatus(Message):
    """A goal's progress on ``goals/<goal_id>/status``, put by the coordinator's dispatcher on
    every change and answered to ``get``. ``error_m`` / ``heading_error_deg``: the map box
    against the target (0 before the box is known)."""

    SCHEMA: ClassVar[str] = "boxpush.GoalStatus"
    goal_id: str = fld(NAME, doc="goal id")
    state: str = fld(Str(choices=GOAL_STATES), doc="progress (see Goals under Payloads)")
    reason: str = fld(Str(max_len=512), default="", doc="why it failed or waits")
    box_id: str = fld(Str(name=True), default="", doc="the map box ('' until resolved)")
    pose: Pose2D = fld(Nested(Pose2D), doc="target pose, map frame")
    tolerance_m: float = fld(Float(0.0, 10.0, "m", lo_open=True), default=0.05,
                             doc="position tolerance")
    tolerance_deg: float = fld(Float(0.0, 180.0, "deg", lo_open=True), default=5.0,
                               doc="heading tolerance (degrees)")
    robots: tuple[str, ...] = fld(List(NAME, 1000), default=(), doc="the team on it now")
    needs_robots: int = fld(Int(0, 1000), default=0,
                            doc="robots the box needs (its sliding friction against traction)")
    error_m: float = fld(Float(0.0, unit="m"), default=0.0, doc="map centre to target")
    heading_error_deg: float = fld(Float(0.0, 180.0, "deg"), default=0.0,
                                   doc="map heading to target (degrees)")
    delivered_s: float = fld(Float(0.0, unit="s"), default=0.0,
                             doc="sim time it was delivered (0: not yet)")


@dataclass(frozen=True, eq=False, kw_only=True)
class Task(Message):
    """The dispatcher's order to one robot on ``tasks/<robot_id>``; each replaces the last. An
    empty ``goal_id`` stands the robot down. ``team`` lists every robot on the box in slot order
    (formation: slot ``i`` of ``n`` pushes the face at offset ``(i + 1/2) / n - 1/2`` of its
    length); a member at its contact point reports ``wait`` until a task with ``go`` comes (the
    dispatcher sends it when every member waits); ``box_pose`` is the map's estimate when the task was made; a task is re-sent when the
    map moves the box. A task with ``look`` has no box yet: the goal names its box by where it
    is and the map has none there, so the robot looks for it round ``box_pose``'s ``(x, y)``
    (robots/look.py); ``box_id`` is then empty and ``team`` this robot alone."""

    SCHEMA: ClassVar[str] = "boxpush.Task"
    robot_id: str = fld(NAME, doc="robot the task is for")
    goal_id: str = fld(Str(name=True), default="", doc="goal ('' : no task, stop pushing)")
    box_id: str = fld(Str(name=True), default="", doc="map box to push")
    box_pose: Pose2D = fld(Nested(Pose2D), default=Pose2D(x=0.0, y=0.0, theta=0.0),
                           doc="the box in the map now")
    box_size: BoxSize = fld(Nested(BoxSize), default=BoxSize(), doc="the box's kind and size")
    target: Pose2D = fld(Nested(Pose2D), default=Pose2D(x=0.0, y=0.0, theta=0.0),
                         doc="target pose of the box centre, map frame")
    tolerance_m: float = fld(Float(0.0, 10.0, "m", lo_open=True), default=0.05,
                             doc="position tolerance")
    tolerance_deg: float = fld(Float(0.0, 180.0, "deg", lo_open=True), default=5.0,
                               doc="heading tolerance (degrees)")
    team: tuple[str, ...] = fld(List(NAME, 100), default=(), doc="robots on this box, slot order")
    slot: int = fld(Int(0, 99), default=0, doc="this robot's index in ``team``")
    go: bool = fld(Bool(), default=True,
                   doc="push now (a team waits at its contacts until every member is there)")
    avoid: tuple[Pose2D, ...] = fld(List(Nested(Pose2D), 100), default=(),
                                    doc="where robots that left the fleet stand near the box "
                                        "(their last poses): obstacles for the box and the pusher")
    look: bool = fld(Bool(), default=False,
                     doc="look for the goal's box round ``box_pose`` (no map box yet)")

    def _check(self) -> None:
        if self.goal_id and (self.robot_id not in self.team
                             or self.team.index(self.robot_id) != self.slot):
            raise FieldError("slot", f"{self.robot_id} is not slot {self.slot} of {self.team}")
        if self.look and (not self.goal_id or self.box_id or len(self.team) != 1):
            raise FieldError("look", "a look is for a goal, with no box_id and a team of one")


@dataclass(frozen=True, eq=False, kw_only=True)
class TaskProgress(Message):
    """What a robot does for its task, on ``robots/<id>/task`` at 2 Hz and on every change.
    ``push_force_n`` (its traction: the most it can push) and ``box_loads_n`` (per box kind of
    its catalogue, the force that slides one) come from its configuration, so the dispatcher
    sizes teams from them. While pushing, ``box_pose`` is the robot's own estimate of the box."""

    SCHEMA: ClassVar[str] = "boxpush.TaskProgress"
    robot_id: str = fld(NAME, doc="robot id")
    goal_id: str = fld(Str(name=True), default="", doc="goal it works on ('' : none)")
    box_id: str = fld(Str(name=True), default="", doc="the box ('' : none)")
    phase: str = fld(Str(choices=PUSH_PHASES), default="idle",
                     doc="what it does (see Goals under Payloads)")
    reason: str = fld(Str(max_len=512), default="", doc="why stalled or failed")
    box_seen: bool = fld(Bool(), default=False, doc="``box_pose`` holds an estimate")
    box_pose: Pose2D = fld(Nested(Pose2D), default=Pose2D(x=0.0, y=0.0, theta=0.0),
                           doc="its own estimate of the box while it works on it")
    push_force_n: float = fld(Float(0.0, unit="N"), default=0.0,
                              doc="the most force it can push with (traction x weight)")
    box_loads_n: dict[str, float] = fld(Dict(Float(0.0, unit="N")), default={},
                                        doc="force that slides each box kind it knows")
    ready: bool = fld(Bool(), default=False,
                      doc="localised and free to take a task")


MESSAGE_TYPES: tuple[type[Message], ...] = (
    Clock,
    Encoders,
    Scan,
    CameraFrame,
    Truth,
    Teleport,
    WheelCommand,
    RobotPose,
    BoxObservations,
    RobotStatus,
    SensorAck,
    FusedBox,
    BoxMap,
    Goal,
    GoalStatus,
    Task,
    TaskProgress,
)
BY_SCHEMA: dict[str, type[Message]] = {m.SCHEMA: m for m in MESSAGE_TYPES}
