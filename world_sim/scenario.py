"""Scenario files: TOML worlds, validated once on load into frozen dataclasses.

A scenario fixes the arena walls, static obstacles, boxes, robots (start pose, wheel geometry,
limits, sensor mounts and specs), sensor rates, noise, the random seed and the physics step.
Units are SI and frames REP-103 (``map``: x, y on the floor; poses ``[x, y, theta]`` in m and
rad; sensor mounts are poses in the robot ``base`` frame). docs/world.md documents every key;
``scenarios/default.toml`` is a commented example.

Loading (``load(path)``) checks every value and raises :class:`ScenarioError` whose message names
the file, the field (``robots[1].laser.rate_hz``) and why. Unknown keys are errors too (a typo
must not silently fall back to a default). The config types are protocol Records: each key's
default, bounds and meaning are written once, in its ``fld``, and the file is read by
``protocol.schema.record_from_doc``, the mechanism that also validates every wire message.

A scenario is the world's, never a robot's: robot processes read only their own configuration
file, which ``boxpush robot-config`` writes from a scenario's start poses, nominal wheels and
stated beliefs (fleet/robot_config.py). The ``*_error`` fields and noise levels describe the
simulated reality.

Example::

    from world_sim import scenario
    sc = scenario.load(scenario.DEFAULT_SCENARIO)
    sc.robot_ids                     # ('r1', 'r2', 'r3')
    r1 = sc.robot("r1"); r1.start_pose, r1.encoders.wheel_radius_m, r1.laser_mount
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocol import keys
from protocol import messages as m
from protocol.frames import wrap_angle
from protocol.messages import DEFAULT_FACE_COLOURS
from protocol.schema import (DocumentError, FieldError, Float, Int, List, Nested, Record, Spec,
                             Str, Vector, fld, read_toml, record_from_doc)

from .scene import (LABEL_COLOURS_BGR, NO_LABEL, Box, Robot, Wall, arena_walls, box_corners,
                    polygon_walls)
from .sensors.camera import CameraSpec
from .sensors.encoders import EncoderSpec
from .sensors.laser import LaserSpec

REPO_ROOT = Path(__file__).resolve().parents[1]


def _scenario_dir() -> Path:
    """``$BOXPUSH_SCENARIOS``, else the repo's scenarios/ (editable install), else ./scenarios
    (an image that installed a copy of the repo into site-packages and runs from the copy)."""
    env = os.environ.get("BOXPUSH_SCENARIOS")
    if env:
        return Path(env)
    for d in (REPO_ROOT / "scenarios", Path.cwd() / "scenarios"):
        if (d / "default.toml").is_file():
            return d.resolve()
    return REPO_ROOT / "scenarios"


SCENARIO_DIR = _scenario_dir()
DEFAULT_SCENARIO = SCENARIO_DIR / "default.toml"
DENSE_SCENARIO = SCENARIO_DIR / "dense.toml"
GRAVITY_M_S2 = 9.81


class ScenarioError(DocumentError):
    """A scenario value that is missing, of the wrong type or out of range."""


_POS = Float(0.0, lo_open=True)
_ID = Str(name=True, allow_empty=False, max_len=64)


class Faces(Spec):
    """The label colours of a box's faces ``+x, +y, -x, -y``; ``""`` is read as ``"none"``."""

    doc_type = "faces"

    def coerce(self, v):
        if isinstance(v, (list, tuple)):
            return tuple("none" if c == "" else c for c in v)
        return v

    def check(self, v, path):
        if not (isinstance(v, tuple) and len(v) == 4 and all(isinstance(c, str) for c in v)):
            raise FieldError(path, f"must be 4 colour names [+x, +y, -x, -y], got {v!r}")
        for c in v:
            if c not in LABEL_COLOURS_BGR and c not in NO_LABEL:
                raise FieldError(path, f"unknown colour {c!r}; one of "
                                       f"{sorted(LABEL_COLOURS_BGR)} or 'none'")

    def from_doc(self, d, path):
        if not isinstance(d, list):
            raise FieldError(path, f"must be 4 colour names [+x, +y, -x, -y], got {d!r}")
        return self.coerce(d)


