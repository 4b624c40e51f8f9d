"""The compose path for real: ``docker compose up -d --build fleet``, watched from the host.

Marked ``compose``. Where no Docker engine (or no compose plugin) answers, the tests are skipped
with the reason, except under ``CI=true``, where that is a failure: ``.ci/run`` readies the
machine with tests/compose/prepare.sh first.

Each run uses its own compose project and a free host port for the router, subscribes over Zenoh
from the host (client mode, tls/127.0.0.1:PORT as the ``reader`` identity with the credentials
copied out of the ``certs`` service, multicast scouting off) and always ends with
``docker compose down -v --remove-orphans``. Poses are in the map frame, metres and radians.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import subprocess
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import pytest

from protocol import keys
from protocol import messages as m
from protocol.frames import angle_diff
from protocol.errors import SetupError
from protocol.session import (ErrorCounter, make_config, open_session, resolve_credentials,
                              subscribe)
from support import free_port

pytestmark = pytest.mark.compose

REPO = Path(__file__).resolve().parents[2]
COMPOSE_FILE = REPO / "compose.yaml"
FLEET = "default"
ROBOTS = ("r1", "r2", "r3")
SERVICES = {"router", "world", "coordinator", "robot-r1", "robot-r2", "robot-r3", "fleet"}
ONE_SHOT = {"certs", "robot-configs", "goals"}  # credentials / robots' files / goals, exit 0
ON_DEMAND = {"view"}  # the live web page: `up view`, not a part of `up fleet`
UP_TIMEOUT_S = 600.0  # a cold build downloads the dependencies once
CONVERGE_TIMEOUT_S = 240.0
POS_TOL_M = 0.15
HEADING_TOL_RAD = math.radians(10.0)
MIN_BOXES = 2
STOP_GRACE_S = 10
PUSH_TIMEOUT_S = 420.0  # realtime factor 1: the four goals take about 100 sim s
CACHE_TAG = "boxpush-compose-test:cache"  # keeps the dependency layers between runs


def _run(argv: list[str], timeout: float, env: dict[str, str] | None = None):
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, env=env,
                          stdin=subprocess.DEVNULL, cwd=REPO)


def _docker_missing(engine: bool) -> str | None:
    """Why the compose path cannot run here (the engine too if ``engine``), or None."""
    if shutil.which("docker") is None:
        return "no docker client on PATH"
    plugin = _run(["docker", "compose", "version", "--short"], timeout=20)
    if plugin.returncode != 0:
        return "the Docker Compose v2 plugin is missing (docker compose version failed)"
    if not engine:
        return None
    try:
        info = _run(["docker", "info", "--format", "{{.ServerVersion}}"], timeout=20)
    except subprocess.TimeoutExpired:
        return "no Docker engine answers (docker info timed out after 20 s)"
    if info.returncode != 0 or not info.stdout.strip():
        last = (info.stderr.strip().splitlines() or ["no output"])[-1]
        return f"no Docker engine answers (docker info: {last})"
    return None


def _require_docker(engine: bool = True) -> None:
    reason = _docker_missing(engine)
    if reason is None:
        return
    msg = f"{reason}; tests/compose/prepare.sh sets this machine up"
    if os.environ.get("CI") == "true":
        pytest.fail(f"CI=true and the compose path cannot run: {msg}")
    pytest.skip(msg)


class Compose:
    """One compose project of this repository's compose.yaml, on its own router port."""

    def __init__(self, project: str, router_port: int, **settings: str) -> None:
        self.project = project
        self.router_port = router_port
        env = {k: v for k, v in os.environ.items()
               if not k.startswith(("BOXPUSH_", "COMPOSE_", "ZENOH_"))}
        env["BOXPUSH_ROUTER_PORT"] = str(router_port)
        env.update(settings)
        self.env = env

    def argv(self, *args: str) -> list[str]:
        return ["docker", "compose", "-p", self.project, "-f", str(COMPOSE_FILE),
                "--project-directory", str(REPO), *args]

    def run(self, *args: str, timeout: float = 120.0):
        return _run(self.argv(*args), timeout=timeout, env=self.env)

    def host_conf(self, dest: Path, identity: str = "reader"):
        """A host-side client config: the fleet's credentials copied out of the `certs`
        service into ``dest``, TLS to the published port as ``identity``."""
        if not (dest / "ca.crt").exists():
            out = self.run("cp", "certs:/var/lib/boxpush/credentials", str(dest), timeout=60)
            assert out.returncode == 0, f"docker compose cp failed: {out.stderr}"
        creds = resolve_credentials(credentials_dir=str(dest), identity=identity, env={})
        return make_config(mode="client", connect=[f"tls/127.0.0.1:{self.router_port}"],
                           connect_timeout_s=30.0, env={}, credentials=creds)

    def logs(self, tail: int = 40) -> str:
        try:
            out = self.run("logs", "--no-color", "--tail", str(tail), timeout=60)
            return out.stdout + out.stderr
        except subprocess.TimeoutExpired:
            return "(docker compose logs timed out)"

    def containers(self) -> list[dict]:
        out = self.run("ps", "-a", "--format", "json", timeout=60)
        assert out.returncode == 0, out.stderr
        text = out.stdout.strip()
        if text.startswith("["):
            return json.loads(text)
        return [json.loads(line) for line in text.splitlines() if line.strip()]

    def down(self) -> None:
        """Remove containers, network, volumes and the project's images; keep the build cache."""
        down = self.run("down", "-v", "--remove-orphans", "--timeout", str(STOP_GRACE_S),
                        timeout=180)
        try:
            _keep_build_cache(self.run("config", "--images", timeout=60).stdout.split())
        except subprocess.TimeoutExpired:
            pass  # only tidying: the containers, network and volumes are gone already
        assert down.returncode == 0, f"docker compose down failed: {down.stderr}"


