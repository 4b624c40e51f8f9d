"""world_sim.pacing: which robots the world waits for (Pacer) and when wheel commands take effect
(CommandQueue). Closed-form cases first, then a toy world loop with randomly slow robots whose
applied-command sequence must not depend on how slow they were."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

from world_sim.pacing import DEFAULT_LAG_S, FUTURE_S, CommandQueue, Pacer

STEP = 0.01
LAG = 0.04


def grid(k: int) -> float:
    """Sim time of step ``k``, as the world computes it (steps * step_s)."""
    return k * STEP


def paced_robot(rid="r1", stamp=1.0, seq=1, cmd_seq=-1, **kw) -> Pacer:
    """A robot that joined (acked ``stamp`` while the world was there) and is paced; its last
    ack names command ``cmd_seq``."""
    p = Pacer(lag_s=LAG, step_s=STEP, **kw)
    p.alive(rid, True)
    p.ack(rid, seq=seq - (cmd_seq != -1), stamp=stamp, cmd_seq=-1, paced=True)
    assert p.blockers(stamp, 0.0) == []  # joined: within lag of the world
    if cmd_seq != -1:
        p.ack(rid, seq=seq, stamp=stamp, cmd_seq=cmd_seq, paced=True)
    return p


def last_step_from(p: Pacer, k0: int, wall: float = 0.0, k_max: int = 10_000) -> int:
    """Step the toy world from step ``k0`` while nothing blocks; the last step it stepped from."""
    k = k0
    while not p.blockers(grid(k), wall):
        k += 1
        assert k < k_max, "never blocked"
    return k - 1


# --- Pacer: who is waited for --------------------------------------------------------------


def test_defaults():
    p = Pacer()
    assert p.lag_s == DEFAULT_LAG_S == 0.04
    assert p.step_s == 0.01 and p.timeout_s == 5.0
    assert FUTURE_S == 1.0


def test_no_robots_nothing_blocks():
    p = Pacer()
    for t in (0.0, 0.01, 1.0, 1e6):
        assert p.blockers(t, 0.0) == []
    assert p.paced == () and p.stalled == ()


def test_alive_but_never_acked_is_not_waited_for():
    p = Pacer(lag_s=LAG, step_s=STEP)
    p.alive("r1", True)
    assert p.blockers(5.0, 0.0) == []
    assert p.blockers(5.0, 100.0) == []  # not even after a long wall time
    assert p.paced == () and p.stalled == ()
    assert not p.ready("r1")


def test_acked_but_not_alive_is_not_waited_for_until_its_token_appears():
    p = Pacer(lag_s=LAG, step_s=STEP)
    p.ack("r1", seq=1, stamp=0.0, cmd_seq=-1, paced=True)
    assert p.blockers(5.0, 0.0) == []
    assert not p.ready("r1") and p.paced == ()
    p.alive("r1", True)
    assert p.ready("r1") and p.paced == ()  # alive and acked: joining
    assert p.blockers(0.0, 0.0) == []  # the world at its stamp: joined
    assert p.paced == ("r1",)
    assert p.blockers(5.0, 0.0) == ["r1"]


def test_paced_robot_blocks_beyond_the_lag():
    p = paced_robot(stamp=1.0)
    assert p.ready("r1") and p.paced == ("r1",)
    # At or behind the ack, and up to exactly lag_s ahead of it: free to step.
    for k in range(90, 105):
        assert p.blockers(grid(k), 0.0) == [], k
    # One step more than the lag ahead: wait.
    assert p.blockers(grid(105), 0.0) == ["r1"]
    assert p.blockers(grid(150), 0.0) == ["r1"]


def test_world_runs_exactly_lag_ahead_on_the_float_grid():
    # Acks at every grid stamp (with float stamps like 0.1 + 0.2): the world steps from the ack
    # + lag_s and no further, whatever the rounding of k * 0.01.
    p = paced_robot(stamp=0.0, seq=0)
    for k in range(0, 2000, 7):
        p.ack("r1", seq=k + 1, stamp=grid(k), cmd_seq=-1, paced=True)
        assert last_step_from(p, k) == k + round(LAG / STEP), k
    p.ack("r1", seq=10_000, stamp=0.1 + 0.2, cmd_seq=-1, paced=True)
    assert last_step_from(p, 30) == 34


def test_tolerance_is_half_a_step():
    p = paced_robot(stamp=1.0)
    # t - lag - tol <= stamp: with lag 0.04 and tol 0.005, t up to 1.045 passes.
    assert p.blockers(1.0449, 0.0) == []
    assert p.blockers(1.0451, 0.0) == ["r1"]


def test_zero_lag_is_lock_step():
    p = Pacer(lag_s=0.0, step_s=STEP)
    p.alive("r1", True)
    p.ack("r1", seq=1, stamp=grid(30), cmd_seq=-1, paced=True)
    assert last_step_from(p, 0) == 30


def test_several_robots_the_slowest_holds_and_blockers_are_sorted():
    p = Pacer(lag_s=LAG, step_s=STEP)
    for rid, stamp in (("r3", 0.5), ("r1", 0.3), ("r2", 1.0)):
        p.alive(rid, True)
        p.ack(rid, seq=1, stamp=stamp, cmd_seq=-1, paced=True)
    assert p.paced == ()  # joining until the world is within lag of each
    assert p.blockers(grid(30), 0.0) == []
    assert p.paced == ("r1", "r2", "r3")
    assert p.blockers(grid(34), 0.0) == []
    assert p.blockers(grid(35), 0.0) == ["r1"]
    assert p.blockers(grid(60), 0.0) == ["r1", "r3"]
    assert p.blockers(grid(200), 0.0) == ["r1", "r2", "r3"]


def test_ack_naming_a_command_blocks_until_that_command_is_seen():
    p = paced_robot(stamp=1.0, cmd_seq=3)
    assert p.blockers(1.0, 0.0) == ["r1"]  # caught up in time, but command 3 not in yet
    p.command("r1", 2)
    assert p.blockers(1.0, 0.0) == ["r1"]
    p.command("r1", 3)
    assert p.blockers(1.0, 0.0) == []
    p.command("r1", 5)  # a newer command already in: fine
    assert p.blockers(1.0, 0.0) == []


def test_command_seen_before_its_ack_is_fine():
    p = Pacer(lag_s=LAG, step_s=STEP)
    p.alive("r1", True)
    p.command("r1", 0)
    p.ack("r1", seq=1, stamp=1.0, cmd_seq=0, paced=True)
    assert p.blockers(1.0, 0.0) == []


def test_not_paced_never_blocks():
    p = Pacer(lag_s=LAG, step_s=STEP)
    p.alive("r1", True)
    p.ack("r1", seq=1, stamp=0.0, cmd_seq=99, paced=False)
    for t in (0.0, 1.0, 100.0):
        assert p.blockers(t, t * 10) == []
    assert p.ready("r1")  # it can be paced...
    assert p.paced == ()  # ...but is not
    assert p.stalled == ()
    assert p.drain_events() == ["robot r1 not paced"]
    # and it can switch to paced
    p.ack("r1", seq=2, stamp=0.0, cmd_seq=-1, paced=True)
    assert p.drain_events() == ["robot r1 paced"]
    assert p.blockers(1.0, 0.0) == []  # 1 s behind: joining, not waited for
    p.ack("r1", seq=3, stamp=1.0, cmd_seq=-1, paced=True)
    assert p.blockers(1.0, 0.0) == [] and p.paced == ("r1",)  # joined
    assert p.drain_events() == ["robot r1 joined at sim t=1.00 s: waited for from now on"]
    assert p.blockers(1.1, 0.0) == ["r1"]
    p.ack("r1", seq=4, stamp=1.0, cmd_seq=-1, paced=False)
    assert p.blockers(1.1, 0.0) == []
    assert p.drain_events() == ["robot r1 not paced"]


def test_liveliness_lost_forgets_the_robot():
    p = paced_robot(stamp=0.0)
    p.drain_events()
    assert p.blockers(1.0, 0.0) == ["r1"]
    p.alive("r1", False)
    assert p.blockers(1.0, 0.0) == []
    assert p.paced == () and p.stalled == ()
    assert "r1" not in p.robots
    assert not p.ready("r1")
    assert p.drain_events() == ["robot r1 left: no longer paced"]
    p.alive("r1", False)  # again, or for a robot never seen: nothing happens
    p.alive("zz", False)
    assert p.drain_events() == [] and p.robots == {}


def test_a_forgotten_robot_coming_back_starts_afresh():
    p = paced_robot(stamp=0.0, seq=50, cmd_seq=7)
    p.command("r1", 7)
    p.alive("r1", False)
    p.alive("r1", True)
    assert not p.ready("r1")  # needs a new ack
    assert p.blockers(10.0, 0.0) == []
    p.ack("r1", seq=3, stamp=9.99, cmd_seq=-1, paced=True)  # a low seq is fine: new robot
    assert p.ready("r1") and p.blockers(10.0, 0.0) == []


def test_a_robot_joining_behind_the_world_is_not_waited_for_until_it_catches_up():
    """Started late, restarted, or back from a partition: the world is at 30 s, the robot's
    first ack says 12 s and names a command the world never got (sent while cut off). Waiting
    would hold everyone: the robot catches up only from the samples of the world's next steps."""
    p = Pacer(lag_s=LAG, step_s=STEP, timeout_s=5.0)
    p.alive("r1", True)
    p.ack("r1", seq=40, stamp=12.0, cmd_seq=9, paced=True)
    p.drain_events()
    for k in range(3000, 3100):  # the world runs on, no stall reported
        assert p.blockers(grid(k), k * 1.0) == []
    assert p.paced == () and p.stalled == () and p.drain_events() == []
    p.ack("r1", seq=41, stamp=grid(3099), cmd_seq=9, paced=True)  # caught up, command 9 lost
    assert p.blockers(grid(3100), 0.0) == [] and p.paced == ()
    p.command("r1", 10)  # its next command: from now on it is waited for
    assert p.blockers(grid(3100), 0.0) == [] and p.paced == ("r1",)
    assert p.drain_events() == ["robot r1 joined at sim t=31.00 s: waited for from now on"]
    assert p.blockers(grid(3105), 0.0) == ["r1"]