@dataclass(frozen=True, eq=False, kw_only=True)
class Arena(Record):
    width_m: float = fld(_POS, 10.0, "extent along map x")
    depth_m: float = fld(_POS, 8.0, "extent along map y")
    origin: tuple[float, float] = fld(Vector(2), (0.0, 0.0),
                                      "map position of the corner (min x, min y)")
    wall_height_m: float = fld(_POS, 0.8, "height of the walls")


@dataclass(frozen=True, eq=False, kw_only=True)
class Obstacle(Record):
    """A static obstacle: a polygon outline (map m, in order) standing ``height_m`` tall."""

    points: tuple[tuple[float, float], ...] = fld(List(Vector(2)), doc="outline, map [x, y]")
    height_m: float = fld(_POS, 0.6, "height")

    def _check(self) -> None:
        if len(self.points) < 2:
            raise FieldError("points", "must be a list of at least 2 [x, y] points")


@dataclass(frozen=True, eq=False, kw_only=True)
class BoxConfig(Record):
    DOC_KEYS = {"id": "box_id"}

    box_id: str = fld(_ID, doc="stable id (in the truth)")
    pose: tuple[float, float, float] = fld(Vector(3), doc="start pose of the centre, map")
    length_m: float = fld(_POS, 1.0, "extent along the box x")
    width_m: float = fld(_POS, 0.5, "extent along the box y")
    height_m: float = fld(_POS, 0.5, "height")
    mass_kg: float = fld(_POS, 5.0, "mass")
    floor_friction: float = fld(Float(0.0), 0.5, "Coulomb coefficient between box and floor")
    faces: tuple[str, str, str, str] = fld(Faces(), DEFAULT_FACE_COLOURS,
                                           "label colours of +x, +y, -x, -y")
    label_diameter_m: float = fld(_POS, 0.2, "diameter of the circular labels")

    def _check(self) -> None:
        if self.length_m < self.width_m:
            raise FieldError("length_m", f"the box x axis is its long side (REP-103 frames, "
                             f"docs/world.md): length {self.length_m} m < width {self.width_m} m; "
                             "swap them and turn the pose and faces by 90 deg")
        if self.label_diameter_m > min(self.height_m, self.width_m):
            raise FieldError("label_diameter_m", f"{self.label_diameter_m} m does not fit on a "
                             f"face {self.width_m} m wide and {self.height_m} m tall")

    def scene_box(self, pose=None) -> Box:
        return Box(pose=self.pose if pose is None else pose, box_id=self.box_id,
                   length_m=self.length_m, width_m=self.width_m, height_m=self.height_m,
                   faces=self.faces, label_diameter_m=self.label_diameter_m)


@dataclass(frozen=True, eq=False, kw_only=True)
class GoalConfig(Record):
    """A goal the scenario sets: move box ``box_id`` (a scenario box) to ``pose`` (map), within
    ``tolerance_m`` of its centre and ``tolerance_deg`` of its heading. A file names the box
    ``box`` and the goal ``id`` (default ``g-<box>``). :func:`goal_message` makes the wire Goal."""

    DOC_KEYS = {"id": "goal_id", "box": "box_id"}

    goal_id: str = fld(Str(name=True, max_len=64), "", "goal id, a key chunk (default g-<box>)")
    box_id: str = fld(_ID, doc="the scenario box to move")
    pose: tuple[float, float, float] = fld(Vector(3), doc="target pose of the box centre, map "
                                                          "[x, y, theta]")
    tolerance_m: float = fld(Float(0.0, 10.0, lo_open=True), 0.05,
                             "delivered when the centre is this close (m)")
    tolerance_deg: float = fld(Float(0.0, 180.0, lo_open=True), 5.0,
                               "... and the heading this close (degrees)")

    def _check(self) -> None:
        if not self.goal_id:
            gid = f"g-{self.box_id}"
            try:
                keys.check_name(gid, "goal id")
            except keys.KeyError_:
                raise FieldError("goal_id", f"the default id {gid!r} is longer than 64 "
                                 "characters; give the goal an id") from None
            object.__setattr__(self, "goal_id", gid)


