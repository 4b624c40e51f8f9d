"""The pymunk world: boxes with floor friction, differential-drive robots, walls and obstacles.

Seen from above, zero gravity, SI units, ``map`` frame (REP-103). One call of :meth:`World.step`
advances the physics by the scenario's fixed ``step_s``; the sim clock is ``steps * step_s``.

* Floor friction (the pymunk tank.py idiom): each box is tied to the static body by a pivot joint
  and a gear joint with ``max_bias = 0`` (they only cancel velocity, never pull back) and a bounded
  ``max_force``: ``mu m g`` for sliding and ``mu m g r_eff`` for turning (``r_eff`` is the mean
  distance of the footprint from its centre). So a pushed box moves, and stops when released.
* Robots: a dynamic disc driven through a kinematic control body (pivot + gear joint, forces
  bounded by ``traction * m * g``). Each wheel's rim speed follows its command within the speed
  and acceleration limits; the body twist comes from :func:`sensors.encoders.body_twist` (the
  UMBmark systematic errors live there). A robot with no command for ``command_timeout_s`` of
  sim time brakes to a stop.
* Collisions: robots, boxes, walls and obstacle outlines all collide.
* Kidnap (tests only): :meth:`World.teleport` puts a robot elsewhere at rest, refusing a pose
  outside the arena, inside an obstacle or overlapping anything; its wheels did not roll, so
  its encoders do not count the jump.

Every sensor is a pure function of :meth:`World.scene` (see sensors/); the world only keeps the
wheel angles that the encoders count.

Example (push box b1 with r1 for 2 s of sim time)::

    from world_sim import scenario
    from world_sim.world import World
    w = World(scenario.load(scenario.DEFAULT_SCENARIO))
    w.command("r1", 0.3, 0.3)
    for _ in range(200): w.step()
    w.robot_pose("r1"), w.box_pose("b1"), w.time
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pymunk

from protocol.frames import wrap_angle

from .scenario import GRAVITY_M_S2, BoxConfig, RobotConfig, Scenario
from .scene import Scene
from .sensors.encoders import body_twist

WALL_RADIUS_M = 0.01
SHAPE_FRICTION = 0.5  # between shapes (robot-box, box-box, box-wall)
ROBOT_CATEGORY, BOX_CATEGORY, STATIC_CATEGORY = 1, 2, 4


def mean_radius(length_m: float, width_m: float, n: int = 40) -> float:
    """Mean distance of a uniform rectangle's points from its centre (friction torque arm)."""
    u = (np.arange(n) + 0.5) / n - 0.5
    x, y = np.meshgrid(u * length_m, u * width_m)
    return float(np.hypot(x, y).mean())


def inside_polygon(x: float, y: float, points) -> bool:
    """Whether ``(x, y)`` lies inside the closed polygon ``points`` (even-odd rule)."""
    inside = False
    n = len(points)
    for i in range(n):
        (x1, y1), (x2, y2) = points[i], points[(i + 1) % n]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


@dataclass
class RobotBody:
    """A robot's bodies, wheel state and last command (mutable, owned by the world)."""

    cfg: RobotConfig
    body: pymunk.Body
    control: pymunk.Body
    left_m_s: float = 0.0  # current rim speeds (after limits)
    right_m_s: float = 0.0
    target_left: float = 0.0
    target_right: float = 0.0
    last_command_t: float = -math.inf
    left_rad: float = 0.0  # cumulative wheel turns (what the encoders count)
    right_rad: float = 0.0
    commands: int = field(default=0)


