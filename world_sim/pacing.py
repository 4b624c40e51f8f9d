"""Back-pressured stepping: the world waits for its paced robots, and applies their wheel
commands at a fixed sim delay. No zenoh and no clock reads here: the node passes wall times in.

The contract (docs/design.md, Time):

* The world publishes a Clock after every step, after that step's samples. A robot acks
  (SensorAck) the newest Clock it has fully processed, after publishing whatever that caused.
* Before stepping from ``t`` the world needs, from every *paced* robot (alive, acking with
  ``paced``, not stalled), an ack ``>= t - lag_s`` and the wheel command the ack names
  (``cmd_seq``). So it never runs more than ``lag_s`` ahead of a paced robot.
* A command stamped ``s`` (the sensor time it was computed for) takes effect at ``s + lag_s``:
  with the wait above, every such command has arrived by then, however slow the robot. A run
  is therefore a function of the scenario, the seed and ``lag_s``, not of the machine's load.
* A paced robot that blocks the world for ``timeout_s`` wall seconds is *stalled*: reported and
  no longer waited for, until an ack puts it back within ``lag_s``. A robot whose liveliness
  token goes away is forgotten.
* A robot *joins* with its first ack (or an ack with seq 0: it restarted): it is waited for only
  once an ack puts it within ``lag_s`` of the world. A robot that comes while the world runs
  (started late, restarted, back from a partition, or acking from before a restarted world)
  cannot catch up while the world waits for it, since the world publishes the next samples and
  tick only after its next step; it would hold everyone for ``timeout_s``. At the start
  (``--await``) every robot acks the world's first stamp and is paced from the first step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

FUTURE_S = 1.0  # an ack or command this far ahead of the world is from another timeline
DEFAULT_LAG_S = 0.04  # one control period: robots command their wheels at 25 Hz


@dataclass
class _Robot:
    alive: bool = False
    acked: bool = False  # has sent at least one ack
    paced: bool = False
    stamp: float = -math.inf  # newest clock the robot fully processed
    ack_seq: int = -1
    cmd_seq_acked: int = -1  # the command the last ack says was published before it
    cmd_seq_seen: int = -1  # the last command the world received
    stalled: bool = False
    joining: bool = True  # acked, but not yet within lag of the world: not waited for
    behind: bool = False  # seen behind the world while joining (its catching up is logged)
    blocking_since: float | None = None  # wall time this robot started holding the world


@dataclass
class Pacer:
    """Which robots the world must wait for before its next step."""

    lag_s: float = DEFAULT_LAG_S
    timeout_s: float = 5.0
    step_s: float = 0.01
    robots: dict[str, _Robot] = field(default_factory=dict)
    events: list[str] = field(default_factory=list)  # what changed, for the log

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lag_s) and self.lag_s >= 0):
            raise ValueError(f"pace lag must be >= 0 s, got {self.lag_s!r}")
        if not self.timeout_s > 0:
            raise ValueError(f"pace timeout must be > 0 s, got {self.timeout_s!r}")

    def _get(self, rid: str) -> _Robot:
        return self.robots.setdefault(rid, _Robot())

    # --- inputs --------------------------------------------------------------------------

    def alive(self, rid: str, up: bool) -> None:
        if up:
            self._get(rid).alive = True
        elif rid in self.robots:
            if self.robots[rid].paced:
                self.events.append(f"robot {rid} left: no longer paced")
            del self.robots[rid]

    def ack(self, rid: str, seq: int, stamp: float, cmd_seq: int, paced: bool) -> None:
        r = self._get(rid)
        if r.acked and seq <= r.ack_seq and seq != 0:  # an old ack; seq 0: a restarted robot
            return
        if not r.acked or r.paced != paced:
            self.events.append(f"robot {rid} {'paced' if paced else 'not paced'}")
        if seq == 0 and r.acked:  # restarted: joins again
            r.joining, r.stalled, r.blocking_since = True, False, None
        r.acked, r.paced, r.ack_seq = True, paced, seq
        r.stamp, r.cmd_seq_acked = stamp, cmd_seq

    def command(self, rid: str, seq: int) -> None:
        self._get(rid).cmd_seq_seen = seq

    # --- the question ---------------------------------------------------------------------

    def _ready(self, r: _Robot, t: float) -> bool:
        tol = 0.5 * self.step_s
        caught_up = t - self.lag_s - tol <= r.stamp <= t + FUTURE_S
        return caught_up and r.cmd_seq_seen >= r.cmd_seq_acked

    def blockers(self, t: float, now_wall: float) -> list[str]:
        """Robots that the world, at sim time ``t``, must hear from before it steps. A robot
        blocking longer than ``timeout_s`` wall seconds becomes stalled and stops blocking."""
        out = []
        for rid in sorted(self.robots):
            r = self.robots[rid]
            if not (r.alive and r.acked and r.paced):
                continue
            if self._ready(r, t):
                r.blocking_since = None
                if r.joining:
                    r.joining = False
                    if r.behind:
                        self.events.append(f"robot {rid} joined at sim t={t:.2f} s: waited for "
                                           "from now on")
                if r.stalled:
                    r.stalled = False
                    self.events.append(f"robot {rid} caught up: paced again")
                continue
            if r.joining:
                r.behind = True
                continue
            if r.stalled:
                continue
            if r.blocking_since is None:
                r.blocking_since = now_wall
            if now_wall - r.blocking_since >= self.timeout_s:
                r.stalled = True
                r.blocking_since = None
                self.events.append(f"robot {rid} stalled: no progress for {self.timeout_s:g} s "
                                   f"(wall), no longer waited for (acked sim t={r.stamp:.2f} s)")
                continue
            out.append(rid)
        return out

    def ready(self, rid: str) -> bool:
        """Alive and has acked at least once (the world can pace it)."""
        r = self.robots.get(rid)
        return r is not None and r.alive and r.acked

    @property
    def paced(self) -> tuple[str, ...]:
        return tuple(sorted(k for k, r in self.robots.items()
                            if r.alive and r.acked and r.paced and not r.stalled
                            and not r.joining))

    @property
    def stalled(self) -> tuple[str, ...]:
        return tuple(sorted(k for k, r in self.robots.items() if r.alive and r.stalled))

    def drain_events(self) -> list[str]:
        out, self.events = self.events, []
        return out


@dataclass(frozen=True)
class _Command:
    stamp: float
    seq: int
    left_m_s: float
    right_m_s: float


@dataclass
class CommandQueue:
    """Wheel commands held until their effect time, ``stamp + lag_s``."""

    lag_s: float = DEFAULT_LAG_S
    step_s: float = 0.01
    _pending: dict[str, list[_Command]] = field(default_factory=dict)
    dropped_future: int = 0

    def push(self, rid: str, stamp: float, seq: int, left_m_s: float, right_m_s: float,
             now: float) -> bool:
        """Queue a command; False (and counted) if it is stamped far in the world's future,
        i.e. computed on another timeline before a world restart."""
        if stamp > now + FUTURE_S:
            self.dropped_future += 1
            return False
        self._pending.setdefault(rid, []).append(_Command(stamp, seq, left_m_s, right_m_s))
        return True

    def pending(self) -> int:
        """Commands queued, every robot together."""
        return sum(len(c) for c in self._pending.values())

    def due(self, now: float) -> dict[str, tuple[float, float]]:
        """Per robot, the newest command whose effect time has come at sim time ``now``
        (stepping from ``now`` on); older ones it supersedes are discarded."""
        cut = now - self.lag_s + 0.5 * self.step_s
        out = {}
        for rid, cmds in list(self._pending.items()):
            ready = [c for c in cmds if c.stamp <= cut]
            if not ready:
                continue
            last = max(ready, key=lambda c: (c.stamp, c.seq))
            out[rid] = (last.left_m_s, last.right_m_s)
            rest = [c for c in cmds if c.stamp > cut]
            if rest:
                self._pending[rid] = rest
            else:
                del self._pending[rid]
        return out