_WHEELS = ("wheel_radius_m", "wheel_separation_m", "ticks_per_rev")


@dataclass(frozen=True, eq=False, kw_only=True)
class RobotConfig(Record):
    """One robot: start pose (map), body, wheels (nominal values in ``encoders``), limits, sensors.

    ``laser_mount`` and ``camera_mount`` are poses in the robot base frame (x forward, y left);
    a file gives them as ``laser.mount`` and ``camera.mount``, and the nominal wheel geometry in
    the robot's own table.
    """

    DOC_KEYS = {"id": "robot_id", "pose": "start_pose", "laser.mount": "laser_mount",
                "camera.mount": "camera_mount", **{k: f"encoders.{k}" for k in _WHEELS}}

    robot_id: str = fld(_ID, doc="robot id")
    start_pose: tuple[float, float, float] = fld(Vector(3), doc="start pose, map")
    radius_m: float = fld(_POS, 0.2, "body radius")
    height_m: float = fld(_POS, 0.3, "body height")
    mass_kg: float = fld(_POS, 10.0, "mass")
    traction: float = fld(_POS, 0.8, "wheel-floor friction coefficient: bounds the driving force")
    max_wheel_speed_m_s: float = fld(Float(0.0, 20.0, lo_open=True), 0.5, "rim speed limit")
    max_wheel_accel_m_s2: float = fld(_POS, 1.0, "rim acceleration limit")
    encoders: EncoderSpec = fld(Nested(EncoderSpec), EncoderSpec(), "wheels and encoders")
    laser_mount: tuple[float, float, float] = fld(Vector(3), (0.1, 0.0, 0.0), "pose in base")
    laser: LaserSpec = fld(Nested(LaserSpec), LaserSpec(), "scanner geometry and noise")
    camera_mount: tuple[float, float, float] = fld(Vector(3), (0.12, 0.0, 0.0), "pose in base")
    camera: CameraSpec = fld(Nested(CameraSpec), CameraSpec(), "camera model")

    def scene_robot(self, pose=None) -> Robot:
        return Robot(pose=self.start_pose if pose is None else pose, robot_id=self.robot_id,
                     radius_m=self.radius_m, height_m=self.height_m)


@dataclass(frozen=True, eq=False, kw_only=True)
class Scenario(Record):
    """A whole world; a file groups the time keys under ``[physics]``."""

    DOC_KEYS = {f"physics.{k}": k for k in
                ("step_s", "command_timeout_s", "clock_rate_hz", "truth_rate_hz")}

    name: str = fld(Str(), "scenario", "scenario name (default: the file's stem)")
    seed: int = fld(Int(lo=0), 0, "seed of every sensor rng")
    step_s: float = fld(Float(1e-4, 0.1), 0.01, "fixed physics step")
    command_timeout_s: float = fld(_POS, 0.5, "stop a robot after this long without a command")
    arena: Arena = fld(Nested(Arena), Arena(), "walls")
    obstacles: tuple[Obstacle, ...] = fld(List(Nested(Obstacle)), (), "static polygons")
    boxes: tuple[BoxConfig, ...] = fld(List(Nested(BoxConfig)), (), "boxes")
    robots: tuple[RobotConfig, ...] = fld(List(Nested(RobotConfig)), (), "robots")
    goals: tuple[GoalConfig, ...] = fld(List(Nested(GoalConfig)), (),
                                        "boxes to move: one goal per box at most")
    clock_rate_hz: float = fld(_POS, 10.0, "clock publication rate")
    truth_rate_hz: float = fld(_POS, 50.0, "truth publication rate")
    source: str = ""  # the file it was read from (not a key)

    def _check(self) -> None:
        for name in ("clock_rate_hz", "truth_rate_hz"):
            if getattr(self, name) > 1 / self.step_s:
                raise FieldError(name, f"must be <= {1 / self.step_s}, got {getattr(self, name)}")
        if not self.robots:
            raise FieldError("robots", "needs at least one [[robots]] entry")
        _unique(self.boxes, "box_id", "boxes")
        _unique(self.robots, "robot_id", "robots")
        for i, r in enumerate(self.robots):
            for part in ("encoders", "laser", "camera"):
                rate = getattr(r, part).rate_hz
                if rate * self.step_s > 1.0 + 1e-9:
                    raise FieldError(f"robots[{i}].{part}.rate_hz", f"{rate} Hz is faster than "
                                     f"the physics step ({1 / self.step_s:g} Hz)")
        _check_inside(self)
        _check_goals(self)

    @property
    def robot_ids(self) -> tuple[str, ...]:
        return tuple(r.robot_id for r in self.robots)

    @property
    def box_ids(self) -> tuple[str, ...]:
        return tuple(b.box_id for b in self.boxes)

    @property
    def goal_ids(self) -> tuple[str, ...]:
        return tuple(g.goal_id for g in self.goals)

    def box(self, box_id: str) -> BoxConfig:
        for b in self.boxes:
            if b.box_id == box_id:
                return b
        raise KeyError(f"no box {box_id!r} in scenario {self.name!r}; boxes: {self.box_ids}")

    def goal(self, goal_id: str) -> GoalConfig:
        for g in self.goals:
            if g.goal_id == goal_id:
                return g
        raise KeyError(f"no goal {goal_id!r} in scenario {self.name!r}; goals: {self.goal_ids}")

    def robot(self, robot_id: str) -> RobotConfig:
        for r in self.robots:
            if r.robot_id == robot_id:
                return r
        raise KeyError(f"no robot {robot_id!r} in scenario {self.name!r}; robots: {self.robot_ids}")

    def walls(self) -> tuple[Wall, ...]:
        """Arena walls then obstacle outlines, as scene walls."""
        a = self.arena
        out = list(arena_walls(a.width_m, a.depth_m, a.origin, a.wall_height_m))
        for ob in self.obstacles:
            out.extend(polygon_walls(ob.points, ob.height_m))
        return tuple(out)


