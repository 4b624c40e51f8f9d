"""A secured router (TLS with client certificates, usrpwd, the ACL of `boxpush certs`) enforces
who may do what: a matrix of (identity, key, operation) cases generated from the fleet, the ways
in without the right credentials, a robot speaking for another, and a robot "evil" that the
coordinator must never map.

One router and one session per identity serve every matrix test (module fixtures); the cases of
one operation run at once, with short waits. What each identity may do is written here from
docs/security.md, independently of protocol/acl.py, so a wrong generated ACL fails these tests.
"""

from __future__ import annotations

import collections
import contextlib
import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import zenoh

from bench.synthetic import batch, observation
from fleet.certs import make_credentials
from protocol import acl, codec, keys
from protocol import frames as F
from protocol import messages as msgs
from protocol.errors import SetupError
from protocol.session import make_config, open_session, resolve_credentials
from support import Procs, free_port, wait_port

pytestmark = pytest.mark.integration

FLEET = "sec"
ROBOTS = ("r1", "r2", "r3")
DESC = acl.FleetDescription(FLEET, ROBOTS)
IDENTITIES = ("world", "coordinator", *ROBOTS, "reader", "goals")
COUNTS: dict[str, collections.Counter] = {}


# --- what each identity may do (docs/security.md) -------------------------------------------


def may(ident: str, op: str, key: str) -> bool:
    """Whether ``ident`` may do ``op`` on ``key`` (a concrete key; for ``watch_alive`` a
    liveliness pattern)."""
    robot = ident in ROBOTS
    if op == "watch_alive":
        return {"world": True, "reader": True, "goals": True,
                "coordinator": key == keys.all_alive(FLEET, "robot")}.get(ident, False)
    k = keys.parse(key)
    own = robot and k.ident == ident
    if op == "put":
        if ident == "world":
            return k.kind in ("clock", "truth", *keys.WORLD_ROBOT_TOPICS)
        if ident == "coordinator":
            return k.kind in ("map", "map_box", "goal_status", "task_order")
        if ident == "goals":
            return k.kind == "goal"
        return robot and k.kind in keys.ROBOT_TOPICS and own
    if op == "subscribe":
        if ident in ("reader", "goals"):
            return True
        if ident == "world":
            return k.kind in ("cmd", "ack", "teleport")
        if ident == "coordinator":
            return k.kind in (*keys.ROBOT_TOPICS, "goal", "clock")
        return ((k.kind in keys.WORLD_ROBOT_TOPICS and own) or k.kind in ("clock", "map", "map_box")
                or (k.kind == "task_order" and own)
                or k.kind in ("pose", "task"))  # every robot's: the neighbours it avoids
    if op == "query":
        return ident in ("reader", "goals")
    if op == "answer":
        return ident == "coordinator" and k.kind in ("map", "map_box", "goal_status")
    if op == "token":
        mine = {"world": ("world", "world"), "coordinator": ("coordinator", "coordinator")}
        return (k.role, k.ident) == mine.get(ident, ("robot", ident) if robot else None)
    raise ValueError(op)


def data_keys() -> list[str]:
    """One concrete key of every kind, for two robots (so another robot's keys are there too)."""
    f = FLEET
    out = [keys.clock(f), keys.truth(f), keys.teleport(f)]
    for r in ("r1", "r2"):
        out += [keys.world_robot(f, r, t) for t in keys.WORLD_ROBOT_TOPICS]
        out += [keys.robot(f, r, t) for t in keys.ROBOT_TOPICS]
        out.append(keys.task(f, r))
    return out + [keys.map_(f), keys.map_box(f, "b1"), keys.goal(f, "g1"), keys.goal_status(f, "g1")]


def owner(key: str) -> str | None:
    """Who puts ``key`` in the fleet (the privileged publisher of the subscribe cases)."""
    k = keys.parse(key)
    if k.kind in ("clock", "truth", *keys.WORLD_ROBOT_TOPICS):
        return "world"
    if k.kind in keys.ROBOT_TOPICS:
        return k.ident
    if k.kind in ("map", "map_box", "goal_status", "task_order"):
        return "coordinator"
    return "goals" if k.kind == "goal" else None  # teleport: nobody in a secured fleet


