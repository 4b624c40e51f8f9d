"""Robot-robot avoidance: Optimal Reciprocal Collision Avoidance (ORCA) for a differential drive.

Conventions: map frame (REP-103), SI units, radians; positions and velocities are ``(x, y)``
tuples of floats (a handful of neighbours per tick: plain floats are faster than small arrays);
times are sim seconds passed in by the caller. Nothing here reads a clock, the network or the
simulator.

The method is van den Berg, Guy, Lin and Manocha, "Reciprocal n-body collision avoidance"
(ISRR 2009 / STAR 2011), as their RVO2 library computes it:

* for each neighbour ``j`` the velocity obstacle of the relative position ``p = p_j - p_i``
  and the combined radius ``R`` within the time horizon ``tau`` (``time_horizon_s``;
  ``committed_horizon_s`` for a committed neighbour) (a cone cut off by the
  circle of centre ``p / tau`` and radius ``R / tau``); ``u`` is the smallest change of the
  relative velocity ``v_i - v_j`` that takes it out, ``n`` the outward normal there;
* robot ``i`` takes the share ``r`` of it: the permitted velocities are the half-plane
  ``(v - (v_i + r u)) . n >= 0``. ``r = 1/2`` for a neighbour that avoids too; ``r = 1``
  (full responsibility) for one that does not give way (:attr:`Agent.committed`: pushing a
  box in contact, waiting docked, standing);
* already overlapping, the cut-off is the time step ``step_s`` instead of ``tau`` (the
  quickest way apart);
* the new velocity is the one nearest the preferred velocity (turned right by
  ``pass_right_rad`` when it is forbidden: a rule of the road that breaks the symmetric
  deadlocks reciprocal avoidance has) inside every half-plane and the speed circle (a 2-D linear program, incremental, RVO2's ``linearProgram1/2``); when no
  velocity satisfies them all (:attr:`Avoided.feasible` False), the one that violates the
  worst of them least (``linearProgram3``): it degrades to the safest compromise, not to a
  failure.

Radii are enlarged for what is not known: each disc by ``sigma_k`` times the largest standard
deviation of its position (the pose covariance's xy block; at most ``max_inflation_m``), and
by ``margin_m`` for the differential drive's tracking error (it cannot follow a holonomic
velocity exactly: Alonso-Mora et al., "Optimal reciprocal collision avoidance for multiple
non-holonomic robots", DARS 2010) and the command lag.

:func:`unicycle` maps the safe velocity back to a ``(v, omega)`` command: forward speed the
safe velocity's component along the heading, the wanted turn rate plus a turn towards it. It
slows and steers what the robot wanted (``0 <= v <= v_wanted``), so the laser's stop that came
before it stays in force; only when standing where it is would be hit (the robot's own velocity
is forbidden, e.g. a pusher comes at it) may it drive off at up to ``dodge_m_s``, and only with
its corridor clear (the caller says). A robot that backs up is not steered (its laser does
not see behind it): it stops reversing while a neighbour's disc lies in the strip its own
sweeps over ``time_horizon_s`` of the reverse and the reverse would bring it nearer,
turning as it wanted. A robot that
wants to stand (turning on the spot to search, centring, measuring) is standing to the others,
which give it all the way (a standing neighbour is committed), so it reacts only to committed
neighbours: it neither turns the other way nor creeps off for one that avoids it anyway.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

EPS = 1e-9


@dataclass(frozen=True)
class OrcaParams:
    """Tuning (SI units)."""

    time_horizon_s: float = 2.0  # velocities that collide within this are excluded
    committed_horizon_s: float = 6.0  # the same against a robot that does not give way: a
    # diff drive must turn before it can step aside, and it does all of the avoiding
    step_s: float = 0.1  # the cut-off already overlapping: apart within one control step
    margin_m: float = 0.03  # added to every radius: tracking error of the diff drive, lag
    sigma_k: float = 2.0  # radius grows by this many sigmas of the position's uncertainty
    max_inflation_m: float = 0.1  # at most this much (a lost robot's covariance is huge)
    range_m: float = 3.0  # neighbours farther than this (centre to centre) are ignored
    pass_right_rad: float = math.radians(15.0)  # the preferred velocity turned right by this
    # when it is forbidden: everyone passing on the right breaks the symmetric deadlocks
    # (head-on, a crossing) in which reciprocal avoidance only slows both to a halt
    stale_s: float = 1.0  # a neighbour's pose older than this (sim s) is dropped
    delay_s: float = 0.1  # only poses at least this old are used (see Avoidance)
    standing_m_s: float = 0.02  # a neighbour slower than this is taken as not giving way
    heading_gain_per_s: float = 6.0  # turn rate per rad between the safe and wanted direction
    dodge_m_s: float = 0.3  # the most it drives off at to get out of a committed robot's way
    max_turn_rad_s: float = 2.0


@dataclass(frozen=True)
class Agent:
    """A disc robot in the map frame: centre ``position`` (m), ``velocity`` (m/s), ``radius_m``
    (already enlarged), and ``committed``: it does not give way (the other takes all)."""

    position: tuple[float, float]
    velocity: tuple[float, float]
    radius_m: float
    committed: bool = False
    standing: bool = False  # committed only as it stands (turning on the spot, measuring)


@dataclass(frozen=True)
class Line:
    """A half-plane of velocities: those left of ``direction`` through ``point``."""

    point: tuple[float, float]
    direction: tuple[float, float]


@dataclass(frozen=True)
class Avoided:
    """The safe ``velocity`` (map, m/s), whether every constraint holds (``feasible``), and
    how many neighbours constrained it."""

    velocity: tuple[float, float]
    feasible: bool
    constraints: int


def _det(a, b) -> float:
    return a[0] * b[1] - a[1] * b[0]


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1]


def inflated_radius(radius_m: float, P_xy, params: OrcaParams) -> float:
    """``radius_m + margin_m + min(sigma_k * sigma_max, max_inflation_m)``, ``sigma_max`` the
    square root of the largest eigenvalue of the 2x2 position covariance ``P_xy``."""
    a, b, d = float(P_xy[0][0]), float(P_xy[0][1]), float(P_xy[1][1])
    lam = 0.5 * (a + d) + math.sqrt(max(0.25 * (a - d) ** 2 + b * b, 0.0))
    grow = min(params.sigma_k * math.sqrt(max(lam, 0.0)), params.max_inflation_m)
    return radius_m + params.margin_m + grow


def orca_line(me: Agent, other: Agent, params: OrcaParams) -> Line:
    """The half-plane of ``me``'s velocities that avoid ``other`` for ``time_horizon_s``
    (RVO2's construction; ``me`` takes half, or all if ``other`` is committed)."""
    px, py = other.position[0] - me.position[0], other.position[1] - me.position[1]
    vx, vy = me.velocity[0] - other.velocity[0], me.velocity[1] - other.velocity[1]
    dist2 = px * px + py * py
    R = me.radius_m + other.radius_m
    R2 = R * R
    if dist2 > R2:
        inv_t = 1.0 / (params.committed_horizon_s if other.committed else params.time_horizon_s)
        wx, wy = vx - inv_t * px, vy - inv_t * py  # from the cut-off centre to the velocity
        w2 = wx * wx + wy * wy
        dot1 = wx * px + wy * py
        if dot1 < 0.0 and dot1 * dot1 > R2 * w2:  # nearest the cut-off circle
            wl = math.sqrt(w2)
            ux_, uy_ = wx / wl, wy / wl
            direction = (uy_, -ux_)
            s = R * inv_t - wl
            ux, uy = s * ux_, s * uy_
        else:  # nearest a leg of the cone
            leg = math.sqrt(dist2 - R2)
            if px * wy - py * wx > 0.0:  # left leg
                direction = ((px * leg - py * R) / dist2, (px * R + py * leg) / dist2)
            else:  # right leg
                direction = (-(px * leg + py * R) / dist2, -(-px * R + py * leg) / dist2)
            d2 = vx * direction[0] + vy * direction[1]
            ux, uy = d2 * direction[0] - vx, d2 * direction[1] - vy
    else:  # overlapping already: apart within one step
        inv_t = 1.0 / params.step_s
        wx, wy = vx - inv_t * px, vy - inv_t * py
        wl = math.hypot(wx, wy)
        if wl < EPS:  # the same place and velocity: any way out, here to the right
            wx, wy, wl = 0.0, -1.0, 1.0
        ux_, uy_ = wx / wl, wy / wl
        direction = (uy_, -ux_)
        s = R * inv_t - wl
        ux, uy = s * ux_, s * uy_
    share = 1.0 if other.committed else 0.5
    return Line((me.velocity[0] + share * ux, me.velocity[1] + share * uy), direction)


def _lp1(lines, k: int, radius: float, opt, direction_opt: bool):
    """The best point on line ``k`` under lines ``0..k-1`` and the speed circle, or None."""
    ln = lines[k]
    dot = _dot(ln.point, ln.direction)
    disc = dot * dot + radius * radius - _dot(ln.point, ln.point)
    if disc < 0.0:  # the speed circle excludes the whole line
        return None
    sq = math.sqrt(disc)
    t_left, t_right = -dot - sq, -dot + sq
    for i in range(k):
        denom = _det(ln.direction, lines[i].direction)
        numer = _det(lines[i].direction, (ln.point[0] - lines[i].point[0],
                                          ln.point[1] - lines[i].point[1]))
        if abs(denom) <= EPS:  # parallel
            if numer < 0.0:
                return None
            continue
        t = numer / denom
        if denom >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return None
    if direction_opt:
        t = t_right if _dot(opt, ln.direction) > 0.0 else t_left
    else:
        t = min(max(_dot(ln.direction, (opt[0] - ln.point[0], opt[1] - ln.point[1])), t_left),
                t_right)
    return (ln.point[0] + t * ln.direction[0], ln.point[1] + t * ln.direction[1])


def _violates(ln: Line, v) -> float:
    """How far ``v`` lies on the forbidden (right) side of ``ln`` (negative: permitted)."""
    return _det(ln.direction, (ln.point[0] - v[0], ln.point[1] - v[1]))


def _lp2(lines, radius: float, opt, direction_opt: bool):
    """``(result, index of the first line that could not be met, or len(lines))``."""
    if direction_opt:
        result = (opt[0] * radius, opt[1] * radius)
    elif _dot(opt, opt) > radius * radius:
        n = math.hypot(*opt)
        result = (opt[0] / n * radius, opt[1] / n * radius)
    else:
        result = opt
    for i, ln in enumerate(lines):
        if _violates(ln, result) > 0.0:
            new = _lp1(lines, i, radius, opt, direction_opt)
            if new is None:
                return result, i
            result = new
    return result, len(lines)


def _lp3(lines, begin: int, radius: float, result):
    """From line ``begin`` on, the velocity whose worst violation is least."""
    distance = 0.0
    for i in range(begin, len(lines)):
        li = lines[i]
        if _violates(li, result) <= distance:
            continue
        proj = []
        for j in range(i):
            lj = lines[j]
            det = _det(li.direction, lj.direction)
            if abs(det) <= EPS:
                if _dot(li.direction, lj.direction) > 0.0:
                    continue  # same direction
                point = (0.5 * (li.point[0] + lj.point[0]), 0.5 * (li.point[1] + lj.point[1]))
            else:
                t = _det(lj.direction, (li.point[0] - lj.point[0], li.point[1] - lj.point[1])) / det
                point = (li.point[0] + t * li.direction[0], li.point[1] + t * li.direction[1])
            dx, dy = lj.direction[0] - li.direction[0], lj.direction[1] - li.direction[1]
            n = math.hypot(dx, dy)
            proj.append(Line(point, (dx / n, dy / n)))
        new, fail = _lp2(proj, radius, (-li.direction[1], li.direction[0]), True)
        if fail >= len(proj):  # else a rounding error: keep the previous result
            result = new
        distance = _violates(li, result)
    return result


def solve(lines: list[Line], preferred, max_speed_m_s: float) -> tuple[tuple[float, float], bool]:
    """The velocity nearest ``preferred`` inside every half-plane and ``|v| <= max_speed_m_s``,
    and True; if there is none, the one of least worst violation, and False."""
    result, fail = _lp2(lines, max_speed_m_s, preferred, False)
    if fail < len(lines):
        return _lp3(lines, fail, max_speed_m_s, result), False
    return result, True


def safe_velocity(me: Agent, preferred, others: list[Agent], max_speed_m_s: float,
                  params: OrcaParams) -> Avoided:
    """ORCA's velocity for ``me`` among ``others`` (within ``range_m``), nearest ``preferred``."""
    lines = []
    for o in others:
        if math.hypot(o.position[0] - me.position[0],
                      o.position[1] - me.position[1]) <= params.range_m:
            lines.append(orca_line(me, o, params))
    if not lines:
        return Avoided((float(preferred[0]), float(preferred[1])), True, 0)
    v, ok = solve(lines, preferred, max_speed_m_s)
    px, py = float(preferred[0]), float(preferred[1])
    if params.pass_right_rad and math.hypot(v[0] - px, v[1] - py) > 1e-6:
        c, s = math.cos(params.pass_right_rad), math.sin(params.pass_right_rad)
        v, ok = solve(lines, (c * px + s * py, -s * px + c * py), max_speed_m_s)
    return Avoided(v, ok, len(lines))


def wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def unicycle(safe, theta: float, v_wanted: float, omega_wanted: float,
             params: OrcaParams, v_max: float | None = None) -> tuple[float, float]:
    """A differential drive's ``(v, omega)`` for the holonomic ``safe`` velocity, the robot
    heading ``theta`` and wanting ``(v_wanted, omega_wanted)``: forward speed the safe
    velocity's component along the heading, within ``[0, v_max]`` (``v_max`` defaults to
    ``v_wanted``: it never speeds up nor backs up for avoidance), and the wanted turn rate plus
    ``heading_gain_per_s`` times the angle from the heading to the safe velocity. Backing up
    (``v_wanted < 0``), the command is kept as it is."""
    if v_wanted < 0.0:
        return v_wanted, omega_wanted
    cap = v_wanted if v_max is None else max(v_max, v_wanted)
    speed = math.hypot(safe[0], safe[1])
    if speed < 1e-3:
        return 0.0, omega_wanted
    e = wrap(math.atan2(safe[1], safe[0]) - theta)
    v = min(max(speed * math.cos(e), 0.0), cap)
    w = omega_wanted + params.heading_gain_per_s * e
    return v, max(-params.max_turn_rad_s, min(params.max_turn_rad_s, w))


@dataclass(frozen=True)
class Neighbour:
    """Another robot as its last pose message told it: ``stamp`` (sim s), ``pose`` ``(x, y,
    theta)``, ``P_xy`` (2x2), forward speed ``linear_m_s``, turn rate ``angular_rad_s``."""

    stamp: float
    pose: tuple[float, float, float]
    P_xy: tuple[tuple[float, float], tuple[float, float]]
    linear_m_s: float
    angular_rad_s: float = 0.0


def predict(n: Neighbour, now: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """``(position, velocity)`` of neighbour ``n`` at ``now``: moved on along its heading at
    its speed, its heading turned at its rate (an arc; a straight line when it does not turn)."""
    x, y, th = n.pose
    dt = now - n.stamp
    v, w = n.linear_m_s, n.angular_rad_s
    if abs(w) < 1e-6:
        x2, y2, th2 = x + v * dt * math.cos(th), y + v * dt * math.sin(th), th
    else:
        th2 = th + w * dt
        x2 = x + v / w * (math.sin(th2) - math.sin(th))
        y2 = y - v / w * (math.cos(th2) - math.cos(th))
    return (x2, y2), (v * math.cos(th2), v * math.sin(th2))


class Avoidance:
    """One robot's ORCA: neighbours in (:meth:`neighbour`, :meth:`committed`), a command out
    (:meth:`command`). ``radius_m`` is every robot's footprint (the fleet's robots are alike),
    ``max_speed_m_s`` the fastest it drives.

    A neighbour is its newest pose stamped at least ``delay_s`` before ``now``, predicted to
    ``now``. In a paced fleet another robot's pose stamped ``t - pace_lag_s`` or earlier was
    published before the world stepped past ``t`` (world_sim/pacing.py), so those are the
    poses every run has heard by ``now``, however the machine is loaded: the commands, and the
    run, stay the same from run to run."""

    def __init__(self, params: OrcaParams, radius_m: float, max_speed_m_s: float) -> None:
        self.params = params
        self.radius_m = radius_m
        self.max_speed_m_s = max_speed_m_s
        self._heard: dict[str, deque[Neighbour]] = {}
        self._committed: dict[str, deque[tuple[float, bool]]] = {}
        self.last: Avoided | None = None  # the last avoided velocity (None: nobody near)
        self.changed = 0  # commands changed for avoidance
        self.infeasible = 0  # ticks with no velocity that met every constraint

    def neighbour(self, robot_id: str, n: Neighbour) -> None:
        """Another robot's pose; one older than the newest known is ignored."""
        q = self._heard.setdefault(robot_id, deque(maxlen=8))
        if not q or n.stamp > q[-1].stamp:
            q.append(n)

    @property
    def neighbours(self) -> dict[str, Neighbour]:
        """The newest pose heard of each neighbour."""
        return {rid: q[-1] for rid, q in self._heard.items() if q}

    def _usable(self, robot_id: str, now: float) -> Neighbour | None:
        """The newest pose of ``robot_id`` stamped ``delay_s`` or more before ``now``."""
        for n in reversed(self._heard[robot_id]):
            if n.stamp <= now - self.params.delay_s + 1e-9:
                return n
        return None

    def committed(self, robot_id: str, stamp: float, committed: bool) -> None:
        """Whether another robot gives way (False) or not (True: pushing in contact), as it
        said at ``stamp``; used from ``delay_s`` after it, as its poses are."""
        q = self._committed.setdefault(robot_id, deque(maxlen=8))
        if not q or stamp > q[-1][0]:
            q.append((stamp, committed))

    def _is_committed(self, robot_id: str, now: float) -> bool:
        p = self.params
        for stamp, committed in reversed(self._committed.get(robot_id, ())):
            if stamp <= now - p.delay_s + 1e-9:
                return committed and now - stamp <= 2.0 * p.stale_s + 1.0  # said at 2 Hz
        return False

    def reset(self) -> None:
        self._heard.clear()
        self._committed.clear()

    def agents(self, now: float) -> list[Agent]:
        """The fresh neighbours, each predicted to ``now``; stale ones are dropped."""
        out = []
        p = self.params
        for rid in sorted(self._heard):
            if self._heard[rid][-1].stamp < now - p.stale_s - p.delay_s:  # silent: gone
                del self._heard[rid]
                continue
            n = self._usable(rid, now)
            if n is None or now - n.stamp > p.stale_s:
                continue
            pos, vel = predict(n, now)
            # Standing, it may not be avoiding: take all of it too.
            pushing = self._is_committed(rid, now)
            standing = not pushing and abs(n.linear_m_s) < p.standing_m_s
            out.append(Agent(pos, vel, inflated_radius(self.radius_m, n.P_xy, p),
                             pushing or standing, standing))
        return out

    def positions(self, now: float) -> list[tuple[float, float]]:
        """Where the fresh neighbours are at ``now`` (map, m), heard as :meth:`agents` hears
        them (their poses stamped ``delay_s`` or more before it, predicted on)."""
        return [a.position for a in self.agents(now)]

    def _reverse(self, others: list[Agent], pose, P_xy, v_wanted: float,
                 omega_wanted: float) -> tuple[float, float]:
        """Backing up (the laser does not see behind, and ORCA here steers forward motion
        only): no reversing while a neighbour's disc lies in the strip the robot's disc
        sweeps over what the reverse covers in ``time_horizon_s`` and the reverse would bring
        it nearer by more than ``margin_m``; it turns as it wanted, and waits. A neighbour
        beside it, however little behind, is neither (two pushers side by side on one face,
        their discs grown by their poses' uncertainty until they overlapped: each backing
        off to look at the box waited for the other)."""
        x, y, th = (float(pose[0]), float(pose[1]), float(pose[2]))
        me = inflated_radius(self.radius_m, P_xy, self.params)
        reach = -v_wanted * self.params.time_horizon_s
        hx, hy = math.cos(th), math.sin(th)
        for o in others:
            dx, dy = o.position[0] - x, o.position[1] - y
            behind = -(dx * hx + dy * hy)
            if behind <= 0.0:  # ahead or level: backing away from it
                continue
            u = min(behind, reach)  # the sweep's point nearest the neighbour
            nearest = math.hypot(dx + u * hx, dy + u * hy)
            if (nearest < me + o.radius_m
                    and nearest < math.hypot(dx, dy) - self.params.margin_m):
                self.changed += 1
                return 0.0, omega_wanted
        return v_wanted, omega_wanted

    def command(self, now: float, pose, P_xy, linear_m_s: float, v_wanted: float,
                omega_wanted: float, clear_ahead: bool = False) -> tuple[float, float]:
        """The ``(v, omega)`` to drive: the wanted one, slowed and steered by ORCA among the
        neighbours. ``pose`` ``(x, y, theta)`` and ``P_xy`` are this robot's, ``linear_m_s``
        its forward speed now; ``clear_ahead``: its corridor is free, so it may drive off (at
        most ``dodge_m_s``) when staying put would be hit."""
        others = self.agents(now)
        if v_wanted < 0.0:
            return self._reverse(others, pose, P_xy, v_wanted, omega_wanted)
        if v_wanted < self.params.standing_m_s:
            # Wanting to stand (turning on the spot, measuring), it is standing to the others:
            # they take it as committed and give it all the way. So it moves for none of
            # them, only out of a committed robot's way (a pusher's, a docked robot's).
            others = [o for o in others if o.committed and not o.standing]
        self.last = None
        if not others:
            return v_wanted, omega_wanted
        x, y, th = (float(pose[0]), float(pose[1]), float(pose[2]))
        c, s = math.cos(th), math.sin(th)
        me = Agent((x, y), (linear_m_s * c, linear_m_s * s),
                   inflated_radius(self.radius_m, P_xy, self.params))
        out = safe_velocity(me, (v_wanted * c, v_wanted * s), others, self.max_speed_m_s,
                            self.params)
        if out.constraints == 0:
            return v_wanted, omega_wanted
        self.last = out
        if not out.feasible:
            self.infeasible += 1
        if math.hypot(out.velocity[0] - v_wanted * c, out.velocity[1] - v_wanted * s) < 1e-6:
            return v_wanted, omega_wanted
        self.changed += 1
        # The wanted velocity is forbidden (a committed robot may be coming at it): with its
        # corridor clear it may drive off faster than it wanted, up to dodge_m_s.
        cap = max(v_wanted, self.params.dodge_m_s) if clear_ahead else v_wanted
        return unicycle(out.velocity, th, v_wanted, omega_wanted, self.params, cap)