def _unique(items, attr: str, what: str) -> None:
    seen: set[str] = set()
    for i, it in enumerate(items):
        v = getattr(it, attr)
        if v in seen:
            raise FieldError(f"{what}[{i}].id", f"duplicate id {v!r}")
        seen.add(v)


def _check_inside(sc: Scenario) -> None:
    """Every robot and box must start inside the arena."""
    x0, y0 = sc.arena.origin
    x1, y1 = x0 + sc.arena.width_m, y0 + sc.arena.depth_m
    items = [(f"robots[{i}].pose", r.start_pose, r.radius_m) for i, r in enumerate(sc.robots)]
    items += [(f"boxes[{i}].pose", b.pose, 0.0) for i, b in enumerate(sc.boxes)]
    for field, (x, y, _), margin in items:
        if not (x0 + margin < x < x1 - margin and y0 + margin < y < y1 - margin):
            raise FieldError(field, f"({x}, {y}) is outside the arena "
                                    f"[{x0}, {x1}] x [{y0}, {y1}]")


def _check_goals(sc: Scenario) -> None:
    """Each goal names a scenario box, no box twice, no id twice, and puts the box's whole
    footprint inside the arena."""
    x0, y0 = sc.arena.origin
    x1, y1 = x0 + sc.arena.width_m, y0 + sc.arena.depth_m
    boxes = {b.box_id: b for b in sc.boxes}
    by_box: dict[str, int] = {}
    by_id: dict[str, int] = {}
    for i, g in enumerate(sc.goals):
        b = boxes.get(g.box_id)
        if b is None:
            raise FieldError(f"goals[{i}].box", f"no box {g.box_id!r} in the scenario; boxes: "
                             f"{', '.join(boxes) or 'none'}")
        if g.box_id in by_box:
            raise FieldError(f"goals[{i}].box", f"box {g.box_id!r} already has a goal "
                             f"(goals[{by_box[g.box_id]}]); one goal per box")
        if g.goal_id in by_id:
            raise FieldError(f"goals[{i}].id", f"duplicate id {g.goal_id!r} "
                             f"(also goals[{by_id[g.goal_id]}])")
        by_box[g.box_id], by_id[g.goal_id] = i, i
        x, y, _ = g.pose
        corners = box_corners(g.pose, b.length_m, b.width_m)
        if not (x0 < corners[:, 0].min() and corners[:, 0].max() < x1
                and y0 < corners[:, 1].min() and corners[:, 1].max() < y1):
            raise FieldError(f"goals[{i}].pose", f"box {g.box_id!r} ({b.length_m:g} x "
                             f"{b.width_m:g} m) at ({x}, {y}) would reach outside the arena "
                             f"[{x0}, {x1}] x [{y0}, {y1}]")


