"""The dispatcher's pure core: which robots push which box (docs/pushing.md, Allocation).

No Zenoh here: coordinator/node.py feeds it decoded messages and publishes what ``tick`` returns.
Conventions: map frame, metres, radians (degrees only where the wire says so); time is simulation
time, the ``now`` the node passes (the world's clock) and the stamps of the robots' messages.

Inputs: users' :class:`Goal` s (``goal``), the robots' :class:`TaskProgress` (``progress``) and
:class:`RobotPose` (``robot_pose``), robots that left (``robot_gone``) and the map as it is now
(``boxes``). ``tick(now)`` does the work: resolves goals against the map, drops team members
that stopped helping (impatience), sizes teams, assigns free robots optimally
(``scipy.optimize.linear_sum_assignment``), follows the teams' progress, sends a free robot
to look for a box named by where it is that the map lacks (a ``Task`` with ``look``), and
returns the :class:`Task` s and :class:`GoalStatus` es to publish: those that changed, plus a
refresh of every live one each ``refresh_s``. Bad input never raises: a goal that cannot be handled becomes
``failed`` with a reason; a message that cannot be used is counted in ``errors`` and logged in
``events``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from protocol import messages as msgs
from protocol.schema import record_from_doc, record_to_doc

SCHEMA = "boxpush.coordinator.dispatch"
VERSION = 1
ACTIVE = ("pending", "assigned", "pushing")
TERMINAL = ("delivered", "failed", "cancelled")
GOOD_LOCALISATION = ("tracking", "dead_reckoning")
FORBIDDEN = 1e9  # cost of a barred robot (never chosen: such pairs are rejected after solving)


@dataclass(frozen=True)
class DispatchParams:
    """Every threshold of the dispatcher (sim seconds, metres, newtons)."""

    unknown_grace_s: float = 20.0  # a box the map does not know (or lost) fails the goal after this
    find_grace_s: float = 300.0  # ... named by where it is: the robots may not have found it
    # yet (they explore only while they have no task, and a robot is sent to look: look_after_s)
    look_after_s: float = 10.0  # a goal's box named by where it is, not in the map this long:
    # a free robot is sent to look for it there (a Task with look; robots/look.py)
    look_s: float = 150.0  # a look ends after this (its ring of viewpoints gone round once);
    # another robot, or the same once every other has looked, may look next
    avoid_radius_m: float = 3.0  # robots that left this near a box are obstacles in its tasks
    margin: float = 0.8  # a team pushes with at most margin x the sum of its members' forces
    max_team: int = 6  # largest team: a box that needs more fails; a stall grows a team to it
    silence_s: float = 3.0  # a robot without TaskProgress this long is not alive
    lost_s: float = 8.0  # a member lost / relocalising / ambiguous this long is dropped (the
    # localiser's own way back: a 1.5 s search, a second search 2 s later if ambiguous, 1 s of
    # confirming scans, so a shorter wait drops robots that are finding themselves again)
    take_s: float = 5.0  # a member not reporting its task this long after it got it is dropped
    bar_s: float = 60.0  # a dropped robot is not given the same goal again for this long
    max_attempts: int = 3  # teams dropped before the goal fails
    refresh_s: float = 2.0  # every live task and status is re-sent this often
    terminal_refresh_s: float = 10.0  # a finished goal's status is re-sent this long
    starve_s: float = 60.0  # a goal still waiting this long holds the robots that come free for
    # itself: younger goals wait behind it
    keep_finished: int = 1000  # finished goals kept (the newest by end) for get and the state file
    target_weight: float = 0.0  # cost += target_weight x (box to target distance)
    clearance_m: float = 0.0  # a target's footprint must clear other boxes by this
    default_length_m: float = 0.5  # footprint of a box whose size is not reported
    default_width_m: float = 0.5
    box_moved_m: float = 0.05  # a task is re-sent when the map moves its box this far
    box_moved_deg: float = 5.0  # ... or turns it this much
    settle_s: float = 0.5  # a member's reports count from this long after its team formed
    clock_reset_s: float = 30.0  # sim time jumping back this far: a restarted world
    confident_fraction: float = 0.5  # delivered only while the map's box is known to this
    # fraction of the tolerances (1 sigma: its largest position deviation, its heading's)
    reform_s: float = 10.0  # a member done this long with the goal not delivered: the team is
    # stood down (no blame) and the goal assigned again from where the map has the box


@dataclass
class _Robot:
    robot_id: str
    progress: msgs.TaskProgress | None = None
    heard_s: float = -math.inf  # stamp of the last TaskProgress
    pose: msgs.RobotPose | None = None
    bad_since: float | None = None  # localisation lost / relocalising / ambiguous since
    created_s: float = 0.0  # dispatcher time this robot was first heard of
    gone: bool = False


@dataclass
class _Goal:
    goal: msgs.Goal
    received_s: float
    state: str = "pending"
    reason: str = ""
    box_id: str = ""
    team: tuple[str, ...] = ()
    go: bool = False
    formed_s: float = 0.0
    attempts: int = 0
    reasons: list[str] = field(default_factory=list)
    barred: dict[str, float] = field(default_factory=dict)  # robot -> sim time the bar ends
    needs: int = 0
    needs_floor: int = 0  # raised by stalls
    reserved: tuple[str, ...] = ()  # members of a team just dissolved: first in line for it
    missing_since: float | None = None  # the resolved box left the map at
    last_xy: tuple[float, float] | None = None  # where the map last had it
    delivered_s: float = 0.0
    ended_s: float = 0.0
    error_m: float = 0.0
    heading_error_deg: float = 0.0
    sigma_m: float = 0.0  # the map's box: largest position deviation (1 sigma)
    sigma_deg: float = 0.0  # ... heading deviation
    done_since: float | None = None  # a member of the team said done, since
    looker: str = ""  # the robot sent to look for the box (the goal not resolved yet)
    look_since: float = 0.0
    looked: dict[str, float] = field(default_factory=dict)  # robot -> when its look ended

    @property
    def active(self) -> bool:
        return self.state in ACTIVE


class Dispatcher:
    """Goals in, tasks and statuses out; see the module docstring."""

    def __init__(self, params: DispatchParams = DispatchParams(), source: str = "coordinator"):
        self.params = params
        self.source = source
        self.goals: dict[str, _Goal] = {}
        self.robots: dict[str, _Robot] = {}
        self.map: dict[str, msgs.FusedBox] = {}
        self.now_s = 0.0
        self.errors = 0
        self.events: list[str] = []
        self._seq = 0
        self._sent_tasks: dict[str, msgs.Task] = {}  # robot -> last task sent
        self._sent_status: dict[str, tuple] = {}  # goal -> key of the last status sent
        self._standdown: set[str] = set()  # robots to stand down at the next tick
        self._forgotten: list[str] = []  # finished goals pruned, for the edge to let go of
        self._last_refresh = -math.inf

    # --- inputs ----------------------------------------------------------------------------

    def goal(self, msg: msgs.Goal, now: float) -> None:
        try:
            self._goal(msg, float(now))
        except Exception as e:  # never raise out of the dispatcher
            self._error(f"goal {getattr(msg, 'goal_id', '?')}: {e!r}")
            gid = getattr(msg, "goal_id", "")
            if isinstance(gid, str) and gid:
                g = self.goals.get(gid)
                if g is None or g.goal is not msg:
                    try:
                        g = self.goals[gid] = _Goal(msg, self.now_s)
                    except Exception:
                        return
                self._fail(g, f"bad goal: {e}")

    def progress(self, msg: msgs.TaskProgress) -> None:
        try:
            r = self._robot(msg.robot_id)
            self._advance_if_reset(float(msg.stamp))
            if msg.stamp >= r.heard_s or r.gone or self._reset(msg.stamp, r.heard_s):
                r.progress, r.heard_s, r.gone = msg, float(msg.stamp), False
        except Exception as e:
            self._error(f"progress: {e!r}")

    def robot_pose(self, msg: msgs.RobotPose) -> None:
        try:
            r = self._robot(msg.robot_id)
            self._advance_if_reset(float(msg.stamp))
            if r.pose is not None and msg.stamp < r.pose.stamp \
                    and not self._reset(msg.stamp, r.pose.stamp):
                return
            r.pose = msg
            if msg.localisation in GOOD_LOCALISATION:
                r.bad_since = None
            elif r.bad_since is None:
                r.bad_since = float(msg.stamp)
        except Exception as e:
            self._error(f"robot pose: {e!r}")

    def robot_gone(self, robot_id: str, now: float) -> None:
        try:
            self._robot(robot_id).gone = True
            self._advance(float(now))
        except Exception as e:
            self._error(f"robot gone: {e!r}")

    def boxes(self, boxes: Sequence[msgs.FusedBox], now: float) -> None:
        """The map as it is now (every box; a box missing from it has left the map)."""
        try:
            self.map = {b.box_id: b for b in boxes}
            self._advance(float(now))
        except Exception as e:
            self._error(f"boxes: {e!r}")

    # --- outputs ---------------------------------------------------------------------------

    def tick(self, now: float) -> tuple[list[msgs.Task], list[msgs.GoalStatus]]:
        """Advance to sim time ``now``; the tasks and statuses to publish now."""
        try:
            self._advance(float(now))
            for g in self._sorted_goals():
                if g.active:
                    try:
                        self._follow(g)
                    except Exception as e:
                        self._error(f"goal {g.goal.goal_id}: {e!r}")
                        self._fail(g, f"internal error: {e}")
            self._assign()
            self._send_lookers()
            out = self._outputs()
            self._prune()
            return out
        except Exception as e:
            self._error(f"tick: {e!r}")
            return [], []

    def statuses(self) -> list[msgs.GoalStatus]:
        """Every goal's status (for ``get``), by goal id."""
        return [self._status(g) for g in self._sorted_goals()]

    def drain_events(self) -> list[str]:
        ev, self.events = self.events, []
        return ev

    def drain_forgotten(self) -> list[str]:
        """Ids of the finished goals pruned since the last call (``keep_finished``)."""
        ids, self._forgotten = self._forgotten, []
        return ids

    def _prune(self) -> None:
        """Forget the oldest finished goals beyond ``keep_finished`` (by end time, then id), once
        their final status has been sent: a fleet that runs for months keeps a bounded state."""
        done = [g for g in self.goals.values() if not g.active
                and g.goal.goal_id in self._sent_status]
        extra = len(done) - max(0, self.params.keep_finished)
        if extra <= 0:
            return
        done.sort(key=lambda g: (g.ended_s, g.goal.goal_id))
        for g in done[:extra]:
            gid = g.goal.goal_id
            del self.goals[gid]
            self._sent_status.pop(gid, None)
            self._forgotten.append(gid)

    # --- persistence -----------------------------------------------------------------------

    def to_doc(self) -> dict:
        """The goals as a JSON-able document (robots are not saved: they report again)."""
        return {
            "schema": SCHEMA, "version": VERSION, "now_s": self.now_s, "seq": self._seq,
            "goals": [{
                "goal": record_to_doc(g.goal), "received_s": g.received_s, "state": g.state,
                "reason": g.reason, "box_id": g.box_id, "team": list(g.team), "go": g.go,
                "formed_s": g.formed_s, "attempts": g.attempts, "reasons": list(g.reasons),
                "barred": dict(g.barred), "needs": g.needs, "needs_floor": g.needs_floor,
                "missing_since": g.missing_since, "delivered_s": g.delivered_s,
                "ended_s": g.ended_s, "error_m": g.error_m,
                "heading_error_deg": g.heading_error_deg, "looker": g.looker,
                "look_since": g.look_since, "looked": dict(g.looked),
            } for g in self._sorted_goals()],
        }

    @classmethod
    def from_doc(cls, doc: dict, params: DispatchParams = DispatchParams(),
                 source: str = "coordinator") -> "Dispatcher":
        """A dispatcher resumed from :meth:`to_doc`; raises ValueError on a bad document. Teams
        are kept: a member that does not report within ``silence_s`` of the first tick is
        dropped as usual."""
        if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
            raise ValueError(f"not a {SCHEMA} document")
        if doc.get("version") != VERSION:
            raise ValueError(f"{SCHEMA}: unsupported version {doc.get('version')!r}")
        d = cls(params, source)
        d.now_s = float(doc.get("now_s", 0.0))
        for i, e in enumerate(doc.get("goals", [])):
            try:
                g = _Goal(record_from_doc(msgs.Goal, e["goal"]), float(e["received_s"]))
                state = str(e["state"])
                if state not in msgs.GOAL_STATES:
                    raise ValueError(f"unknown state {state!r}")
                g.state, g.reason, g.box_id = state, str(e["reason"]), str(e["box_id"])
                g.team = tuple(str(r) for r in e["team"])
                g.go, g.formed_s = bool(e["go"]), float(e["formed_s"])
                g.attempts, g.reasons = int(e["attempts"]), [str(r) for r in e["reasons"]]
                g.barred = {str(k): float(v) for k, v in e["barred"].items()}
                g.needs, g.needs_floor = int(e["needs"]), int(e["needs_floor"])
                ms = e["missing_since"]
                g.missing_since = None if ms is None else float(ms)
                g.delivered_s, g.ended_s = float(e["delivered_s"]), float(e["ended_s"])
                g.error_m = float(e["error_m"])
                g.heading_error_deg = float(e["heading_error_deg"])
                g.looker, g.look_since = str(e.get("looker", "")), float(e.get("look_since", 0))
                g.looked = {str(k): float(v) for k, v in e.get("looked", {}).items()}
            except (KeyError, TypeError, ValueError, AttributeError) as err:
                raise ValueError(f"{SCHEMA}: goals[{i}]: {err}") from None
            d.goals[g.goal.goal_id] = g
        d._seq = int(doc.get("seq", 0))
        return d

    # --- goals -----------------------------------------------------------------------------

    def _goal(self, msg: msgs.Goal, now: float) -> None:
        self._advance(now)
        old = self.goals.get(msg.goal_id)
        if msg.cancel:
            if old is None:
                g = _Goal(msg, now)
                self.goals[msg.goal_id] = g
                self._end(g, "cancelled", "cancelled by its owner (never active)")
            elif old.active:
                self._dissolve(old)
                self._end(old, "cancelled", "cancelled by its owner")
            return
        g = _Goal(msg, now)
        replacing = old is not None and old.active
        if replacing:  # re-plan: a fresh goal; the old one's box is free for it
            old_state, old.state = old.state, "cancelled"
            self.events.append(f"{msg.goal_id} replaced: re-planned")
        self.goals[msg.goal_id] = g
        self._resolve(g)
        if replacing:
            if g.active and g.box_id and g.box_id == old.box_id and old.team:
                # the same box: the team keeps it and gets the new target
                g.team, g.go, g.formed_s, g.state = old.team, old.go, old.formed_s, old_state
            else:
                self._standdown.update(old.team)
                g.reserved = old.team
            if old.looker:
                self._standdown.add(old.looker)

    def _resolve(self, g: _Goal) -> bool:
        """Find the goal's box in the map; check the target. False while it waits or failed."""
        msg, p = g.goal, self.params
        if g.box_id:
            return True
        box = None
        if msg.box_id:
            box = self.map.get(msg.box_id)
            if box is None:
                missing = f"no box '{msg.box_id}' in the map"
            elif box.state == "tentative":
                box, missing = None, f"box '{msg.box_id}' is not yet confirmed in the map"
        else:
            x, y = msg.near
            best = math.inf
            for b in sorted(self.map.values(), key=lambda b: b.box_id):
                d = math.hypot(b.pose.x - x, b.pose.y - y)
                seen = b.state == "confirmed" or (b.state == "tentative" and b.n_observations >= 2)
                if seen and d <= msg.near_radius_m and d < best:
                    box, best = b, d
            missing = f"no box within {msg.near_radius_m:g} m of ({x:g}, {y:g})"
        if box is None:
            grace = p.find_grace_s if msg.near else p.unknown_grace_s
            if self.now_s - g.received_s >= grace:
                self._fail(g, f"{missing} after {grace:g} s")
            else:
                g.reason = missing
            return False
        other = self._goal_on(box.box_id, g)
        if other is not None:
            self._fail(g, f"{box.box_id} already has goal {other}")
            return False
        hit = self._target_blocked(g, box)
        if hit:
            self._fail(g, hit)
            return False
        g.box_id, g.reason = box.box_id, ""
        self.events.append(f"{msg.goal_id}: box {box.box_id}")
        return True

    def _successor(self, g: _Goal) -> msgs.FusedBox | None:
        """The map box that took the place of a goal's box that left the map (the map merged
        two tracks of it and kept the other id): the confirmed box nearest where it last was,
        within ``near_radius_m``, with no goal of its own. The goal (and its team's
        task) follows it."""
        if g.last_xy is None:
            return None
        x, y = g.last_xy
        best, best_d = None, g.goal.near_radius_m
        for b in sorted(self.map.values(), key=lambda b: b.box_id):
            d = math.hypot(b.pose.x - x, b.pose.y - y)
            if b.state == "confirmed" and d <= best_d and self._goal_on(b.box_id, g) is None:
                best, best_d = b, d
        if best is not None:
            self.events.append(f"{g.goal.goal_id}: box {g.box_id} is now {best.box_id}")
            g.box_id = best.box_id
        return best

    def _followed(self, g: _Goal, box: msgs.FusedBox, far_m: float = 0.3) -> msgs.FusedBox:
        """The map box where the team says its box is: pushed faster than the map's track of
        it followed, the map may start a new track where the box went and keep the old one
        where it was left. When every member that sees the box puts it more than ``far_m``
        from the goal's map box, the confirmed box within ``far_m`` of where they put it,
        with no goal of its own, takes its place."""
        seen = []
        for rid in g.team:
            pr = self._robot(rid).progress
            if pr is None or pr.goal_id != g.goal.goal_id or not pr.box_seen:
                continue
            seen.append((pr.box_pose.x, pr.box_pose.y))
        if not seen:
            return box
        x, y = np.mean(np.array(seen), axis=0)
        if math.hypot(box.pose.x - x, box.pose.y - y) <= far_m:
            return box
        best, best_d = None, far_m
        for b in sorted(self.map.values(), key=lambda b: b.box_id):
            d = math.hypot(b.pose.x - x, b.pose.y - y)
            if (b.box_id != box.box_id and b.state == "confirmed" and d <= best_d
                    and self._goal_on(b.box_id, g) is None):
                best, best_d = b, d
        if best is None:
            return box
        self.events.append(f"{g.goal.goal_id}: box {g.box_id} is now {best.box_id} "
                           "(where the team has it)")
        g.box_id = best.box_id
        return best

    def _goal_on(self, box_id: str, me: _Goal) -> str | None:
        for o in self._sorted_goals():
            if o is not me and o.active and o.box_id == box_id:
                return o.goal.goal_id
        return None

    def _target_blocked(self, g: _Goal, box: msgs.FusedBox) -> str:
        """Why the box at its target would overlap another map box or goal target ('' if not)."""
        t = g.goal.pose
        mine = _rect(t.x, t.y, t.theta, *self._size(box), self.params.clearance_m)
        for b in sorted(self.map.values(), key=lambda b: b.box_id):
            if b.box_id == box.box_id:
                continue
            if _overlap(mine, _rect(b.pose.x, b.pose.y, b.pose.theta, *self._size(b))):
                return (f"target ({t.x:g}, {t.y:g}) overlaps box {b.box_id} at "
                        f"({b.pose.x:.2f}, {b.pose.y:.2f})")
        for o in self._sorted_goals():
            if o is g or not o.active or not o.box_id or o.box_id not in self.map:
                continue
            ot = o.goal.pose
            if _overlap(mine, _rect(ot.x, ot.y, ot.theta, *self._size(self.map[o.box_id]))):
                return f"target ({t.x:g}, {t.y:g}) overlaps the target of goal {o.goal.goal_id}"
        return ""

    def _size(self, b: msgs.FusedBox) -> tuple[float, float]:
        if b.size.length_m > 0 and b.size.width_m > 0:
            return b.size.length_m, b.size.width_m
        return self.params.default_length_m, self.params.default_width_m

    def _follow(self, g: _Goal) -> None:
        """One goal's step: resolve, errors, impatience, progress, delivery."""
        p = self.params
        if not g.box_id:
            if not self._resolve(g):
                if g.active and g.looker:
                    self._follow_look(g)
                return
            if g.looker:  # found: the looker may take the push at once (it is nearest)
                self.events.append(f"{g.goal.goal_id}: {g.box_id} found while {g.looker} "
                                   "looked")
                g.reserved = (g.looker,)
                self._end_look(g)
        box = self.map.get(g.box_id)
        if box is None:
            box = self._successor(g)
        if box is None:
            if g.missing_since is None:
                g.missing_since = self.now_s
            if g.team:
                self._dissolve(g)
            g.state = "pending"
            g.reason = f"box {g.box_id} is no longer in the map"
            if self.now_s - g.missing_since >= p.unknown_grace_s:
                self._fail(g, g.reason)
            return
        g.missing_since = None
        box = self._followed(g, box)
        g.last_xy = (box.pose.x, box.pose.y)
        g.error_m, g.heading_error_deg = self._errors(g, box)
        g.sigma_m, g.sigma_deg = _sigmas(box)
        g.needs = self._needs(g, box)
        if g.needs > p.max_team:
            self._fail(g, f"{g.box_id} needs {g.needs} robots; a team has at most {p.max_team}")
            return
        if not g.team:
            return
        members = {r: self._robot(r) for r in g.team}
        for r in members.values():  # a member never heard (e.g. after a restart) gets a grace
            if r.heard_s == -math.inf:
                r.heard_s = self.now_s
        phases = {rid: self._phase(g, r) for rid, r in members.items()}
        # a failure with no path: the pose cannot be reached
        for rid in g.team:
            ph, why = phases[rid]
            if ph == "failed" and why.startswith("no path"):
                self._dissolve(g)
                self._fail(g, why)
                return
        # delivery: the map box inside the tolerance, known well enough to tell, and a member
        # says done
        done = [rid for rid in g.team if phases[rid][0] == "done"]
        if done and self._inside(g):
            self._dissolve(g)
            g.delivered_s = self.now_s
            self._end(g, "delivered", "")
            return
        if not done:
            g.done_since = None
        elif g.done_since is None:
            g.done_since = self.now_s
        elif self.now_s - g.done_since >= p.reform_s:
            # done by its own estimate, not by the map's: the members disagree (one done,
            # another still at work waits for a go that needs the done one), or the map, fed
            # by all of them, has the box elsewhere. The team is stood down, and the goal waits
            # for free robots (these, once they report ready), whose tasks start from the map's
            # pose of the box.
            why = (f"{', '.join(done)} done but the map has {g.box_id} "
                   f"{g.error_m:.3f} m, {g.heading_error_deg:.1f} deg from the target "
                   f"(1 sigma {g.sigma_m:.3f} m, {g.sigma_deg:.1f} deg)")
            self.events.append(f"{g.goal.goal_id}: team stood down: {why}")
            self._dissolve(g)
            g.state, g.reason = "pending", f"starting again: {why}"
            return
        # impatience: members that stopped helping
        dropped: list[tuple[str, str]] = []
        stalled = []
        for rid, r in members.items():
            ph, why = phases[rid]
            gone = self._unwell(r)
            if gone:
                dropped.append((rid, gone))
            elif ph == "stalled":
                stalled.append(rid)
                dropped.append((rid, f"{rid} stalled" + (f": {why}" if why else "")))
            elif ph == "failed":
                dropped.append((rid, f"{rid} failed" + (f": {why}" if why else "")))
            elif not ph and self.now_s - max(g.formed_s, r.created_s) > p.take_s:
                dropped.append((rid, f"{rid} has not taken the task"))
        if stalled and not (len(dropped) > len(stalled)):
            # only stalls: was the team too small for the box?
            if len(g.team) < g.needs:
                self.events.append(f"{g.goal.goal_id}: team of {len(g.team)} stalled; "
                                   f"re-sized to {g.needs}")
                keep = g.team
                self._dissolve(g)
                g.reserved = keep
                g.state, g.reason = "pending", f"re-sized to {g.needs} robots"
                return
            if len(stalled) == len(g.team) and len(g.team) < p.max_team:
                g.needs_floor = max(g.needs_floor, len(g.team) + 1)
                g.needs = min(p.max_team, self._needs(g, box))
        if dropped:
            for rid, _ in dropped:
                g.barred[rid] = self.now_s + p.bar_s
            why = "; ".join(w for _, w in dropped)
            if any(not self.robots[rid].gone for rid, _ in dropped):
                g.attempts += 1  # a robot that died is a fault of the fleet, not of the goal
            g.reasons = (g.reasons + [why])[-p.max_attempts:]
            self.events.append(f"{g.goal.goal_id}: dropped {', '.join(r for r, _ in dropped)} "
                               f"({why}), attempt {g.attempts}")
            keep = tuple(r for r in g.team if r not in g.barred)
            self._dissolve(g)
            g.reserved = keep
            if g.attempts >= p.max_attempts:
                self._fail(g, f"gave up after {g.attempts} attempts: " + " | ".join(g.reasons))
            else:
                g.state, g.reason = "pending", f"re-assigning: {why}"
            return
        # a team of several waits at its contacts until every member is there
        if not g.go and all(ph in ("wait", "push") for ph, _ in phases.values()):
            g.go = True
        elif (g.go and len(g.team) > 1
              and any(ph in ("approach", "reposition") for ph, _ in phases.values())):
            # a member left its contact (slid, re-planned, going round for the next face):
            # the others hold until it is back, or one alone on a box too heavy for it
            # would spin its wheels (and its odometry) against it
            g.go = False
        if g.state == "assigned" and any(ph == "push" for ph, _ in phases.values()):
            g.state, g.reason = "pushing", ""

    def _phase(self, g: _Goal, r: _Robot) -> tuple[str, str]:
        """The member's phase for this goal since the team formed ('' when none yet)."""
        m = r.progress
        if m is None or m.goal_id != g.goal.goal_id \
                or m.stamp < g.formed_s + self.params.settle_s:
            return "", ""
        return m.phase, m.reason

    def _errors(self, g: _Goal, box: msgs.FusedBox) -> tuple[float, float]:
        t = g.goal.pose
        d = math.hypot(box.pose.x - t.x, box.pose.y - t.y)
        a = abs(math.remainder(box.pose.theta - t.theta, 2 * math.pi))
        if not box.heading_known:
            a = min(a, math.pi - a)  # the map's heading is ambiguous by pi
        return d, min(180.0, math.degrees(a))

    def _inside(self, g: _Goal) -> bool:
        """The map's box inside the tolerances, with a covariance that can tell: its 1-sigma
        deviations within ``confident_fraction`` of them (a box pushed unseen, or seen only by
        robots whose own poses drifted, is not known to 5 cm)."""
        f = self.params.confident_fraction
        return (g.error_m <= g.goal.tolerance_m
                and g.heading_error_deg <= g.goal.tolerance_deg
                and g.sigma_m <= f * g.goal.tolerance_m
                and g.sigma_deg <= f * g.goal.tolerance_deg)

    def _needs(self, g: _Goal, box: msgs.FusedBox) -> int:
        """ceil(load / (margin x force)): load for the box's kind (largest over the robots'
        reports; an unknown kind: the largest load known), force the weakest robot's."""
        loads: dict[str, float] = {}
        forces = []
        for r in self.robots.values():
            m = r.progress
            if m is None or r.gone:
                continue
            if m.push_force_n > 0:
                forces.append(m.push_force_n)
            for k, v in m.box_loads_n.items():
                loads[k] = max(loads.get(k, 0.0), v)
        kind = box.size.box_type
        load = loads.get(kind, max(loads.values(), default=0.0))
        n = 1
        if load > 0 and forces:
            n = max(1, math.ceil(load / (self.params.margin * min(forces)) - 1e-9))
        # A stall may have grown the team beyond what the load asks (the box was blocked, not
        # heavy); a fleet that cannot field that many tries again with what it has.
        alive = sum(1 for rid in self.robots if self._usable(rid))
        return max(n, min(g.needs_floor, max(alive, n)))

    # --- teams -----------------------------------------------------------------------------

    def _usable(self, rid: str) -> bool:
        """Alive, heard lately, localised, with a pose: may push (ready or not)."""
        r = self.robots.get(rid)
        return (r is not None and not r.gone and r.progress is not None
                and self.now_s - r.heard_s <= self.params.silence_s and r.pose is not None
                and r.pose.localisation in GOOD_LOCALISATION)

    def _free(self) -> list[str]:
        """Robots that may take any task: usable, ready and on no team."""
        busy = self._busy()
        return [rid for rid in sorted(self.robots) if rid not in busy and self._usable(rid)
                and self.robots[rid].progress.ready]

    def _busy(self) -> set[str]:
        """Robots on a team or looking for a box."""
        return {r for g in self.goals.values() if g.active
                for r in g.team + ((g.looker,) if g.looker else ())}

    def _assign(self) -> None:
        """Free robots to waiting goals: optimal assignment over goal slots, all-or-nothing.
        The members of a team dissolved in this tick (``reserved``) may rejoin their goal
        without reporting ready first (they are standing down from it)."""
        waiting = [g for g in self._sorted_goals()
                   if g.active and g.box_id and not g.team and g.box_id in self.map
                   and self._heading_ready(g)]
        try:
            if waiting:
                self._assign_to(waiting)
        finally:
            for g in self.goals.values():
                g.reserved = ()

    def _heading_ready(self, g: _Goal) -> bool:
        """A goal that asks for a heading waits until the map knows the box's (a label seen:
        otherwise the box could be delivered half a turn wrong)."""
        if g.goal.tolerance_deg >= 90.0 or self.map[g.box_id].heading_known:
            return True
        g.reason = f"waiting for the map to know the heading of {g.box_id} (a label seen)"
        return False

    def _assign_to(self, waiting: list[_Goal]) -> None:
        p = self.params
        free = self._free()
        busy = self._busy()
        reserved = {r for g in waiting for r in g.reserved
                    if r not in busy and self._usable(r)}
        rows = sorted(set(free) | reserved)
        live = [r for r in sorted(self.robots) if self._usable(r)]
        for g in waiting:
            for rid in [r for r, until in g.barred.items() if until <= self.now_s]:
                del g.barred[rid]
            if g.barred and len([r for r in live if r not in g.barred]) < g.needs:
                # A bar hands the goal to other robots; with too few of those alive it would
                # only hold the goal up (its attempts stay counted).
                self.events.append(f"{g.goal.goal_id}: bar on {', '.join(sorted(g.barred))} "
                                   "lifted: too few other robots")
                g.barred = {}

        def may(g: _Goal) -> list[str]:
            return [r for r in rows if r not in g.barred and (r in free or r in g.reserved)]

        first, held = self._held(waiting, may)

        def allowed(g: _Goal) -> list[str]:
            if first is None or (g.received_s, g.goal.goal_id) <= \
                    (first.received_s, first.goal.goal_id):
                return may(g)
            return [r for r in may(g) if r not in held]

        def wait(g: _Goal) -> None:
            n = len(allowed(g))
            if n < g.needs <= len(may(g)):
                g.reason = f"waiting behind {first.goal.goal_id}, which needs {first.needs} " \
                           f"robot{'s' if first.needs != 1 else ''}"
            else:
                self._wait_reason(g, n)

        cands = list(waiting)
        while cands:
            able = []  # a goal that needs more robots than it may have cannot start
            for g in cands:
                n = len(allowed(g))
                if n >= g.needs:
                    able.append(g)
                else:
                    wait(g)
            cands = able
            if not cands:
                return
            cols = [g for g in cands for _ in range(g.needs)]
            ok = {g.goal.goal_id: set(allowed(g)) for g in cands}
            cost = np.full((len(rows), len(cols)), FORBIDDEN)
            for i, rid in enumerate(rows):
                pose = self.robots[rid].pose.pose
                for j, g in enumerate(cols):
                    if rid not in ok[g.goal.goal_id]:
                        continue
                    b = self.map[g.box_id].pose
                    c = math.hypot(pose.x - b.x, pose.y - b.y)
                    c += p.target_weight * math.hypot(b.x - g.goal.pose.x, b.y - g.goal.pose.y)
                    cost[i, j] = c
            got: dict[str, list[str]] = {}
            for i, j in zip(*linear_sum_assignment(cost)):
                if cost[i, j] < FORBIDDEN:
                    got.setdefault(cols[j].goal.goal_id, []).append(rows[i])
            short = [g for g in cands if len(got.get(g.goal.goal_id, ())) < g.needs]
            if short:
                for g in short:
                    wait(g)
                cands = [g for g in cands if g not in short]
                continue
            for g in cands:
                self._form(g, tuple(sorted(got[g.goal.goal_id])))
            return

    def _held(self, waiting: list[_Goal], may) -> tuple[_Goal | None, set[str]]:
        """The goal that holds the robots it may have, and those robots. Without a hold, a goal
        that needs a team could wait for good while one-robot goals take each robot that comes
        free (a goal left short gives its robots back). The oldest goal still waiting
        ``starve_s`` after it came, that the live robots not barred from it could fill, holds
        every free robot it may have: younger goals may take only the others."""
        live = [r for r in sorted(self.robots) if self._usable(r)]
        starving = [g for g in waiting if self.now_s - g.received_s >= self.params.starve_s
                    and len([r for r in live if r not in g.barred]) >= g.needs]
        if not starving:
            return None, set()
        first = min(starving, key=lambda g: (g.received_s, g.goal.goal_id))
        return first, set(may(first))

    def _wait_reason(self, g: _Goal, n_free: int) -> None:
        g.reason = (f"waiting for {g.needs} free robot{'s' if g.needs != 1 else ''} "
                    f"({n_free} free)")

    def _form(self, g: _Goal, team: tuple[str, ...]) -> None:
        g.team, g.go, g.formed_s = team, len(team) == 1, self.now_s
        g.state, g.reason = "assigned", ""
        for r in team:
            self._standdown.discard(r)
        self.events.append(f"{g.goal.goal_id}: team {', '.join(team)} on {g.box_id}")

    def _dissolve(self, g: _Goal) -> None:
        self._standdown.update(g.team)
        g.team, g.go, g.done_since = (), False, None
        self._end_look(g)

    # --- looking for a box the map does not have -------------------------------------------

    def _send_lookers(self) -> None:
        """A goal whose box is named by where it is, not found there for ``look_after_s``,
        gets a free robot sent to look (the nearest, by optimal assignment over such goals;
        a robot that has looked for this goal only once every other free one has)."""
        p = self.params
        goals = [g for g in self._sorted_goals()
                 if g.active and not g.box_id and g.goal.near and not g.looker
                 and self.now_s - g.received_s >= p.look_after_s]
        free = self._free()
        if not goals or not free:
            return
        cost = np.full((len(free), len(goals)), FORBIDDEN)
        for j, g in enumerate(goals):
            fresh = [r for r in free if r not in g.looked] or free
            x, y = g.goal.near
            for i, rid in enumerate(free):
                if rid in fresh:
                    q = self.robots[rid].pose.pose
                    cost[i, j] = math.hypot(q.x - x, q.y - y)
        for i, j in zip(*linear_sum_assignment(cost)):
            if cost[i, j] < FORBIDDEN:
                g, rid = goals[j], free[i]
                g.looker, g.look_since = rid, self.now_s
                self._standdown.discard(rid)
                self.events.append(f"{g.goal.goal_id}: {rid} sent to look for its box")

    def _follow_look(self, g: _Goal) -> None:
        """The looker's health: it ends the look when it left, fell silent, stayed lost,
        failed, never took the task, or has looked for ``look_s``."""
        p, rid = self.params, g.looker
        r = self._robot(rid)
        if r.heard_s == -math.inf:  # never heard (e.g. after a restart): a grace
            r.heard_s = self.now_s
        m = r.progress
        mine = m is not None and m.goal_id == g.goal.goal_id and m.stamp >= g.look_since
        why = self._unwell(r)
        if not why:
            if mine and m.phase == "failed":
                why = f"{rid} failed" + (f": {m.reason}" if m.reason else "")
            elif not mine and self.now_s - g.look_since > p.take_s:
                why = f"{rid} has not taken the look"
            elif self.now_s - g.look_since >= p.look_s:
                why = f"{rid} looked for {p.look_s:g} s"
        if why:
            self.events.append(f"{g.goal.goal_id}: look ended: {why}")
            self._end_look(g)
        else:
            g.reason += f"; {rid} looks for it"

    def _unwell(self, r: _Robot) -> str:
        """Why robot ``r`` can work on no goal now: it left, is silent for ``silence_s``, or has
        not known where it is for ``lost_s``; '' when it can."""
        p = self.params
        if r.gone:
            return f"{r.robot_id} left"
        if self.now_s - r.heard_s > p.silence_s:
            return f"{r.robot_id} silent for {self.now_s - r.heard_s:.1f} s"
        if r.bad_since is not None and self.now_s - r.bad_since > p.lost_s:
            return (f"{r.robot_id} {r.pose.localisation if r.pose else 'lost'} for "
                    f"{self.now_s - r.bad_since:.1f} s")
        return ""

    def _end_look(self, g: _Goal) -> None:
        if g.looker:
            g.looked[g.looker] = self.now_s
            self._standdown.add(g.looker)
            g.looker = ""

    def _fail(self, g: _Goal, reason: str) -> None:
        self._dissolve(g)
        self._end(g, "failed", reason)

    def _end(self, g: _Goal, state: str, reason: str) -> None:
        g.state, g.reason, g.ended_s = state, reason, self.now_s
        self.events.append(f"{g.goal.goal_id} {state}" + (f": {reason}" if reason else ""))

    # --- messages --------------------------------------------------------------------------

    def _outputs(self) -> tuple[list[msgs.Task], list[msgs.GoalStatus]]:
        p = self.params
        refresh = self.now_s - self._last_refresh >= p.refresh_s
        if refresh:
            self._last_refresh = self.now_s
        want: dict[str, msgs.Task] = {}
        for g in self._sorted_goals():
            if g.active and g.team:
                try:
                    mine = {rid: self._task(g, rid, slot) for slot, rid in enumerate(g.team)}
                except Exception as e:
                    self._error(f"goal {g.goal.goal_id}: {e!r}")
                    self._fail(g, f"cannot make its tasks: {e}")
                    continue
                want.update(mine)
            elif g.active and g.looker:
                want[g.looker] = self._look_task(g)
        for rid in sorted(self._standdown):
            if rid not in want:
                want[rid] = self._idle(rid)
        self._standdown.clear()
        if refresh:  # a robot still reporting a goal it does not have: stand it down again
            for rid, r in sorted(self.robots.items()):
                if rid not in want and not r.gone and r.progress is not None \
                        and r.progress.goal_id:
                    want[rid] = self._idle(rid)
        tasks = []
        for rid in sorted(want):
            t, last = want[rid], self._sent_tasks.get(rid)
            if refresh or last is None or self._task_changed(last, t):
                t = _restamp(t, self.now_s, self._next_seq())
                tasks.append(t)
                self._sent_tasks[rid] = t
        statuses = []
        for g in self._sorted_goals():
            s = self._status(g)
            key = _status_key(s)
            recent = g.active or self.now_s - g.ended_s <= p.terminal_refresh_s
            if self._sent_status.get(g.goal.goal_id) != key or (refresh and recent):
                statuses.append(replace(s, seq=self._next_seq()))
                self._sent_status[g.goal.goal_id] = key
        return tasks, statuses

    def _task_changed(self, a: msgs.Task, b: msgs.Task) -> bool:
        if (a.goal_id, a.box_id, a.team, a.slot, a.go, a.tolerance_m, a.tolerance_deg,
                len(a.avoid), a.look) != (b.goal_id, b.box_id, b.team, b.slot, b.go,
                                          b.tolerance_m, b.tolerance_deg, len(b.avoid), b.look):
            return True
        if (a.box_size.box_type, a.box_size.length_m, a.box_size.width_m) != \
                (b.box_size.box_type, b.box_size.length_m, b.box_size.width_m):
            return True
        if (a.target.x, a.target.y, a.target.theta) != (b.target.x, b.target.y, b.target.theta):
            return True
        moved = math.hypot(a.box_pose.x - b.box_pose.x, a.box_pose.y - b.box_pose.y)
        turned = abs(math.degrees(math.remainder(a.box_pose.theta - b.box_pose.theta,
                                                 2 * math.pi)))
        return moved >= self.params.box_moved_m or turned >= self.params.box_moved_deg

    def _task(self, g: _Goal, rid: str, slot: int) -> msgs.Task:
        b = self.map[g.box_id]
        return msgs.Task(
            stamp=self.now_s, seq=0, source=self.source, robot_id=rid, goal_id=g.goal.goal_id,
            box_id=g.box_id, box_pose=msgs.Pose2D(x=b.pose.x, y=b.pose.y, theta=b.pose.theta),
            box_size=b.size, target=g.goal.pose, tolerance_m=g.goal.tolerance_m,
            tolerance_deg=g.goal.tolerance_deg, team=g.team, slot=slot, go=g.go,
            avoid=self._wrecks(b))

    def _look_task(self, g: _Goal) -> msgs.Task:
        x, y = g.goal.near
        return msgs.Task(
            stamp=self.now_s, seq=0, source=self.source, robot_id=g.looker,
            goal_id=g.goal.goal_id, box_pose=msgs.Pose2D(x=float(x), y=float(y), theta=0.0),
            target=g.goal.pose, tolerance_m=g.goal.tolerance_m,
            tolerance_deg=g.goal.tolerance_deg, team=(g.looker,), slot=0, go=True, look=True)

    def _wrecks(self, b: msgs.FusedBox) -> tuple[msgs.Pose2D, ...]:
        """The last poses of robots that left, within ``avoid_radius_m`` of box ``b``: a robot
        that died there still stands there (e.g. at the face it pushed)."""
        out = []
        for rid in sorted(self.robots):
            r = self.robots[rid]
            if r.gone and r.pose is not None:
                p = r.pose.pose
                if math.hypot(p.x - b.pose.x, p.y - b.pose.y) <= self.params.avoid_radius_m:
                    out.append(msgs.Pose2D(x=p.x, y=p.y, theta=p.theta))
        return tuple(out[:100])

    def _idle(self, rid: str) -> msgs.Task:
        return msgs.Task(stamp=self.now_s, seq=0, source=self.source, robot_id=rid)

    def _status(self, g: _Goal) -> msgs.GoalStatus:
        m = g.goal
        pose = m.pose if not m.cancel else msgs.Pose2D(x=0.0, y=0.0, theta=0.0)
        return msgs.GoalStatus(
            stamp=max(0.0, self.now_s), seq=self._seq, source=self.source, goal_id=m.goal_id,
            state=g.state, reason=g.reason[:512], box_id=g.box_id,
            pose=pose, tolerance_m=m.tolerance_m, tolerance_deg=m.tolerance_deg,
            robots=g.team, needs_robots=min(1000, g.needs), error_m=g.error_m,
            heading_error_deg=g.heading_error_deg, delivered_s=g.delivered_s)

    # --- helpers ---------------------------------------------------------------------------

    def _robot(self, rid: str) -> _Robot:
        r = self.robots.get(rid)
        if r is None:
            r = self.robots[rid] = _Robot(rid, created_s=self.now_s)
        return r

    def _sorted_goals(self) -> list[_Goal]:
        return [self.goals[k] for k in sorted(self.goals)]

    def _reset(self, stamp: float, last: float) -> bool:
        """``stamp`` is so far before ``last`` that the world must have restarted."""
        return stamp < last - self.params.clock_reset_s

    def _advance_if_reset(self, stamp: float) -> None:
        if self._reset(stamp, self.now_s):
            self._advance(stamp)

    def _advance(self, now: float) -> None:
        """The clock moves to ``now``; a jump back of more than ``clock_reset_s`` (a restarted
        world) shifts every time kept by the same amount, so ages and bars are kept."""
        if self._reset(now, self.now_s):
            self.restart_clock(now)
        self.now_s = max(self.now_s, now)

    def restart_clock(self, now: float) -> None:
        """The world restarted and its clock says ``now``, behind ``now_s``: every time kept
        is shifted by the jump, so ages and bars are kept, and ``now_s`` follows the clock."""
        shift = now - self.now_s
        if shift >= 0.0:
            return
        for g in self.goals.values():
            g.received_s += shift
            g.formed_s += shift
            g.ended_s += shift
            if g.missing_since is not None:
                g.missing_since += shift
            if g.done_since is not None:
                g.done_since += shift
            g.barred = {r: t + shift for r, t in g.barred.items()}
        for r in self.robots.values():
            r.heard_s += shift
            if r.bad_since is not None:
                r.bad_since += shift
        self._last_refresh += shift
        self.events.append(f"sim clock went back {-shift:.1f} s: ages kept")
        self.now_s = now

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _error(self, what: str) -> None:
        self.errors += 1
        self.events.append(f"dispatch error: {what}")


