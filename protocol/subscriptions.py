"""What each boxpush process subscribes to: key expressions and the message each key kind carries.

One table, :data:`SUBSCRIPTIONS`, by process role. tests/protocol/test_subscriptions.py holds it
against the processes' own code: it builds each node (world_sim/node.py, robots/node.py,
coordinator/node.py with its dispatcher, viewer/view.py's feed) on a fake session that records
every subscriber declared, checks that the expressions are the table's, and hands every
subscriber a bad payload on a key of every kind it matches: the node must count it under the
table's schema for that kind, and ignore the kinds the table does not list. The fuzz benchmark
(bench/fuzz.py) publishes at every entry.

Liveliness subscribers (no payloads) and queryables are not listed; ``boxpush record`` reads
``boxpush/<fleet>/**`` without decoding (recording/record.py), so it is not listed either.

Templates use ``{fleet}`` and ``{id}`` (the process's own robot id). Pure: no zenoh.
"""

from __future__ import annotations

from dataclasses import dataclass

from . import keys
from . import messages as m


@dataclass(frozen=True)
class Subscription:
    """One subscriber: ``expr`` (a template), the message type of each key kind it decodes
    (other kinds it matches are ignored undecoded), ``latest_only`` when it reads through a
    ring buffer that keeps the newest samples and drops older ones under a burst (so it counts
    at most what was sent), ``flag`` when only a process started with that option has it."""

    expr: str
    kinds: tuple[tuple[str, type[m.Message]], ...]
    latest_only: bool = False
    flag: str = ""

    def key_expr(self, fleet: str, ident: str | None = None) -> str:
        return self.expr.format(fleet=fleet, id=ident or "{id}")

    def schema_of(self, kind: str) -> str | None:
        for k, cls in self.kinds:
            if k == kind:
                return cls.SCHEMA
        return None


_F = "boxpush/{fleet}"

SUBSCRIPTIONS: dict[str, tuple[Subscription, ...]] = {
    "world": (
        Subscription(f"{_F}/robots/*/cmd", (("cmd", m.WheelCommand),)),
        Subscription(f"{_F}/robots/*/ack", (("ack", m.SensorAck),)),
        Subscription(f"{_F}/world/test/teleport", (("teleport", m.Teleport),),
                     flag="--test-commands"),
    ),
    "robot": (
        Subscription(f"{_F}/world/robots/{{id}}/*", (
            ("encoders", m.Encoders), ("scan", m.Scan), ("camera", m.CameraFrame),
            ("tick", m.Clock))),
        Subscription(f"{_F}/tasks/{{id}}", (("task_order", m.Task),)),
        Subscription(f"{_F}/map/boxes/*", (("map_box", m.FusedBox),)),
        Subscription(f"{_F}/robots/*/pose", (("pose", m.RobotPose),)),
        Subscription(f"{_F}/robots/*/task", (("task", m.TaskProgress),)),
    ),
    "coordinator": (
        Subscription(f"{_F}/robots/*/*", (
            ("boxes", m.BoxObservations), ("ack", m.SensorAck), ("task", m.TaskProgress),
            ("pose", m.RobotPose))),
        Subscription(f"{_F}/world/clock", (("clock", m.Clock),)),
        Subscription(f"{_F}/goals/*", (("goal", m.Goal),)),
    ),
    "view": (
        Subscription(f"{_F}/world/clock", (("clock", m.Clock),)),
        Subscription(f"{_F}/robots/*/pose", (("pose", m.RobotPose),)),
        Subscription(f"{_F}/robots/*/status", (("status", m.RobotStatus),)),
        Subscription(f"{_F}/robots/*/task", (("task", m.TaskProgress),)),
        Subscription(f"{_F}/map", (("map", m.BoxMap),)),
        Subscription(f"{_F}/map/boxes/*", (("map_box", m.FusedBox),)),
        Subscription(f"{_F}/goals/*/status", (("goal_status", m.GoalStatus),)),
        Subscription(f"{_F}/world/robots/*/scan", (("scan", m.Scan),)),
        Subscription(f"{_F}/world/robots/*/camera", (("camera", m.CameraFrame),),
                     latest_only=True),
    ),
}


def subscriptions(role: str, flags: frozenset[str] | set[str] = frozenset()
                  ) -> tuple[Subscription, ...]:
    """The role's subscribers, with those its ``flags`` turn on."""
    return tuple(s for s in SUBSCRIPTIONS[role] if not s.flag or s.flag in flags)


def example_key(kind: str, fleet: str, robot_id: str = "r1", name: str = "fuzz") -> str:
    """A concrete key of ``kind`` (protocol.keys.parse kinds): ``robot_id`` where a robot id
    goes, ``name`` for a box or goal id."""
    builders = {
        "clock": lambda: keys.clock(fleet), "truth": lambda: keys.truth(fleet),
        "teleport": lambda: keys.teleport(fleet),
        "map": lambda: keys.map_(fleet), "map_box": lambda: keys.map_box(fleet, name),
        "goal": lambda: keys.goal(fleet, name),
        "goal_status": lambda: keys.goal_status(fleet, name),
        "task_order": lambda: keys.task(fleet, robot_id),
    }
    if kind in keys.WORLD_ROBOT_TOPICS:
        return keys.world_robot(fleet, robot_id, kind)
    if kind in keys.ROBOT_TOPICS:
        return keys.robot(fleet, robot_id, kind)
    return builders[kind]()


PAYLOAD_KINDS = ("clock", "truth", "teleport", *keys.WORLD_ROBOT_TOPICS, *keys.ROBOT_TOPICS,
                 "map", "map_box", "goal", "goal_status", "task_order")


def matches(expr: str, key: str) -> bool:
    """Whether the concrete ``key`` is in ``expr`` (``*`` is one whole chunk; the table uses
    no other wildcard)."""
    e, k = expr.split("/"), key.split("/")
    return len(e) == len(k) and all(a == "*" or a == b for a, b in zip(e, k))


@dataclass(frozen=True)
class Receiver:
    """A process that decodes a key: ``name`` (e.g. ``robot-r1``), the ``schema`` it counts a
    bad payload under, and whether it reads through a ring buffer."""

    name: str
    schema: str
    latest_only: bool


def receivers(key: str, fleet: str, processes: dict[str, tuple[str, str | None, frozenset]]
              ) -> list[Receiver]:
    """Who decodes a payload on ``key``: ``processes`` maps a name to (role, its id, its
    flags). Each receiver counts a bad payload there once."""
    kind = keys.parse(key).kind
    out = []
    for name, (role, ident, flags) in processes.items():
        for s in subscriptions(role, flags):
            schema = s.schema_of(kind)
            if schema is not None and matches(s.key_expr(fleet, ident), key):
                out.append(Receiver(name, schema, s.latest_only))
    return out
