"""The robot's behaviour: search -> centre -> measure -> report -> move on, as a pure state machine.

Conventions: poses ``[x, y, theta]`` of the robot base in map (m, rad); bearings in the robot base
frame (0 straight ahead, positive to the left, rad); times are simulation seconds; the command is
``(v, omega)``: forward speed (m/s) and turn rate (rad/s, counter-clockwise positive).

States:

* SEARCH: turn on the spot clockwise (as in the 2008 method) until a label blob is seen that was
  not measured recently from about here. After a full turn with nothing new: MOVE_ON (drive).
* CENTRE: turn towards the blob until it sits on the image's centre line (``centre_tol_rad``);
  the blob's bearing is kept in map terms, so the 10 Hz camera and the 50 Hz control loop agree.
  Lost for ``blob_lost_s``: back to SEARCH.
* MEASURE: stop, let the robot settle, then the caller fits ``measure_scans`` scans and reports
  back with :meth:`Behaviour.measured`.
* REPORT: the caller publishes the observation (one tick).
* MOVE_ON: turn past the face just measured and search again; when a full search turn found
  nothing new, turn towards the most open direction of the scan and drive up to
  ``drive_distance_m``, then search again. So, over time, the robot measures every box it can
  reach, from more than one face.
* STOPPED: a sensor is missing; the robot holds still until it is back.

Safety: the robot never drives forward while the laser shows an obstacle closer than
``stop_distance_m`` inside its footprint corridor (:func:`forward_clearance`); it only turns on the
spot, which a round robot can always do.

The caller passes in everything (pose, blobs, scan points, time, rng): nothing here reads a clock,
a global or the network.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from protocol.frames import wrap_angle


class State(str, enum.Enum):
    SEARCH = "search"
    CENTRE = "centre"
    MEASURE = "measure"
    REPORT = "report"
    MOVE_ON = "move_on"
    STOPPED = "stopped"


class BlobLike(Protocol):
    colour: str
    bearing_rad: float
    confidence: float


@dataclass(frozen=True)
class BehaviourParams:
    """Tuning of the behaviour (SI units)."""

    search_turn_rad_s: float = 0.6
    centre_tol_rad: float = math.radians(1.0)
    centre_gain_per_s: float = 2.5
    max_turn_rad_s: float = 1.0
    min_turn_rad_s: float = 0.05
    blob_lost_s: float = 1.0
    settle_s: float = 0.3
    measure_timeout_s: float = 3.0
    move_on_turn_rad: float = math.radians(30.0)
    revisit_cooldown_s: float = 90.0
    revisit_bearing_rad: float = math.radians(10.0)
    revisit_radius_m: float = 1.0
    drive_speed_m_s: float = 0.3
    drive_distance_m: float = 1.5
    robot_radius_m: float = 0.2
    stop_distance_m: float = 0.35
    min_confidence: float = 0.5

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"behaviour parameter {name} must be finite and >= 0, got {v!r}")


@dataclass(frozen=True)
class Visit:
    """A face measured (or tried) recently: its colour, where the box is, and when."""

    colour: str
    xy: tuple[float, float]
    stamp: float


@dataclass(frozen=True)
class Command:
    v_m_s: float
    omega_rad_s: float


STOP = Command(0.0, 0.0)


def forward_clearance(points_base: np.ndarray, half_width_m: float) -> float:
    """Free distance ahead (m): the nearest scan point in the corridor ``|y| <= half_width_m``
    with ``x > 0``, minus nothing (points are in the base frame). ``inf`` if the corridor is clear."""
    if len(points_base) == 0:
        return math.inf
    p = np.asarray(points_base)
    ahead = p[(p[:, 0] > 0.0) & (np.abs(p[:, 1]) <= half_width_m)]
    return float(ahead[:, 0].min()) if len(ahead) else math.inf


def most_open_bearing(points_base: np.ndarray, rng: np.random.Generator,
                      min_free_m: float = 1.0) -> float | None:
    """A bearing (base frame) towards open space: drawn among the directions whose free range is
    within 80% of the most open one, so repeated calls explore rather than oscillate."""
    if len(points_base) == 0:
        return None
    p = np.asarray(points_base)
    r = np.hypot(p[:, 0], p[:, 1])
    b = np.arctan2(p[:, 1], p[:, 0])
    best = float(r.max())
    if best < min_free_m:
        return None
    candidates = b[r >= 0.8 * best]
    return float(rng.choice(candidates))


@dataclass
class Behaviour:
    """The state machine. Call :meth:`step` on every control tick."""

    params: BehaviourParams = field(default_factory=BehaviourParams)
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    state: State = State.SEARCH
    since: float = 0.0
    visits: list[Visit] = field(default_factory=list)
    _target_colour: str = ""
    _target_heading: float = 0.0  # map-frame heading of the blob
    _target_seen: float = 0.0
    _turned: float = 0.0  # rad turned while searching since the last target or drive
    _last_theta: float | None = None
    _move_goal: float | None = None  # map heading to turn to before driving
    _move_phase: str = ""
    _drive_start: tuple[float, float] | None = None
    _turn_left: float = 0.0

    @property
    def target_colour(self) -> str:
        """The label colour being centred or measured ('' when none)."""
        return self._target_colour

    def _go(self, state: State, now: float) -> None:
        self.state = state
        self.since = now

    # --- inputs from the caller ---------------------------------------------------------

    def sensors_lost(self, now: float) -> None:
        if self.state is not State.STOPPED:
            self._go(State.STOPPED, now)

    def sensors_back(self, now: float) -> None:
        if self.state is State.STOPPED:
            self._turned = 0.0
            self._go(State.SEARCH, now)

    def search_here(self, now: float, near: tuple[float, float] | None = None,
                    radius_m: float = 0.0) -> None:
        """Search afresh from where the robot stands (a look's viewpoint: robots/look.py): a
        full turn before it moves on, whatever it was doing (unless its sensors are lost). The
        faces measured within ``radius_m`` of ``near`` (map) may be measured again from here: a
        box seen only once is not in the map yet (the map forgets it after a minute), and a face
        seen again from another side is its second sighting."""
        if near is not None:
            self.visits = [v for v in self.visits
                           if math.hypot(v.xy[0] - near[0], v.xy[1] - near[1]) > radius_m]
        if self.state is not State.STOPPED:
            self._turned = 0.0
            self._go(State.SEARCH, now)

    def measured(self, now: float, box_xy: tuple[float, float] | None, ok: bool) -> None:
        """The caller's verdict on MEASURE: ``ok`` if a fit was accepted (then REPORT), else the
        face is skipped. ``box_xy`` (map) marks where the face is, to avoid measuring it again."""
        if self.state is not State.MEASURE:
            return
        if box_xy is not None:
            self.visits.append(Visit(self._target_colour, (float(box_xy[0]), float(box_xy[1])), now))
        self._go(State.REPORT if ok else State.MOVE_ON, now)
        if not ok:
            self._start_move_on()

    def _start_move_on(self) -> None:
        self._move_phase = "leave"
        self._turn_left = self.params.move_on_turn_rad

    # --- the control tick -------------------------------------------------------------------

    def wants_measurement(self, now: float) -> bool:
        """True once the robot has stopped and settled in MEASURE: fit the scans from now on."""
        return self.state is State.MEASURE and now - self.since >= self.params.settle_s

    def measure_timed_out(self, now: float) -> bool:
        return (self.state is State.MEASURE
                and now - self.since > self.params.settle_s + self.params.measure_timeout_s)

    def step(self, now: float, pose: Sequence[float], blobs: Sequence[BlobLike],
             blobs_stamp_theta: float | None, points_base: np.ndarray) -> Command:
        """One tick. ``blobs`` are the newest detections (empty if none in view) and
        ``blobs_stamp_theta`` the robot heading when that frame was taken (``None``: no new frame
        this tick). ``points_base``: the newest scan as points in the base frame."""
        theta = float(pose[2])
        dtheta = 0.0 if self._last_theta is None else wrap_angle(theta - self._last_theta)
        self._last_theta = theta
        p = self.params
        self._forget(now)

        if self.state is State.STOPPED:
            return STOP
        if self.state is State.SEARCH:
            self._turned += abs(dtheta)
            if blobs_stamp_theta is not None:
                blob = self._pick(pose, blobs, blobs_stamp_theta)
                if blob is not None:
                    self._target_colour = blob.colour
                    self._target_heading = wrap_angle(blobs_stamp_theta + blob.bearing_rad)
                    self._target_seen = now
                    self._go(State.CENTRE, now)
                    return self._centre(now, theta)
            if self._turned >= 2.0 * math.pi:
                self._go(State.MOVE_ON, now)
                self._move_phase = "aim"
                self._move_goal = None
                return self._move_on(now, pose, points_base)
            return Command(0.0, -p.search_turn_rad_s)
        if self.state is State.CENTRE:
            if blobs_stamp_theta is not None:
                match = self._match(blobs, blobs_stamp_theta)
                if match is not None:
                    self._target_heading = wrap_angle(blobs_stamp_theta + match.bearing_rad)
                    self._target_seen = now
            if now - self._target_seen > p.blob_lost_s:
                self._turned = 0.0
                self._go(State.SEARCH, now)
                return Command(0.0, -p.search_turn_rad_s)
            return self._centre(now, theta)
        if self.state is State.MEASURE:
            return STOP
        if self.state is State.REPORT:
            self._go(State.MOVE_ON, now)
            self._start_move_on()
            return STOP
        return self._move_on(now, pose, points_base, dtheta)

    # --- helpers ------------------------------------------------------------------------

    def _forget(self, now: float) -> None:
        cut = now - self.params.revisit_cooldown_s
        if self.visits and self.visits[0].stamp < cut:
            self.visits = [v for v in self.visits if v.stamp >= cut]

    def _recently_measured(self, pose: Sequence[float], colour: str, heading: float) -> bool:
        x, y = float(pose[0]), float(pose[1])
        for v in self.visits:
            if v.colour != colour:
                continue
            dx, dy = v.xy[0] - x, v.xy[1] - y
            dist = math.hypot(dx, dy)
            tol = max(self.params.revisit_bearing_rad,
                      math.atan2(self.params.revisit_radius_m, max(dist, 1e-6)))
            if abs(wrap_angle(math.atan2(dy, dx) - heading)) <= tol:
                return True
        return False

    def _pick(self, pose, blobs, theta_at_frame) -> BlobLike | None:
        best = None
        for b in blobs:
            if b.confidence < self.params.min_confidence:
                continue
            heading = wrap_angle(theta_at_frame + b.bearing_rad)
            if self._recently_measured(pose, b.colour, heading):
                continue
            if best is None or abs(b.bearing_rad) < abs(best.bearing_rad):
                best = b
        return best

    def _match(self, blobs, theta_at_frame) -> BlobLike | None:
        best, best_err = None, math.radians(15.0)
        for b in blobs:
            if b.colour != self._target_colour or b.confidence < self.params.min_confidence:
                continue
            err = abs(wrap_angle(theta_at_frame + b.bearing_rad - self._target_heading))
            if err < best_err:
                best, best_err = b, err
        return best

    def _centre(self, now: float, theta: float) -> Command:
        p = self.params
        bearing = wrap_angle(self._target_heading - theta)
        if abs(bearing) <= p.centre_tol_rad and now - self._target_seen < 0.25:
            self._go(State.MEASURE, now)
            return STOP
        omega = float(np.clip(p.centre_gain_per_s * bearing, -p.max_turn_rad_s, p.max_turn_rad_s))
        if abs(omega) < p.min_turn_rad_s:
            omega = math.copysign(p.min_turn_rad_s, bearing)
        return Command(0.0, omega)

    def _move_on(self, now: float, pose, points_base, dtheta: float = 0.0) -> Command:
        p = self.params
        theta = float(pose[2])
        if self._move_phase == "leave":
            if self._turn_left <= 0.0:
                self._turned = 0.0
                self._go(State.SEARCH, now)
                return Command(0.0, -p.search_turn_rad_s)
            self._turn_left -= abs(dtheta)
            return Command(0.0, -p.search_turn_rad_s)
        if self._move_phase == "aim":
            if self._move_goal is None:
                b = most_open_bearing(points_base, self.rng)
                if b is None:
                    self._turned = 0.0
                    self._go(State.SEARCH, now)
                    return Command(0.0, -p.search_turn_rad_s)
                self._move_goal = wrap_angle(theta + b)
            err = wrap_angle(self._move_goal - theta)
            if abs(err) < math.radians(3.0):
                self._move_phase = "drive"
                self._drive_start = (float(pose[0]), float(pose[1]))
                return STOP
            omega = float(np.clip(p.centre_gain_per_s * err, -p.max_turn_rad_s, p.max_turn_rad_s))
            if abs(omega) < p.min_turn_rad_s:
                omega = math.copysign(p.min_turn_rad_s, err)
            return Command(0.0, omega)
        # drive
        assert self._drive_start is not None
        gone = math.hypot(pose[0] - self._drive_start[0], pose[1] - self._drive_start[1])
        clear = forward_clearance(points_base, p.robot_radius_m + 0.05)
        room = clear - p.robot_radius_m - p.stop_distance_m
        if gone >= p.drive_distance_m or room <= 0.0:
            self._turned = 0.0
            self._go(State.SEARCH, now)
            return STOP
        v = min(p.drive_speed_m_s, max(0.05, room))
        return Command(v, 0.0)