QUERY_KEYS = [keys.map_(FLEET), keys.map_box(FLEET, "b1"), keys.goal_status(FLEET, "g1")]
ANSWER_KEYS = QUERY_KEYS + [keys.pose(FLEET, "r1"), keys.clock(FLEET)]
TOKEN_KEYS = [keys.alive(FLEET, "world", "world"), keys.alive(FLEET, "coordinator", "coordinator"),
              keys.alive(FLEET, "robot", "r1"), keys.alive(FLEET, "robot", "r2"),
              keys.alive(FLEET, "robot", "evil"), keys.alive(FLEET, "router", "fake")]
ALIVE_PATTERNS = [keys.all_alive(FLEET), keys.all_alive(FLEET, "robot")]


# --- fixtures --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def creds(tmp_path_factory):
    folder = tmp_path_factory.mktemp("credentials")
    make_credentials(folder, DESC)
    return folder


@pytest.fixture(scope="module")
def secured_router(creds, tmp_path_factory):
    """A secured `boxpush router` process: yields its endpoint."""
    procs = Procs(tmp_path_factory.mktemp("router-logs"))
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    try:
        procs.boxpush("router", "router", "--listen", endpoint, "--fleet", FLEET,
                      "--credentials", str(creds))
        wait_port(port)
        yield endpoint
    finally:
        procs.stop_all()


def conf_for(endpoint, creds, ident, timeout_s=10.0, **overrides):
    c = resolve_credentials(credentials_dir=str(creds), identity=ident, env={}, **overrides)
    return make_config(connect=[endpoint], connect_timeout_s=timeout_s, env={}, credentials=c)


@pytest.fixture(scope="module")
def sessions(secured_router, creds):
    """One session per identity: the ones under test."""
    with contextlib.ExitStack() as stack:
        yield {i: stack.enter_context(open_session(conf_for(secured_router, creds, i)))
               for i in IDENTITIES}


@pytest.fixture(scope="module")
def others(secured_router, creds):
    """A second session per identity: the witnesses and the owners (a session hears its own
    puts, answers its own queries and sees its own tokens without the router, so a witness is
    never the session under test)."""
    with contextlib.ExitStack() as stack:
        yield {i: stack.enter_context(open_session(conf_for(secured_router, creds, i)))
               for i in IDENTITIES}


@pytest.fixture(scope="module", autouse=True)
def report_counts(request):
    """The matrix's counts, on the terminal whether or not output is captured."""
    yield
    reporter = request.config.pluginmanager.get_plugin("terminalreporter")
    if COUNTS:
        total = sum(COUNTS.values(), collections.Counter())
        lines = [f"  {op:<12s} {c['cases']:4d} cases: {c['allowed']:3d}/{c['allowed_cases']:3d} "
                 f"allowed delivered, {c['denied']:3d}/{c['denied_cases']:3d} forbidden denied"
                 for op, c in COUNTS.items()]
        text = ("ACL matrix (identity x key x operation):\n" + "\n".join(lines)
                + f"\n  {'total':<12s} {total['cases']:4d} cases: {total['allowed']}/"
                  f"{total['allowed_cases']} allowed delivered, {total['denied']}/"
                  f"{total['denied_cases']} forbidden denied")
        capture = request.config.pluginmanager.get_plugin("capturemanager")
        with capture.global_and_fixture_disabled() if capture else contextlib.nullcontext():
            if reporter is not None:
                reporter.write_line("")
                for line in text.splitlines():
                    reporter.write_line(line)
            else:
                print(text)