def _restamp(t: msgs.Task, now: float, seq: int) -> msgs.Task:
    return replace(t, stamp=max(0.0, now), seq=seq)


def _status_key(s: msgs.GoalStatus) -> tuple:
    return (s.state, s.reason, s.box_id, s.robots, s.needs_robots, round(s.error_m, 2),
            round(s.heading_error_deg, 1), s.delivered_s)


def _rect(x: float, y: float, th: float, length: float, width: float,
          grow: float = 0.0) -> np.ndarray:
    """The 4 corners of a box footprint (grown by ``grow`` on every side)."""
    c, s = math.cos(th), math.sin(th)
    hl, hw = length / 2 + grow, width / 2 + grow
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    return local @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def _overlap(a: np.ndarray, b: np.ndarray, eps: float = 1e-9) -> bool:
    """Two convex polygons overlap (touching is not overlapping): separating axis test."""
    for poly in (a, b):
        for i in range(len(poly)):
            e = poly[(i + 1) % len(poly)] - poly[i]
            n = np.array([-e[1], e[0]])
            pa, pb = a @ n, b @ n
            if pa.max() <= pb.min() + eps * np.linalg.norm(n) or \
                    pb.max() <= pa.min() + eps * np.linalg.norm(n):
                return False
    return True


def _sigmas(box: msgs.FusedBox) -> tuple[float, float]:
    """The map box's largest position deviation (m) and heading deviation (deg), 1 sigma."""
    P = np.asarray(box.pose.covariance, float).reshape(3, 3)
    if not np.isfinite(P).all():
        return math.inf, math.inf
    pos = float(np.linalg.eigvalsh(0.5 * (P[:2, :2] + P[:2, :2].T)).max())
    return math.sqrt(max(pos, 0.0)), math.degrees(math.sqrt(max(float(P[2, 2]), 0.0)))
