"""Two routers in a mesh on 127.0.0.1, the fleet split across them, each router killed in turn.

Router A listens on one port and connects to B, B listens on another and connects to A (either
may start first). The world, the coordinator and the robots are clients given both endpoints,
their own router first: the world and r1 prefer A, the coordinator and r2 prefer B, so every
message crosses the mesh. When a client's router dies it goes over to the other one; the map
keeps updating (every robot's poses arriving and the coordinator's map with every robot alive)
within 5 s of the kill. Then the router comes back and the other one is killed. No confirmed box
is lost.
"""

from __future__ import annotations

import os
import signal
import time

import pytest

from protocol.session import make_config, open_session
from support import Procs, free_port, robot_config_files, wait_port
from watch import Watch, check_boxes_kept, confirmed, wait_for
from world_sim.scenario import DEFAULT_SCENARIO

pytestmark = pytest.mark.integration
SCEN = str(DEFAULT_SCENARIO)
ROBOTS = ("r1", "r2")
FAILOVER_S = 5.0


class Mesh:
    def __init__(self, tmp) -> None:
        self.procs = Procs(tmp / "logs")
        self.ports = {"a": free_port(), "b": free_port()}
        self.ep = {k: f"tcp/127.0.0.1:{p}" for k, p in self.ports.items()}
        self.state_dir = str(tmp / "state")
        self.configs = dict(zip(ROBOTS, robot_config_files(tmp / "robots", SCEN, *ROBOTS)))
        self.p: dict = {}

    def both(self, first: str) -> str:
        other = "b" if first == "a" else "a"
        return f"{self.ep[first]},{self.ep[other]}"

    def start(self, name, *args):
        self.p[name] = self.procs.boxpush(name, *args)
        return self.p[name]

    def start_router(self, k: str) -> None:
        other = "b" if k == "a" else "a"
        self.start(f"router-{k}", "router", "--id", f"router-{k}", "--listen", self.ep[k],
                   "--connect", self.ep[other])
        wait_port(self.ports[k])

    def kill(self, name: str) -> None:
        os.kill(self.p[name].pid, signal.SIGKILL)
        self.p[name].wait(5)

    def alive_or_log(self):
        for n, p in self.p.items():
            assert p.poll() is None, f"{n} died:\n{self.procs.log(n)[-3000:]}"


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    f = Mesh(tmp_path_factory.mktemp("mesh"))
    try:
        f.start_router("a")
        f.start_router("b")
        f.start("coordinator", "coordinator", "--state-dir", f.state_dir, "--connect", f.both("b"))
        f.start("robot-r1", "robot", f.configs["r1"], "--connect", f.both("a"))
        f.start("robot-r2", "robot", f.configs["r2"], "--connect", f.both("b"))
        f.start("world", "world", "--scenario", SCEN, "--realtime-factor", "2",
                "--await", "coordinator/coordinator", "--await", "robot/r1", "--await", "robot/r2",
                "--connect", f.both("a"))
        # The test's own client sits on A first, and goes over to B like everyone else.
        with open_session(make_config(connect=f.both("a").split(","), env={})) as session:
            f.watch = Watch(session)
            yield f
            f.watch.close()
    finally:
        f.procs.stop_all()


def test_the_fleet_maps_across_the_mesh(mesh):
    def one_confirmed():
        mesh.alive_or_log()
        bm = mesh.watch.query_map()
        return bm if confirmed(bm) else None

    wait_for(one_confirmed, 240, "a confirmed box in the map", poll=1.0)
    t = time.monotonic()
    wait_for(mesh.watch.waiting_back(ROBOTS, t), 10, "poses and a map from across the mesh")


