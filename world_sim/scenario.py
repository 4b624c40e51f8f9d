"""Scenario files: TOML worlds, validated once on load into frozen dataclasses.

A scenario fixes the arena walls, static obstacles, boxes, robots (start pose, wheel geometry,
limits, sensor mounts and specs), sensor rates, noise, the random seed and the physics step.
Units are SI and frames REP-103 (``map``: x, y on the floor; poses ``[x, y, theta]`` in m and
rad; sensor mounts are poses in the robot ``base`` frame). docs/world.md documents every key;
``scenarios/default.toml`` is a commented example.

Loading (``load(path)``) checks every value and raises :class:`ScenarioError` whose message names
the file, the field (``robots[1].laser.rate_hz``) and why. Unknown keys are errors too (a typo
must not silently fall back to a default).

Robot processes may read their own :class:`RobotConfig` for the start pose and *nominal*
parameters (wheel radius and separation, ticks per revolution, mounts and sensor geometry). The
``*_error`` fields and noise levels describe the simulated reality and are for the world only.

Example::

    from world_sim import scenario
    sc = scenario.load(scenario.DEFAULT_SCENARIO)
    sc.robot_ids                     # ('r1', 'r2', 'r3')
    r1 = sc.robot("r1"); r1.start_pose, r1.encoders.wheel_radius_m, r1.laser_mount
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from protocol.keys import KeyError_, check_name
from protocol.messages import DEFAULT_FACE_COLOURS

from .scene import LABEL_COLOURS_BGR, NO_LABEL, Box, Robot, Wall, arena_walls, polygon_walls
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
MAX_LASER_HZ = 32.0
MAX_CAMERA_HZ = 30.0


class ScenarioError(ValueError):
    """A scenario value that is missing, of the wrong type or out of range."""

    def __init__(self, field: str, problem: str, source: str = "") -> None:
        self.field, self.problem, self.source = field, problem, source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field}: {problem}")


@dataclass(frozen=True)
class Arena:
    width_m: float = 10.0
    depth_m: float = 8.0
    origin: tuple[float, float] = (0.0, 0.0)  # map position of the corner (min x, min y)
    wall_height_m: float = 0.8


@dataclass(frozen=True)
class Obstacle:
    """A static obstacle: a polygon outline (map m, in order) standing ``height_m`` tall."""

    points: tuple[tuple[float, float], ...]
    height_m: float = 0.6


@dataclass(frozen=True)
class BoxConfig:
    box_id: str
    pose: tuple[float, float, float]
    length_m: float = 1.0
    width_m: float = 0.5
    height_m: float = 0.5
    mass_kg: float = 5.0
    floor_friction: float = 0.5  # Coulomb coefficient between box and floor
    faces: tuple[str, str, str, str] = DEFAULT_FACE_COLOURS
    label_diameter_m: float = 0.2

    def scene_box(self, pose=None) -> Box:
        return Box(pose=self.pose if pose is None else pose, box_id=self.box_id,
                   length_m=self.length_m, width_m=self.width_m, height_m=self.height_m,
                   faces=self.faces, label_diameter_m=self.label_diameter_m)


@dataclass(frozen=True)
class RobotConfig:
    """One robot: start pose (map), body, wheels (nominal values in ``encoders``), limits, sensors.

    ``laser_mount`` and ``camera_mount`` are poses in the robot base frame (x forward, y left).
    """

    robot_id: str
    start_pose: tuple[float, float, float]
    radius_m: float = 0.2
    height_m: float = 0.3
    mass_kg: float = 10.0
    traction: float = 0.8  # wheel-floor friction coefficient: bounds the driving force
    max_wheel_speed_m_s: float = 0.5
    max_wheel_accel_m_s2: float = 1.0
    encoders: EncoderSpec = EncoderSpec()
    laser_mount: tuple[float, float, float] = (0.1, 0.0, 0.0)
    laser: LaserSpec = LaserSpec()
    camera_mount: tuple[float, float, float] = (0.12, 0.0, 0.0)
    camera: CameraSpec = CameraSpec()

    def scene_robot(self, pose=None) -> Robot:
        return Robot(pose=self.start_pose if pose is None else pose, robot_id=self.robot_id,
                     radius_m=self.radius_m, height_m=self.height_m)


@dataclass(frozen=True)
class Scenario:
    name: str
    seed: int
    step_s: float
    command_timeout_s: float
    arena: Arena
    obstacles: tuple[Obstacle, ...]
    boxes: tuple[BoxConfig, ...]
    robots: tuple[RobotConfig, ...]
    clock_rate_hz: float = 10.0
    truth_rate_hz: float = 10.0
    source: str = ""

    @property
    def robot_ids(self) -> tuple[str, ...]:
        return tuple(r.robot_id for r in self.robots)

    @property
    def box_ids(self) -> tuple[str, ...]:
        return tuple(b.box_id for b in self.boxes)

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


# --- reading ---------------------------------------------------------------------------------


class _Reader:
    """Typed access to one TOML table; every error names the field's full path."""

    def __init__(self, table: Any, path: str, source: str) -> None:
        if not isinstance(table, dict):
            raise ScenarioError(path or "scenario", f"must be a table, got {type(table).__name__}",
                                source)
        self.t, self.path, self.source, self.used = table, path, source, set()

    def err(self, key: str, problem: str) -> ScenarioError:
        return ScenarioError(self.sub(key), problem, self.source)

    def sub(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.t

    def raw(self, key: str, default: Any = None) -> Any:
        self.used.add(key)
        return self.t.get(key, default)

    def num(self, key: str, default: float | None = None, lo: float | None = None,
            hi: float | None = None, lo_open: bool = False) -> float:
        v = self.raw(key, default)
        if v is None:
            raise self.err(key, "is required")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.err(key, f"must be a finite number, got {v!r}")
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise self.err(key, f"must be {'>' if lo_open else '>='} {lo}, got {v}")
        if hi is not None and v > hi:
            raise self.err(key, f"must be <= {hi}, got {v}")
        return float(v)

    def integer(self, key: str, default: int | None = None, lo: int | None = None) -> int:
        v = self.raw(key, default)
        if v is None:
            raise self.err(key, "is required")
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.err(key, f"must be an integer, got {v!r}")
        if lo is not None and v < lo:
            raise self.err(key, f"must be >= {lo}, got {v}")
        return v

    def text(self, key: str, default: str | None = None) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            raise self.err(key, "is required" if v is None else f"must be a string, got {v!r}")
        return v

    def name(self, key: str) -> str:
        v = self.text(key)
        try:
            return check_name(v, key)
        except KeyError_ as e:
            raise self.err(key, str(e)) from None

    def vector(self, key: str, n: int, default=None) -> tuple[float, ...]:
        v = self.raw(key, default)
        if v is None:
            raise self.err(key, "is required")
        what = "[x, y, theta]" if n == 3 else "[x, y]"
        if (not isinstance(v, (list, tuple)) or len(v) != n or any(
                isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c)
                for c in v)):
            raise self.err(key, f"must be {n} finite numbers {what}, got {v!r}")
        return tuple(float(c) for c in v)

    def table(self, key: str) -> "_Reader":
        v = self.raw(key, {})
        return _Reader(v, self.sub(key), self.source)

    def tables(self, key: str) -> list["_Reader"]:
        v = self.raw(key, [])
        if not isinstance(v, list):
            raise self.err(key, "must be an array of tables ([[" + key + "]])")
        return [_Reader(x, f"{self.sub(key)}[{i}]", self.source) for i, x in enumerate(v)]

    def done(self) -> None:
        extra = sorted(set(self.t) - self.used)
        if extra:
            raise self.err(extra[0], "unknown key (check the spelling; docs/world.md lists keys)")