def test_stall_after_timeout_then_no_longer_waited_for():
    p = paced_robot(stamp=1.0, timeout_s=5.0)
    p.drain_events()
    t = 2.0
    assert p.blockers(t, 100.0) == ["r1"]
    assert p.blockers(t, 104.99) == ["r1"]
    assert p.stalled == () and p.paced == ("r1",)
    assert p.drain_events() == []
    assert p.blockers(t, 105.0) == []  # blocking for timeout_s: stalled
    assert p.stalled == ("r1",)
    assert p.paced == ()
    ev = p.drain_events()
    assert len(ev) == 1 and "r1" in ev[0] and "stalled" in ev[0]
    assert "t=1.00" in ev[0]
    # It is not waited for while the world runs on.
    for k in range(201, 400):
        assert p.blockers(grid(k), 105.0 + k) == []
    assert p.drain_events() == []  # the stall is reported once


def test_stalled_robot_rejoins_once_within_lag_again():
    p = paced_robot(stamp=1.0, timeout_s=5.0)
    p.blockers(3.0, 0.0)
    p.blockers(3.0, 5.0)
    assert p.stalled == ("r1",)
    p.drain_events()
    p.ack("r1", seq=2, stamp=2.0, cmd_seq=-1, paced=True)  # acks, but still too far behind
    assert p.blockers(3.0, 6.0) == []
    assert p.stalled == ("r1",)
    p.ack("r1", seq=3, stamp=2.96, cmd_seq=-1, paced=True)  # within lag of the world
    assert p.blockers(3.0, 7.0) == []
    assert p.stalled == () and p.paced == ("r1",)
    ev = p.drain_events()
    assert len(ev) == 1 and "r1" in ev[0] and "caught up" in ev[0]
    # Waited for again, with a fresh timeout.
    assert p.blockers(3.01, 8.0) == ["r1"]
    assert p.blockers(3.01, 12.99) == ["r1"]
    assert p.blockers(3.01, 13.0) == []
    assert p.stalled == ("r1",)


