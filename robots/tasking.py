"""A robot's task: the dispatcher's :class:`protocol.messages.Task` in, the pusher and the tracker
of the pushed box driven, the robot's :class:`protocol.messages.TaskProgress` out.

* ``on_task``: a task for a new goal (or box) starts the job: the box pose from the task (the map)
  seeds the :class:`~robots.push_tracker.PushTracker`, the other boxes of the map and the robots
  that left the fleet near the box (the task's ``avoid``) are the obstacles of the box's path, and the :class:`~robots.pusher.Pusher` plans (a refusal is the
  phase ``failed`` with its reason). The same goal again updates ``go`` only; an empty
  ``goal_id`` stands the robot down.
* ``on_map_box``: the map's boxes (obstacles; the pushed box's map pose is the tracker's prior
  while the robot's own fits do not agree).
* ``on_scan``: the robot's own laser fit of the pushed box at the scan's stamp corrects the
  tracker (the beams that end on another robot are misses; for the corner fits that may take
  the track up again, also those on a wreck); an accepted fit is returned as an observation for
  the map. The task's wrecks are looked for in the same scan (robots/wrecks.py): one sighted
  stands where its disc is; one not (yet) sighted, from its last pose on along its heading as
  far as the box estimate leaves free, placed again as the estimate moves until this robot
  pushes.
* A task with ``look`` (the goal's box not in the map yet) starts a :class:`~robots.look.Look`
  round the place it names instead (phase ``look``): ``step`` drives to the look's viewpoints
  and returns None while the robot's behaviour searches from one, and ``searches`` counts the
  searches begun (the caller starts its behaviour's search afresh on each).
* ``step``: the command of this control tick, or None when no job runs (the robot explores).
  When the pusher has looked again at the end of a push (``Pusher.looks``: its pose corrected
  by the walls across the push direction), the tracker's covariance is widened to
  ``LOOK_AGAIN_SIGMA`` so the fits made with the corrected pose decide where the box is.

The pusher is made by a factory passed in; nothing here imports zenoh or the simulator.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from protocol import frames as F
from protocol import messages as m

from .behaviour import STOP, Command
from .box_path import Rect, rect_signed_distance
from .config import BoxType
from .look import Look
from .push_tracker import PushTracker, TrackParams
from .pusher import PushJob
from .scan_match import ScanPoints
from .wrecks import moved, sight, wreck_centres, wreck_rect

PUSH_SLIP_VAR_M2_PER_M = 0.003  # slip along the heading while pushing: ~5 cm per metre, 1 sigma


LOOK_AGAIN_SIGMA = (0.08, math.radians(3.0))  # m, rad: the box estimate widened to at least
# this when the pusher looks at it again after its pose was corrected (robots/pusher.py, done)
WRECK_ROLL_M = 0.2  # how far a robot that left may have rolled on past its last pose (at up to
# 0.35 m/s until its drive's 0.5 s command timeout): its beams are no box that far
SIGHT_OFF_M = 0.04  # returns this near a known box are no wreck
REPORT_AT_REST_S = 1.0  # sim s between the map reports of a box the robot does not move


class TaskRunner:
    def __init__(self, robot_id: str, catalogue: tuple[BoxType, ...], push_force_n: float,
                 make_pusher: Callable[[], object], sigma_r: Callable[[], float],
                 track: TrackParams = TrackParams(), robot_radius_m: float = 0.2,
                 make_look: Callable[[], Look] | None = None) -> None:
        self.robot_id = robot_id
        self.make_look = make_look
        self.robot_radius_m = robot_radius_m
        self.catalogue = tuple(catalogue)
        self.push_force_n = float(push_force_n)
        self.make_pusher = make_pusher
        self.sigma_r = sigma_r
        self.track_params = track
        self.task: m.Task | None = None
        self.pusher = None
        self.look: Look | None = None
        self.tracker: PushTracker | None = None
        self.phase = "idle"
        self.reason = ""
        self.map_boxes: dict[str, m.FusedBox] = {}
        self.tasks_refused = 0
        self._reported_s = -math.inf
        self._looks = 0
        self._wrecks_placed = False  # the wrecks no longer follow the box estimate
        self._sighted: dict[int, tuple[float, float]] = {}  # wreck index -> its disc's centre

    @property
    def active(self) -> bool:
        return self.task is not None and self.phase not in ("idle", "failed", "done")

    @property
    def tracking(self) -> bool:
        """The robot fits its task's box in its scans: while the job runs, and once done (the
        map goes on hearing where the delivered box lies)."""
        return self.task is not None and self.tracker is not None and self.phase not in (
            "idle", "failed")

    @property
    def box_loads_n(self) -> dict[str, float]:
        return {k.name: round(k.load_n, 3) for k in self.catalogue if k.load_n > 0.0}

    def kind_of(self, size: m.BoxSize) -> BoxType | None:
        """The catalogue entry of a task's box: by name, else by size."""
        for k in self.catalogue:
            if k.name == size.box_type:
                return k
        for k in self.catalogue:
            if abs(k.length_m - size.length_m) < 0.02 and abs(k.width_m - size.width_m) < 0.02:
                return k
        return None

    # --- inputs -----------------------------------------------------------------------------

    def on_task(self, task: m.Task, now: float) -> None:
        if task.robot_id != self.robot_id:
            self.tasks_refused += 1
            return
        if not task.goal_id:
            self.stand_down()
            return
        # The same goal, slot, team and obstacles: the job goes on (the map may have renamed
        # the box).
        same = (self.task is not None and self.task.goal_id == task.goal_id
                and self.task.slot == task.slot and self.task.team == task.team
                and len(self.task.avoid) == len(task.avoid) and self.task.look == task.look
                and self.phase != "failed")
        self.task = task
        if same:
            return
        self.pusher, self.tracker, self.look = None, None, None
        if task.look:
            self._start_look(task, now)
            return
        kind = self.kind_of(task.box_size)
        if kind is None:
            self._fail(f"box {task.box_id} is of no kind this robot knows "
                       f"({task.box_size.box_type or 'unsized'})")
            return
        self.tracker = PushTracker(kind, self.sigma_r(), self.track_params)
        bp = task.box_pose
        self.tracker.reset(np.array([bp.x, bp.y, bp.theta]), np.diag([0.05, 0.05, 0.05]) ** 2,
                           now)
        job = PushJob(box_length_m=kind.length_m, box_width_m=kind.width_m,
                      target=(task.target.x, task.target.y, task.target.theta),
                      tolerance_m=task.tolerance_m,
                      tolerance_rad=math.radians(task.tolerance_deg),
                      slot=task.slot, team_size=max(1, len(task.team)))
        self.pusher = self.make_pusher()
        self._looks = getattr(self.pusher, "looks", 0)
        self._wrecks_placed = False
        self._sighted = {}
        why = self.pusher.start(job, self.tracker.pose, self._obstacles(task.box_id), now,
                                wrecks=self._wrecks(task, self.tracker.pose))
        if why:
            self._fail(why)
            return
        self.phase, self.reason = "approach", ""

    def _start_look(self, task: m.Task, now: float) -> None:
        if self.make_look is None:
            self._fail("this robot cannot look for a box")
            return
        self.look = self.make_look()
        side = max(math.hypot(k.length_m, k.width_m) for k in self.catalogue) if self.catalogue \
            else 1.2
        why = self.look.start((task.box_pose.x, task.box_pose.y), self._obstacles(""),
                              None, now, box_side_m=side)  # nearest where it stands at its step
        if why:
            self._fail(why)
            return
        self.phase, self.reason = "look", ""

    @property
    def searches(self) -> int:
        """Searches begun by the look of this task (0 without one)."""
        return self.look.searches if self.look is not None else 0

    def on_map_box(self, box: m.FusedBox) -> None:
        self.map_boxes[box.box_id] = box
        if self.tracker is not None and self.task is not None and box.box_id == self.task.box_id:
            self.tracker.prior(box.pose.as_array(), box.pose.covariance, box.stamp)

    def on_map_removed(self, box_id: str) -> None:
        self.map_boxes.pop(box_id, None)

    def on_scan(self, scan: m.Scan, at, robots=()) -> m.BoxObservation | None:
        """The pushed box fitted in ``scan`` (robot at ``at``; the other robots at the scan's
        time at ``robots``, map ``(x, y)``: their beams are no box), as an observation for the
        map, or None. Every fit corrects the robot's own estimate; the map gets one per scan while
        the box moves (phase ``push``), one per ``REPORT_AT_REST_S`` otherwise (consecutive fits
        of a box at rest share their errors: more would make the map overconfident)."""
        if not self.tracking:
            return None
        self.tracker.others = [(b.pose.x, b.pose.y) for b in self.map_boxes.values()
                               if b.box_id != self.task.box_id]
        if self.task.avoid:
            self._sight_wrecks(scan, at[0], robots)
        fitted = self.tracker.scan(scan, at, robots, self._wreck_centres())
        if fitted is None:
            return None
        if self.phase != "push" and scan.stamp - self._reported_s < REPORT_AT_REST_S:
            return None
        self._reported_s = scan.stamp
        return fitted.observation

    def off_pushed_box(self, pts_map: np.ndarray, margin_m: float = 0.08) -> np.ndarray | None:
        """Which of the map points ``pts_map`` (N, 2) lie off the box being pushed (more than
        ``margin_m`` outside its tracked outline); None when no box is being tracked."""
        if not self.tracking:
            return None
        k = self.tracker.kind
        return rect_signed_distance(np.asarray(pts_map, float), self.tracker.x, k.length_m,
                                    k.width_m) > margin_m

    def stand_down(self) -> None:
        self.task, self.pusher, self.tracker, self.look = None, None, None, None
        self.phase, self.reason = "idle", ""

    def _fail(self, why: str) -> None:
        self.pusher, self.look = None, None
        self.phase, self.reason = "failed", why

    def _obstacles(self, box_id: str) -> list[Rect]:
        """The map's other confirmed boxes; an unsized one as the largest kind."""
        big = max(self.catalogue, key=lambda k: k.length_m * k.width_m)
        out = []
        for b in self.map_boxes.values():
            if b.box_id == box_id or b.state == "tentative":
                continue
            length = b.size.length_m or big.length_m
            width = b.size.width_m or big.width_m
            out.append(Rect((b.pose.x, b.pose.y, b.pose.theta), length, width))
        return out

    def _wrecks(self, task: m.Task, box_pose) -> list[Rect]:
        """Robots that left the fleet near the box (the task's ``avoid``): each the rectangle
        round its disc swept from its last pose on along its heading, as far as it may have
        rolled before meeting the box at ``box_pose`` (robots/wrecks.py)."""
        k = self.tracker.kind
        side = 2.0 * self.robot_radius_m
        return [Rect((*self._sighted[i], float(box_pose[2])), side, side) if i in self._sighted
                else wreck_rect((p.x, p.y, p.theta), box_pose, k.length_m, k.width_m,
                                self.robot_radius_m, WRECK_ROLL_M)
                for i, p in enumerate(task.avoid)]

    def _place_wrecks(self) -> None:
        """Until this robot pushes, where the wrecks stand follows its box estimate: a dying
        pusher rolled on with its box unseen, so the map's pose that began the job put the box,
        and the wreck flush with it, behind where its own fits find them. Pushed by this robot,
        the box no longer bounds the wreck, which stays where it was last placed unless the
        laser sights it (``_sight_wrecks``)."""
        if not self.task.avoid or not hasattr(self.pusher, "set_wrecks"):
            return
        if self.phase == "push":
            self._wrecks_placed = True
        if self._wrecks_placed and not self._sighted:
            return
        rects = self._wrecks(self.task, self.tracker.pose)
        old = self.pusher.wrecks
        if self._wrecks_placed and len(rects) == len(old):
            rects = [new if i in self._sighted else was
                     for i, (was, new) in enumerate(zip(old, rects))]
        if len(rects) != len(old) or any(moved(a, b, 0.01) for a, b in zip(old, rects)):
            self.pusher.set_wrecks(rects)

    def _sight_wrecks(self, scan: m.Scan, pose, robots) -> None:
        """Each wreck's disc looked for in ``scan`` (robot at ``pose``) among the returns off the
        pushed box, the other boxes and the other robots (robots/wrecks.py): a robot that died
        turning, or was pushed on by its box, stands where no last pose and heading put it."""
        beams = ScanPoints.from_scan(scan.ranges, scan.angles, scan.mount.as_array(),
                                     scan.range_max_m, min_range_m=scan.range_min_m)
        if len(beams) < 8:
            return
        pts = beams.in_map(pose)[0]
        laser_xy = F.transform_points(pose, [beams.origin])[0]
        k = self.tracker.kind
        off = rect_signed_distance(pts, self.tracker.x, k.length_m, k.width_m) > SIGHT_OFF_M
        for o in self._obstacles(self.task.box_id):
            off &= rect_signed_distance(pts, o.pose, o.length_m, o.width_m) > SIGHT_OFF_M
        for x, y in robots:
            off &= np.hypot(pts[:, 0] - x, pts[:, 1] - y) > self.track_params.robot_mask_m
        pts = pts[off]
        for i, p in enumerate(self.task.avoid):
            c = sight(pts, laser_xy, (p.x, p.y, p.theta), WRECK_ROLL_M, self.robot_radius_m,
                      self.sigma_r())
            if c is not None:
                self._sighted[i] = c

    def _wreck_centres(self) -> list[tuple[float, float]]:
        """Where the task's wrecks may stand, whatever the box did (robots/wrecks.py): the
        push tracker's corner fits read their beams as misses (a wreck pressed on the box,
        taken for part of it, was reacquired as the box half a turn round)."""
        return [c for i, p in enumerate(self.task.avoid)
                for c in ([self._sighted[i]] if i in self._sighted
                          else wreck_centres((p.x, p.y, p.theta), WRECK_ROLL_M))]

    # --- the control tick -------------------------------------------------------------------

    def step(self, now: float, pose, points_base, measuring: bool = False) -> Command | None:
        """This tick's command for the job, None when no job runs (or a look hands the wheels
        to the behaviour, which is ``measuring`` while it centres on a label or fits one)."""
        if self.look is not None and self.task is not None:
            return self.look.step(now, pose, points_base, measuring)
        if self.pusher is None or self.task is None:
            return None
        if self.phase in ("done", "failed"):
            return STOP
        self.tracker.moving = self.phase == "push"
        self.tracker.predict(now)
        self._place_wrecks()
        if hasattr(self.pusher, "carried"):
            d = self.pusher.carried(pose, self.tracker.pose, points_base)
            # the robot's slip (robots/core.py) moves the carried box estimate with it
            self.tracker.carry(d, math.sqrt(PUSH_SLIP_VAR_M2_PER_M * float(np.hypot(*d))))
        out = self.pusher.step(now, np.asarray(pose, float), self.tracker.pose,
                               go=self.task.go, points_base=points_base)
        looks = getattr(self.pusher, "looks", 0)
        if looks != self._looks:
            # the pusher looked at the walls across its push (its pose corrected along it) and
            # faces the box again: the fits from here decide where the box is
            self._looks = looks
            self.tracker.loosen(*LOOK_AGAIN_SIGMA)
        self.phase, self.reason = out.phase, out.reason
        return out.command

    def progress(self, stamp: float, seq: int, ready: bool) -> m.TaskProgress:
        t = self.task
        seen = self.tracking
        bp = self.tracker.pose if seen else np.zeros(3)
        return m.TaskProgress(
            stamp=stamp, seq=seq, source=self.robot_id, robot_id=self.robot_id,
            goal_id=t.goal_id if t else "", box_id=t.box_id if t else "", phase=self.phase,
            reason=self.reason[:512], box_seen=seen,
            box_pose=m.Pose2D(x=float(bp[0]), y=float(bp[1]), theta=float(bp[2])),
            push_force_n=self.push_force_n, box_loads_n=self.box_loads_n,
            ready=ready and self.task is None)