def _merged(defaults: dict, item: dict) -> dict:
    """``item`` over ``defaults``, one level of sub-tables merged too."""
    out = dict(defaults)
    for k, v in item.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **v}
        else:
            out[k] = v
    return out


def _spec(cls, reader: _Reader, ints: tuple[str, ...] = (), **fixed):
    """Build a sensor spec from a table: its keys are the spec's fields (minus ``fixed`` ones)."""
    kw = dict(fixed)
    for f in fields(cls):
        if f.name in fixed or not reader.has(f.name):
            continue
        kw[f.name] = reader.integer(f.name) if f.name in ints else reader.num(f.name)
    reader.done()
    try:
        return cls(**kw)
    except ValueError as e:
        text = str(e)
        hits = sorted((text.find(f.name), f.name) for f in fields(cls) if f.name in text)
        field = hits[0][1] if hits else ""  # the field the message names first
        if field.endswith("_rad") and reader.has(field[:-4] + "_deg"):
            field = field[:-4] + "_deg"  # as the file spelled it
        raise reader.err(field, str(e)) if field else ScenarioError(reader.path, str(e),
                                                                   reader.source) from None


def _laser(r: _Reader) -> LaserSpec:
    degrees = {key.replace("_deg", "_rad"): math.radians(r.num(key))  # friendlier in a file
               for key in ("angle_min_deg", "angle_max_deg", "angle_increment_deg") if r.has(key)}
    if r.has("rate_hz"):
        r.num("rate_hz", lo=0.0, hi=MAX_LASER_HZ, lo_open=True)
    return _spec(LaserSpec, r, **degrees)


