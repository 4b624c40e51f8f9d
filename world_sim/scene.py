"""The world state the sensors see: walls, boxes and robots at one instant (no physics).

Conventions: ``map`` frame, metres and radians, REP-103 (x forward, y left, theta CCW). A pose is
``(x, y, theta)``. Walls and static obstacles are vertical segments standing on the floor; a box
is a ``length_m`` x ``width_m`` x ``height_m`` cuboid whose frame has x along its length, with one
circular colour label at the centre of each vertical face, faces ordered ``+x, +y, -x, -y``
(default red, green, blue, yellow); a robot is a vertical cylinder.

A :class:`Scene` is a frozen value; its geometry arrays (:attr:`Scene.geometry`) are built once,
on first use, and shared by every sensor that renders the same instant.

Example (one box 3 m ahead of the origin, inside a 10 x 8 m arena)::

    from world_sim.scene import Box, Scene, arena_walls
    scene = Scene(walls=arena_walls(10.0, 8.0, origin=(-5.0, -4.0)),
                  boxes=(Box(pose=(3.0, 0.0, 0.0)),))
    scene.geometry.seg_start.shape    # (4 + 4, 2): arena walls then the box faces
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from protocol.messages import DEFAULT_FACE_COLOURS  # +x, +y, -x, -y faces

# Label colours (BGR, 8 bit): saturated, well separated hues (OpenCV hue 0, 60, 120, 30 ...).
# "none" (or "") is a face without a label. Everything else in the world is low-saturation grey.
LABEL_COLOURS_BGR: dict[str, tuple[int, int, int]] = {
    "red": (30, 30, 220),
    "green": (40, 190, 40),
    "blue": (220, 40, 40),
    "yellow": (30, 215, 215),
    "cyan": (215, 215, 30),
    "magenta": (215, 30, 215),
}
NO_LABEL = ("", "none")
WALL_GREY = 175
OBSTACLE_GREY = 140
BOX_GREY = 150
ROBOT_GREY = 75


def _pose(p, what: str) -> tuple[float, float, float]:
    try:
        x, y, t = (float(v) for v in p)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: a pose needs three numbers (x, y, theta), got {p!r}") from None
    if not all(math.isfinite(v) for v in (x, y, t)):
        raise ValueError(f"{what}: pose must be finite, got {p!r}")
    return (x, y, t)


def _point(p, what: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in p)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: a point needs two numbers (x, y), got {p!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"{what}: point must be finite, got {p!r}")
    return (x, y)


def _positive(v: float, what: str) -> None:
    if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
        raise ValueError(f"{what}: must be a positive number, got {v!r}")


@dataclass(frozen=True)
class Wall:
    """A vertical segment from ``start`` to ``end`` (map, m); ``grey`` is its 0-255 shade."""

    start: tuple[float, float]
    end: tuple[float, float]
    height_m: float = 0.8
    grey: int = WALL_GREY

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _point(self.start, "wall start"))
        object.__setattr__(self, "end", _point(self.end, "wall end"))
        _positive(self.height_m, "wall height_m")
        if self.start == self.end:
            raise ValueError(f"wall: start and end are the same point {self.start}")


@dataclass(frozen=True)
class Box:
    """A box: centre pose in map, size, label colours of faces +x, +y, -x, -y, label size."""

    pose: tuple[float, float, float]
    box_id: str = "box"
    length_m: float = 1.0
    width_m: float = 0.5
    height_m: float = 0.5
    faces: tuple[str, str, str, str] = DEFAULT_FACE_COLOURS
    label_diameter_m: float = 0.2
    label_height_m: float | None = None  # centre height of the labels; None: half the height
    grey: int = BOX_GREY

    def __post_init__(self) -> None:
        object.__setattr__(self, "pose", _pose(self.pose, f"box {self.box_id} pose"))
        object.__setattr__(self, "faces", tuple(self.faces))
        for name in ("length_m", "width_m", "height_m", "label_diameter_m"):
            _positive(getattr(self, name), f"box {self.box_id} {name}")
        if len(self.faces) != 4:
            raise ValueError(f"box {self.box_id} faces: needs 4 colours (+x, +y, -x, -y)")
        for c in self.faces:
            if c not in LABEL_COLOURS_BGR and c not in NO_LABEL:
                raise ValueError(f"box {self.box_id} faces: unknown label colour {c!r}; one of "
                                 f"{sorted(LABEL_COLOURS_BGR)} or 'none'")

    @property
    def label_centre_m(self) -> float:
        return self.height_m / 2 if self.label_height_m is None else self.label_height_m

    def corners(self) -> np.ndarray:
        """The 4 footprint corners in map, shape (4, 2), CCW from (+L/2, -W/2)."""
        return box_corners(self.pose, self.length_m, self.width_m)


def box_corners(pose, length_m: float, width_m: float) -> np.ndarray:
    """The 4 footprint corners in map of a ``length_m`` x ``width_m`` box at ``pose``, shape
    (4, 2), CCW from (+L/2, -W/2): face k (+x, +y, -x, -y) runs from corner k to corner k + 1."""
    x, y, t = pose
    hl, hw = length_m / 2, width_m / 2
    local = np.array([[hl, -hw], [hl, hw], [-hl, hw], [-hl, -hw]])
    c, s = math.cos(t), math.sin(t)
    R = np.array([[c, -s], [s, c]])
    return local @ R.T + np.array([x, y])


@dataclass(frozen=True)
class Robot:
    """A robot seen from outside: a vertical cylinder at ``pose`` (map)."""

    pose: tuple[float, float, float]
    robot_id: str = "robot"
    radius_m: float = 0.2
    height_m: float = 0.3
    grey: int = ROBOT_GREY

    def __post_init__(self) -> None:
        object.__setattr__(self, "pose", _pose(self.pose, f"robot {self.robot_id} pose"))
        _positive(self.radius_m, f"robot {self.robot_id} radius_m")
        _positive(self.height_m, f"robot {self.robot_id} height_m")


def arena_walls(width_m: float, depth_m: float, origin=(0.0, 0.0), height_m: float = 0.8,
                grey: int = WALL_GREY) -> tuple[Wall, ...]:
    """Four walls around the rectangle ``[x0, x0 + width] x [y0, y0 + depth]``."""
    x0, y0 = _point(origin, "arena origin")
    return polygon_walls([(x0, y0), (x0 + width_m, y0), (x0 + width_m, y0 + depth_m),
                          (x0, y0 + depth_m)], height_m=height_m, grey=grey)


def polygon_walls(points, height_m: float = 0.8, grey: int = OBSTACLE_GREY) -> tuple[Wall, ...]:
    """The closed outline of a polygon (points in order, map m) as walls."""
    pts = [_point(p, "polygon point") for p in points]
    if len(pts) < 2:
        raise ValueError("a polygon needs at least 2 points")
    n = len(pts) if len(pts) > 2 else 1
    return tuple(Wall(pts[i], pts[(i + 1) % len(pts)], height_m, grey) for i in range(n))


@dataclass(frozen=True)
class Geometry:
    """Flat arrays of a scene for vectorised ray casting.

    Segments (S of them: walls, then 4 faces per box in face order +x, +y, -x, -y): ``seg_start``
    and ``seg_vec`` (S, 2), ``seg_len``, ``seg_height``, ``seg_grey`` (S,), ``seg_label`` (S,)
    index into :data:`label names <Geometry.label_names>` (-1: no label), ``seg_label_r`` and
    ``seg_label_z`` (S,) label radius and centre height. Circles (C robots): ``circ_centre``
    (C, 2), ``circ_r``, ``circ_height``, ``circ_grey`` (C,).
    """

    seg_start: np.ndarray
    seg_vec: np.ndarray
    seg_len: np.ndarray
    seg_height: np.ndarray
    seg_grey: np.ndarray
    seg_label: np.ndarray
    seg_label_r: np.ndarray
    seg_label_z: np.ndarray
    label_names: tuple[str, ...]
    circ_centre: np.ndarray
    circ_r: np.ndarray
    circ_height: np.ndarray
    circ_grey: np.ndarray

    @property
    def n_segments(self) -> int:
        return len(self.seg_len)


@dataclass(frozen=True)
class Scene:
    """Everything a sensor can see at one instant."""

    walls: tuple[Wall, ...] = ()
    boxes: tuple[Box, ...] = ()
    robots: tuple[Robot, ...] = ()
    stamp: float = field(default=0.0, compare=False)

    def __post_init__(self) -> None:
        for name, cls in (("walls", Wall), ("boxes", Box), ("robots", Robot)):
            items = tuple(getattr(self, name))
            for i, it in enumerate(items):
                if not isinstance(it, cls):
                    raise ValueError(f"scene {name}[{i}]: expected {cls.__name__}, "
                                     f"got {type(it).__name__}")
            object.__setattr__(self, name, items)

    @cached_property
    def geometry(self) -> Geometry:
        return _build_geometry(self)


def _build_geometry(scene: Scene) -> Geometry:
    starts, ends, heights, greys, labels, label_r, label_z = [], [], [], [], [], [], []
    names: list[str] = []
    for w in scene.walls:
        starts.append(w.start)
        ends.append(w.end)
        heights.append(w.height_m)
        greys.append(w.grey)
        labels.append(-1)
        label_r.append(0.0)
        label_z.append(0.0)
    for b in scene.boxes:
        c = b.corners()
        for f in range(4):  # face f runs from corner f to corner f+1: +x, +y, -x, -y
            starts.append(c[f])
            ends.append(c[(f + 1) % 4])
            heights.append(b.height_m)
            greys.append(b.grey)
            colour = b.faces[f]
            if colour in NO_LABEL:
                labels.append(-1)
            else:
                if colour not in names:
                    names.append(colour)
                labels.append(names.index(colour))
            label_r.append(b.label_diameter_m / 2)
            label_z.append(b.label_centre_m)
    s = np.array(starts, dtype=float).reshape(-1, 2)
    v = np.array(ends, dtype=float).reshape(-1, 2) - s
    rob = scene.robots
    return Geometry(
        seg_start=s, seg_vec=v, seg_len=np.hypot(v[:, 0], v[:, 1]),
        seg_height=np.array(heights, dtype=float), seg_grey=np.array(greys, dtype=float),
        seg_label=np.array(labels, dtype=np.int64), seg_label_r=np.array(label_r),
        seg_label_z=np.array(label_z), label_names=tuple(names),
        circ_centre=np.array([r.pose[:2] for r in rob], dtype=float).reshape(-1, 2),
        circ_r=np.array([r.radius_m for r in rob], dtype=float),
        circ_height=np.array([r.height_m for r in rob], dtype=float),
        circ_grey=np.array([r.grey for r in rob], dtype=float),
    )
