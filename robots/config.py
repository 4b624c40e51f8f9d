"""A robot's own configuration file: what a real robot knows of itself, and nothing of the world.

One TOML file per robot (docs/robot.md shows one whole)::

    id = "r1"
    start_pose = [1.0, 1.0, 0.0]          # map: m, m, rad
    start_sigma = [0.001, 0.001, 0.001]   # how well the start pose is known (m, m, rad)
    radius_m = 0.2                        # footprint (a disc)
    max_wheel_speed_m_s = 0.5
    camera_calibration = "labels.toml"    # `boxpush calibrate`'s file, beside this one
    seed = 1000                           # of its own random choices

    [wheels]                              # nominal geometry and what the robot believes of it
    radius_m = 0.05
    separation_m = 0.3
    slip_var_m2_per_m = 1e-5
    radius_sigma = 0.003                  # 1-sigma fractional calibration uncertainty
    separation_sigma = 0.02

    [laser]                               # the datasheet's noise; the robot refines it from data
    sigma_m = 0.01
    bias_sigma_m = 0.005

    [[floor_plan]]                        # the fixed structure it localises against (map m):
    points = [[0.0, 0.0], [10.0, 0.0], [10.0, 8.0], [0.0, 8.0]]   # the arena's wall faces
    [[floor_plan]]                        # a pillar; each outline is closed unless closed = false
    points = [[6.6, 4.6], [7.4, 4.6], [7.4, 5.4], [6.6, 5.4]]

    [[boxes]]                             # the box catalogue: every kind of box it may meet
    name = "standard"
    length_m = 1.0
    width_m = 0.5
    label_diameter_m = 0.2
    faces = ["red", "green", "blue", "yellow"]   # +x, +y, -x, -y; "none": no label

Sensor mounts are not here: every scan and camera frame carries its mount (docs/protocol.md).
:func:`load` validates a file with the protocol's field specs (protocol/schema.py): an error names
the file and the field (``boxes[1].width_m: must be > 0, got 0``), unknown keys included.
:func:`dump` writes one; ``boxpush robot-config`` writes a starting one from a scenario.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

from .behaviour import BehaviourParams
from .box_model import BoxShape
from .calibration import CalibrationPrior
from .odometry import OdometryParams

from protocol.messages import DEFAULT_FACE_COLOURS
from protocol.schema import (Bool, DocumentError, FieldError, Float, Int, List, Nested, Record,
                             Str, Vector, fld, read_toml, record_from_doc, toml_text)

NO_LABEL = ("", "none")
POSITIVE = Float(lo=0.0, lo_open=True)
GRAVITY_M_S2 = 9.81
FRACTION = Float(lo=0.0, hi=0.49)


class ConfigError(DocumentError):
    """A robot configuration that cannot be used: ``{source}: {field}: {problem}``."""


@dataclass(frozen=True, eq=False, kw_only=True)
class Wheels(Record):
    """Nominal wheel geometry and the robot's belief about its errors."""

    radius_m: float = fld(POSITIVE, 0.05, doc="nominal wheel radius")
    separation_m: float = fld(POSITIVE, 0.3, doc="nominal distance between the wheel contacts")
    slip_var_m2_per_m: float = fld(Float(lo=0.0), 1e-5,
                                   doc="wheel distance variance per metre rolled (slip)")
    radius_sigma: float = fld(FRACTION, 0.0, doc="1-sigma fractional error of each wheel radius")
    separation_sigma: float = fld(FRACTION, 0.0,
                                  doc="1-sigma fractional error of the wheel separation")


@dataclass(frozen=True, eq=False, kw_only=True)
class Laser(Record):
    """What the robot is told of its scanner's noise (a datasheet), before it measures it."""

    sigma_m: float = fld(Float(lo=1e-4, hi=1.0), 0.01, doc="range noise, 1 sigma")
    bias_sigma_m: float = fld(Float(lo=0.0, hi=1.0), 0.0,
                              doc="uncertainty of a constant range offset, 1 sigma")


@dataclass(frozen=True, eq=False, kw_only=True)
class Outline(Record):
    """A fixed wall or obstacle of the floor plan: its outline's corners in order (map m). The
    boxes are never in it: they move."""

    points: tuple = fld(List(Vector(2), max_len=10_000), doc="corners, map [x, y]")
    closed: bool = fld(Bool(), True, doc="the last corner joins the first")

    def _check(self) -> None:
        if len(self.points) < 2:
            raise FieldError("points", f"an outline needs at least 2 corners, got "
                                       f"{len(self.points)}")
        for i in range(len(self.points) - 1):
            if self.points[i] == self.points[i + 1]:
                raise FieldError(f"points[{i + 1}]", f"repeats the corner before it "
                                                     f"{self.points[i]}")

    def segments(self) -> list[tuple[tuple[float, float], tuple[float, float]]]:
        """The outline's sides as ``(start, end)`` pairs."""
        pts = list(self.points)
        ends = pts[1:] + (pts[:1] if self.closed and len(pts) > 2 else [])
        return [(a, b) for a, b in zip(pts, ends) if a != b]


