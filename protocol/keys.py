"""Zenoh key expressions of boxpush: builders and a parser.

Every key lives under ``boxpush/<fleet>/`` with no leading slash (docs/protocol.md is the
contract). Names (fleet, robot ids, box ids, roles) are single chunks of letters, digits, ``_``
and ``-``: anything that would make an invalid key or a wildcard (``*``, ``$``, ``?``, ``#``,
``/``, spaces, an empty string) is rejected with :class:`KeyError_`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "boxpush"
DEFAULT_FLEET = "default"
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_-]{0,63}$")

ROLES = ("router", "world", "robot", "coordinator")
STATS_ROLES = ("world", "robot", "coordinator", "view")
WORLD_ROBOT_TOPICS = ("encoders", "scan", "camera", "tick")
ROBOT_TOPICS = ("cmd", "pose", "boxes", "status", "ack", "task")


class KeyError_(ValueError):
    """A name that cannot be part of a boxpush key, or a key that is not a boxpush key."""


def check_name(name: str, what: str = "name") -> str:
    """Return ``name`` if it is a valid single key chunk, else raise :class:`KeyError_`."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise KeyError_(
            f"invalid {what} {name!r}: use 1-64 letters, digits, '_' or '-' "
            "(no '/', wildcards '*' '$' '?' '#', or spaces; not starting with '-')"
        )
    return name


def _prefix(fleet: str) -> str:
    return f"{ROOT}/{check_name(fleet, 'fleet name')}"


# --- world ---------------------------------------------------------------------------------


def clock(fleet: str = DEFAULT_FLEET) -> str:
    return f"{_prefix(fleet)}/world/clock"


def truth(fleet: str = DEFAULT_FLEET) -> str:
    return f"{_prefix(fleet)}/world/truth"


def teleport(fleet: str = DEFAULT_FLEET) -> str:
    """Test commands to the world: a Teleport (heard only by a world run with
    ``--test-commands``)."""
    return f"{_prefix(fleet)}/world/test/teleport"


def world_robot(fleet: str, robot_id: str, topic: str) -> str:
    """``boxpush/<fleet>/world/robots/<id>/<topic>`` for topic in encoders, scan, camera, tick."""
    if topic not in WORLD_ROBOT_TOPICS:
        raise KeyError_(f"unknown world robot topic {topic!r}; one of {WORLD_ROBOT_TOPICS}")
    return f"{_prefix(fleet)}/world/robots/{check_name(robot_id, 'robot id')}/{topic}"


def encoders(fleet: str, robot_id: str) -> str:
    return world_robot(fleet, robot_id, "encoders")


def scan(fleet: str, robot_id: str) -> str:
    return world_robot(fleet, robot_id, "scan")


def camera(fleet: str, robot_id: str) -> str:
    return world_robot(fleet, robot_id, "camera")


def tick(fleet: str, robot_id: str) -> str:
    """The world's Clock for one robot, after every step and after that robot's samples."""
    return world_robot(fleet, robot_id, "tick")


def cameras_all(fleet: str) -> str:
    """Every robot's camera frames."""
    return f"{_prefix(fleet)}/world/robots/*/camera"


def world_robot_all(fleet: str, robot_id: str) -> str:
    """Every world topic of one robot (one subscriber keeps their order)."""
    return f"{_prefix(fleet)}/world/robots/{check_name(robot_id, 'robot id')}/*"


# --- robots --------------------------------------------------------------------------------


def robot(fleet: str, robot_id: str, topic: str) -> str:
    """``boxpush/<fleet>/robots/<id>/<topic>`` for topic in cmd, pose, boxes, status, ack."""
    if topic not in ROBOT_TOPICS:
        raise KeyError_(f"unknown robot topic {topic!r}; one of {ROBOT_TOPICS}")
    return f"{_prefix(fleet)}/robots/{check_name(robot_id, 'robot id')}/{topic}"


def cmd(fleet: str, robot_id: str) -> str:
    return robot(fleet, robot_id, "cmd")


def pose(fleet: str, robot_id: str) -> str:
    return robot(fleet, robot_id, "pose")


def boxes(fleet: str, robot_id: str) -> str:
    return robot(fleet, robot_id, "boxes")


def status(fleet: str, robot_id: str) -> str:
    return robot(fleet, robot_id, "status")


def ack(fleet: str, robot_id: str) -> str:
    """A robot's SensorAck: the newest world clock it has fully processed."""
    return robot(fleet, robot_id, "ack")


def all_robots(fleet: str, topic: str) -> str:
    """Subscriber expression for one topic of every robot: ``boxpush/<fleet>/robots/*/<topic>``."""
    if topic not in ROBOT_TOPICS:
        raise KeyError_(f"unknown robot topic {topic!r}; one of {ROBOT_TOPICS}")
    return f"{_prefix(fleet)}/robots/*/{topic}"


def all_robots_all(fleet: str) -> str:
    """Every topic of every robot: ``boxpush/<fleet>/robots/*/*`` (one subscriber keeps the
    order of each robot's topics)."""
    return f"{_prefix(fleet)}/robots/*/*"


# --- coordinator ---------------------------------------------------------------------------


