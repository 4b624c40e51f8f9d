"""Who may do what in a secured fleet: identities, their grants, and the router's Zenoh ACL.

Pure data (no zenoh import). An identity is a certificate common name and a usrpwd user name at
once (``boxpush certs`` makes both): ``router``, ``world``, ``coordinator``, each robot id,
``reader`` (watch, map, third parties: subscribe and query only) and ``goals`` (a reader that may
also put goals). :func:`grants` says what each may do on the keys of protocol/keys.py
(docs/security.md has the table); :func:`access_control` turns that into the
``access_control`` section of the router's Zenoh configuration, deny by default, one subject per
identity that needs both its certificate and its password.

How a grant becomes Zenoh messages, from the router's side (``ingress``: from the identity,
``egress``: to it). Zenoh allows a message only when one of the identity's rule key expressions
*includes* the message's key expression.

* ``put``: put and delete ingress on the keys; declare_subscriber egress on the fleet (a
  publisher learns that someone subscribes, which Zenoh needs before it sends anything);
* ``subscribe``: declare_subscriber ingress, put and delete egress on the keys;
* ``query``: query ingress, reply egress on the keys; declare_queryable egress on the fleet;
* ``answer``: declare_queryable ingress, query egress, reply ingress on the keys;
* ``token``: liveliness_token ingress on the keys;
* ``watch_alive``: declare_liveliness_subscriber and liveliness_query ingress, liveliness_token
  egress on the keys.
"""

from __future__ import annotations

from dataclasses import dataclass

from . import keys

ROLE_IDENTITIES = ("router", "world", "coordinator")
TOOL_IDENTITIES = ("reader", "goals")
RESERVED = ROLE_IDENTITIES + TOOL_IDENTITIES
OPERATIONS = ("put", "subscribe", "query", "answer", "token", "watch_alive")


@dataclass(frozen=True)
class Grant:
    """The key expressions one identity may use, per operation (see the module doc)."""

    put: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    query: tuple[str, ...] = ()
    answer: tuple[str, ...] = ()
    token: tuple[str, ...] = ()
    watch_alive: tuple[str, ...] = ()


@dataclass(frozen=True)
class FleetDescription:
    """What the ACL is generated from: the fleet name, its robot ids, and the names of extra
    read-only identities (third parties, each with its own certificate and password)."""

    fleet: str
    robots: tuple[str, ...]
    readers: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        keys.check_name(self.fleet, "fleet name")
        for what, names in (("robot id", self.robots), ("reader name", self.readers)):
            for r in names:
                keys.check_name(r, what)
                if r in RESERVED:
                    raise keys.KeyError_(f"{what} {r!r} is an identity name of its own "
                                         f"({', '.join(RESERVED)}): pick another")
        names = self.robots + self.readers
        if len(set(names)) != len(names):
            raise keys.KeyError_(f"identity names repeat: {', '.join(names)}")

    @property
    def identities(self) -> tuple[str, ...]:
        """Every identity the fleet needs, roles first, then robots, then tools and readers."""
        return ROLE_IDENTITIES + self.robots + TOOL_IDENTITIES + self.readers