@dataclass(frozen=True, eq=False, kw_only=True)
class BoxType(Record):
    """One entry of the box catalogue: a size and a label layout."""

    name: str = fld(Str(name=True, allow_empty=False), doc="catalogue name")
    length_m: float = fld(POSITIVE, 1.0, doc="size along the box x axis (the +x/-x faces' normal)")
    width_m: float = fld(POSITIVE, 0.5, doc="size along the box y axis")
    label_diameter_m: float = fld(POSITIVE, 0.2, doc="diameter of the round face labels")
    faces: tuple = fld(List(Str(max_len=32), max_len=4), DEFAULT_FACE_COLOURS,
                       doc="label colour of faces +x, +y, -x, -y ('none': no label)")
    mass_kg: float = fld(Float(lo=0.0), 0.0, doc="mass (0: not known)")
    floor_friction: float = fld(Float(lo=0.0, hi=5.0), 0.5,
                                doc="Coulomb coefficient between this kind and the floor")

    @property
    def load_n(self) -> float:
        """The force that slides one on the floor (N; 0 when its mass is not known)."""
        return self.mass_kg * self.floor_friction * GRAVITY_M_S2

    def _check(self) -> None:
        if len(self.faces) != 4:
            raise FieldError("faces", f"needs 4 colours [+x, +y, -x, -y], got {len(self.faces)}")
        if self.length_m < self.width_m:
            raise FieldError("length_m", f"the length ({self.length_m} m) is the longer side; "
                                         f"width_m is {self.width_m} m")
        if self.label_diameter_m > self.width_m:
            raise FieldError("label_diameter_m", f"{self.label_diameter_m} m does not fit on a "
                                                 f"face {self.width_m} m wide")
        named = [c for c in self.faces if c not in NO_LABEL]
        if len(set(named)) != len(named):
            raise FieldError("faces", f"a colour marks two faces of one box: {self.faces}")

    @property
    def label_colours(self) -> tuple[str, ...]:
        return tuple(c for c in self.faces if c not in NO_LABEL)

    @functools.cached_property
    def shape(self) -> BoxShape:
        """What the laser fit looks for."""
        return BoxShape(self.length_m, self.width_m, tuple(self.faces))


@dataclass(frozen=True, eq=False, kw_only=True)
class RobotDescription(Record):
    """The whole file (see the module docstring)."""

    id: str = fld(Str(name=True, allow_empty=False), doc="robot id, the key chunk")
    start_pose: tuple = fld(Vector(3), doc="start pose in map (m, m, rad)")
    start_sigma: tuple = fld(Vector(3), (1e-3, 1e-3, 1e-3), doc="1-sigma of the start pose")
    radius_m: float = fld(POSITIVE, 0.2, doc="footprint radius")
    push_force_n: float = fld(Float(lo=0.0), 0.0,
                              doc="the most force its wheels push with before they slip "
                                  "(traction x weight; 0: not known)")
    max_wheel_speed_m_s: float = fld(Float(lo=0.0, hi=20.0, lo_open=True), 0.5,
                                     doc="wheel speed limit")
    camera_calibration: str = fld(Str(max_len=4096), "",
                                  doc="label colour calibration file (`boxpush calibrate`), "
                                      "relative to this file; '' for the packaged default")
    seed: int = fld(Int(lo=0), 0, doc="seed of the robot's own random choices (its search)")
    estimate_unknown_sizes: bool = fld(Bool(), False,
                                       doc="measure a box of no catalogue kind, its size "
                                           "estimated from two faces (docs/robot.md)")
    wheels: Wheels = fld(Nested(Wheels), Wheels(), doc="wheels")
    laser: Laser = fld(Nested(Laser), Laser(), doc="laser noise belief")
    boxes: tuple = fld(List(Nested(BoxType), max_len=64), (BoxType(name="standard"),),
                       doc="the box catalogue")
    floor_plan: tuple = fld(List(Nested(Outline), max_len=1000), (),
                            doc="walls and fixed obstacles to localise against; none: dead "
                                "reckoning only")

    def _check(self) -> None:
        if not self.boxes:
            raise FieldError("boxes", "the catalogue needs at least one [[boxes]] entry")
        names = [b.name for b in self.boxes]
        for i, n in enumerate(names):
            if n in names[:i]:
                raise FieldError(f"boxes[{i}].name", f"duplicate name {n!r}")
        if any(s < 0 or not math.isfinite(s) for s in self.start_sigma):
            raise FieldError("start_sigma", f"must be >= 0, got {self.start_sigma}")

    @property
    def label_colours(self) -> tuple[str, ...]:
        """Every label colour of the catalogue, in first-seen order."""
        return tuple(dict.fromkeys(c for b in self.boxes for c in b.label_colours))