def map_(fleet: str = DEFAULT_FLEET) -> str:
    """The whole map snapshot (published on change, queryable)."""
    return f"{_prefix(fleet)}/map"


def map_box(fleet: str, box_id: str) -> str:
    return f"{_prefix(fleet)}/map/boxes/{check_name(box_id, 'box id')}"


def all_map_boxes(fleet: str = DEFAULT_FLEET) -> str:
    return f"{_prefix(fleet)}/map/boxes/*"


# --- goals and tasks -----------------------------------------------------------------------


def goal(fleet: str, goal_id: str) -> str:
    """A user's Goal: ``boxpush/<fleet>/goals/<goal_id>``."""
    return f"{_prefix(fleet)}/goals/{check_name(goal_id, 'goal id')}"


def all_goals(fleet: str = DEFAULT_FLEET) -> str:
    return f"{_prefix(fleet)}/goals/*"


def goal_status(fleet: str, goal_id: str) -> str:
    """A goal's GoalStatus (put by the dispatcher, queryable): ``goals/<goal_id>/status``."""
    return f"{_prefix(fleet)}/goals/{check_name(goal_id, 'goal id')}/status"


def all_goal_status(fleet: str = DEFAULT_FLEET) -> str:
    return f"{_prefix(fleet)}/goals/*/status"


def task(fleet: str, robot_id: str) -> str:
    """The dispatcher's Task for one robot: ``boxpush/<fleet>/tasks/<robot_id>``."""
    return f"{_prefix(fleet)}/tasks/{check_name(robot_id, 'robot id')}"


# --- liveliness ----------------------------------------------------------------------------


def alive(fleet: str, role: str, ident: str) -> str:
    if role not in ROLES:
        raise KeyError_(f"unknown role {role!r}; one of {ROLES}")
    return f"{_prefix(fleet)}/alive/{role}/{check_name(ident, 'id')}"


def all_alive(fleet: str = DEFAULT_FLEET, role: str | None = None) -> str:
    if role is None:
        return f"{_prefix(fleet)}/alive/**"
    if role not in ROLES:
        raise KeyError_(f"unknown role {role!r}; one of {ROLES}")
    return f"{_prefix(fleet)}/alive/{role}/*"


# --- process statistics ----------------------------------------------------------------------


def stats(fleet: str, role: str, ident: str) -> str:
    """A process's counters, answered to ``get`` (JSON; protocol/session.py serve_stats):
    ``boxpush/<fleet>/stats/<role>/<id>``."""
    if role not in STATS_ROLES:
        raise KeyError_(f"unknown stats role {role!r}; one of {STATS_ROLES}")
    return f"{_prefix(fleet)}/stats/{role}/{check_name(ident, 'id')}"


def all_stats(fleet: str = DEFAULT_FLEET) -> str:
    return f"{_prefix(fleet)}/stats/*/*"


def everything(fleet: str = DEFAULT_FLEET) -> str:
    return f"{_prefix(fleet)}/**"


# --- parsing -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ParsedKey:
    """A boxpush key taken apart.

    ``kind`` is one of: ``clock``, ``truth``, ``teleport``, ``encoders``, ``scan``, ``camera``,
    ``tick``, ``cmd``, ``pose``, ``boxes``, ``status``, ``ack``, ``task`` (a robot's TaskProgress),
    ``map``, ``map_box``, ``goal``, ``goal_status``, ``task_order`` (the dispatcher's Task),
    ``alive``, ``stats``.
    ``ident``
    is the robot id, box id or liveliness id where the key has one; ``role`` is set for
    liveliness keys.
    """

    fleet: str
    kind: str
    ident: str | None = None
    role: str | None = None


def parse(key: str) -> ParsedKey:
    """Parse a concrete boxpush key (no wildcards); raise :class:`KeyError_` if it is not one."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise KeyError_(f"not a boxpush key: {key!r}")
    for i, p in enumerate(parts[1:], start=1):
        check_name(p, f"key chunk {i}")
    fleet, rest = parts[1], parts[2:]
    match rest:
        case ["world", "clock"]:
            return ParsedKey(fleet, "clock")
        case ["world", "truth"]:
            return ParsedKey(fleet, "truth")
        case ["world", "test", "teleport"]:
            return ParsedKey(fleet, "teleport")
        case ["world", "robots", rid, topic] if topic in WORLD_ROBOT_TOPICS:
            return ParsedKey(fleet, topic, rid)
        case ["robots", rid, topic] if topic in ROBOT_TOPICS:
            return ParsedKey(fleet, topic, rid)
        case ["map"]:
            return ParsedKey(fleet, "map")
        case ["map", "boxes", bid]:
            return ParsedKey(fleet, "map_box", bid)
        case ["goals", gid]:
            return ParsedKey(fleet, "goal", gid)
        case ["goals", gid, "status"]:
            return ParsedKey(fleet, "goal_status", gid)
        case ["tasks", rid]:
            return ParsedKey(fleet, "task_order", rid)
        case ["alive", role, ident] if role in ROLES:
            return ParsedKey(fleet, "alive", ident, role)
        case ["stats", role, ident] if role in STATS_ROLES:
            return ParsedKey(fleet, "stats", ident, role)
    raise KeyError_(f"unknown boxpush key: {key!r}")