def check(op: str, cases: list[tuple[str, str]], delivered: set[tuple[str, str]]) -> None:
    """Every allowed case delivered, every forbidden one not; counts for the report."""
    c = COUNTS.setdefault(op, collections.Counter())
    wrong = []
    for ident, key in cases:
        allowed, got = may(ident, op, key), (ident, key) in delivered
        c["cases"] += 1
        c["allowed_cases" if allowed else "denied_cases"] += 1
        c["allowed" if allowed and got else "denied" if not allowed and not got else "wrong"] += 1
        if allowed != got:
            wrong.append(f"{ident} {op} {key}: {'delivered' if got else 'denied'}, should be "
                         f"{'delivered' if allowed else 'denied'}")
    assert not wrong, f"{len(wrong)} of {len(cases)} {op} cases wrong:\n" + "\n".join(wrong)


def wait_for(pred, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not pred():
        time.sleep(0.02)


class Inbox:
    """Thread-safe set of what arrived."""

    def __init__(self) -> None:
        self.items: set = set()
        self.lock = threading.Lock()

    def add(self, item) -> None:
        with self.lock:
            self.items.add(item)

    def snapshot(self) -> set:
        with self.lock:
            return set(self.items)


def _tag(payload: bytes) -> tuple[str, str]:
    ident, _, key = payload.decode().partition("|")
    return ident, key


# --- the matrix ------------------------------------------------------------------------------


def test_put_reaches_a_subscriber_only_when_allowed(sessions, others):
    """Each identity puts on every key; a reader (who may hear everything) is the witness."""
    inbox = Inbox()
    sub = others["reader"].declare_subscriber(
        keys.everything(FLEET), lambda s: inbox.add(_tag(s.payload.to_bytes())))
    try:
        time.sleep(0.5)  # the subscription reaches every publisher's session
        cases = [(i, k) for i in IDENTITIES for k in data_keys()]
        for ident, key in cases:
            sessions[ident].put(key, f"{ident}|{key}".encode())
        want = {c for c in cases if may(c[0], "put", c[1])}
        wait_for(lambda: want <= inbox.snapshot(), 5.0)
        time.sleep(0.3)  # stragglers, if any forbidden put were let through
        check("put", cases, inbox.snapshot())
    finally:
        sub.undeclare()


def test_subscribe_hears_the_owner_only_when_allowed(sessions, others):
    """Each identity subscribes to every key; each key's owner puts on it."""
    inbox = Inbox()
    witness = Inbox()
    subs = [others["reader"].declare_subscriber(
        keys.everything(FLEET), lambda s: witness.add(str(s.key_expr)))]
    cases = [(i, k) for i in IDENTITIES for k in data_keys() if owner(k)]
    try:
        for ident, key in cases:
            subs.append(sessions[ident].declare_subscriber(
                key, lambda s, c=(ident, key): inbox.add(c)))
        time.sleep(0.5)
        owned = sorted({k for _, k in cases})
        for key in owned:
            others[owner(key)].put(key, b"owner")
        want = {c for c in cases if may(c[0], "subscribe", c[1])}
        wait_for(lambda: want <= inbox.snapshot(), 5.0)
        time.sleep(0.3)
        assert witness.snapshot() >= set(owned), "an owner's put did not reach the reader"
        check("subscribe", cases, inbox.snapshot())
    finally:
        for s in subs:
            s.undeclare()


def _gets(session, key, timeout_s, **kw):
    return session.get(key, timeout=timeout_s, **kw)


def test_query_is_answered_only_when_allowed(sessions, others):
    """The coordinator answers the map, its boxes and goal statuses; everyone asks."""
    def answer(q: zenoh.Query) -> None:
        try:
            q.reply(q.key_expr if "*" not in str(q.key_expr) else keys.map_box(FLEET, "b1"),
                    b"coordinator")
        finally:
            q.drop()

    co = others["coordinator"]
    qs = [co.declare_queryable(k, answer) for k in
          (keys.map_(FLEET), keys.all_map_boxes(FLEET), keys.all_goal_status(FLEET))]
    try:
        time.sleep(0.5)
        cases = [(i, k) for i in IDENTITIES for k in QUERY_KEYS]
        pending = {c: _gets(sessions[c[0]], c[1], 1.5) for c in cases}  # all at once
        delivered = {c for c, replies in pending.items()
                     if any(r.ok is not None and r.ok.payload.to_bytes() == b"coordinator"
                            for r in replies)}
        check("query", cases, delivered)
    finally:
        for q in qs:
            q.undeclare()


def test_answer_reaches_the_querier_only_when_allowed(sessions, others):
    """Each identity declares a queryable on map and other keys; the reader asks."""
    decls = []
    cases = [(i, k) for i in IDENTITIES for k in ANSWER_KEYS]
    try:
        for ident, key in cases:
            def answer(q: zenoh.Query, ident=ident, key=key) -> None:
                try:
                    q.reply(key, f"{ident}|{key}".encode())
                finally:
                    q.drop()
            decls.append(sessions[ident].declare_queryable(key, answer))
        time.sleep(0.5)
        rd = others["reader"]
        pending = [_gets(rd, k, 1.5, target=zenoh.QueryTarget.ALL,
                         consolidation=zenoh.ConsolidationMode.NONE) for k in ANSWER_KEYS]
        delivered = {_tag(r.ok.payload.to_bytes()) for replies in pending for r in replies
                     if r.ok is not None}
        check("answer", cases, delivered)
    finally:
        for d in decls:
            d.undeclare()


def _alive(session, pattern=keys.all_alive(FLEET), timeout_s=1.0) -> set[str]:
    return {str(r.ok.key_expr) for r in session.liveliness().get(pattern, timeout=timeout_s)
            if r.ok is not None}


def test_liveliness_tokens_only_ones_own(sessions, others):
    """Each identity in turn declares every token; a reader looks."""
    rd = others["reader"]
    delivered, cases = set(), []
    for ident in IDENTITIES:
        tokens = [sessions[ident].liveliness().declare_token(k) for k in TOKEN_KEYS]
        want = {k for k in TOKEN_KEYS if may(ident, "token", k)}
        wait_for(lambda: want <= _alive(rd, timeout_s=0.3), 3.0)
        time.sleep(0.1)
        seen = _alive(rd, timeout_s=0.5)
        delivered |= {(ident, k) for k in TOKEN_KEYS if k in seen}
        cases += [(ident, k) for k in TOKEN_KEYS]
        for t in tokens:
            t.undeclare()
        wait_for(lambda: not (set(TOKEN_KEYS) & _alive(rd, timeout_s=0.3)), 3.0)
        assert not set(TOKEN_KEYS) & _alive(rd, timeout_s=0.3), "tokens outlived their undeclare"
    check("token", cases, delivered)


def test_liveliness_is_watched_only_when_allowed(sessions, others):
    """The roles hold their tokens; everyone asks who is alive."""
    owners = {"world": keys.alive(FLEET, "world", "world"),
              "coordinator": keys.alive(FLEET, "coordinator", "coordinator"),
              **{r: keys.alive(FLEET, "robot", r) for r in ROBOTS}}
    tokens = [others[i].liveliness().declare_token(k) for i, k in owners.items()]
    try:
        wait_for(lambda: set(owners.values()) <= _alive(others["reader"], timeout_s=0.3), 3.0)
        cases = [(i, p) for i in IDENTITIES for p in ALIVE_PATTERNS]
        with ThreadPoolExecutor(len(cases)) as pool:
            seen = list(pool.map(lambda c: _alive(sessions[c[0]], c[1], 1.0), cases))
        delivered = {c for c, got in zip(cases, seen) if keys.alive(FLEET, "robot", "r1") in got}
        check("watch_alive", cases, delivered)
    finally:
        for t in tokens:
            t.undeclare()


def test_the_matrix_is_large_and_both_ways(sessions):
    """Runs after the matrix tests: at least 200 cases, every one right, both outcomes."""
    total = sum(COUNTS.values(), collections.Counter())
    if set(COUNTS) != {"put", "subscribe", "query", "answer", "token", "watch_alive"}:
        pytest.skip("run with the whole matrix (-k not used)")
    assert total["cases"] >= 200 and total["wrong"] == 0
    assert total["allowed"] == total["allowed_cases"] >= 50
    assert total["denied"] == total["denied_cases"] >= 150


# --- the ways in -----------------------------------------------------------------------------


def _plain_conf(endpoint: str, **tls) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/timeout_ms", json.dumps({"client": 2000}))
    for k, v in tls.items():
        conf.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
    return conf


def test_no_way_in_without_the_right_credentials(secured_router, creds, tmp_path):
    other = tmp_path / "other-ca"
    make_credentials(other, DESC)  # same names, another CA
    wrong_pw = tmp_path / "wrong.password"
    wrong_pw.write_text("not-the-password\n")
    plain_tcp = secured_router.replace("tls/", "tcp/")
    attempts = {
        "plain TCP to the TLS port": _plain_conf(plain_tcp),
        "TLS, no client certificate": _plain_conf(secured_router,
                                                  root_ca_certificate=str(creds / "ca.crt")),
        "right certificate, no password": _plain_conf(
            secured_router, root_ca_certificate=str(creds / "ca.crt"), enable_mtls=True,
            connect_certificate=str(creds / "reader.crt"),
            connect_private_key=str(creds / "reader.key")),
        "right certificate, wrong password": conf_for(secured_router, creds, "reader", 2.0,
                                                      password_file=str(wrong_pw)),
        "another CA's certificate, right password": conf_for(
            secured_router, creds, "reader", 2.0, cert=str(other / "reader.crt"),
            key=str(other / "reader.key")),
        "another CA's credentials": conf_for(secured_router, other, "reader", 2.0,
                                             ca=str(creds / "ca.crt")),
    }

    def attempt(conf):
        t0 = time.monotonic()
        try:
            with open_session(conf):
                return "connected", time.monotonic() - t0
        except SetupError as e:
            return str(e), time.monotonic() - t0

    with ThreadPoolExecutor(len(attempts)) as pool:
        results = dict(zip(attempts, pool.map(attempt, attempts.values())))
    connected = [name for name, (what, _) in results.items() if what == "connected"]
    assert not connected, f"connected: {connected}"
    for name, (what, _) in results.items():
        assert "cannot open a zenoh session" in what, (name, what)


def test_a_certificate_with_another_identitys_password_can_do_nothing(secured_router, creds,
                                                                      sessions):
    """r1's certificate and the reader's user and password both check out, but no subject of
    the ACL is both: the session opens and is denied everything."""
    inbox = Inbox()
    sub = sessions["reader"].declare_subscriber(keys.everything(FLEET),
                                                lambda s: inbox.add(str(s.key_expr)))
    conf = conf_for(secured_router, creds, "r1", user="reader",
                    password_file=str(creds / "reader.password"))
    heard = Inbox()
    with open_session(conf) as mixed:
        mixed.declare_subscriber(keys.everything(FLEET), lambda s: heard.add(str(s.key_expr)))
        time.sleep(0.5)
        for k in (keys.boxes(FLEET, "r1"), keys.pose(FLEET, "r1"), keys.goal(FLEET, "g9")):
            mixed.put(k, b"x")
        sessions["world"].put(keys.clock(FLEET), b"tick")
        wait_for(lambda: keys.clock(FLEET) in inbox.snapshot(), 3.0)
        time.sleep(0.3)
        alive = _alive(mixed, timeout_s=0.5)
    sub.undeclare()
    assert inbox.snapshot() == {keys.clock(FLEET)}, "the mixed identity's puts went through"
    # It hears only its own puts (delivered inside its session), nothing through the router.
    assert keys.clock(FLEET) not in heard.snapshot() and alive == set()


def test_robot_r1_cannot_speak_for_r2_nor_for_the_world(sessions):
    """Real messages, as a compromised r1 would send them: r2's boxes and pose, r2's scan and
    the clock. r2's own subscribers and the coordinator hear none; r1's own boxes do arrive."""
    co_heard, r2_heard = Inbox(), Inbox()
    subs = [sessions["coordinator"].declare_subscriber(
                keys.all_robots_all(FLEET), lambda s: co_heard.add(str(s.key_expr))),
            sessions["r2"].declare_subscriber(
                keys.world_robot_all(FLEET, "r2"), lambda s: r2_heard.add(str(s.key_expr))),
            sessions["r2"].declare_subscriber(keys.clock(FLEET),
                                              lambda s: r2_heard.add(str(s.key_expr)))]
    try:
        time.sleep(0.5)
        r1 = sessions["r1"]
        obs = batch("r2", 1.0, [observation(np.zeros(3), np.eye(3) * 1e-4, np.array([1.0, 0, 0]),
                                            np.eye(3) * 1e-5, face="red")], 0)
        scan = msgs.Scan(stamp=1.0, seq=0, source="world", robot_id="r2", frame_id="r2/laser",
                         mount=msgs.Pose2D(x=0.0, y=0.0, theta=0.0), angle_min_rad=-1.0,
                         angle_max_rad=1.0, angle_increment_rad=1.0, range_min_m=0.1,
                         range_max_m=8.0, ranges=np.ones(3, dtype=np.float32))
        clock = msgs.Clock(stamp=99.0, seq=0, source="world", realtime_factor=1.0)
        for key, msg in ((keys.boxes(FLEET, "r2"), obs), (keys.scan(FLEET, "r2"), scan),
                         (keys.clock(FLEET), clock)):
            r1.put(key, codec.encode(msg), encoding=zenoh.Encoding(codec.encoding_of(msg)))
        own = batch("r1", 1.0, obs.observations, 0)
        r1.put(keys.boxes(FLEET, "r1"), codec.encode(own))
        wait_for(lambda: keys.boxes(FLEET, "r1") in co_heard.snapshot(), 3.0)
        time.sleep(0.3)
        assert co_heard.snapshot() == {keys.boxes(FLEET, "r1")}
        assert r2_heard.snapshot() == set()
    finally:
        for s in subs:
            s.undeclare()


# --- the spoof, against a real coordinator ---------------------------------------------------


BOX = np.array([3.0, 1.0, 0.4])


def _obs_batch(rid: str, robot_id: str, stamp: float, seq: int) -> msgs.BoxObservations:
    robot = np.array([0.0, 0.0, 0.3])
    o = observation(robot, np.diag([0.02**2, 0.02**2, 0.01**2]), F.relative(robot, BOX),
                    np.diag([0.005**2, 0.005**2, 0.003**2]), face="red")
    return batch(robot_id, stamp, [o], seq)


def _map(session, timeout_s=1.5) -> msgs.BoxMap | None:
    for r in session.get(keys.map_(FLEET), timeout=timeout_s):
        if r.ok is not None:
            return codec.decode(r.ok.payload.to_bytes(), msgs.BoxMap)
    return None


def test_evil_robot_never_reaches_the_map(secured_router, creds, sessions, tmp_path):
    """A client publishing BoxObservations as robot "evil", with the reader's or r1's
    credentials (on evil's key, and on r1's own key with robot_id evil), leaves a real
    coordinator's map empty; the same observations from r1 as itself confirm the box."""
    procs = Procs(tmp_path / "logs")
    try:
        procs.boxpush("coordinator", "coordinator", "--connect", secured_router, "--fleet", FLEET,
                      "--credentials", str(creds), "--state-dir", str(tmp_path / "state"),
                      "--map-interval", "0.05")
        rd = sessions["reader"]
        wait_for(lambda: _map(rd, 0.5) is not None, 20.0)
        assert _map(rd) is not None, procs.log("coordinator")
        seq = 0
        for spoofer in ("reader", "r1", "goals"):
            on = [keys.boxes(FLEET, "evil")] + ([keys.boxes(FLEET, spoofer)]
                                               if spoofer in ROBOTS else [])
            for k in range(6):
                for key in on:
                    msg = _obs_batch(spoofer, "evil", 1.0 + 0.1 * seq, seq)
                    sessions[spoofer].put(key, codec.encode(msg))
                    seq += 1
                ack = msgs.SensorAck(stamp=1.0 + 0.1 * seq, seq=k, source="evil",
                                     robot_id="evil")
                sessions[spoofer].put(keys.ack(FLEET, "evil"), codec.encode(ack))
        time.sleep(1.5)
        bm = _map(rd)
        assert bm is not None and bm.boxes == () and "evil" not in bm.robots_alive
        # The control: r1 as itself is heard, so the coordinator was listening all along.
        for k in range(4):
            sessions["r1"].put(keys.boxes(FLEET, "r1"),
                               codec.encode(_obs_batch("r1", "r1", 10.0 + k, k)))
        wait_for(lambda: any(b.state == "confirmed" for b in (_map(rd, 0.5) or bm).boxes), 10.0)
        bm = _map(rd)
        assert [b.robots for b in bm.boxes if b.state == "confirmed"] == [("r1",)], bm
        assert all("evil" not in b.robots for b in bm.boxes)
        log = procs.log("coordinator")
        assert "robot_id" in log  # r1's key with robot_id evil: counted as rejected
        # The tools, with their own identities: map as reader, goal as goals; a reader's goal
        # goes nowhere.
        sec = ["--credentials", str(creds), "--connect", secured_router, "--fleet", FLEET]
        out = _boxpush("map", "--json", *sec)
        assert out.returncode == 0 and json.loads(out.stdout)["boxes"][0]["robots"] == ["r1"], out
        box = json.loads(out.stdout)["boxes"][0]["box_id"]
        out = _boxpush("goal", "put", "g1", "--box", box, "--pose", "4", "2", *sec)
        assert out.returncode == 0, out
        out = _boxpush("goal", "put", "g2", "--box", box, "--pose", "4", "2", "--timeout", "1",
                       "--identity", "reader", *sec)
        assert out.returncode == 1 and "no coordinator was alive and subscribed" in out.stderr, out
        out = _boxpush("goal", "list", "--json", *sec)
        assert [g["goal_id"] for g in json.loads(out.stdout)] == ["g1"], out
    finally:
        procs.stop_all()


def _boxpush(*args: str):
    import subprocess
    import sys

    from support import REPO, child_env

    return subprocess.run([sys.executable, "-m", "fleet.cli", *args], capture_output=True,
                          text=True, timeout=60, cwd=REPO, env=child_env())


# --- the plain-Zenoh subscriber of docs/protocol.md, secured ---------------------------------


def test_the_documented_subscriber_reads_a_secured_fleet(secured_router, creds, others,
                                                        tmp_path):
    import re
    import subprocess
    import sys

    from support import REPO, child_env

    doc = (REPO / "docs" / "protocol.md").read_text()
    [example] = [b for b in re.findall(r"```python\n(.*?)```", doc, re.S) if "import zenoh" in b]
    script = tmp_path / "example.py"
    script.write_text(example.replace("boxpush/default/", f"boxpush/{FLEET}/"))
    runs = {who: subprocess.Popen([sys.executable, str(script), secured_router, "2"],
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                  env=child_env(BOXPUSH_CREDENTIALS=str(creds),
                                                BOXPUSH_IDENTITY=who))
            for who in ("reader", "r2", "world")}
    try:
        pose = msgs.PoseCov.from_arrays([1.0, 2.0, 0.5], np.diag([0.01, 0.04, 0.0025]))
        deadline = time.monotonic() + 20
        seq = 0
        while time.monotonic() < deadline and (runs["reader"].poll() is None
                                               or runs["r2"].poll() is None):
            msg = msgs.RobotPose(stamp=0.1 * seq, seq=seq, source="r1", robot_id="r1", pose=pose)
            others["r1"].put(keys.pose(FLEET, "r1"), codec.encode(msg))
            seq += 1
            time.sleep(0.05)
        # r2 reads r1's pose too (its avoidance keeps clear of r1).
        for who in ("reader", "r2"):
            out, _ = runs[who].communicate(timeout=5)
            assert runs[who].returncode == 0, out
            assert len([x for x in out.splitlines() if x.startswith("r1 ")]) == 2, out
            assert "y=2.000 m theta=0.500 rad sigma_xy=(0.100, 0.200) m" in out
        # The world may not read r1's pose: same script, the world's credentials, nothing.
        assert runs["world"].poll() is None
    finally:
        for p in runs.values():
            if p.poll() is None:
                p.kill()
            p.communicate()