def test_blocking_timer_restarts_when_the_robot_catches_up():
    p = paced_robot(stamp=1.0, timeout_s=5.0)
    assert p.blockers(1.05, 0.0) == ["r1"]
    assert p.blockers(1.05, 4.0) == ["r1"]
    p.ack("r1", seq=2, stamp=1.01, cmd_seq=-1, paced=True)
    assert p.blockers(1.05, 4.5) == []  # caught up: timer cleared
    assert p.blockers(1.06, 4.6) == ["r1"]  # blocks again from 4.6 ...
    assert p.blockers(1.06, 9.5) == ["r1"]  # ... so 5 s later than the first block it still does
    assert p.blockers(1.06, 9.6) == []
    assert p.stalled == ("r1",)


def test_old_acks_are_ignored_but_seq_zero_is_a_restart():
    p = paced_robot(stamp=2.0, seq=5)
    p.ack("r1", seq=3, stamp=1.0, cmd_seq=-1, paced=True)  # older
    p.ack("r1", seq=5, stamp=0.5, cmd_seq=-1, paced=True)  # duplicate seq
    assert p.robots["r1"].stamp == 2.0
    assert p.blockers(grid(204), 0.0) == []
    p.ack("r1", seq=6, stamp=2.5, cmd_seq=-1, paced=True)
    assert p.robots["r1"].stamp == 2.5
    p.ack("r1", seq=0, stamp=0.0, cmd_seq=-1, paced=True)  # the robot restarted
    assert p.robots["r1"].stamp == 0.0 and p.robots["r1"].ack_seq == 0
    assert p.blockers(grid(250), 0.0) == []  # restarted: joining again, not waited for
    assert p.paced == ()
    p.ack("r1", seq=1, stamp=2.5, cmd_seq=-1, paced=True)  # and counts up again from 0
    assert p.robots["r1"].stamp == 2.5
    assert p.blockers(grid(250), 0.0) == [] and p.paced == ("r1",)  # caught up: joined
    assert p.blockers(grid(255), 0.0) == ["r1"]


