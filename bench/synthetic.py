"""Synthetic multi-robot box observations with realistic correlated errors, and their scoring.

Used by the fusion benchmark and the tests; nothing here imports zenoh. Every random draw comes
from the ``numpy.random.Generator`` passed in.

World: ``n_boxes`` boxes (1.0 m x 0.5 m, faces red/green/blue/yellow on +x/+y/-x/-y) placed at
least ``min_separation_m`` apart in a square arena ``[0, arena_m]^2``. Each robot repeatedly
picks a box, drives in a straight line to a viewpoint 1.5-3.5 m from it facing it (turning on
the spot first), then stops for ``dwell_s`` and scans at ``scan_hz``: every box within
``range_max_m`` and the laser's 180 deg field gives an observation.

Errors, as a robot's localisation would make them and report them honestly:

* robot pose error, dead reckoning (the default): initial ``N(0, diag(s_xy^2, s_xy^2, s_th^2))``,
  then a random walk in map (x, y, theta) whose variance grows with the distance driven and the
  angle turned; the robot's reported covariance is exactly that variance. One error is shared by
  every box of a scan and by every scan until the robot moves again (correlated over time), and
  the observations do not say how it splits (``shared_covariance`` not given);
* robot pose error, ``localised`` (matching the floor plan at every scan): a constant offset per
  robot, ``N(0, diag(shared_sigma_xy^2, shared_sigma_xy^2, shared_sigma_theta^2))`` (what
  persists: a range offset, calibration and floor plan errors), plus a part drawn afresh at
  every scan with the ``fresh_sigma_*``; the robot reports their sum as its covariance and the
  offset's share of each box covariance as ``shared_covariance``
  (robots.localisation.shared_box_covariance);
* laser fit error: independent per observation, ``N(0, R)`` in the robot frame, its standard
  deviation growing linearly with range;
* face colour: missing with probability ``p_no_face`` (the heading is then reported on a random
  branch, ambiguous by pi), and wrong (the opposite face, heading turned by pi) with probability
  ``p_wrong_face``.

Box ``push_box`` (if >= 0) is moved by ``push_offset`` at sim time ``push_at_s`` (a push nobody
saw); scoring (:func:`score`, on fleet.evaluate.match_boxes) then uses its new pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coordinator.tracks import Track
from fleet.evaluate import match_boxes
from protocol import frames as F
from protocol import messages as msgs
from protocol.messages import DEFAULT_FACE_COLOURS as FACES
from robots.localisation import shared_box_covariance

BOX_L_M, BOX_W_M = 1.0, 0.5


@dataclass(frozen=True)
class SyntheticConfig:
    n_robots: int = 4
    n_boxes: int = 6
    arena_m: float = 12.0
    min_separation_m: float = 2.0
    duration_s: float = 120.0
    scan_hz: float = 2.0
    speed_m_s: float = 0.4
    turn_rad_s: float = 1.0
    dwell_s: float = 2.0
    range_max_m: float = 4.0
    init_sigma_xy_m: float = 0.02
    init_sigma_theta_rad: float = 0.005
    drift_xy_m_per_sqrt_m: float = 0.015     # position random walk, per sqrt(metre driven)
    drift_theta_rad_per_sqrt_m: float = 0.006  # heading random walk, per sqrt(metre driven)
    drift_theta_rad_per_sqrt_rad: float = 0.004  # heading random walk, per sqrt(radian turned)
    fit_sigma_xy_m_per_m: float = 0.004      # laser fit position sigma per metre of range
    fit_sigma_theta_rad: float = 0.005
    p_no_face: float = 0.3
    p_wrong_face: float = 0.0
    push_box: int = -1
    push_at_s: float = 0.0
    push_offset: tuple[float, float, float] = (0.8, 0.0, 0.0)
    localised: bool = False  # the pose from the floor plan (offset + fresh), not dead reckoning
    shared_sigma_xy_m: float = 0.01       # localised: the offset that persists, one per robot
    shared_sigma_theta_rad: float = 0.003
    fresh_sigma_xy_m: float = 0.03        # localised: the error fresh at every scan
    fresh_sigma_theta_rad: float = 0.01

    @property
    def shared_cov(self) -> np.ndarray:
        s, t = self.shared_sigma_xy_m, self.shared_sigma_theta_rad
        return np.diag([s * s, s * s, t * t])

    @property
    def fresh_cov(self) -> np.ndarray:
        s, t = self.fresh_sigma_xy_m, self.fresh_sigma_theta_rad
        return np.diag([s * s, s * s, t * t])


@dataclass
class _Robot:
    robot_id: str
    pose: np.ndarray      # true pose
    err: np.ndarray       # pose error: estimate - truth (localised: the offset that persists)
    P: np.ndarray         # reported covariance of the estimate
    goal: np.ndarray | None = None
    dwell_left_s: float = 0.0
    seq: int = 0


@dataclass(frozen=True, eq=False)
class Scenario:
    """The messages of a run in time order, the true box poses at the end (n, 3), and how many
    observations each box got (n,)."""

    batches: tuple[msgs.BoxObservations, ...]
    truth: np.ndarray
    views: np.ndarray


def place_boxes(cfg: SyntheticConfig, rng: np.random.Generator) -> np.ndarray:
    boxes: list[np.ndarray] = []
    margin = 1.0
    for _ in range(10_000):
        if len(boxes) == cfg.n_boxes:
            break
        p = np.array([*rng.uniform(margin, cfg.arena_m - margin, 2), rng.uniform(-math.pi, math.pi)])
        if all(np.hypot(*(p[:2] - b[:2])) >= cfg.min_separation_m for b in boxes):
            boxes.append(p)
    if len(boxes) < cfg.n_boxes:
        raise ValueError(f"n_boxes: cannot place {cfg.n_boxes} boxes {cfg.min_separation_m} m "
                         f"apart in a {cfg.arena_m} m arena")
    return np.array(boxes)


def _drift_cov(cfg: SyntheticConfig, dist_m: float, turn_rad: float) -> np.ndarray:
    q_xy = cfg.drift_xy_m_per_sqrt_m**2 * dist_m
    q_th = cfg.drift_theta_rad_per_sqrt_m**2 * dist_m + cfg.drift_theta_rad_per_sqrt_rad**2 * turn_rad
    return np.diag([q_xy, q_xy, q_th])


def _move(r: _Robot, cfg: SyntheticConfig, boxes: np.ndarray, dt: float,
          rng: np.random.Generator) -> None:
    """Advance robot ``r`` by ``dt``: turn toward its goal, drive, or dwell; grow its error."""
    if r.goal is None:
        b = boxes[rng.integers(len(boxes))]
        ang = rng.uniform(-math.pi, math.pi)
        d = rng.uniform(1.5, 3.5)
        gx, gy = b[0] + d * math.cos(ang), b[1] + d * math.sin(ang)
        r.goal = np.array([gx, gy, math.atan2(b[1] - gy, b[0] - gx)])
    if r.dwell_left_s > 0.0:
        r.dwell_left_s -= dt
        if r.dwell_left_s <= 0.0:
            r.goal = None
        return
    delta = r.goal[:2] - r.pose[:2]
    dist = float(np.hypot(*delta))
    want = math.atan2(delta[1], delta[0]) if dist > 1e-6 else r.goal[2]
    turn = F.angle_diff(want, r.pose[2])
    if abs(turn) > 1e-6:
        step = math.copysign(min(abs(turn), cfg.turn_rad_s * dt), turn)
        r.pose[2] = F.wrap_angle(r.pose[2] + step)
        ds, dturn = 0.0, abs(step)
    elif dist > 1e-6:
        r.pose[2] = want
        step = min(dist, cfg.speed_m_s * dt)
        r.pose[:2] += delta / dist * step
        ds, dturn = step, 0.0
    else:
        r.dwell_left_s = cfg.dwell_s
        return
    if cfg.localised:
        return
    Q = _drift_cov(cfg, ds, dturn)
    r.err = r.err + rng.multivariate_normal(np.zeros(3), Q)
    r.P = r.P + Q


def _face_seen(box: np.ndarray, robot_xy: np.ndarray) -> int:
    """Index into FACES of the face turned toward the robot."""
    local = F.transform_points(F.inverse(box), robot_xy[None, :])[0]
    # The face whose outward normal is closest to the robot direction, scaled by the box shape.
    u = np.array([local[0] / (BOX_L_M / 2), local[1] / (BOX_W_M / 2)])
    phi = math.atan2(u[1], u[0])
    return int(round(phi / (math.pi / 2))) % 4


def observation(robot_est, P_robot, rel, R, face: str = "",
                P_shared=None) -> msgs.BoxObservation:
    """A BoxObservation as a robot builds it: the measured relative pose ``rel`` (covariance
    ``R``, robot frame) composed with the robot's estimated pose ``robot_est`` (covariance
    ``P_robot``, map); ``P_shared``, if given, is the part of ``P_robot`` that persists, and the
    observation then carries its share of the box covariance."""
    box_map, P_map = F.compose_with_cov(robot_est, P_robot, rel, R)
    shared = (np.zeros((0, 0)) if P_shared is None
              else F.symmetrize(shared_box_covariance(robot_est, P_shared, np.zeros(3), rel)))
    return msgs.BoxObservation(
        pose=msgs.PoseCov.from_arrays(box_map, P_map), shared_covariance=shared,
        relative=msgs.PoseCov.from_arrays(rel, R),
        robot_pose=msgs.PoseCov.from_arrays(robot_est, P_robot), face=face, n_faces=1,
        n_points=30, method="synthetic",
    )


def batch(robot_id: str, stamp: float, observations, seq: int = 0) -> msgs.BoxObservations:
    return msgs.BoxObservations(stamp=stamp, seq=seq, source=robot_id, robot_id=robot_id,
                                observations=tuple(observations))


def without_shared(batches) -> tuple[msgs.BoxObservations, ...]:
    """The same messages without ``shared_covariance``: what a robot that does not split its
    error sends."""
    empty = np.zeros((0, 0))
    return tuple(b.replace(observations=tuple(o.replace(shared_covariance=empty)
                                              for o in b.observations)) for b in batches)


def _observe(r: _Robot, cfg: SyntheticConfig, boxes: np.ndarray, stamp: float,
             rng: np.random.Generator, views: np.ndarray) -> msgs.BoxObservations | None:
    err, P_shared = r.err, None
    if cfg.localised:
        err = r.err + rng.multivariate_normal(np.zeros(3), cfg.fresh_cov)
        P_shared = cfg.shared_cov
    est = r.pose + err
    est[2] = F.wrap_angle(est[2])
    obs = []
    for i, b in enumerate(boxes):
        rel = F.relative(r.pose, b)
        rng_m = float(np.hypot(rel[0], rel[1]))
        if rng_m > cfg.range_max_m or rel[0] <= 0.0:
            continue
        s_xy = cfg.fit_sigma_xy_m_per_m * rng_m
        R = np.diag([s_xy**2, s_xy**2, cfg.fit_sigma_theta_rad**2])
        z = rel + rng.multivariate_normal(np.zeros(3), R)
        face = FACES[_face_seen(b, r.pose[:2])]
        u = rng.uniform()
        if u < cfg.p_no_face:
            face = ""
            if rng.uniform() < 0.5:
                z[2] += math.pi
        elif u < cfg.p_no_face + cfg.p_wrong_face:
            face = FACES[(FACES.index(face) + 2) % 4]
            z[2] += math.pi
        z[2] = F.wrap_angle(z[2])
        obs.append(observation(est, r.P, z, R, face, P_shared))
        views[i] += 1
    if not obs:
        return None
    r.seq += 1
    return batch(r.robot_id, stamp, obs, r.seq - 1)


def generate(cfg: SyntheticConfig, rng: np.random.Generator) -> Scenario:
    """Simulate a run; returns every robot's BoxObservations in time order and the true boxes."""
    boxes = place_boxes(cfg, rng)
    robots = []
    P0 = np.diag([cfg.init_sigma_xy_m**2, cfg.init_sigma_xy_m**2, cfg.init_sigma_theta_rad**2])
    if cfg.localised:  # the offset, and the covariance the robot reports at every scan
        P0, P_robot = cfg.shared_cov, cfg.shared_cov + cfg.fresh_cov
    for k in range(cfg.n_robots):
        pose = np.array([*rng.uniform(0.5, cfg.arena_m - 0.5, 2), rng.uniform(-math.pi, math.pi)])
        err = rng.multivariate_normal(np.zeros(3), P0)
        robots.append(_Robot(f"r{k + 1}", pose, err, P_robot if cfg.localised else P0))
    dt = 1.0 / cfg.scan_hz
    batches = []
    views = np.zeros(len(boxes), dtype=int)
    pushed = False
    for step in range(1, int(round(cfg.duration_s * cfg.scan_hz)) + 1):
        stamp = step * dt
        if cfg.push_box >= 0 and not pushed and stamp >= cfg.push_at_s:
            boxes[cfg.push_box] = F.compose(boxes[cfg.push_box], cfg.push_offset)
            pushed = True
        for r in robots:
            _move(r, cfg, boxes, dt, rng)
            if r.dwell_left_s > 0.0:
                b = _observe(r, cfg, boxes, stamp, rng, views)
                if b is not None:
                    batches.append(b)
    return Scenario(tuple(batches), boxes.copy(), views)


@dataclass(frozen=True, eq=False)
class Score:
    """Per matched box: position error (m), NEES (3 dof), heading error (rad). ``missed``: true
    boxes without a confirmed track within ``max_dist``; ``extra``: confirmed tracks left over."""

    pos_err_m: np.ndarray
    nees: np.ndarray
    heading_err_rad: np.ndarray
    matched: tuple[tuple[int, str], ...]
    missed: int
    extra: int


def score(tracks: list[Track], truth: np.ndarray, max_dist_m: float = 1.0) -> Score:
    """Match confirmed tracks to true boxes and score them (fleet.evaluate.match_boxes: a track
    whose heading is not known is scored on its nearer branch)."""
    conf = [t for t in tracks if t.state != "tentative"]
    found = match_boxes([t.mean for t in conf], [t.covariance for t in conf],
                        [t.heading_known for t in conf], truth, max_dist_m)
    return Score(np.array([k.error_m for k in found]), np.array([k.nees for k in found]),
                 np.array([abs(float(k.error[2])) for k in found]),
                 tuple((k.truth, conf[k.est].track_id) for k in found),
                 len(truth) - len(found), len(conf) - len(found))