@pytest.mark.parametrize("k", ["a", "b"])
def test_killing_either_router_the_map_keeps_updating(mesh, k):
    w = mesh.watch
    if mesh.p[f"router-{k}"].poll() is not None:
        mesh.start_router(k)
    other = "b" if k == "a" else "a"
    if mesh.p[f"router-{other}"].poll() is not None:  # the one killed before: back first
        mesh.start_router(other)
    time.sleep(2.0)  # the routers link up again
    before = confirmed(w.query_map())
    mesh.kill(f"router-{k}")
    t0 = time.monotonic()
    took = wait_for(w.waiting_back(ROBOTS, t0), 20, f"the map updating without router {k}")
    print(f"failover: router-{k} killed: {w.breakdown(ROBOTS, t0)} s after the kill")
    for n in ("world", "coordinator", "robot-r1", "robot-r2"):
        assert mesh.p[n].poll() is None, f"{n} died:\n{mesh.procs.log(n)[-3000:]}"
    check_boxes_kept(w, before, f"router-{k} kill")
    assert took <= FAILOVER_S, f"the map updating again {took:.2f} s after router-{k} died"


# --- secured: the routers link up with the router's certificate and password ----------------


def test_a_secured_mesh_carries_data_and_liveliness_and_keeps_the_acl(tmp_path):
    """Two secured routers (TLS with client certificates, usrpwd, the ACL), each connecting to
    the other as identity ``router``: a robot on A reaches a reader on B (a put and a
    liveliness token); the ACL still holds across the mesh (a put that is not a reader's to
    make, by a reader on A, does not reach B)."""
    from fleet.certs import make_credentials
    from protocol import acl, keys
    from protocol.session import resolve_credentials

    creds = tmp_path / "creds"
    make_credentials(creds, acl.FleetDescription("default", ("r1",)))
    procs = Procs(tmp_path / "logs")
    ports = {"a": free_port(), "b": free_port()}
    ep = {k: f"tls/127.0.0.1:{p}" for k, p in ports.items()}

    def conf(ident, k):
        c = resolve_credentials(credentials_dir=str(creds), identity=ident, env={})
        return make_config(connect=[ep[k]], connect_timeout_s=10.0, env={}, credentials=c)

    try:
        for k, other in (("a", "b"), ("b", "a")):
            procs.boxpush(f"router-{k}", "router", "--id", f"router-{k}", "--listen", ep[k],
                          "--connect", ep[other], "--credentials", str(creds))
            wait_port(ports[k])
        got, alive = [], []
        with open_session(conf("reader", "b")) as reader, open_session(conf("r1", "a")) as r1, \
                open_session(conf("reader", "a")) as intruder:
            pose_key = keys.pose("default", "r1")
            sub = reader.declare_subscriber(keys.everything("default"),
                                            lambda s: got.append(str(s.key_expr)))
            live = reader.liveliness().declare_subscriber(
                keys.all_alive("default", "robot"), lambda s: alive.append(str(s.key_expr)),
                history=True)  # as every boxpush role watches tokens
            token = None

            def delivered():
                nonlocal token
                if token is None:
                    token = r1.liveliness().declare_token(keys.alive("default", "robot", "r1"))
                r1.put(pose_key, b"x")
                intruder.put(keys.boxes("default", "r1"), b"forged")  # not a reader's to put
                return pose_key in got and alive or None

            try:
                wait_for(delivered, 20, "r1's put and token on A reaching the reader on B",
                         poll=0.2)
            except AssertionError as e:
                raise AssertionError(f"{e}: the reader got {sorted(set(got))}, tokens {alive}\n"
                                     f"{procs.log('router-a')[-1500:]}\n"
                                     f"{procs.log('router-b')[-1500:]}") from None
            assert keys.boxes("default", "r1") not in got, "the ACL let the reader's put through"
            assert alive == [keys.alive("default", "robot", "r1")]
            token.undeclare()
            sub.undeclare()
            live.undeclare()
    finally:
        procs.stop_all()
        for k in ("a", "b"):
            assert "router stopped" in procs.log(f"router-{k}"), procs.log(f"router-{k}")[-2000:]
