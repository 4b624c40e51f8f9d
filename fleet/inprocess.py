"""World and robots in one process, with no transport: the closed loop for tests and benchmarks.

The world steps physics and samples sensors (world_sim.sampler), each robot's
:class:`robots.core.RobotCore` consumes the same messages the robot process gets over Zenoh, and
its wheel commands go back into the world at the same effect time as in the paced fleet (stamp
plus ``pace_lag_s``, world_sim/pacing.py). Every observation is scored against the true box
nearest to it at its stamp (fleet.evaluate), and contacts (a robot touching a box, a wall or
another robot) are counted from the true poses, so accuracy and safety can be judged on the very
same code path. Every published robot pose is scored against the true pose at its stamp
(fleet.pose_accuracy; with ``keep_poses``, kept over time too).

With goals (the scenario's ``[[goals]]``, or ``goals=`` given) and a coordinator, the
coordinator's dispatcher (coordinator/dispatch.py) runs beside its core: at every map tick it
sees the map and sends tasks to the robots' cores, which also get the map's boxes; every
TaskProgress and RobotPose a core returns goes to the dispatcher and to the other robots' cores
(their avoidance, as each robot process subscribes to ``robots/*/pose`` and ``robots/*/task``),
and a robot's word that it pushes a box marks that box as moving in the map. Contacts between robots, of robots with walls
and of boxes with walls or obstacles are counted from the truth every
``CONTACT_EVERY_STEPS`` steps (fleet/contacts.py); each goal's status is kept
(``InProcessRun.goal_status``) and scored against the truth (``InProcessRun.goal_report()``).

Tests may kidnap robots: ``teleports`` (world_sim/teleport.py) are applied at the first step at
or after their time, before that step's samples, as the world node applies them; one the world
refuses then (its pose not free) is recorded, not raised.

:func:`replay` feeds a run's messages, or some of them, to a fresh coordinator
core on the loop's own schedule (:class:`MapFeed`), e.g. to map what one robot saw alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from coordinator.core import assemble, fused_box
from coordinator.dispatch import Dispatcher
from protocol import messages as m
from robots import label_calibration
from robots.blob import BlobDetector
from robots.config import core_config
from robots.core import RobotCore
from world_sim.pacing import DEFAULT_LAG_S, CommandQueue
from world_sim.sampler import Sampler
from world_sim.scenario import goal_message
from world_sim.teleport import Teleport, TeleportQueue
from world_sim.world import World

from .contacts import ContactCounter, point_rect_distance
from .evaluate import nearest, pose_error_nees, position_error_m
from .goal_report import Target, goal_results
from .pose_accuracy import PoseAccuracy
from .robot_config import describe


@dataclass(frozen=True)
class ObservationCheck:
    """One box observation against the truth at its stamp."""

    robot_id: str
    stamp: float
    obs: m.BoxObservation
    truth_id: str
    error: np.ndarray  # (x, y, theta) estimate - truth
    nees: float

    @property
    def error_m(self) -> float:
        return position_error_m(self.error)


@dataclass(frozen=True)
class TeleportDone:
    """A scheduled teleport: applied at sim time ``applied_s``, or refused (``refused`` says
    why, ``applied_s`` is None)."""

    teleport: Teleport
    applied_s: float | None
    refused: str = ""


@dataclass
class InProcessRun:
    world: World
    cores: dict[str, RobotCore]
    checks: list[ObservationCheck] = field(default_factory=list)
    messages: list[m.BoxObservations] = field(default_factory=list)
    contacts: dict[str, int] = field(default_factory=dict)
    min_clearance_m: dict[str, float] = field(default_factory=dict)
    map: m.BoxMap | None = None
    pose_accuracy: PoseAccuracy = field(default_factory=PoseAccuracy)
    teleports: list[TeleportDone] = field(default_factory=list)
    goals: tuple = ()  # the scenario goals (GoalConfig) the run pursued
    goal_status: dict[str, m.GoalStatus] = field(default_factory=dict)
    box_trails: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)
    contact_counter: ContactCounter | None = None
    dispatcher: Dispatcher | None = None

    def goal_report(self) -> dict:
        """``{"goals": [...], "delivered_fraction": f}`` against the truth now (fleet/goal_report)."""
        delivered = {g: s.delivered_s for g, s in self.goal_status.items()
                     if s.state == "delivered"}
        return goal_results([Target.of(g) for g in self.goals], self.truth(), delivered)

    def truth(self) -> m.Truth:
        """Where every box of the world is now (for scoring the map)."""
        w = self.world
        return m.Truth(stamp=w.time, seq=0, source="world", robots=(), boxes=[
            m.TruthBox(box_id=b.box_id, pose=m.Pose2D.from_array(w.box_pose(b.box_id)),
                       length_m=b.length_m, width_m=b.width_m) for b in w.scenario.boxes])


def clearances(world: World) -> dict[str, float]:
    """Per robot: the gap (m) between its footprint and the nearest box, wall or robot."""
    sc = world.scenario
    a = sc.arena
    out = {}
    poses = {rid: world.robot_pose(rid) for rid in world.robots}
    for rid, rb in world.robots.items():
        x, y, _ = poses[rid]
        rad = rb.cfg.radius_m
        gaps = [x - a.origin[0], a.origin[0] + a.width_m - x, y - a.origin[1],
                a.origin[1] + a.depth_m - y]
        for b in sc.boxes:
            gaps.append(point_rect_distance((x, y), world.box_pose(b.box_id), b.length_m,
                                            b.width_m))
        for other, (ox, oy, _) in poses.items():
            if other != rid:
                gaps.append(math.hypot(ox - x, oy - y) - world.robots[other].cfg.radius_m)
        out[rid] = min(gaps) - rad
    return out


def nearest_truth(world: World, p) -> tuple[str, np.ndarray]:
    """The id and true pose of the box nearest to the point ``p`` now."""
    ids = [b.box_id for b in world.scenario.boxes]
    poses = np.array([world.box_pose(i) for i in ids])
    k = nearest(p, poses)
    return ids[k], poses[k]


def box_map(coord, stamp: float, seq: int) -> m.BoxMap:
    boxes = [fused_box(t, "coordinator", seq) for t in coord.tracks.values()]
    return m.BoxMap(stamp=stamp, seq=seq, source="coordinator", boxes=boxes)


def _teleport_queue(world: World, teleports) -> TeleportQueue:
    q = TeleportQueue(world.step_s)
    for item in teleports or ():
        tp = Teleport.of(item)
        if tp.robot_id not in world.robots:
            raise ValueError(f"teleport: no robot {tp.robot_id!r} in this world (robots: "
                             f"{', '.join(world.robots)})")
        q.push(tp)
    return q



MAP_PERIOD_S = 0.2  # sim seconds between the coordinator's clock ticks (and maps)


class MapFeed:
    """The coordinator's core fed as this loop feeds it: every BoxObservations as it comes
    (:meth:`observe`); at every world step :meth:`clock`, which ages the tracks and takes the map
    (``map``) once ``MAP_PERIOD_S`` of sim time has passed since the last tick."""

    def __init__(self, coord) -> None:
        self.coord = coord
        self.map: m.BoxMap | None = None
        self._next_s = 0.0

    def observe(self, batch: m.BoxObservations) -> None:
        self.coord.process_batch(batch)

    def clock(self, now_s: float, step: int) -> None:
        if now_s >= self._next_s:
            self._next_s = now_s + MAP_PERIOD_S
            self.coord.tick(now_s)
            self.map = box_map(self.coord, now_s, step)


def replay(batches, steps: int, step_s: float, coord=None) -> m.BoxMap | None:
    """The map a fresh coordinator core (``coord``, else ``assemble()``) makes of ``batches``
    fed as :func:`run` feeds it, in stamp order, over ``steps`` world steps of ``step_s``
    (``InProcessRun.world.steps`` and ``.step_s``; later stamps are left out), e.g. one robot's
    messages alone."""
    feed = MapFeed(coord if coord is not None else assemble())
    order = sorted(batches, key=lambda b: b.stamp)
    k = 0
    for step in range(1, steps + 1):
        now = step * step_s
        while k < len(order) and order[k].stamp <= now:
            feed.observe(order[k])
            k += 1
        feed.clock(now, step)
    return feed.map


CONTACT_EVERY_STEPS = 2  # 50 Hz: a touch lasts longer than that


def _dispatch(res: InProcessRun, bm: m.BoxMap, now: float) -> None:
    """One map tick of the dispatcher: the map in; tasks to the robots, the map's boxes to
    every robot; each goal's status kept."""
    d = res.dispatcher
    d.boxes(bm.boxes, now)
    tasks, statuses = d.tick(now)
    for st in statuses:
        res.goal_status[st.goal_id] = st
    for core in res.cores.values():
        for b in bm.boxes:
            core.on_map_box(b)
    for t in tasks:
        core = res.cores.get(t.robot_id)
        if core is not None:
            core.on_task(t)