def test_an_old_ack_does_not_change_pacedness():
    p = paced_robot(stamp=2.0, seq=5)
    p.drain_events()
    p.ack("r1", seq=4, stamp=2.0, cmd_seq=-1, paced=False)
    assert p.paced == ("r1",) and p.drain_events() == []


def test_ack_from_far_in_the_future_blocks():
    # More than FUTURE_S ahead of the world: from another timeline (the world restarted).
    p = paced_robot(stamp=2.0 + 1.2)
    assert p.blockers(2.0, 0.0) == ["r1"]
    p = paced_robot(stamp=2.0 + 0.9)  # ahead, but plausibly the same timeline
    assert p.blockers(2.0, 0.0) == []
    p = paced_robot(stamp=2.0 + FUTURE_S)
    assert p.blockers(2.0, 0.0) == []
    # The future robot stalls like any other, and is then not waited for.
    p = paced_robot(stamp=50.0, timeout_s=1.0)
    assert p.blockers(0.0, 0.0) == ["r1"]
    assert p.blockers(0.0, 1.0) == []
    assert p.stalled == ("r1",)


@pytest.mark.parametrize("lag", [-0.01, -1e-12, math.nan, math.inf, -math.inf])
def test_invalid_lag_raises(lag):
    with pytest.raises(ValueError, match="lag"):
        Pacer(lag_s=lag)


@pytest.mark.parametrize("timeout", [0.0, -1.0, math.nan])
def test_invalid_timeout_raises(timeout):
    with pytest.raises(ValueError, match="timeout"):
        Pacer(timeout_s=timeout)


def test_drain_events_clears():
    p = paced_robot()
    assert p.drain_events() == ["robot r1 paced"]
    assert p.drain_events() == []
    assert p.events == []


# --- CommandQueue ----------------------------------------------------------------------------


def test_command_due_exactly_lag_after_its_stamp():
    q = CommandQueue(lag_s=LAG, step_s=STEP)
    assert q.push("r1", 1.0, 0, 0.1, 0.2, now=1.0)
    for k in range(100, 104):
        assert q.due(grid(k)) == {}, k
    assert q.due(grid(104)) == {"r1": (0.1, 0.2)}
    assert q.due(grid(105)) == {}  # applied once