def _camera(r: _Reader) -> CameraSpec:
    if r.has("rate_hz"):
        r.num("rate_hz", lo=0.0, hi=MAX_CAMERA_HZ, lo_open=True)
    return _spec(CameraSpec, r, ints=("width", "height", "layers"))


def _robot(r: _Reader, step_s: float) -> RobotConfig:
    rid = r.name("id")
    enc = r.table("encoders")
    wheel = {k: r.num(k, lo=0.0, lo_open=True) for k in ("wheel_radius_m", "wheel_separation_m")
             if r.has(k)}
    if r.has("ticks_per_rev"):
        wheel["ticks_per_rev"] = r.integer("ticks_per_rev", lo=1)
    encoders = _spec(EncoderSpec, enc, ints=("ticks_per_rev",), **wheel)
    laser_t, camera_t = r.table("laser"), r.table("camera")
    laser_mount = laser_t.vector("mount", 3, (0.1, 0.0, 0.0))
    camera_mount = camera_t.vector("mount", 3, (0.12, 0.0, 0.0))
    cfg = RobotConfig(
        robot_id=rid, start_pose=r.vector("pose", 3),
        radius_m=r.num("radius_m", 0.2, lo=0.0, lo_open=True),
        height_m=r.num("height_m", 0.3, lo=0.0, lo_open=True),
        mass_kg=r.num("mass_kg", 10.0, lo=0.0, lo_open=True),
        traction=r.num("traction", 0.8, lo=0.0, lo_open=True),
        max_wheel_speed_m_s=r.num("max_wheel_speed_m_s", 0.5, lo=0.0, lo_open=True, hi=20.0),
        max_wheel_accel_m_s2=r.num("max_wheel_accel_m_s2", 1.0, lo=0.0, lo_open=True),
        encoders=encoders, laser_mount=laser_mount, laser=_laser(laser_t),
        camera_mount=camera_mount, camera=_camera(camera_t),
    )
    r.done()
    for path, rate in (("encoders", encoders.rate_hz), ("laser", cfg.laser.rate_hz),
                       ("camera", cfg.camera.rate_hz)):
        if rate * step_s > 1.0 + 1e-9:
            raise r.err(f"{path}.rate_hz", f"{rate} Hz is faster than the physics step "
                                           f"({1 / step_s:g} Hz)")
    return cfg


def _box(r: _Reader) -> BoxConfig:
    bid = r.name("id")
    faces = r.raw("faces", list(BoxConfig.faces))
    if not isinstance(faces, list) or len(faces) != 4 or not all(isinstance(f, str) for f in faces):
        raise r.err("faces", f"must be 4 colour names [+x, +y, -x, -y], got {faces!r}")
    faces = ["none" if f == "" else f for f in faces]
    for f in faces:
        if f not in LABEL_COLOURS_BGR and f not in NO_LABEL:
            raise r.err("faces", f"unknown colour {f!r}; one of {sorted(LABEL_COLOURS_BGR)} "
                                 "or 'none'")
    cfg = BoxConfig(
        box_id=bid, pose=r.vector("pose", 3),
        length_m=r.num("length_m", 1.0, lo=0.0, lo_open=True),
        width_m=r.num("width_m", 0.5, lo=0.0, lo_open=True),
        height_m=r.num("height_m", 0.5, lo=0.0, lo_open=True),
        mass_kg=r.num("mass_kg", 5.0, lo=0.0, lo_open=True),
        floor_friction=r.num("floor_friction", 0.5, lo=0.0),
        faces=tuple(faces), label_diameter_m=r.num("label_diameter_m", 0.2, lo=0.0, lo_open=True),
    )
    if cfg.label_diameter_m > min(cfg.height_m, cfg.width_m):
        raise r.err("label_diameter_m", f"{cfg.label_diameter_m} m does not fit on a face "
                                        f"{cfg.width_m} m wide and {cfg.height_m} m tall")
    r.done()
    return cfg