def _to_neighbours(cores, msg) -> None:
    """A robot's pose or task progress to every other robot, as each subscribes to
    ``robots/*/pose`` and ``robots/*/task`` (their avoidance, robots/avoidance.py)."""
    for rid, other in cores.items():
        if rid != msg.robot_id:
            if isinstance(msg, m.RobotPose):
                other.on_robot_pose(msg)
            else:
                other.on_robot_task(msg)


def run(scenario, robot_ids=None, duration_s: float = 60.0, detector: BlobDetector | None = None,
        contact_gap_m: float = 0.005, coordinator=False,
        pace_lag_s: float = DEFAULT_LAG_S, beliefs=None, teleports=(), instrument=None,
        keep_poses: bool = False, goals=None, stop_when=None) -> InProcessRun:
    """Run the closed loop for ``duration_s`` of sim time. With ``coordinator`` (``True``: the
    core ``assemble()`` makes; or a core to feed), the coordinator's core fuses the observations
    as they come (``InProcessRun.map``). Each robot runs with its own configuration:
    ``beliefs[robot_id]`` (a robots.config.RobotDescription) where given, else the one
    ``boxpush robot-config`` writes from ``scenario``; the detector is the packaged camera
    calibration's.

    ``teleports``: :class:`~world_sim.teleport.Teleport` values or ``(at_s, robot_id, (x,
    y, theta))`` tuples (an unknown robot or a bad pose raises ValueError before the run);
    ``instrument(cores)`` is called with the robots' cores once built, before the first step
    (a benchmark wraps their methods there); ``keep_poses`` keeps every scored pose
    (``InProcessRun.pose_accuracy.tracks``). ``goals``: scenario goals to pursue (None: the
    scenario's own; they need a coordinator). ``stop_when(res)``, called at every map tick,
    ends the run early when it returns True (e.g. every goal delivered)."""
    world = World(scenario)
    sampler = Sampler(world)
    commands = CommandQueue(pace_lag_s, world.step_s)
    kidnaps = _teleport_queue(world, teleports)
    ids = list(robot_ids) if robot_ids is not None else [r.robot_id for r in scenario.robots]
    descs = {rid: (beliefs or {}).get(rid) or describe(scenario, rid) for rid in ids}
    if detector is None:
        colours = tuple(dict.fromkeys(c for d in descs.values() for c in d.label_colours))
        detector = label_calibration.load().detector(colours)
    cores = {rid: RobotCore(core_config(descs[rid]), detector) for rid in ids}
    if instrument is not None:
        instrument(cores)
    if coordinator is True:
        coordinator = assemble()
    feed = None if coordinator is False or coordinator is None else MapFeed(coordinator)
    goals = tuple(scenario.goals if goals is None else goals)
    if goals and feed is None:
        raise ValueError("goals need the coordinator: pass coordinator=True")
    res = InProcessRun(world, cores, contacts={rid: 0 for rid in ids},
                       min_clearance_m={rid: math.inf for rid in ids},
                       pose_accuracy=PoseAccuracy(keep=keep_poses), goals=goals,
                       contact_counter=ContactCounter(scenario))
    if goals:
        res.dispatcher = Dispatcher(source="coordinator")
        for i, g in enumerate(goals):
            res.dispatcher.goal(goal_message(g, scenario, 0.0, i, "launcher"), 0.0)
    map_seen = None
    touching = {rid: False for rid in ids}
    while world.time < duration_s:
        for rid, (left, right) in commands.due(world.time).items():
            world.command(rid, left, right)
        world.step()
        for tp in kidnaps.due(world.time):
            try:
                world.teleport(tp.robot_id, tp.pose)
            except ValueError as e:
                res.teleports.append(TeleportDone(tp, None, str(e)))
            else:
                res.teleports.append(TeleportDone(tp, world.time))
        s = sampler.sample(want_camera=lambda rid: rid in cores)
        inputs = [(msg, "on_encoders") for msg in s.encoders]
        inputs += [(msg, "on_scan") for msg in s.scans] + [(msg, "on_camera") for msg in s.frames]
        for msg, method in inputs:
            core = cores.get(msg.robot_id)
            if core is None:
                continue
            for out in getattr(core, method)(msg):
                if isinstance(out, (m.RobotPose, m.TaskProgress)):  # robots/*/pose, */task
                    _to_neighbours(cores, out)
                if isinstance(out, m.TaskProgress) and res.dispatcher is not None:
                    if out.box_id:
                        feed.coord.pushing(out.box_id, out.stamp, out.phase)
                    res.dispatcher.progress(out)
                if isinstance(out, m.WheelCommand):
                    commands.push(out.robot_id, out.stamp, out.seq, out.left_m_s, out.right_m_s,
                                  world.time)
                elif isinstance(out, m.RobotPose):  # stamped now: the truth is the world's
                    if res.dispatcher is not None:
                        res.dispatcher.robot_pose(out)
                    res.pose_accuracy.add_truth(world.time, out.robot_id,
                                                world.robot_pose(out.robot_id))
                    res.pose_accuracy.add_estimate(out.stamp, out.robot_id, out.pose.as_array(),
                                                   out.pose.covariance)
                elif isinstance(out, m.BoxObservations):
                    res.messages.append(out)
                    if feed is not None:
                        feed.observe(out)
                    for o in out.observations:
                        tid, t = nearest_truth(world, o.pose.as_array())
                        e, nees = pose_error_nees(o.pose.as_array(), o.pose.covariance, t)
                        res.checks.append(ObservationCheck(out.robot_id, out.stamp, o, tid, e, nees))
        if feed is not None:
            feed.clock(world.time, world.steps)
            res.map = feed.map
            if res.dispatcher is not None and res.map is not map_seen:
                map_seen = res.map
                _dispatch(res, res.map, world.time)
                if stop_when is not None and stop_when(res):
                    break
        if world.steps % CONTACT_EVERY_STEPS == 0:
            res.contact_counter.update_poses(
                {rid: world.robot_pose(rid) for rid in world.robots},
                {bid: world.box_pose(bid) for bid in world.boxes}, world.time)
            if goals and world.steps % 50 == 0:
                for g in goals:
                    res.box_trails.setdefault(g.box_id, []).append(world.box_pose(g.box_id))
        if world.steps % 10 == 0:
            for rid, gap in clearances(world).items():
                if rid not in cores:
                    continue
                res.min_clearance_m[rid] = min(res.min_clearance_m[rid], gap)
                now = gap <= contact_gap_m
                if now and not touching[rid]:
                    res.contacts[rid] += 1
                touching[rid] = now
    return res