def parse(doc: dict, source: str = "") -> RobotDescription:
    try:
        return record_from_doc(RobotDescription, doc)
    except FieldError as e:
        raise ConfigError(e.path, e.problem, source) from None


def load(path: str | Path) -> RobotDescription:
    """Read and validate a robot configuration file. Raises :class:`ConfigError`."""
    try:
        doc = read_toml(path)
    except FieldError as e:
        raise ConfigError(e.path, e.problem, str(path)) from None
    return parse(doc, str(path))


def dumps(desc: RobotDescription, header: str = "") -> str:
    """The file's text; ``header`` becomes its leading comment lines."""
    return toml_text(desc, header)


def calibration_path(desc: RobotDescription, source: str | Path) -> Path | None:
    """The calibration file ``desc`` names, resolved against the config file's folder."""
    if not desc.camera_calibration:
        return None
    p = Path(desc.camera_calibration)
    return p if p.is_absolute() else Path(source).resolve().parent / p


@dataclass(frozen=True)
class MeasureParams:
    """The checks a fit must pass, and how many scans a measurement combines."""

    measure_scans: int = 3
    min_points: int = 8
    max_residual_m: float = 0.03
    max_see_through: int = 2  # beams that pass through a fitted box before the fit is refused
    blob_range_ratio: float = 2.0  # laser range vs the range the label's size implies
    max_range_m: float = 6.5  # farther labels are not centred on; farther fits refused
    laser_bias_sigma_m: float = 0.0  # uncertainty of a constant range offset of this scanner
    ambiguity_m: float = 0.05  # two kinds whose fits' centres differ more are told apart
    estimate_sizes: bool = False  # measure a box of no catalogue kind with its size estimated
    max_side_m: float = 2.0  # an estimated side longer than this is no box
    min_side_m: float = 0.2  # nor one shorter than this

    def __post_init__(self) -> None:
        if self.measure_scans < 1 or self.min_points < 3:
            raise ValueError("measure_scans must be >= 1 and min_points >= 3")


@dataclass(frozen=True)
class RobotConfig:
    """What the robot's core runs with: its description (the file) turned into the parameters of
    its parts, and the tuning of its pipeline (not in the file: the same for every robot)."""

    robot_id: str
    start_pose: tuple[float, float, float]
    odometry: OdometryParams
    calibration: CalibrationPrior = field(default_factory=CalibrationPrior)
    start_sigma: tuple[float, float, float] = (1e-3, 1e-3, 1e-3)  # the start pose is given
    max_wheel_speed_m_s: float = 0.5
    wheel_radius_m: float | None = None  # None: the radius the encoder messages state
    boxes: tuple[BoxType, ...] = (BoxType(name="standard"),)
    laser_sigma_m: float = 0.01
    sensor_timeout_s: float = 1.0
    restart_jump_s: float = 1.0
    pose_period_s: float = 0.1
    cmd_period_s: float = 0.04
    status_period_s: float = 1.0
    task_period_s: float = 0.5
    measure: MeasureParams = field(default_factory=MeasureParams)  # the measurer's checks
    behaviour: BehaviourParams = field(default_factory=BehaviourParams)
    floor_plan: tuple[Outline, ...] = ()  # none: dead reckoning
    push_force_n: float = 0.0  # its traction (N; 0: not known)
    seed: int = 0

    def __post_init__(self) -> None:
        if len(self.start_pose) != 3 or not all(math.isfinite(v) for v in self.start_pose):
            raise ValueError(f"start_pose must be three finite numbers, got {self.start_pose!r}")
        for name in ("max_wheel_speed_m_s", "laser_sigma_m", "sensor_timeout_s",
                     "pose_period_s", "cmd_period_s", "status_period_s", "task_period_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if not self.boxes:
            raise ValueError("boxes: the catalogue needs at least one box type")



def core_config(desc: RobotDescription, seed: int | None = None) -> RobotConfig:
    """The core's parameters from a robot's description (``seed`` overrides its seed)."""
    w = desc.wheels
    return RobotConfig(
        robot_id=desc.id, start_pose=tuple(desc.start_pose),
        odometry=OdometryParams(wheel_separation_m=w.separation_m, k_left_m=w.slip_var_m2_per_m,
                                k_right_m=w.slip_var_m2_per_m),
        calibration=CalibrationPrior(w.radius_sigma, w.separation_sigma),
        start_sigma=tuple(desc.start_sigma), max_wheel_speed_m_s=desc.max_wheel_speed_m_s,
        wheel_radius_m=w.radius_m, boxes=tuple(desc.boxes),
        laser_sigma_m=desc.laser.sigma_m,
        measure=MeasureParams(laser_bias_sigma_m=desc.laser.bias_sigma_m,
                              estimate_sizes=desc.estimate_unknown_sizes),
        behaviour=BehaviourParams(robot_radius_m=desc.radius_m),
        floor_plan=tuple(desc.floor_plan), push_force_n=desc.push_force_n,
        seed=desc.seed if seed is None else seed)