def _obstacle(r: _Reader) -> Obstacle:
    pts = r.raw("points")
    if not isinstance(pts, list) or len(pts) < 2:
        raise r.err("points", "must be a list of at least 2 [x, y] points")
    for i, p in enumerate(pts):
        if (not isinstance(p, list) or len(p) != 2 or any(
                isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c)
                for c in p)):
            raise r.err(f"points[{i}]", f"must be 2 finite numbers [x, y], got {p!r}")
    ob = Obstacle(tuple((float(p[0]), float(p[1])) for p in pts),
                  r.num("height_m", 0.6, lo=0.0, lo_open=True))
    r.done()
    return ob


def _unique(items, attr: str, what: str, source: str) -> None:
    seen: set[str] = set()
    for i, it in enumerate(items):
        v = getattr(it, attr)
        if v in seen:
            raise ScenarioError(f"{what}[{i}].id", f"duplicate id {v!r}", source)
        seen.add(v)


def parse(doc: dict, source: str = "") -> Scenario:
    """Validate a parsed TOML document (a dict) into a :class:`Scenario`."""
    top = _Reader(doc, "", source)
    phys = top.table("physics")
    step_s = phys.num("step_s", 0.01, lo=1e-4, hi=0.1)
    timeout = phys.num("command_timeout_s", 0.5, lo=0.0, lo_open=True)
    clock_hz = phys.num("clock_rate_hz", 10.0, lo=0.0, lo_open=True, hi=1 / step_s)
    truth_hz = phys.num("truth_rate_hz", 10.0, lo=0.0, lo_open=True, hi=1 / step_s)
    phys.done()
    at = top.table("arena")
    arena = Arena(at.num("width_m", 10.0, lo=0.0, lo_open=True),
                  at.num("depth_m", 8.0, lo=0.0, lo_open=True), at.vector("origin", 2, (0.0, 0.0)),
                  at.num("wall_height_m", 0.8, lo=0.0, lo_open=True))
    at.done()
    box_defaults = top.raw("box_defaults", {})
    robot_defaults = top.raw("robot_defaults", {})
    for key, v in (("box_defaults", box_defaults), ("robot_defaults", robot_defaults)):
        if not isinstance(v, dict):
            raise ScenarioError(key, "must be a table", source)
    boxes = tuple(_box(_Reader(_merged(box_defaults, b.t), b.path, source))
                  for b in top.tables("boxes"))
    robots = tuple(_robot(_Reader(_merged(robot_defaults, r.t), r.path, source), step_s)
                   for r in top.tables("robots"))
    if not robots:
        raise ScenarioError("robots", "needs at least one [[robots]] entry", source)
    _unique(boxes, "box_id", "boxes", source)
    _unique(robots, "robot_id", "robots", source)
    sc = Scenario(name=top.text("name", Path(source).stem or "scenario"),
                  seed=top.integer("seed", 0, lo=0), step_s=step_s, command_timeout_s=timeout,
                  arena=arena, obstacles=tuple(_obstacle(o) for o in top.tables("obstacles")),
                  boxes=boxes, robots=robots, clock_rate_hz=clock_hz, truth_rate_hz=truth_hz,
                  source=source)
    top.done()
    _check_inside(sc)
    return sc


def _check_inside(sc: Scenario) -> None:
    """Every robot and box must start inside the arena."""
    x0, y0 = sc.arena.origin
    x1, y1 = x0 + sc.arena.width_m, y0 + sc.arena.depth_m
    items = [(f"robots[{i}].pose", r.start_pose, r.radius_m) for i, r in enumerate(sc.robots)]
    items += [(f"boxes[{i}].pose", b.pose, 0.0) for i, b in enumerate(sc.boxes)]
    for field, (x, y, _), margin in items:
        if not (x0 + margin < x < x1 - margin and y0 + margin < y < y1 - margin):
            raise ScenarioError(field, f"({x}, {y}) is outside the arena "
                                       f"[{x0}, {x1}] x [{y0}, {y1}]", sc.source)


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
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ScenarioError("file", f"cannot read {p}: {e.strerror or e}", str(p)) from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError("toml", str(e), str(p)) from None
    return parse(doc, str(p))


def loads(text: str, source: str = "<string>") -> Scenario:
    """Validate a scenario given as TOML text."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError("toml", str(e), source) from None
    return parse(doc, source)
