"""``boxpush goal put|list|cancel``: ask the fleet to move a box, see the goals, withdraw one.

::

    boxpush goal put g1 --near 3 2 --pose 5.5 2 --heading-deg 90   # the box now near (3, 2)
    boxpush goal put g2 --box t3 --pose 7 4.5 --tolerance-m 0.1    # map box t3
    boxpush goal list [--json]                                     # every goal's GoalStatus
    boxpush goal cancel g1
    boxpush goal load scenarios/push.toml                          # a scenario's [[goals]]

``put`` puts a ``Goal`` on ``goals/<ID>`` (docs/protocol.md, Goals): the box by its map id
(``--box``) or by a point it is near now (``--near X Y``, within ``--near-radius-m``), exactly one
of the two; the target ``--pose X Y`` (map, m) with ``--heading-deg`` (default 0;
``--tolerance-deg 180`` accepts any heading). ``cancel`` puts a Goal with ``cancel`` set. ``load SCENARIO`` puts every ``[[goals]]`` of a
scenario file, each naming its box by where the scenario starts it (what ``boxpush fleet`` and
the compose service ``goals`` do at start). All three
wait up to ``--timeout`` seconds for the coordinator's dispatcher (a coordinator's liveliness
token and a subscriber: a mere reader of every key is not enough) and put the goal anyway; they
exit 0 when it was there, 1 when it was not. ``list`` gets
``goals/*/status`` and prints one row per goal (id, state, box, robots, errors, reason); it exits
1 when nobody answered and no coordinator is alive. A bad argument is one line on stderr and
exit code 2 (never a traceback).

The tool has no sim clock: its Goals carry ``stamp`` 0, ``source`` ``goal-cli`` and ``seq`` the
wall clock in microseconds, so a later command's Goal has the larger seq.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import zenoh

from protocol import codec, keys
from protocol import messages as m
from protocol.errors import SetupError
from protocol.frames import wrap_angle
from protocol.schema import FieldError
from protocol.session import MessagePublisher, add_zenoh_arguments, config_from_args, open_session

from .format import to_jsonable

SOURCE = "goal-cli"

# A Goal's field -> the option that sets it (for errors).
OPTION_OF = {"goal_id": "ID", "box_id": "--box", "near": "--near", "near_radius_m": "--near-radius-m",
             "pose": "--pose", "pose.x": "--pose X", "pose.y": "--pose Y",
             "pose.theta": "--heading-deg", "tolerance_m": "--tolerance-m",
             "tolerance_deg": "--tolerance-deg"}


def _name(what: str):
    def check(s: str) -> str:
        try:
            return keys.check_name(s, what)
        except keys.KeyError_ as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    check.__name__ = what  # argparse names the type in its messages
    return check


def _number(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {s!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {s!r}")
    return v


def _seconds(s: str) -> float:
    v = _number(s)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected seconds >= 0, got {s!r}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    fmt = parser.formatter_class
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    put = sub.add_parser("put", formatter_class=fmt, help="ask for a box to be moved",
                         description="Put a Goal on goals/ID: move one box (by map id or by a "
                                     "point it is near now) to a target pose.")
    put.add_argument("goal_id", metavar="ID", type=_name("goal id"), help="goal id (a key chunk)")
    which = put.add_mutually_exclusive_group(required=True)
    which.add_argument("--box", metavar="MAPID", type=_name("box id"), dest="box_id",
                       help="the map box id (see `boxpush map`)")
    which.add_argument("--near", nargs=2, type=_number, metavar=("X", "Y"),
                       help="the box whose map centre is nearest this point (map, m)")
    put.add_argument("--near-radius-m", type=_number, default=0.5, metavar="M",
                     help="how far from --near the box may be")
    put.add_argument("--pose", nargs=2, type=_number, metavar=("X", "Y"), required=True,
                     help="target of the box centre (map, m)")
    put.add_argument("--heading-deg", type=_number, default=0.0, metavar="D",
                     help="target heading of the box x axis (map, degrees, CCW from x)")
    put.add_argument("--tolerance-m", type=_number, default=0.05, metavar="T", help="position tolerance")
    put.add_argument("--tolerance-deg", type=_number, default=5.0, metavar="A",
                     help="heading tolerance (180: any heading)")

    ls = sub.add_parser("list", formatter_class=fmt, help="every goal's status",
                        description="Get goals/*/status and print one row per goal.")
    ls.add_argument("--json", action="store_true", help="the GoalStatus messages as a JSON list")

    cancel = sub.add_parser("cancel", formatter_class=fmt, help="withdraw a goal",
                            description="Put a Goal with cancel set on goals/ID.")
    cancel.add_argument("goal_id", metavar="ID", type=_name("goal id"), help="goal id")

    load = sub.add_parser("load", formatter_class=fmt, help="put a scenario's [[goals]]",
                          description="Put every [[goals]] entry of a scenario file, the box "
                                      "named by where the scenario starts it.")
    load.add_argument("scenario", metavar="SCENARIO", help="scenario TOML file")

    for p in (put, ls, cancel, load):
        p.add_argument("--timeout", type=_seconds, default=3.0, metavar="S",
                       help="seconds to wait for the dispatcher")
        add_zenoh_arguments(p, identity="goals")


def goal_from_args(args: argparse.Namespace, seq: int | None = None) -> m.Goal:
    """The Goal that ``put`` or ``cancel`` sends; SetupError naming the option if invalid."""
    seq = time.time_ns() // 1000 if seq is None else seq
    head = dict(stamp=0.0, seq=seq, source=SOURCE, goal_id=args.goal_id)
    try:
        if args.action == "cancel":
            return m.Goal(**head, pose=m.Pose2D(x=0.0, y=0.0, theta=0.0), cancel=True)
        return m.Goal(**head, box_id=args.box_id or "", near=tuple(args.near or ()),
                      near_radius_m=args.near_radius_m,
                      pose=m.Pose2D(x=args.pose[0], y=args.pose[1],
                                    theta=wrap_angle(math.radians(args.heading_deg))),
                      tolerance_m=args.tolerance_m, tolerance_deg=args.tolerance_deg)
    except FieldError as e:
        option = OPTION_OF.get(e.path, OPTION_OF.get(e.path.partition(".")[0], e.path))
        raise SetupError(f"{option}: {e.problem}") from None


def describe(goal: m.Goal) -> str:
    if goal.cancel:
        return f"cancel goal {goal.goal_id}"
    box = goal.box_id or (f"the box near ({goal.near[0]:g}, {goal.near[1]:g}) "
                          f"within {goal.near_radius_m:g} m")
    p = goal.pose
    return (f"goal {goal.goal_id}: {box} to ({p.x:g}, {p.y:g}) heading "
            f"{math.degrees(p.theta):g} deg, within {goal.tolerance_m:g} m and "
            f"{goal.tolerance_deg:g} deg")


def put_goal(session: zenoh.Session, fleet: str, goal: m.Goal, timeout_s: float) -> bool:
    """Put ``goal`` on ``goals/<id>``, after waiting up to ``timeout_s`` for a coordinator to be
    alive and for a subscriber; whether both were there. A subscriber alone is not enough: a
    recorder or any reader of ``boxpush/<fleet>/**`` matches too, and a goal put before the
    dispatcher listens is lost. The dispatcher subscribes before its coordinator declares its
    liveliness token, so a live token means the goal reaches it."""
    pub = MessagePublisher(session, keys.goal(fleet, goal.goal_id), m.Goal,
                           congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        deadline = time.monotonic() + timeout_s
        ready = False
        while not ready and time.monotonic() < deadline:
            ready = pub.matched and bool(coordinators_alive(
                session, fleet, max(0.05, min(0.5, deadline - time.monotonic()))))
            if not ready:
                time.sleep(0.02)
        pub.put(goal)
        return ready
    finally:
        pub.undeclare()


def put_goals(session: zenoh.Session, fleet: str, scenario, timeout_s: float = 30.0) -> int:
    """Put every goal of ``scenario`` (a Scenario); each waits up to ``timeout_s`` for the
    dispatcher (:func:`put_goal`). The number put while it was there."""
    from world_sim.scenario import goal_message

    heard = 0
    for i, g in enumerate(scenario.goals):
        heard += put_goal(session, fleet, goal_message(g, scenario, 0.0, time.time_ns() // 1000
                                                        + i, SOURCE), timeout_s)
    return heard


def query_goals(session: zenoh.Session, fleet: str, timeout_s: float,
                errors: list[str] | None = None) -> list[m.GoalStatus]:
    """Every GoalStatus answered on ``goals/*/status``, one per goal (the newest by stamp, then
    seq), sorted by id. Replies that do not decode, or whose goal id is not their key's, are
    left out and described in ``errors``."""
    errors = [] if errors is None else errors
    out: dict[str, m.GoalStatus] = {}
    for reply in session.get(keys.all_goal_status(fleet), timeout=timeout_s,
                             consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is None:
            try:
                errors.append(f"error reply: {reply.err.payload.to_string()}")
            except Exception:
                errors.append("error reply")
            continue
        key = str(reply.ok.key_expr)
        try:
            st = codec.decode(reply.ok.payload.to_bytes(), m.GoalStatus)
        except codec.DecodeError as e:
            errors.append(f"rejected reply on {key}: {e}")
            continue
        try:
            pk = keys.parse(key)
        except keys.KeyError_:
            pk = None
        if pk is None or pk.kind != "goal_status" or pk.ident != st.goal_id:
            errors.append(f"rejected reply on {key}: it carries goal {st.goal_id!r}")
            continue
        old = out.get(st.goal_id)
        if old is None or (st.stamp, st.seq) > (old.stamp, old.seq):
            out[st.goal_id] = st
    return [out[k] for k in sorted(out)]


def coordinators_alive(session: zenoh.Session, fleet: str, timeout_s: float) -> list[str]:
    """The ids of the coordinators whose liveliness token is up."""
    prefix = keys.all_alive(fleet, "coordinator")[:-1]
    return sorted(str(r.ok.key_expr)[len(prefix):]
                  for r in session.liveliness().get(keys.all_alive(fleet, "coordinator"),
                                                    timeout=timeout_s) if r.ok is not None)


def goal_table(statuses: list[m.GoalStatus]) -> str:
    """One row per goal: id, state, box, robots, the map's errors, the reason."""
    rows = [f"{'goal':<14s}{'state':<11s}{'box':<10s}{'robots':<14s}{'error m':>9s}"
            f"{'err deg':>9s}  reason"]
    for s in statuses:
        robots = ",".join(s.robots) or "-"
        if s.needs_robots and len(s.robots) < s.needs_robots:
            robots += f" (needs {s.needs_robots})"
        rows.append(f"{s.goal_id:<14s}{s.state:<11s}{s.box_id or '-':<10s}{robots:<14s}"
                    f"{s.error_m:9.3f}{s.heading_error_deg:9.1f}  {s.reason or '-'}")
    return "\n".join(rows)