@pytest.mark.parametrize("k", list(range(0, 3000, 37)) + [1, 2, 3, 29, 30, 70, 999])
def test_due_on_the_step_grid_with_float_stamps(k):
    q = CommandQueue(lag_s=LAG, step_s=STEP)
    # The same stamp reached three ways: grid, accumulated sum, and a decimal-ish sum.
    stamps = [grid(k), sum([STEP] * k), (k // 10) * 0.1 + (k % 10) * 0.01]
    for i, s in enumerate(stamps):
        assert q.push(f"r{i}", s, 0, float(i), 0.0, now=s)
    assert q.due(grid(k + 3)) == {}
    assert q.due(grid(k + 4)) == {f"r{i}": (float(i), 0.0) for i in range(3)}


def test_point_one_plus_point_two():
    q = CommandQueue(lag_s=LAG, step_s=STEP)
    q.push("r1", 0.1 + 0.2, 0, 1.0, 1.0, now=0.3)
    assert q.due(grid(33)) == {}
    assert q.due(grid(34)) == {"r1": (1.0, 1.0)}


def test_newest_by_stamp_then_seq_wins_older_dropped_later_pending():
    q = CommandQueue(lag_s=LAG, step_s=STEP)
    # pushed out of order
    q.push("r1", 0.12, 7, 0.3, 0.3, now=0.2)
    q.push("r1", 0.10, 5, 0.1, 0.1, now=0.2)
    q.push("r1", 0.12, 6, 0.2, 0.2, now=0.2)  # same stamp, lower seq
    q.push("r1", 0.20, 8, 0.8, 0.8, now=0.2)  # later: stays pending
    q.push("r1", 0.11, 9, 0.9, 0.9, now=0.2)  # higher seq but older stamp: stamp wins
    assert q.due(grid(14)) == {"r1": (0.1, 0.1)}
    assert q.due(grid(15)) == {"r1": (0.9, 0.9)}
    assert q.due(grid(16)) == {"r1": (0.3, 0.3)}  # both 0.12 due: (0.12, seq 7) wins
    assert q.due(grid(16)) == {}  # the superseded ones were discarded
    for k in range(17, 24):
        assert q.due(grid(k)) == {}, k
    assert q.due(grid(24)) == {"r1": (0.8, 0.8)}
    assert q.due(grid(1000)) == {}
    assert q._pending == {}


def test_several_due_at_once_stamp_beats_seq_and_seq_breaks_ties():
    q = CommandQueue(lag_s=LAG, step_s=STEP)
    q.push("r1", 0.12, 7, 0.3, 0.3, now=0.2)
    q.push("r1", 0.10, 5, 0.1, 0.1, now=0.2)
    q.push("r1", 0.12, 6, 0.2, 0.2, now=0.2)
    q.push("r1", 0.11, 9, 0.9, 0.9, now=0.2)
    q.push("r1", 0.20, 8, 0.8, 0.8, now=0.2)
    assert q.due(grid(16)) == {"r1": (0.3, 0.3)}
    assert q.due(grid(23)) == {}
    assert q.due(grid(24)) == {"r1": (0.8, 0.8)}


def test_due_catching_up_applies_only_the_newest():
    q = CommandQueue(lag_s=LAG, step_s=STEP)
    for k in range(10):
        q.push("r1", grid(k), k, k / 10, -k / 10, now=grid(k))
    assert q.due(grid(100)) == {"r1": (0.9, -0.9)}
    assert q.due(grid(100)) == {}


def test_robots_are_independent():
    q = CommandQueue(lag_s=LAG, step_s=STEP)
    q.push("r1", 0.10, 0, 1.0, 1.0, now=0.1)
    q.push("r2", 0.12, 0, 2.0, 2.0, now=0.12)
    assert q.due(grid(14)) == {"r1": (1.0, 1.0)}
    assert q.due(grid(15)) == {}
    assert q.due(grid(16)) == {"r2": (2.0, 2.0)}


def test_command_from_far_future_is_refused():
    q = CommandQueue(lag_s=LAG, step_s=STEP)
    assert not q.push("r1", 5.0, 0, 1.0, 1.0, now=2.0)
    assert q.dropped_future == 1
    assert not q.push("r1", 3.0 + 1e-9, 1, 1.0, 1.0, now=2.0)
    assert q.dropped_future == 2
    assert q.push("r1", 3.0, 2, 0.5, 0.5, now=2.0)  # exactly FUTURE_S ahead: accepted
    assert q.push("r1", 2.5, 3, 0.2, 0.2, now=2.0)
    assert q.dropped_future == 2
    assert q.due(grid(1000)) == {"r1": (0.5, 0.5)}
    assert q.due(grid(1000)) == {}


def test_zero_lag_command_due_at_its_stamp():
    q = CommandQueue(lag_s=0.0, step_s=STEP)
    q.push("r1", 0.1 + 0.2, 0, 1.0, 0.0, now=0.3)
    assert q.due(grid(29)) == {}
    assert q.due(grid(30)) == {"r1": (1.0, 0.0)}


# --- the property pacing exists for ------------------------------------------------------------


class FakeRobot:
    """Processes the world's per-step samples in order, each after a random number of loop
    iterations (its load), commands its wheels every ``cmd_every`` samples from what it sensed,
    and acks each sample after publishing what it caused."""

    def __init__(self, rid: str, rng: np.random.Generator, max_delay: int, cmd_every: int,
                 pacer: Pacer, queue: CommandQueue, paced: bool = True) -> None:
        self.rid, self.rng, self.max_delay, self.cmd_every = rid, rng, max_delay, cmd_every
        self.pacer, self.queue, self.paced = pacer, queue, paced
        self.inbox: deque = deque()
        self.busy = 0
        self.n = 0
        self.cmd_seq = -1
        self.ack_seq = 0
        self.integral = 0.0
        pacer.alive(rid, True)
        pacer.ack(rid, seq=0, stamp=0.0, cmd_seq=-1, paced=paced)  # has seen the clock at 0

    def deliver(self, k: int, stamp: float, position: float) -> None:
        self.inbox.append((k, stamp, position))

    def tick(self, world_time: float) -> None:
        """One loop iteration of processing time: maybe finish the current sample (or several)."""
        while self.inbox:
            if self.busy == 0:
                self.busy = int(self.rng.integers(0, self.max_delay + 1))
            if self.busy > 0:
                self.busy -= 1
                if self.busy > 0:
                    return
            k, stamp, position = self.inbox.popleft()
            self.n += 1
            self.integral += position
            if self.n % self.cmd_every == 0:
                # A controller with memory: what it commands depends on everything it sensed.
                left = round(math.sin(position * 3.0) + 0.01 * self.integral, 9)
                right = round(math.cos(position * 2.0) - 0.02 * self.integral, 9)
                self.cmd_seq += 1
                self.queue.push(self.rid, stamp, self.cmd_seq, left, right, now=world_time)
                self.pacer.command(self.rid, self.cmd_seq)
            self.ack_seq += 1
            self.pacer.ack(self.rid, seq=self.ack_seq, stamp=stamp, cmd_seq=self.cmd_seq,
                           paced=self.paced)
            if self.busy == 0 and self.rng.random() < 0.5:
                return


def toy_world(seeds: dict[str, int], max_delay: int, steps: int = 600, paced: bool = True,
              lag_s: float = LAG):
    """World of 1-D robots: position integrates (left + right) / 2. Returns the applied
    (step, robot, command) sequence and the final positions."""
    pacer = Pacer(lag_s=lag_s, step_s=STEP, timeout_s=1e9)
    queue = CommandQueue(lag_s=lag_s, step_s=STEP)
    robots = {rid: FakeRobot(rid, np.random.default_rng(s), max_delay, cmd_every=4, pacer=pacer,
                             queue=queue, paced=paced)
              for rid, s in seeds.items()}
    pos = dict.fromkeys(robots, 0.0)
    speed = dict.fromkeys(robots, 0.0)
    applied = []
    k, wall, waits = 0, 0.0, 0
    while k < steps:
        wall += 0.001
        t = grid(k)
        if pacer.blockers(t, wall):
            waits += 1
        else:
            for rid, (left, right) in sorted(queue.due(t).items()):
                applied.append((k, rid, (left, right)))
                speed[rid] = 0.5 * (left + right)
            for rid in robots:
                pos[rid] += speed[rid] * STEP
            k += 1
            for rid, r in robots.items():
                r.deliver(k, grid(k), pos[rid])
        for r in robots.values():
            r.tick(grid(k))
        assert waits < 100_000
    assert queue.dropped_future == 0
    return applied, pos, waits


def test_paced_run_is_independent_of_robot_delays():
    base, pos0, waits0 = toy_world({"r1": 1, "r2": 2}, max_delay=0)
    assert len(base) > 200  # commands from both robots, applied throughout
    assert {rid for _, rid, _ in base} == {"r1", "r2"}
    for seeds, max_delay in (({"r1": 11, "r2": 12}, 3), ({"r1": 21, "r2": 22}, 9),
                             ({"r1": 31, "r2": 32}, 25)):
        applied, pos, waits = toy_world(seeds, max_delay)
        assert waits > 0  # the world did have to wait for the slow robots
        assert applied == base, max_delay
        assert pos == pos0


def test_commands_take_effect_exactly_lag_after_their_stamp_in_the_loop():
    applied, _, _ = toy_world({"r1": 5}, max_delay=6)
    # r1 commands on every 4th sample; sample j is stamped at step j and its command is applied
    # when the world steps from step j + 4 (the lag): steps 8, 12, 16, ...
    steps = [k for k, _, _ in applied]
    assert len(steps) > 100
    assert steps == [8 + 4 * i for i in range(len(steps))]


def test_without_pacing_the_run_depends_on_the_delays():
    # The control experiment: the same robots, not paced, give a different run.
    base, _, _ = toy_world({"r1": 1, "r2": 2}, max_delay=0, paced=False)
    slow, _, _ = toy_world({"r1": 21, "r2": 22}, max_delay=9, paced=False)
    assert slow != base