class World:
    """Physics state of one scenario; not thread-safe (the node calls it from one thread)."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.step_s = scenario.step_s
        self.steps = 0
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        self.space.iterations = 15
        self._walls = scenario.walls()
        for w in self._walls:
            seg = pymunk.Segment(self.space.static_body, w.start, w.end, WALL_RADIUS_M)
            seg.friction = SHAPE_FRICTION
            self.space.add(seg)
        self.boxes: dict[str, pymunk.Body] = {}
        for b in scenario.boxes:
            self.boxes[b.box_id] = self._add_box(b)
        self.robots: dict[str, RobotBody] = {}
        for r in scenario.robots:
            self.robots[r.robot_id] = self._add_robot(r)

    @property
    def time(self) -> float:
        """Sim time, s (steps times the fixed step)."""
        return self.steps * self.step_s

    # --- building ------------------------------------------------------------------------

    def _friction_joints(self, body: pymunk.Body, force_n: float, torque_nm: float,
                         other: pymunk.Body | None = None) -> None:
        other = other or self.space.static_body
        pivot = pymunk.PivotJoint(other, body, (0.0, 0.0), (0.0, 0.0))
        pivot.max_bias = 0.0
        pivot.max_force = force_n
        gear = pymunk.GearJoint(other, body, 0.0, 1.0)
        gear.max_bias = 0.0
        gear.max_force = torque_nm
        self.space.add(pivot, gear)

    def _add_box(self, b: BoxConfig) -> pymunk.Body:
        body = pymunk.Body(b.mass_kg, pymunk.moment_for_box(b.mass_kg, (b.length_m, b.width_m)))
        body.position = b.pose[:2]
        body.angle = b.pose[2]
        shape = pymunk.Poly.create_box(body, (b.length_m, b.width_m))
        shape.friction = SHAPE_FRICTION
        self.space.add(body, shape)
        f = b.floor_friction * b.mass_kg * GRAVITY_M_S2
        self._friction_joints(body, f, f * mean_radius(b.length_m, b.width_m))
        return body

    def _add_robot(self, r: RobotConfig) -> RobotBody:
        body = pymunk.Body(r.mass_kg, pymunk.moment_for_circle(r.mass_kg, 0.0, r.radius_m))
        body.position = r.start_pose[:2]
        body.angle = r.start_pose[2]
        shape = pymunk.Circle(body, r.radius_m)
        shape.friction = SHAPE_FRICTION
        control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        control.position = body.position
        control.angle = body.angle
        self.space.add(body, shape, control)
        f = r.traction * r.mass_kg * GRAVITY_M_S2
        self._friction_joints(body, f, f * r.radius_m, other=control)
        return RobotBody(cfg=r, body=body, control=control)

    # --- commands and stepping -------------------------------------------------------------

    def command(self, robot_id: str, left_m_s: float, right_m_s: float) -> None:
        """Set a robot's wheel rim speed targets (m/s); clipped to its speed limit."""
        rb = self.robots[robot_id]
        if not (math.isfinite(left_m_s) and math.isfinite(right_m_s)):
            raise ValueError(f"wheel command for {robot_id}: speeds must be finite")
        vmax = rb.cfg.max_wheel_speed_m_s
        rb.target_left = min(max(float(left_m_s), -vmax), vmax)
        rb.target_right = min(max(float(right_m_s), -vmax), vmax)
        rb.last_command_t = self.time
        rb.commands += 1

    def _drive(self, rb: RobotBody) -> None:
        dt = self.step_s
        if self.time - rb.last_command_t > self.scenario.command_timeout_s:
            rb.target_left = rb.target_right = 0.0
        # The wheels turn by the speeds the body moved with over the step that just ended (the
        # control body's twist, set last step), so the encoders count the motion the truth shows:
        # turning them by the new speeds would put the body one step behind its own wheels.
        r = rb.cfg.encoders.wheel_radius_m
        rb.left_rad += rb.left_m_s / r * dt
        rb.right_rad += rb.right_m_s / r * dt
        dv = rb.cfg.max_wheel_accel_m_s2 * dt
        rb.left_m_s += min(max(rb.target_left - rb.left_m_s, -dv), dv)
        rb.right_m_s += min(max(rb.target_right - rb.right_m_s, -dv), dv)
        v, w = body_twist(rb.left_m_s, rb.right_m_s, rb.cfg.encoders)
        a = rb.body.angle
        rb.control.velocity = (v * math.cos(a), v * math.sin(a))
        rb.control.angular_velocity = w
        rb.control.position = rb.body.position  # keep the (kinematic) control body on top

    def step(self) -> None:
        """Advance the world by one fixed step."""
        for rb in self.robots.values():
            self._drive(rb)
        self.space.step(self.step_s)
        self.steps += 1

    # --- kidnap (tests only) ----------------------------------------------------------------

    def blocker(self, x: float, y: float, radius_m: float, ignore: str | None = None) -> str | None:
        """What a disc of ``radius_m`` at map ``(x, y)`` would overlap now (outside the arena,
        inside an obstacle, a wall, a box or a robot other than ``ignore``), or None if it is
        free."""
        a = self.scenario.arena
        x0, y0 = a.origin
        if not (x0 + radius_m < x < x0 + a.width_m - radius_m
                and y0 + radius_m < y < y0 + a.depth_m - radius_m):
            return (f"({x:.3f}, {y:.3f}) is not {radius_m:g} m inside the arena "
                    f"[{x0:g}, {x0 + a.width_m:g}] x [{y0:g}, {y0 + a.depth_m:g}]")
        for i, ob in enumerate(self.scenario.obstacles):
            if len(ob.points) > 2 and inside_polygon(x, y, ob.points):
                return f"({x:.3f}, {y:.3f}) is inside obstacles[{i}]"
        names = {body: f"box {bid}" for bid, body in self.boxes.items()}
        names.update({rb.body: f"robot {rid}" for rid, rb in self.robots.items()})
        own = self.robots[ignore].body if ignore in self.robots else None
        for hit in self.space.point_query((x, y), radius_m, pymunk.ShapeFilter()):
            body = hit.shape.body
            if body is own:
                continue
            what = names.get(body, "a wall or obstacle")
            return f"a disc of {radius_m:g} m at ({x:.3f}, {y:.3f}) overlaps {what}"
        return None

    def teleport(self, robot_id: str, pose) -> None:
        """Put robot ``robot_id`` at ``pose`` ``[x, y, theta]`` (map) at rest: body velocities
        and wheel rim speeds zero (its wheel commands still apply from the next step). The
        wheels did not roll, so the encoders do not count the jump. Raises ValueError for an
        unknown robot, a pose that is not three finite numbers, or one where the robot would
        not be free (:meth:`blocker`)."""
        rb = self.robots.get(robot_id)
        if rb is None:
            raise ValueError(f"teleport: no robot {robot_id!r} in this world (robots: "
                             f"{', '.join(self.robots)})")
        try:
            x, y, theta = (float(v) for v in pose)
        except (TypeError, ValueError):
            raise ValueError(f"teleport {robot_id}: a pose needs three numbers (x, y, theta), "
                             f"got {pose!r}") from None
        if not all(math.isfinite(v) for v in (x, y, theta)):
            raise ValueError(f"teleport {robot_id}: the pose must be finite, got {pose!r}")
        why = self.blocker(x, y, rb.cfg.radius_m, ignore=robot_id)
        if why is not None:
            raise ValueError(f"teleport {robot_id}: {why}")
        theta = wrap_angle(theta)
        for body in (rb.body, rb.control):
            body.position = (x, y)
            body.angle = theta
            body.velocity = (0.0, 0.0)
            body.angular_velocity = 0.0
        rb.left_m_s = rb.right_m_s = 0.0
        self.space.reindex_shapes_for_body(rb.body)

    # --- state -------------------------------------------------------------------------------

    @staticmethod
    def _pose(body: pymunk.Body) -> tuple[float, float, float]:
        p = body.position
        return (float(p.x), float(p.y), wrap_angle(float(body.angle)))

    def robot_pose(self, robot_id: str) -> tuple[float, float, float]:
        return self._pose(self.robots[robot_id].body)

    def box_pose(self, box_id: str) -> tuple[float, float, float]:
        return self._pose(self.boxes[box_id])

    def wheel_angles(self, robot_id: str) -> tuple[float, float]:
        """Cumulative true wheel turns (rad) of a robot: the input of its encoders."""
        rb = self.robots[robot_id]
        return rb.left_rad, rb.right_rad

    def wheel_speeds(self, robot_id: str) -> tuple[float, float]:
        rb = self.robots[robot_id]
        return rb.left_m_s, rb.right_m_s

    def scene(self) -> Scene:
        """What the sensors see now (a frozen snapshot)."""
        sc = self.scenario
        return Scene(
            walls=self._walls,
            boxes=tuple(b.scene_box(self.box_pose(b.box_id)) for b in sc.boxes),
            robots=tuple(r.scene_robot(self.robot_pose(r.robot_id)) for r in sc.robots),
            stamp=self.time,
        )