def _image_id(ref: str) -> str | None:
    out = _run(["docker", "image", "inspect", "--format", "{{.Id}}", ref], timeout=60)
    return out.stdout.strip() if out.returncode == 0 else None


def _keep_build_cache(images: list[str]) -> None:
    """Tag one of this run's images CACHE_TAG, then remove the run's images and the old cache.

    The tag keeps the dependency layers, so the next run rebuilds only what changed, and no
    untagged images pile up from run to run.
    """
    built = [i for i in images if _image_id(i)]
    if not built:
        return
    old, new = _image_id(CACHE_TAG), _image_id(built[0])
    _run(["docker", "image", "tag", built[0], CACHE_TAG], timeout=60)
    _run(["docker", "image", "rm", *built], timeout=120)
    if old and old != new:
        _run(["docker", "image", "rm", old], timeout=120)


@pytest.fixture
def compose_push():
    """The compose project with BOXPUSH_SCENARIO set to the pushing scenario."""
    _require_docker()
    c = Compose(f"boxpush-test-{uuid.uuid4().hex[:8]}", free_port(),
                BOXPUSH_SCENARIO="scenarios/push.toml")
    try:
        yield c
    finally:
        c.down()


# --- what the host sees ----------------------------------------------------------------------


class HostView:
    """The latest truth, map and robot poses, as a host-side Zenoh client receives them."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.truth: m.Truth | None = None
        self.map: m.BoxMap | None = None
        self.poses: dict[str, m.RobotPose] = {}
        self.errors = ErrorCounter(logging.getLogger("test.compose"))

    def on_truth(self, msg: m.Truth, _key: str) -> None:
        with self.lock:
            self.truth = msg

    def on_map(self, msg: m.BoxMap, _key: str) -> None:
        with self.lock:
            if self.map is None or msg.stamp >= self.map.stamp:
                self.map = msg

    def on_pose(self, msg: m.RobotPose, _key: str) -> None:
        with self.lock:
            self.poses[msg.robot_id] = msg


@dataclass(frozen=True)
class Verdict:
    ok: bool
    found: int
    detail: str


def judge(bm: m.BoxMap | None, truth: m.Truth | None) -> Verdict:
    """Does every confirmed box lie within tolerance of a true box, with >= MIN_BOXES found?

    Each confirmed box is compared with its nearest true box (by position); ``found`` counts the
    distinct true boxes so matched, so a duplicate track does not count twice.
    """
    if bm is None or truth is None:
        return Verdict(False, 0, f"map {'missing' if bm is None else 'ok'}, "
                                 f"truth {'missing' if truth is None else 'ok'}")
    confirmed = [b for b in bm.boxes if b.state == "confirmed"]
    if not truth.boxes:
        return Verdict(False, 0, "the truth has no boxes")
    found: set[str] = set()
    bad: list[str] = []
    for b in confirmed:
        t = min(truth.boxes, key=lambda t: math.hypot(b.pose.x - t.pose.x, b.pose.y - t.pose.y))
        d = math.hypot(b.pose.x - t.pose.x, b.pose.y - t.pose.y)
        dh = abs(angle_diff(b.pose.theta, t.pose.theta))
        if d <= POS_TOL_M and dh <= HEADING_TOL_RAD:
            found.add(t.box_id)
        else:
            bad.append(f"{b.box_id}->{t.box_id}: {d:.3f} m, {math.degrees(dh):.1f} deg")
    detail = (f"{len(bm.boxes)} tracks, {len(confirmed)} confirmed, true boxes matched "
              f"{sorted(found)}; out of tolerance: {bad or 'none'}")
    return Verdict(not bad and len(found) >= MIN_BOXES, len(found), detail)


def watch_until_converged(conf, deadline_s: float) -> tuple[Verdict, HostView, float]:
    """Watch the fleet through the published router port until ``judge`` passes or time is up."""
    view = HostView()
    t0 = time.monotonic()
    verdict = Verdict(False, 0, "nothing received")
    with open_session(conf) as session:
        subs = [
            subscribe(session, keys.truth(FLEET), m.Truth, view.on_truth, view.errors),
            subscribe(session, keys.map_(FLEET), m.BoxMap, view.on_map, view.errors),
            subscribe(session, keys.all_robots(FLEET, "pose"), m.RobotPose, view.on_pose,
                      view.errors),
        ]
        while time.monotonic() - t0 < deadline_s:
            _query_map(session, view)
            with view.lock:
                verdict = judge(view.map, view.truth)
                poses_from = set(view.poses)
            if verdict.ok and poses_from >= set(ROBOTS):
                break
            time.sleep(2.0)
        for s in subs:
            s.undeclare()
    return verdict, view, time.monotonic() - t0


def _query_map(session, view: HostView) -> None:
    """Ask the coordinator for the map too (it publishes on change; a query never misses)."""
    from protocol import codec

    for reply in session.get(keys.map_(FLEET), timeout=3.0):
        if reply.ok is None:
            continue
        try:
            view.on_map(codec.decode(reply.ok.payload.to_bytes(), m.BoxMap), "")
        except codec.DecodeError as e:
            view.errors.add(m.BoxMap.SCHEMA, e)


# --- tests -----------------------------------------------------------------------------------


def test_compose_file_is_offline_and_local():
    """compose.yaml as docker compose reads it: the services, no pulls, 127.0.0.1 only."""
    _require_docker(engine=False)
    c = Compose("boxpush-config-check", 17447)
    out = c.run("--profile", "view", "config", "--format", "json", timeout=60)
    assert out.returncode == 0, out.stderr
    conf = json.loads(out.stdout)
    services = conf["services"]
    assert set(services) == SERVICES | ONE_SHOT | ON_DEMAND
    for name, s in services.items():
        assert "image" not in s, name
        assert s.get("build", {}).get("dockerfile") == "Dockerfile", name
        assert s.get("pull_policy") == "never", name
        assert s.get("init") is True, name
        assert s.get("dns_opt") == ["timeout:1"], name  # a lookup in an outage gives up soon
    ports = services["router"]["ports"]
    assert [(p["host_ip"], p["target"], p["published"]) for p in ports] == [
        ("127.0.0.1", 7447, "17447")]  # the host port follows BOXPUSH_ROUTER_PORT
    assert services["coordinator"]["volumes"][0]["type"] == "volume"
    view = services["view"]
    assert [(p["host_ip"], p["target"], p["published"]) for p in view["ports"]] == [
        ("127.0.0.1", 8765, "8765")]
    assert view["command"][:3] == ["view", "--http", "0.0.0.0:8765"]
    assert view["environment"]["BOXPUSH_CONNECT"] == "tls/router:7447"
    assert view["depends_on"]["router"]["condition"] == "service_healthy"
    assert view["profiles"] == ["view"]  # a plain `up` (whose Ctrl-C stops all) leaves it out
    plain = json.loads(c.run("config", "--format", "json", timeout=60).stdout)
    assert set(plain["services"]) == SERVICES | ONE_SHOT
    assert services["coordinator"]["depends_on"]["router"]["condition"] == "service_healthy"
    assert services["fleet"]["depends_on"]["coordinator"]["condition"] == "service_healthy"
    for name in SERVICES - {"router"}:
        assert services[name]["environment"]["BOXPUSH_CONNECT"] == "tls/router:7447", name
    assert services["router"]["command"] == ["router", "--listen", "tls/0.0.0.0:7447"]
    assert services["router"]["depends_on"]["certs"]["condition"] == \
        "service_completed_successfully"
    for name in SERVICES | {"goals"}:  # secured: each its own identity from the credentials
        s = services[name]
        assert s["environment"]["BOXPUSH_CREDENTIALS"] == "/etc/boxpush/credentials", name
        assert any(v["source"] == "credentials" and v["target"] == "/etc/boxpush/credentials"
                   and v.get("read_only") for v in s["volumes"]), name
        assert "--identity" not in s["command"] and "--tls-cert" not in s["command"], name
    for rid in ROBOTS:  # a robot runs from its own file, which the one-shot service wrote
        robot = services[f"robot-{rid}"]
        assert robot["command"] == ["robot", f"/etc/boxpush/robots/{rid}.toml"]
        assert robot["depends_on"]["robot-configs"]["condition"] == \
            "service_completed_successfully"
        assert "scenario" not in " ".join(robot["command"])


@pytest.mark.timeout(UP_TIMEOUT_S + CONVERGE_TIMEOUT_S + 300)
def test_compose_fleet_map_converges_to_truth(compose, tmp_path):
    """`up -d --build fleet`; from the host the fused map converges; every container stops cleanly."""
    up = compose.run("up", "-d", "--build", "--wait", "--wait-timeout", "180", "fleet",
                     timeout=UP_TIMEOUT_S)
    assert up.returncode == 0, f"docker compose up failed:\n{up.stderr[-4000:]}\n{compose.logs()}"
    states = {c["Service"]: c["State"] for c in compose.containers()}
    assert states == {**{s: "running" for s in SERVICES}, **{s: "exited" for s in ONE_SHOT}}, \
        f"{states}\n{compose.logs()}"

    conf = compose.host_conf(tmp_path / "credentials")
    verdict, view, took = watch_until_converged(conf, CONVERGE_TIMEOUT_S)
    assert verdict.ok, (f"the map did not converge within {CONVERGE_TIMEOUT_S:.0f} s: "
                        f"{verdict.detail}\n{compose.logs()}")
    assert set(view.poses) >= set(ROBOTS), f"poses only from {sorted(view.poses)}"
    assert view.errors.total == 0, f"payloads rejected on the host: {dict(view.errors.counts)}"
    print(f"converged after {took:.1f} s: {verdict.detail}")
    plain = make_config(mode="client", connect=[f"tcp/127.0.0.1:{compose.router_port}"],
                        connect_timeout_s=2.0, env={})
    with pytest.raises(SetupError, match="cannot open a zenoh session"):
        with open_session(plain):
            pass  # plain TCP, no credentials: the secured router lets nobody in

    t0 = time.monotonic()
    stop = compose.run("stop", "--timeout", str(STOP_GRACE_S), timeout=120)
    stop_s = time.monotonic() - t0
    assert stop.returncode == 0, stop.stderr
    exits = {c["Service"]: c["ExitCode"] for c in compose.containers()}
    # 0, not 137: SIGTERM reached every boxpush process and it shut down by itself.
    assert exits == {s: 0 for s in SERVICES | ONE_SHOT}, f"unclean exits {exits}\n{compose.logs()}"
    print(f"docker compose stop took {stop_s:.1f} s")


# Its own timeout: under pytest's default of 300 s a slow run was cut during `down`, which left
# the project's containers behind.
@pytest.mark.timeout(UP_TIMEOUT_S + PUSH_TIMEOUT_S + 300)
def test_compose_with_a_pushing_scenario_delivers_its_goals(compose_push, tmp_path):
    """BOXPUSH_SCENARIO=scenarios/push.toml: the goals service puts its four goals, the robots
    push the boxes there; from the host every goal's status reads delivered and the truth
    agrees within the tolerances."""
    c = compose_push
    up = c.run("up", "-d", "--build", "--wait", "--wait-timeout", "180", "fleet",
               timeout=UP_TIMEOUT_S)
    assert up.returncode == 0, f"docker compose up failed:\n{up.stderr[-4000:]}\n{c.logs()}"
    from fleet.goal_cli import query_goals
    from world_sim.scenario import load

    sc = load(REPO / "scenarios" / "push.toml")
    conf = c.host_conf(tmp_path / "credentials")
    view = HostView()
    statuses: list[m.GoalStatus] = []
    t0 = time.monotonic()
    with open_session(conf) as session:
        sub = subscribe(session, keys.truth(FLEET), m.Truth, view.on_truth, view.errors)
        while time.monotonic() - t0 < PUSH_TIMEOUT_S:
            statuses = query_goals(session, FLEET, 3.0)
            if len(statuses) == len(sc.goals) and all(
                    s.state in ("delivered", "failed") for s in statuses):
                break
            time.sleep(3.0)
        time.sleep(1.0)
        sub.undeclare()
    states = {s.goal_id: (s.state, s.reason) for s in statuses}
    assert states == {g.goal_id: ("delivered", "") for g in sc.goals}, f"{states}\n{c.logs()}"
    with view.lock:
        truth = view.truth
    from fleet.goal_report import goal_results

    rows = goal_results(sc.goals, truth)["goals"]
    assert all(r["delivered"] for r in rows), rows
    print(f"every goal delivered after {time.monotonic() - t0:.0f} s: {rows}")

