"""Pushing a box to a goal pose: a pure state machine over the box path (robots/box_path.py).

Conventions: map frame (REP-103), SI units, radians; poses ``[x, y, theta]``; times are sim
seconds passed in by the caller; the command is :class:`robots.behaviour.Command` ``(v, omega)``.
Nothing here reads a clock, the network or the simulator.

Phases (:attr:`PushStep.phase`, exact strings):

* ``approach``: drive to the staging point ``standoff_m`` in front of this robot's contact
  point on the first pushed face, round the box and the other boxes near the way (a visibility
  route over their corners grown by the robot's radius and ``route_margin_m``, off the walls),
  turn to face it, then creep forward until touching. A box estimate off the path's
  segment as ``reposition`` below says (a path planned from the map's older pose) is planned
  again first: the contact point, and the room for the robot at it, are where the box is now.
  Forward motion stops while the scan
  (``points_base``) shows something other than the box in the robot's corridor within
  ``safety_m`` (:func:`robots.behaviour.forward_clearance`); blocked for ``blocked_s`` the route
  is planned again round what the scan shows, for ``give_up_s`` the push has failed.
* ``push``: in contact, moving the box along the current segment with feedback from the box
  pose at every step. Every robot of a team computes its own velocity from the same desired box
  twist: the velocity of its contact point on the box, plus a correction that keeps it on its
  contact point and pressing. A translation steers the box's direction inside the face's
  stable cone (``cone_rad`` about its normal) by the lateral error; a rotation turns it about
  its centre (a long face pushed beyond the friction torque arm; a team pushes a couple, one
  robot on each long face). A segment ends on the box estimate; the last translation stops
  within ``final_stop_m`` of its end, the last rotation within 0.8 of the aim.
* ``reposition``: the contact changes: the path's next segment has another face or offset, the
  robot slid ``slip_offset_m`` along its face, lost contact, or the box left its path (lateral
  ``replan_lateral_m``, heading ``replan_heading_rad``: re-planned from where it is); back
  off, go round, dock again.
* ``wait``: at its contact point with ``go=False``: holding still (a teammate finishing the
  segment moves it on to the next).
* ``done``: the path is finished and, after a look again, the box estimate is within
  ``aim_fraction`` of the job's tolerances (0.6: 3 cm and 3 deg for 5 cm and 5 deg, so the
  truth is inside with the estimate's noise). The look again: back off ``check_gap_m``, turn
  along the face and hold ``look_s`` (the walls across the push direction, hidden while docked,
  correct the robot's pose along it: :attr:`Pusher.looks` counts these views, and the caller
  widens its box estimate's covariance then), face the box again and hold ``check_s`` (fitted
  whole with the corrected pose). A residual is re-planned (along the box axes, or a turn in
  place). A robot not pushing that finds its estimate inside the aim looks again too (it was
  carried by a push), unless it has not pushed since a look that found the box short.
* ``stalled``: pushing, but the box has moved less than ``stall_move_m`` in ``stall_s`` (too
  heavy, blocked; ``team_stall_s`` in a team, whose members may arrive one after the other
  while ``go`` stays true); the robot stops.
* ``failed``: no plan (the reason says why; a new path refused while the robot has one, it
  keeps that one and asks again every ``replan_every_s``, failing after ``refused_s``), the way
  blocked, the box unseen for ``lost_s``, or
  no progress: the box (as estimated) has come no nearer its target (``progress_m``, a radian
  of heading counting ``turn_m_per_rad``) for ``acquiesce_s`` while this robot was not waiting
  for its team (acquiescence in the sense of Parker's ALLIANCE: a robot that makes no headway
  gives its task up, and the dispatcher hands the goal on with the map's pose of the box).

``done``, ``stalled`` and ``failed`` are final until the next :meth:`Pusher.start`.

Usage::

    p = Pusher(PushParams(), robot_radius_m=0.2, plan=floor_plan)
    why = p.start(PushJob(1.0, 0.5, target=(6, 2, 0)), box_pose, obstacles=[Rect(...)], now=t)
    step = p.step(t, robot_pose, box_pose, go=True, points_base=scan_points)
    step.command, step.phase, step.reason
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from protocol.frames import wrap_angle

from .behaviour import STOP, Command, forward_clearance
from .box_path import (ROTATE, BoxPath, BoxPlanner, PathParams, Rect, Refusal, face_frame,
                       face_half_length, rect_signed_distance, team_offsets)
from .floor_plan import FloorPlan
from .route import clear_of, shortest_route
from .wrecks import moved

APPROACH, PUSH, REPOSITION, WAIT, DONE, STALLED, FAILED = (
    "approach", "push", "reposition", "wait", "done", "stalled", "failed")
PHASES = (APPROACH, PUSH, REPOSITION, WAIT, DONE, STALLED, FAILED)
CHECK_STAGES = ("check", "look", "refit")  # back off, look across the push, look at the box
WRECK_REPLAN_M = 0.05  # a wreck placed this far from where the path went round it: plan again


@dataclass(frozen=True)
class PushJob:
    """What a task asks: move a ``box_length_m`` x ``box_width_m`` box to ``target`` (map pose)
    within ``tolerance_m`` and ``tolerance_rad``; this robot is slot ``slot`` of ``team_size``."""

    box_length_m: float
    box_width_m: float
    target: tuple[float, float, float]
    tolerance_m: float = 0.05
    tolerance_rad: float = math.radians(5.0)
    slot: int = 0
    team_size: int = 1


@dataclass(frozen=True)
class PushParams:
    """Controller tuning (SI units)."""

    push_speed_m_s: float = 0.25
    min_push_speed_m_s: float = 0.03
    slow_gain_per_s: float = 0.8  # push speed = gain * distance left (capped)
    rotate_speed_m_s: float = 0.15  # contact-point speed when turning the box
    rotate_gain: float = 1.5  # box turn rate (rad/s) per rad of heading error (capped)
    approach_speed_m_s: float = 0.35
    dock_speed_m_s: float = 0.08
    max_turn_rad_s: float = 2.0
    heading_gain_per_s: float = 4.0
    standoff_m: float = 0.15  # gap robot-face at the staging point
    route_margin_m: float = 0.12  # gap robot-box kept while going round it
    contact_gap_m: float = 0.012  # robot surface within this of the face: touching
    press_m: float = 0.01  # the contact target lies this far inside the face
    normal_gain_per_s: float = 2.0
    tangent_gain_per_s: float = 0.6
    lateral_gain_per_m: float = 3.0  # direction correction (rad per m of lateral error)
    cone_rad: float = math.radians(22.0)  # push direction limit about the face normal
    heading_gain_per_s_team: float = 0.5  # a team's box heading correction
    aim_fraction: float = 0.6
    final_stop_m: float = 0.012  # the last translation stops this close to its end
    waypoint_tol_m: float = 0.04
    stall_s: float = 3.0
    team_stall_s: float = 45.0  # in a team: long enough for a teammate to come round (a
    # lone member pressing on a box it cannot move harms nothing: its force is its traction)
    stall_move_m: float = 0.02
    check_gap_m: float = 0.3  # pushed to the goal: back off this far from the box, then
    look_s: float = 1.0  # turn along the face and hold this long (the walls across the push
    # direction, hidden by the box while docked, correct the pose along it), then
    check_s: float = 1.5  # face the box again and hold this long (the box is fitted whole with
    # the corrected pose), and only then say done (else plan the rest)
    lost_s: float = 3.0
    acquiesce_s: float = 90.0
    progress_m: float = 0.05
    turn_m_per_rad: float = 0.3
    slip_offset_m: float = 0.08  # contact offset error that calls for a re-position
    replan_lateral_m: float = 0.12
    replan_heading_rad: float = math.radians(8.0)
    replan_every_s: float = 1.0
    refused_s: float = 10.0  # a new path refused while the robot has one (an estimate at odds
    # with a wreck sighted since: kill seed 5) keeps the one it has and is asked for again every
    # replan_every_s; refused this long, the push has failed
    safety_m: float = 0.2  # stop driving forward with something this close ahead (stopping
    # from 0.35 m/s takes about 11 cm with the command lag and a 0.1 s old scan)
    blocked_s: float = 2.0  # blocked this long: route round what the scan shows
    give_up_s: float = 30.0  # blocked this long: failed
    wreck_margin_m: float = 0.2  # scan points this near a wreck's last pose are the wreck (it
    # may have rolled on for the drive's command timeout after its last pose)
    wreck_gap_m: float = 0.03  # a wreck stops the robot only this near
    path: PathParams = field(default_factory=PathParams)


@dataclass(frozen=True)
class PushStep:
    command: Command
    phase: str
    reason: str = ""


@dataclass
class _Contact:
    """Where this robot should touch the box for the current segment."""

    face: int
    offset_m: float


def _point_segment(q, a, b) -> float:
    """Distance from point ``q`` to the segment ``a``-``b``."""
    d = b - a
    u = 0.0 if float(d @ d) < 1e-12 else float(np.clip((q - a) @ d / (d @ d), 0.0, 1.0))
    return float(np.linalg.norm(q - (a + u * d)))


def _heading_cmd(p: PushParams, robot, vx: float, vy: float, ff_omega: float = 0.0,
                 turn_in_place_rad: float = math.radians(60.0)) -> Command:
    """Follow the velocity ``(vx, vy)`` (map) with a differential drive."""
    speed = math.hypot(vx, vy)
    if speed < 1e-4:
        return Command(0.0, 0.0)
    e = wrap_angle(math.atan2(vy, vx) - robot[2])
    w = float(np.clip(p.heading_gain_per_s * e + ff_omega, -p.max_turn_rad_s, p.max_turn_rad_s))
    v = speed * math.cos(e) if abs(e) < turn_in_place_rad else 0.0
    return Command(max(v, 0.0), w)


class Pusher:
    """One robot's pushing controller; :meth:`start` a job, then :meth:`step` every tick."""

    def __init__(self, params: PushParams, robot_radius_m: float, plan: FloorPlan | None) -> None:
        self.params = params
        self.r = float(robot_radius_m)
        self.floor = plan
        self.planner = BoxPlanner(plan, robot_radius_m, params.path)
        self.job: PushJob | None = None
        self.path: BoxPath | None = None
        self.obstacles: list[Rect] = []
        self.wrecks: list[Rect] = []  # of the obstacles, those that never move (robots that left)
        self._boxes: list[Rect] = []  # the others: the map's other boxes
        self._planned_wrecks: list[Rect] = []  # the wrecks the path was planned round
        self._wrecks_moved = False
        self.phase = FAILED
        self.reason = "no job"
        self.seg = 0
        self.replans = 0
        self.plan_ms: list[float] = []
        self._route: list[np.ndarray] = []
        self._route_box: np.ndarray | None = None
        self._stage = ""  # approach/reposition sub-stage: back, route, turn, dock
        self._last_box: np.ndarray | None = None
        self._box_seen = 0.0
        self._last_replan = -math.inf
        self._refused_since: float | None = None  # new paths refused since, the old one kept
        self._retry_at: float | None = None  # when to ask for a new path again
        self._progress: deque = deque()
        self._blocked_since: float | None = None
        self._rerouted = -math.inf
        self._scan_tree: cKDTree | None = None  # scan points the route keeps off (map)
        self._carry_from: np.ndarray | None = None  # the robot's position at the last carry
        self._check_since: float | None = None  # backed off to check the box, since
        self._pushed = False  # this job has pushed the box (its estimate was carried)
        self._pushed_since_check = False  # ... since its last look again
        self.looks = 0  # views of the walls across the push direction taken at the end
        self._best: tuple[float, float] | None = None  # (least distance left, since)

    @property
    def segment(self) -> tuple[int, str, int] | None:
        """``(index, kind, face)`` of the current path segment (a team pushes together only
        while its members agree on it), None without a path."""
        if self.path is None or self.seg >= len(self.path):
            return None
        return self.seg, self.path.kinds[self.seg], self.path.faces[self.seg]

    def carried(self, robot_pose, box_pose, points_base=None) -> np.ndarray:
        """How far (map, m) the box estimate must move for the robot at ``robot_pose`` to be
        where it is against its face: docked, waiting or pushing, the face's distance is what
        the scan shows straight ahead when nearer than the estimate says (``points_base``,
        base frame; the robot's own measure,
        however poorly the whole box fits from a few cm), and without it a robot in contact
        cannot be inside the face, so an estimate the robot's motion has run into is carried
        ahead along the face's normal. Pushed inside the friction cone (``cone_rad``) the
        face also moves with the robot along itself. Zero when not docking or pushing. When the box
        is not seen well (at a few cm the face fills the scan, a team mate hides its ends),
        this keeps the robot's box moving with it rather than standing still while the robot
        pushes it, and a dock ends where the face is, not where a stale estimate puts it."""
        robot = np.asarray(robot_pose, float)
        last, self._carry_from = self._carry_from, robot[:2].copy()
        docking = self.phase in (APPROACH, REPOSITION) and self._stage == "dock"
        if (self.phase != PUSH and not docking) or self.path is None \
                or self.seg >= len(self.path):
            return np.zeros(2)
        job = self.job
        c = self._contact()
        mid, n, t = face_frame(np.asarray(box_pose, float), c.face, job.box_length_m,
                               job.box_width_m)
        rel = robot[:2] - mid
        if abs(float(rel @ t)) > face_half_length(c.face, job.box_length_m, job.box_width_m):
            return np.zeros(2)  # beyond the face's end: not at it
        depth = float(rel @ n) - self.r  # robot surface to the face plane (< 0: inside)
        seen = self._seen_gap(robot, n, depth, points_base)
        if seen is not None and seen < depth:  # the face is nearer than the estimate says
            out = n * (depth - seen)
        elif self.phase == PUSH and depth <= self.params.contact_gap_m:
            out = n * min(depth, 0.0)
        else:
            return np.zeros(2)
        if (self.phase == PUSH and last is not None and self.path.kinds[self.seg] != ROTATE
                and min(depth, seen if seen is not None else depth) <= self.params.contact_gap_m):
            out = out + float((robot[:2] - last) @ t) * t
        return out

    def _seen_gap(self, robot, n, depth: float, points_base, half_width_m: float = 0.1,
                  window_m: float = 0.15) -> float | None:
        """The robot surface's distance to the face plane (outward normal ``n``) as the scan
        shows it straight ahead: the median over the beams in the corridor ``|y| <=
        half_width_m`` that lie within ``window_m`` of where the estimate puts the face
        (``depth``); None with fewer than 3 such beams."""
        if points_base is None or len(points_base) == 0:
            return None
        pts = np.asarray(points_base, float)
        ahead = pts[(pts[:, 0] > 0.0) & (np.abs(pts[:, 1]) <= half_width_m)]
        if len(ahead) < 3:
            return None
        c, s_ = math.cos(robot[2]), math.sin(robot[2])
        xy = robot[:2] + ahead @ np.array([[c, s_], [-s_, c]])
        d = (robot[:2] - xy) @ n - self.r
        d = d[np.abs(d - depth) <= window_m]
        return float(np.median(d)) if len(d) >= 3 else None

    # --- the job -------------------------------------------------------------------------

    def start(self, job: PushJob, box_pose, obstacles=(), now: float = 0.0,
              wrecks=()) -> str | None:
        """Plan ``job`` from ``box_pose``; None when planned (phase ``approach``), else the
        reason it cannot (phase ``failed``). ``obstacles``: other boxes, as
        :class:`robots.box_path.Rect`; ``wrecks``: robots that left the fleet, obstacles that
        never move (the path keeps its clearance from them as from the boxes, and the scan
        stop lets the robot come as near as that: they stop it only on touching)."""
        self.job = job
        self.path = None
        self._refused_since = self._retry_at = None
        self._boxes = list(obstacles)
        self.set_wrecks(wrecks)
        self.seg = 0
        self.replans = 0
        self._pushed = self._pushed_since_check = False
        self._box_seen = now
        self._progress.clear()
        self._best = None
        why = self._plan(np.asarray(box_pose, float), now)
        if why is not None:
            return why
        self._go(APPROACH, "")
        return None

    def set_wrecks(self, wrecks) -> None:
        """Where the robots that left stand now (:class:`robots.box_path.Rect`): the route and
        scan stop go by these, and a robot not yet docking plans again when one stands more
        than ``WRECK_REPLAN_M`` from where the path was planned round it."""
        self.wrecks = list(wrecks)
        self.obstacles = self._boxes + self.wrecks
        planned = self._planned_wrecks
        self._wrecks_moved = self.path is not None and (len(planned) != len(self.wrecks) or any(
            moved(a, b, WRECK_REPLAN_M) for a, b in zip(planned, self.wrecks)))

    def _plan(self, box, now: float, goal=None) -> str | None:
        """Plan from ``box`` to the target (or to ``goal``, a pose on the way)."""
        job = self.job
        assert job is not None
        self._last_replan = now
        self._planned_wrecks, self._wrecks_moved = list(self.wrecks), False
        # A residual a team leaves across its faces, with the other axis stopped within
        # final_stop_m, must stay inside the aim (a tighter tolerance leaves less).
        p = self.params
        aim = p.aim_fraction * job.tolerance_m
        skip = math.sqrt(max(aim * aim - p.final_stop_m ** 2, 0.0))
        out = self.planner.plan(box, job.target if goal is None else goal, job.box_length_m,
                                job.box_width_m, self.obstacles, job.team_size,
                                skip_residual_m=skip)
        if isinstance(out, Refusal):
            if self.path is not None:  # keep the path in hand a while, and ask again
                if self._refused_since is None:
                    self._refused_since = now
                if now - self._refused_since < p.refused_s:
                    self._retry_at = now + p.replan_every_s
                    self.reason = f"a new path was refused ({out.reason}): keeps its own"
                    return out.reason
            self.path = None
            self._go(FAILED, out.reason)
            return out.reason
        self._refused_since = self._retry_at = None
        self.plan_ms.append(out.plan_ms)
        self.path = out
        self.seg = 0
        self._stage = ""
        return None

    def _check(self) -> None:
        """Docked, the robot saw little but the box: it backs off and looks again."""
        self._go(REPOSITION, "backing off to check the box")
        self._stage, self._check_since = "check", None

    def _go(self, phase: str, reason: str) -> None:
        self.phase, self.reason = phase, reason
        if phase in (APPROACH, REPOSITION):
            self._stage = ""
            self._route = []
            self._scan_tree = None
            self._blocked_since = None
        self._progress.clear()

    # --- geometry ------------------------------------------------------------------------

    def _contact(self) -> _Contact:
        """This robot's face and offset on the current segment."""
        job, path = self.job, self.path
        assert job is not None and path is not None
        face = path.faces[self.seg]
        if path.kinds[self.seg] == ROTATE:
            a, b = path.waypoints[self.seg], path.waypoints[self.seg + 1]
            d = 1 if wrap_angle(b[2] - a[2]) >= 0 else -1
            hl = face_half_length(face, job.box_length_m, job.box_width_m)
            off = d * min(self.params.path.pivot_offset_m, hl - 0.05)
            if job.team_size > 1:
                # A team turns the box with a couple: the slot on the side the turn needs stays
                # on this face and slides out to the pivot offset, the other goes round its own
                # end of the box to the opposite face (neither passes the other).
                mine = team_offsets(face, job.box_length_m, job.box_width_m,
                                    job.team_size)[min(job.slot, job.team_size - 1)]
                if mine * d < 0:
                    face = (face + 2) % 4
            return _Contact(face, off)
        offs = team_offsets(face, job.box_length_m, job.box_width_m, job.team_size)
        return _Contact(face, offs[min(job.slot, len(offs) - 1)])

    def _points(self, box, c: _Contact, gap: float):
        """Map (robot centre target, outward normal, tangent, face middle) for ``c``."""
        job = self.job
        mid, n, t = face_frame(box, c.face, job.box_length_m, job.box_width_m)
        return mid + c.offset_m * t + (self.r + gap) * n, n, t, mid

    def _gap(self, robot, box) -> float:
        """Robot surface to the box outline (m; negative if overlapping)."""
        job = self.job
        return float(rect_signed_distance(np.asarray(robot[:2], float), box, job.box_length_m,
                                          job.box_width_m)) - self.r

    # --- the tick -------------------------------------------------------------------------

    def step(self, now: float, robot_pose, box_pose, go: bool = True,
             points_base=None) -> PushStep:
        """One control tick. ``box_pose``: the newest estimate of the box (None: not seen);
        ``go``: the team may push (with False a robot at its contact point waits);
        ``points_base``: the newest scan, (N, 2) points in the base frame."""
        if self.phase in (DONE, FAILED, STALLED) or self.job is None:
            return PushStep(STOP, self.phase, self.reason)
        robot = np.asarray(robot_pose, float)
        if box_pose is None:
            if self._last_box is None or now - self._box_seen > self.params.lost_s:
                self._go(FAILED, f"box not seen for {self.params.lost_s:g} s")
                return PushStep(STOP, self.phase, self.reason)
            return PushStep(STOP, self.phase, "box not seen")
        box = np.asarray(box_pose, float)
        self._last_box, self._box_seen = box, now
        if self._no_headway(now, box):
            self._go(FAILED, f"the box has come no nearer its goal in {self.params.acquiesce_s:g} s")
            return PushStep(STOP, self.phase, self.reason)
        if self.phase != PUSH and self._stage not in CHECK_STAGES and self._delivered(box):
            if not self._pushed:  # there already: nothing moved it, nothing to look again at
                self._go(DONE, "")
                return PushStep(STOP, DONE, "")
            if self._pushed_since_check:
                # Inside by an estimate the push carried (e.g. waiting while a team mate
                # checks): look again first, as at the end of the path. (Not pushed since the
                # last look, which found it short: that verdict stands, or an estimate at the
                # aim's edge would send the robot back to look again and again.)
                self._check()
                return PushStep(STOP, self.phase, self.reason)
        if self._retry_at is not None and now >= self._retry_at:
            cmd = self._replan_or_reposition(now, box, "asked again", force=True)
            return PushStep(cmd, self.phase, self.reason)
        if (self._wrecks_moved and self.phase in (APPROACH, REPOSITION)
                and self._stage in ("", "route", "back")):
            cmd = self._replan_or_reposition(now, box, "a wreck seen elsewhere", force=True)
            return PushStep(cmd, self.phase, self.reason)
        if (self.phase in (APPROACH, REPOSITION) and self._stage not in CHECK_STAGES
                and self._off_path(box)):
            # Planned from an older estimate (the map's, or a fit since corrected): the contact
            # point, and the room for it, are wherever the box is now.
            cmd = self._replan_or_reposition(now, box, "box not where its path begins")
            return PushStep(cmd, self.phase, self.reason)
        if self.phase in (APPROACH, REPOSITION):
            cmd = self._approach(now, robot, box, go, points_base)
        elif self.phase == WAIT:
            cmd = self._wait(now, robot, box, go)
        else:
            cmd = self._push(now, robot, box, go)
        return PushStep(cmd, self.phase, self.reason)

    def _no_headway(self, now: float, box) -> bool:
        """Whether the box has come no nearer its target for ``acquiesce_s`` (the clock runs
        only while this robot is not waiting for its team)."""
        p, (tx, ty, tth) = self.params, self.job.target
        left = math.hypot(box[0] - tx, box[1] - ty) + p.turn_m_per_rad * abs(
            wrap_angle(box[2] - tth))
        if self.phase == WAIT or self._best is None or left < self._best[0] - p.progress_m:
            self._best = (left, now)
            return False
        return now - self._best[1] > p.acquiesce_s

    def _off_path(self, box) -> bool:
        """Whether the box is more than ``replan_lateral_m`` off the current segment (a turn:
        from where it turns), or, pushed alone along it, ``replan_heading_rad`` off its
        heading."""
        p, path = self.params, self.path
        a, b = path.waypoints[self.seg], path.waypoints[self.seg + 1]
        rel = np.asarray(box[:2], float) - a[:2]
        if path.kinds[self.seg] == ROTATE:
            return float(np.linalg.norm(rel)) > p.replan_lateral_m
        d = b[:2] - a[:2]
        u = d / max(float(np.linalg.norm(d)), 1e-9)
        lat = float(u[0] * rel[1] - u[1] * rel[0])
        return abs(lat) > p.replan_lateral_m or (
            self.job.team_size == 1 and abs(wrap_angle(b[2] - box[2])) > p.replan_heading_rad)

    def _delivered(self, box) -> bool:
        job, p = self.job, self.params
        tx, ty, tth = job.target
        return (math.hypot(box[0] - tx, box[1] - ty) <= p.aim_fraction * job.tolerance_m
                and abs(wrap_angle(box[2] - tth)) <= p.aim_fraction * job.tolerance_rad)

    # --- approach and reposition ----------------------------------------------------------------

    def _approach(self, now, robot, box, go, points_base) -> Command:
        p = self.params
        c = self._contact()
        stage_pt, n, _, _ = self._points(box, c, p.standoff_m)
        gap = self._gap(robot, box)
        if self._stage == "check":  # back off
            if gap < p.check_gap_m:
                return Command(-0.12, 0.0)
            self._stage, self._check_since = "look", None
        if self._stage == "look":
            # Docked, the box hid the walls ahead and the laser does not see behind: the pose
            # along the push ran on odometry, which slips under load. Turned along the face
            # (away from its middle, so not at a team mate), the laser sees the walls across
            # the push direction.
            mid, _, t = face_frame(box, c.face, self.job.box_length_m, self.job.box_width_m)
            side = t if float((robot[:2] - mid) @ t) >= 0.0 else -t
            cmd = self._turn_to(now, robot, math.atan2(side[1], side[0]), math.radians(5.0))
            if cmd is not None:
                return cmd
            if now - self._check_since < p.look_s:
                return STOP
            self._stage, self._check_since = "refit", None
        if self._stage == "refit":  # face the box again: fits with the corrected pose
            if self._check_since is None:
                cmd = self._turn_to(now, robot, math.atan2(-n[1], -n[0]), math.radians(3.0))
                if cmd is not None:
                    return cmd
                self.looks += 1
            if now - self._check_since < p.check_s:
                return STOP
            self._pushed_since_check = False
            if self._delivered(box):
                self._go(DONE, "")
                return STOP
            self._stage = ""
            return self._replan_or_reposition(now, box, "short of the goal (checked)",
                                              force=True)
        if self._stage == "":
            self._stage = "back" if gap < p.route_margin_m - 0.02 else "route"
        if self._stage == "back":
            # Near the face being docked to already? Then slide straight to docking.
            contact_pt, _, _, _ = self._points(box, c, 0.0)
            if np.linalg.norm(robot[:2] - contact_pt) < 0.05:
                self._stage = "dock"
            elif gap >= p.route_margin_m - 0.02:
                self._stage = "route"
            else:
                return Command(-0.12, 0.0)
        if self._stage == "route" and gap < 0.04:  # touching the box on the way: back off
            self._stage = "back"
            return Command(-0.12, 0.0)
        if self._stage == "route":
            if (not self._route or self._route_box is None
                    or np.linalg.norm(box[:2] - self._route_box[:2]) > 0.05):
                self._route = self._plan_route(robot[:2], stage_pt, box)
                self._route_box = box.copy()
            else:
                self._route[-1] = stage_pt
            while len(self._route) > 1 and np.linalg.norm(self._route[0] - robot[:2]) < 0.1:
                self._route.pop(0)
            target = self._route[0]
            d = np.linalg.norm(target - robot[:2])
            if len(self._route) == 1 and d < p.waypoint_tol_m:
                self._stage = "turn"
            else:
                speed = min(p.approach_speed_m_s, max(0.05, 1.2 * d))
                v = (target - robot[:2]) / max(d, 1e-9) * speed
                cmd = _heading_cmd(p, robot, v[0], v[1])
                return self._safe(now, cmd, robot, box, points_base, float(d))
        if self._stage == "turn":
            e = wrap_angle(math.atan2(-n[1], -n[0]) - robot[2])
            if abs(e) < math.radians(3.0):
                self._stage = "dock"
            else:
                w = float(np.clip(p.heading_gain_per_s * e, -p.max_turn_rad_s, p.max_turn_rad_s))
                if abs(w) < 0.15:
                    w = math.copysign(0.15, e)
                return Command(0.0, w)
        # dock: creep onto the contact point.
        if gap <= p.contact_gap_m:
            if not go:
                self._go(WAIT, "")
                return STOP
            self._go(PUSH, "")
            return self._push(now, robot, box, go)
        target, n, t, _ = self._points(box, c, -p.press_m)
        err = target - robot[:2]
        v = (-n * p.dock_speed_m_s + p.tangent_gain_per_s * float(err @ t) * t)
        return _heading_cmd(p, robot, v[0], v[1])

    def _turn_to(self, now, robot, heading: float, tol_rad: float) -> Command | None:
        """Turning on the spot to ``heading``: the command, or None once within ``tol_rad``
        (the hold of a check stage starts then: ``_check_since``)."""
        if self._check_since is not None:
            return None
        p = self.params
        e = wrap_angle(heading - robot[2])
        if abs(e) < tol_rad:
            self._check_since = now
            return None
        w = float(np.clip(p.heading_gain_per_s * e, -p.max_turn_rad_s, p.max_turn_rad_s))
        return Command(0.0, w if abs(w) >= 0.15 else math.copysign(0.15, e))

    def _safe(self, now, cmd: Command, robot, box, points_base, ahead_m: float) -> Command:
        """No forward motion while something other than the box is within ``safety_m`` in
        the robot's corridor and nearer than the waypoint ``ahead_m`` away (plus 5 cm), or the
        box itself within 5 cm, or a wreck (``wreck_margin_m`` of its last pose) within
        ``wreck_gap_m`` (nearer than ``safety_m``: at ``dock_speed_m_s``; the path keeps the
        plan's clearance from it, which is less than ``safety_m``). Blocked for ``blocked_s``: the
        route is planned again round what the scan shows; for ``give_up_s``: failed."""
        if points_base is None or cmd.v_m_s <= 0.0 or len(points_base) == 0:
            self._blocked_since = None
            return cmd
        pts = np.asarray(points_base, float)
        c, s = math.cos(robot[2]), math.sin(robot[2])
        xy = np.column_stack([robot[0] + c * pts[:, 0] - s * pts[:, 1],
                              robot[1] + s * pts[:, 0] + c * pts[:, 1]])
        job, p = self.job, self.params
        on_box = rect_signed_distance(xy, box, job.box_length_m, job.box_width_m) <= 0.06
        fixed = np.zeros(len(xy), bool)
        for w in self.wrecks:  # a wreck stood a while after its last pose: a wide margin
            fixed |= rect_signed_distance(xy, w.pose, w.length_m, w.width_m) <= p.wreck_margin_m
        fixed &= ~on_box
        other = forward_clearance(pts[~on_box & ~fixed], self.r + 0.03) - self.r
        mine = forward_clearance(pts[on_box], self.r) - self.r
        wreck = forward_clearance(pts[fixed], self.r + 0.03) - self.r
        if ((other >= p.safety_m or other > ahead_m + 0.05) and mine >= 0.05
                and wreck >= p.wreck_gap_m):
            self._blocked_since = None
            if wreck < p.safety_m:  # past a wreck within the plan's clearance: slowly
                return Command(min(cmd.v_m_s, p.dock_speed_m_s), cmd.omega_rad_s)
            return cmd
        if self._blocked_since is None:
            self._blocked_since = now
        waited = now - self._blocked_since
        if waited > p.give_up_s:
            self._go(FAILED, f"the way to the box has been blocked for {p.give_up_s:g} s")
            return STOP
        if waited > p.blocked_s and now - self._rerouted > p.blocked_s:
            self._rerouted = now
            keep = xy[~on_box]
            self._scan_tree = cKDTree(keep) if len(keep) else None
            self._route = []
        return Command(0.0, cmd.omega_rad_s)

    def _plan_route(self, start, goal, box, clear: float | None = None) -> list[np.ndarray]:
        """Shortest route from ``start`` to ``goal`` (map points) round the box and the other
        boxes near the way (robots/route.py): a visibility graph over the corners of the boxes
        grown by the robot's radius and more, whose edges keep ``clear`` from every box
        (``route_margin_m`` less 5 cm by default: backing off leaves that much) and the robot's
        radius from the walls. Without any route: straight to ``goal``."""
        job, p = self.job, self.params
        if clear is None:
            clear = self.r + p.route_margin_m - 0.05
        start, goal = np.asarray(start, float), np.asarray(goal, float)
        rects = [Rect(tuple(box), job.box_length_m, job.box_width_m)]
        span = float(np.linalg.norm(goal - start))
        for o in self.obstacles:
            if _point_segment(np.asarray(o.pose[:2]), start, goal) < 0.5 * span + 1.0:
                rects.append(o)
        wide, tight = self.r + p.route_margin_m + 0.08, self.r + p.route_margin_m - 0.02
        rings = [(rects[0], wide), (rects[0], tight)] + [(o, wide) for o in rects[1:]]
        out = shortest_route(start, goal, rings, lambda pts: self._free(pts, rects, clear))
        if out is None:
            if clear > self.r:  # squeezed (near a wall?): try again with less room
                return self._plan_route(start, goal, box, clear - 0.06)
            return [goal]
        return out

    def _free(self, pts: np.ndarray, rects, clear: float) -> np.ndarray:
        """Which robot centres ``pts`` (N, 2) keep ``clear`` from every rectangle and the
        robot's radius (plus 3 cm) from the walls, inside the floor plan."""
        ok = clear_of(pts, rects, clear, self.planner.wall_field, self.r)
        if self._scan_tree is not None and ok.any():
            ok &= self._scan_tree.query(pts)[0] >= self.r + 0.08
        return ok

    # --- wait and push ------------------------------------------------------------------------

    def _wait(self, now, robot, box, go) -> Command:
        if go:
            self._go(PUSH, "")
            return self._push(now, robot, box, go)
        if self._seg_done(box):  # a teammate finished the segment
            cmd = self._next(now, box)
            if self.phase == PUSH:
                self._go(WAIT, "")
            return cmd
        if self._gap(robot, box) > self.params.contact_gap_m + 0.03:
            self._go(REPOSITION, "lost contact while waiting")
        return STOP

    def _seg_done(self, box) -> bool:
        """Whether the box, as seen now, has finished the current segment."""
        p, job, path = self.params, self.job, self.path
        a, b = path.waypoints[self.seg], path.waypoints[self.seg + 1]
        if path.kinds[self.seg] == ROTATE:
            err = wrap_angle(b[2] - box[2])
            tol = (p.aim_fraction * job.tolerance_rad * 0.8 if self.seg == len(path) - 1
                   else math.radians(2.0))
            return abs(err) <= tol or (np.sign(err) != np.sign(wrap_angle(b[2] - a[2]))
                                       and abs(err) < 0.2)
        d = b[:2] - a[:2]
        u = d / max(float(np.linalg.norm(d)), 1e-9)
        left = float(np.linalg.norm(d)) - float((box[:2] - a[:2]) @ u)
        final = path.kinds[self.seg + 1:].count(ROTATE) == len(path) - self.seg - 1
        if final:
            return float(np.linalg.norm(b[:2] - box[:2])) <= p.final_stop_m or left <= 0.0
        return left <= 0.01

    def _push(self, now, robot, box, go) -> Command:
        p, job, path = self.params, self.job, self.path
        if not go:
            self._go(WAIT, "")
            return STOP
        a, b = path.waypoints[self.seg], path.waypoints[self.seg + 1]
        c = self._contact()
        target, n, t, mid = self._points(box, c, -p.press_m)
        centre = box[:2]
        # Slid off the contact point, or lost contact: go round and dock again.
        rel = robot[:2] - mid
        off_err = float(rel @ t) - c.offset_m
        if abs(off_err) > p.slip_offset_m:
            return self._replan_or_reposition(now, box, f"slid {off_err:+.2f} m along face {c.face}")
        if self._gap(robot, box) > p.standoff_m:
            return self._replan_or_reposition(now, box, "lost contact")
        if path.kinds[self.seg] == ROTATE:
            err = wrap_angle(b[2] - box[2])
            if self._seg_done(box):
                return self._next(now, box)
            omega = float(np.clip(p.rotate_gain * err, -1.0, 1.0))
            arm = max(abs(c.offset_m), 0.1)
            omega = float(np.clip(omega, -p.rotate_speed_m_s / arm, p.rotate_speed_m_s / arm))
            if abs(omega) * arm < p.min_push_speed_m_s:
                omega = math.copysign(p.min_push_speed_m_s / arm, err)
            v_box = np.zeros(2)
        else:
            d = b[:2] - a[:2]
            seg_len = float(np.linalg.norm(d))
            u = d / max(seg_len, 1e-9)
            rel_b = centre - a[:2]
            s = float(rel_b @ u)
            lat = float(u[0] * rel_b[1] - u[1] * rel_b[0])
            left = seg_len - s
            herr = wrap_angle(b[2] - box[2])
            if self._off_path(box):
                return self._replan_or_reposition(now, box, "box off its path")
            # The last translation stops on the goal point (well inside the aim: the turn
            # that may follow moves the centre a little too).
            if self._seg_done(box):
                return self._next(now, box)
            speed = float(np.clip(p.slow_gain_per_s * left, p.min_push_speed_m_s,
                                  p.push_speed_m_s))
            phi = math.atan2(u[1], u[0]) - math.atan(p.lateral_gain_per_m * lat)
            if left < 0.3:  # aim at the segment's end itself on the way in
                g = b[:2] - centre
                phi = math.atan2(g[1], g[0])
            push_dir = math.atan2(-n[1], -n[0])
            phi = push_dir + float(np.clip(wrap_angle(phi - push_dir), -p.cone_rad, p.cone_rad))
            v_box = speed * np.array([math.cos(phi), math.sin(phi)])
            omega = (p.heading_gain_per_s_team * herr) if job.team_size > 1 else 0.0
        # This robot's velocity: its contact point's, plus keeping on it and pressing.
        r = robot[:2] - centre
        v = v_box + omega * np.array([-r[1], r[0]])
        err = target - robot[:2]
        v = v + p.normal_gain_per_s * float(err @ n) * n + p.tangent_gain_per_s * float(err @ t) * t
        if path.kinds[self.seg] != ROTATE:
            push_dir = math.atan2(-n[1], -n[0])
            ang = wrap_angle(math.atan2(v[1], v[0]) - push_dir)
            if abs(ang) > p.cone_rad:
                sp = float(np.linalg.norm(v))
                ang = math.copysign(p.cone_rad, ang)
                v = sp * np.array([math.cos(push_dir + ang), math.sin(push_dir + ang)])
        self._pushed = self._pushed_since_check = True
        self._watch_stall(now, box)
        if self.phase == STALLED:
            return STOP
        return _heading_cmd(p, robot, v[0], v[1], ff_omega=omega)

    def _watch_stall(self, now, box) -> None:
        p = self.params
        q = self._progress
        q.append((now, box.copy()))
        window = p.stall_s if self.job.team_size == 1 else p.team_stall_s
        while q and now - q[0][0] > window:
            q.popleft()
        if not q or now - q[0][0] < window - 0.1:
            return
        old = q[0][1]
        moved = (float(np.linalg.norm(box[:2] - old[:2]))
                 + 0.3 * abs(wrap_angle(box[2] - old[2])))
        if moved < p.stall_move_m:
            self._go(STALLED, f"pushing for {window:g} s, the box moved {moved:.3f} m: "
                              "too heavy or blocked")

    def _next(self, now, box) -> Command:
        """The segment is done: the next one (same face: keep pushing; else re-position)."""
        path = self.path
        if self.seg + 1 >= len(path):
            if self._delivered(box):
                self._check()
                return STOP
            # The end of the path but not inside the aim: in place, only the heading is left to
            # correct (turn about the centre); else plan the rest from here.
            job = self.job
            if (math.hypot(box[0] - job.target[0], box[1] - job.target[1])
                    <= self.params.aim_fraction * job.tolerance_m):
                return self._replan_or_reposition(now, box, "heading correction", force=True,
                                                  goal=(box[0], box[1], job.target[2]))
            return self._replan_or_reposition(now, box, "short of the goal", force=True)
        old = self._contact()
        self.seg += 1
        new = self._contact()
        self._progress.clear()
        if new.face != old.face or abs(new.offset_m - old.offset_m) > 0.05:
            self._go(REPOSITION, f"to face {new.face}")
        return STOP

    def _replan_or_reposition(self, now, box, why: str, force: bool = False,
                              goal=None) -> Command:
        if not force and now - self._last_replan < self.params.replan_every_s:
            self._go(REPOSITION, why)
            return STOP
        self.replans += 1
        old = self._contact() if self.path is not None else None
        if self._plan(box, now, goal) is not None:
            return STOP
        new = self._contact()
        if old is not None and new.face == old.face and abs(new.offset_m - old.offset_m) < 0.05 \
                and self.phase == PUSH:
            self.reason = f"re-planned: {why}"
            return STOP
        self._go(REPOSITION, f"re-planned: {why}")
        return STOP