def run(args: argparse.Namespace) -> int:
    if args.action == "load":
        from world_sim.scenario import load

        try:
            sc = load(args.scenario)
        except (OSError, ValueError) as e:
            raise SetupError(f"scenario {args.scenario}: {e}") from None
        if not sc.goals:
            print(f"{args.scenario} has no [[goals]]: nothing put")
            return 0
        with open_session(config_from_args(args)) as session:
            heard = put_goals(session, args.fleet, sc, args.timeout)
        print(f"put {len(sc.goals)} goals of {args.scenario}: "
              + ", ".join(g.goal_id for g in sc.goals))
        if heard < len(sc.goals):
            print(f"no coordinator was alive and subscribed to {keys.all_goals(args.fleet)} "
                  f"for {len(sc.goals) - heard} of them (waited {args.timeout:g} s each): is "
                  "the coordinator running?", file=sys.stderr)
            return 1
        return 0
    if args.action in ("put", "cancel"):
        goal = goal_from_args(args)
        key = keys.goal(args.fleet, goal.goal_id)
        with open_session(config_from_args(args)) as session:
            heard = put_goal(session, args.fleet, goal, args.timeout)
        print(f"{describe(goal)}: put on {key}")
        if not heard:
            print(f"no coordinator was alive and subscribed to {key} (waited "
                  f"{args.timeout:g} s): is the coordinator running?", file=sys.stderr)
            return 1
        return 0
    errors: list[str] = []
    with open_session(config_from_args(args)) as session:
        statuses = query_goals(session, args.fleet, args.timeout, errors)
        alive = coordinators_alive(session, args.fleet, min(args.timeout, 1.0)) if not statuses \
            else []
    for e in errors:
        print(e, file=sys.stderr)
    if args.json:
        print(json.dumps([to_jsonable(s) for s in statuses]))
    elif statuses:
        print(goal_table(statuses))
    if not statuses:
        where = keys.all_goal_status(args.fleet)
        if not alive:
            print(f"no goals: nobody answered on {where} within {args.timeout:g} s and no "
                  "coordinator is alive", file=sys.stderr)
            return 1
        if not args.json:
            print(f"no goals (coordinator {', '.join(alive)} is alive)")
    return 0