NEAR_RADIUS_M = 0.5  # how far from its start the map box of a scenario goal may be


def goal_message(goal: GoalConfig, scenario: Scenario, stamp: float = 0.0, seq: int = 0,
                 source: str = "launcher", near_radius_m: float = NEAR_RADIUS_M) -> m.Goal:
    """The wire :class:`protocol.messages.Goal` for a scenario goal. The map's box ids are not
    the scenario's, so the box is named by where it starts: ``near`` its start (x, y), within
    ``near_radius_m``; the target heading is wrapped to (-pi, pi]."""
    start = scenario.box(goal.box_id).pose
    x, y, theta = goal.pose
    return m.Goal(stamp=stamp, seq=seq, source=source, goal_id=goal.goal_id,
                  near=(start[0], start[1]), near_radius_m=near_radius_m,
                  pose=m.Pose2D(x=x, y=y, theta=wrap_angle(theta)),
                  tolerance_m=goal.tolerance_m, tolerance_deg=goal.tolerance_deg)


def goal_messages(scenario: Scenario, stamp: float = 0.0, source: str = "launcher",
                  first_seq: int = 0) -> list[m.Goal]:
    """:func:`goal_message` for every goal of ``scenario``, in order, numbered from
    ``first_seq``."""
    return [goal_message(g, scenario, stamp, first_seq + i, source)
            for i, g in enumerate(scenario.goals)]


# --- reading ---------------------------------------------------------------------------------


def _merged(defaults: dict, item: Any) -> Any:
    """``item`` over ``defaults``, one level of sub-tables merged too."""
    if not isinstance(item, dict):
        return item  # record_from_doc says what is wrong with it
    out = dict(defaults)
    for k, v in item.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **v}
        else:
            out[k] = v
    return out


def _with_defaults(doc: dict, source: str) -> dict:
    """The document with ``[box_defaults]`` and ``[robot_defaults]`` merged into every box and
    robot, and the name defaulting to the file's stem."""
    doc = dict(doc)
    doc.setdefault("name", Path(source).stem or "scenario")
    for key, items in (("box_defaults", "boxes"), ("robot_defaults", "robots")):
        defaults = doc.pop(key, {})
        if not isinstance(defaults, dict):
            raise FieldError(key, "must be a table")
        if defaults and isinstance(doc.get(items), list):
            doc[items] = [_merged(defaults, it) for it in doc[items]]
    return doc


def parse(doc: dict, source: str = "") -> Scenario:
    """Validate a parsed TOML document (a dict) into a :class:`Scenario`."""
    try:
        if not isinstance(doc, dict):
            raise FieldError("scenario", f"must be a table, got {type(doc).__name__}")
        sc = record_from_doc(Scenario, _with_defaults(doc, source))
    except FieldError as e:
        raise ScenarioError(e.path or "scenario", e.problem, source) from None
    return dataclasses.replace(sc, source=source)


def resolve(path: str | Path) -> Path:
    """``path`` as given if it exists, else (if relative) under the scenarios folder or the
    folder that holds it, so ``dense.toml`` and ``scenarios/dense.toml`` work from anywhere."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    for cand in (SCENARIO_DIR / p, SCENARIO_DIR.parent / p):
        if cand.exists():
            return cand
    return p


def load(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file (see the module docstring)."""
    p = resolve(path)
    try:
        doc = read_toml(p)
    except FieldError as e:
        raise ScenarioError(e.path, e.problem, str(p)) from None
    return parse(doc, str(p))


def loads(text: str, source: str = "<string>") -> Scenario:
    """Validate a scenario given as TOML text."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError("toml", str(e), source) from None
    return parse(doc, source)