def grants(fleet: FleetDescription) -> dict[str, Grant]:
    """Each identity's grant; the router has none (its own session is not filtered; another
    router of a mesh gets every message on the fleet's keys, :func:`access_control`)."""
    f = fleet.fleet
    p = f"{keys.ROOT}/{f}"
    read_all = Grant(subscribe=(f"{p}/**",), query=(f"{p}/**",),
                     watch_alive=(keys.all_alive(f),))
    out = {
        "router": Grant(),
        "world": Grant(
            put=(keys.clock(f), keys.truth(f), f"{p}/world/robots/**"),
            subscribe=(keys.all_robots(f, "cmd"), keys.all_robots(f, "ack"), keys.teleport(f)),
            answer=(keys.stats(f, "world", "world"),),
            token=(keys.alive(f, "world", "world"),),
            watch_alive=(keys.all_alive(f),),
        ),
        "coordinator": Grant(
            put=(keys.map_(f), f"{p}/map/**", keys.all_goal_status(f), f"{p}/tasks/*"),
            subscribe=(f"{p}/robots/**", keys.all_goals(f), keys.clock(f)),
            answer=(keys.map_(f), f"{p}/map/**", keys.all_goal_status(f),
                    keys.stats(f, "coordinator", "coordinator")),
            token=(keys.alive(f, "coordinator", "coordinator"),),
            watch_alive=(keys.all_alive(f, "robot"),),
        ),
        "reader": read_all,
        "goals": Grant(put=(keys.all_goals(f),), subscribe=read_all.subscribe,
                       query=read_all.query, watch_alive=read_all.watch_alive),
    }
    for name in fleet.readers:
        out[name] = read_all
    for r in fleet.robots:
        out[r] = Grant(
            put=(f"{p}/robots/{r}/**",),
            subscribe=(f"{p}/world/robots/{r}/**", keys.clock(f), keys.map_(f),
                       keys.all_map_boxes(f), keys.task(f, r),
                       # every robot's pose and task phase: the neighbours it avoids
                       keys.all_robots(f, "pose"), keys.all_robots(f, "task")),
            answer=(keys.stats(f, "robot", r),),
            token=(keys.alive(f, "robot", r),),
        )
    return out


# (operation) -> [(flow, messages, on the fleet rather than on the grant's keys)]
_MESSAGES: dict[str, list[tuple[str, tuple[str, ...], bool]]] = {
    "put": [("ingress", ("put", "delete"), False),
            ("egress", ("declare_subscriber",), True)],
    "subscribe": [("ingress", ("declare_subscriber",), False),
                  ("egress", ("put", "delete"), False)],
    "query": [("ingress", ("query",), False), ("egress", ("reply",), False),
              ("egress", ("declare_queryable",), True)],
    "answer": [("ingress", ("declare_queryable", "reply"), False),
               ("egress", ("query",), False)],
    "token": [("ingress", ("liveliness_token",), False)],
    "watch_alive": [("ingress", ("declare_liveliness_subscriber", "liveliness_query"), False),
                    ("egress", ("liveliness_token",), False)],
}


# Every message kind the ACL knows: what a neighbour router of a mesh may pass both ways.
ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")


def access_control(fleet: FleetDescription) -> dict:
    """The router's ``access_control`` configuration section (JSON-ready), deny by default.

    Another router of a mesh (docs/compose.md) links in as identity ``router``: it carries its
    own clients' traffic, which its own ACL already filtered, so it may pass every message on the
    fleet's keys both ways; nothing outside the fleet's keys. It is known by its certificate
    alone: a link from another router carries no usrpwd user name that the ACL could match
    (Zenoh 1.10: a subject naming the user too never matched one)."""
    everything = keys.everything(fleet.fleet)
    rules = [{"id": "router-mesh", "permission": "allow", "flows": ["ingress", "egress"],
              "messages": list(ALL_MESSAGES), "key_exprs": [everything]}]
    subjects = [{"id": "router", "cert_common_names": ["router"]}]
    policies = [{"id": "router", "rules": ["router-mesh"], "subjects": ["router"]}]
    for ident, grant in grants(fleet).items():
        ids = []
        for op in OPERATIONS:
            exprs = getattr(grant, op)
            if not exprs:
                continue
            for n, (flow, messages, fleet_wide) in enumerate(_MESSAGES[op]):
                rule_id = f"{ident}-{op}-{n}"
                rules.append({"id": rule_id, "permission": "allow", "flows": [flow],
                              "messages": list(messages),
                              "key_exprs": [everything] if fleet_wide else list(exprs)})
                ids.append(rule_id)
        if not ids:
            continue
        subjects.append({"id": ident, "cert_common_names": [ident], "usernames": [ident]})
        policies.append({"id": ident, "rules": ids, "subjects": [ident]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}
