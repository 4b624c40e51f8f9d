"""The compose fleet stops when asked, and the two-router mesh (compose.mesh.yaml) rides out
either router's death. Marked ``compose``; skipped without a Docker engine (a failure under
``CI=true``), like tests/compose/test_compose.py, whose helpers these share.

* ``docker compose up --attach fleet`` in the foreground on a pseudo-terminal, then SIGINT to its
  process group (what Ctrl-C at a terminal sends): compose stops every service, and no container
  of the project is left running, each having exited 0. The terminal matters: with its output
  not on a terminal, the docker CLI (26.1 and later) also closes the compose plugin's socket
  on SIGINT, a second path by which the interruption reaches compose that a terminal's Ctrl-C
  does not take.
* ``docker compose -f compose.mesh.yaml up -d --wait fleet``; from the host, a client given both
  routers' published ports watches; ``docker compose kill router-a``: within 5 s every robot's
  poses arrive again and the coordinator's map (its sim clock moving on) has every robot alive;
  the router is
  started again and the same is done to router-b. No confirmed box is lost.
* ``docker compose up -d --wait fleet``; robot-r3's container is cut off the fleet's network for
  10 s (``docker network disconnect``, then ``docker network connect`` with its aliases): within
  2 s of the link's return r3's fresh poses arrive at the host again and the coordinator's map,
  asked for, has r3 alive; r3 still resolves the router by name; no confirmed box is lost.
"""

from __future__ import annotations

import json
import os
import pty
import signal
import subprocess
import sys
import threading
import time
import uuid
from datetime import datetime, timezone
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from protocol.session import make_config, open_session, resolve_credentials  # noqa: E402
from support import free_port  # noqa: E402
from test_compose import (ONE_SHOT, REPO, SERVICES, STOP_GRACE_S, UP_TIMEOUT_S,  # noqa: E402
                          Compose, _require_docker)
from watch import Watch, check_boxes_kept, confirmed, wait_for  # noqa: E402

pytestmark = pytest.mark.compose
MESH_FILE = REPO / "compose.mesh.yaml"
ROBOTS = ("r1", "r2", "r3")
FAILOVER_S = 5.0
PARTITION_S = 10.0
REJOIN_S = 2.0  # after the partition, as for a robot's proxied link (tests/integration)
PARTITIONED = "r3"


class MeshCompose(Compose):
    """compose.mesh.yaml as one project, each router on a free host port."""

    def __init__(self, project: str) -> None:
        super().__init__(project, free_port())
        self.ports = {"a": self.router_port, "b": free_port()}
        self.env["BOXPUSH_ROUTER_A_PORT"] = str(self.ports["a"])
        self.env["BOXPUSH_ROUTER_B_PORT"] = str(self.ports["b"])

    def argv(self, *args: str) -> list[str]:
        return ["docker", "compose", "-p", self.project, "-f", str(MESH_FILE),
                "--project-directory", str(REPO), *args]

    def host_conf(self, dest: Path, identity: str = "reader"):
        if not (dest / "ca.crt").exists():
            out = self.run("cp", "certs:/var/lib/boxpush/credentials", str(dest), timeout=60)
            assert out.returncode == 0, f"docker compose cp failed: {out.stderr}"
        creds = resolve_credentials(credentials_dir=str(dest), identity=identity, env={})
        return make_config(mode="client", connect=[f"tls/127.0.0.1:{self.ports['a']}",
                                                   f"tls/127.0.0.1:{self.ports['b']}"],
                           connect_timeout_s=30.0, env={}, credentials=creds)


@pytest.fixture
def mesh():
    _require_docker()
    c = MeshCompose(f"boxpush-mesh-{uuid.uuid4().hex[:8]}")
    try:
        yield c
    finally:
        c.down()


def _on_a_terminal(argv: list[str], out_path: Path, env: dict):
    """Start ``argv`` in a new session with stdout and stderr on a pseudo-terminal, stdin from
    /dev/null; a thread copies what it prints to ``out_path`` until it closes the terminal.
    Returns the process and the thread."""
    out_path.write_bytes(b"")  # there from the start: the caller reads it at once
    main, sub = pty.openpty()
    try:
        proc = subprocess.Popen(argv, stdout=sub, stderr=sub, stdin=subprocess.DEVNULL, env=env,
                                cwd=REPO, start_new_session=True)
    except BaseException:
        os.close(main)
        raise
    finally:
        os.close(sub)

    def copy() -> None:
        with open(out_path, "ab") as out:
            try:
                while chunk := os.read(main, 65536):
                    out.write(chunk.replace(b"\r\n", b"\n"))
                    out.flush()
            except OSError:  # EIO: every holder of the terminal's other end has closed it
                pass
            finally:
                os.close(main)

    copier = threading.Thread(target=copy, name="up-terminal", daemon=True)
    copier.start()
    return proc, copier


@pytest.mark.timeout(UP_TIMEOUT_S + 300)
def test_ctrl_c_on_up_attach_fleet_stops_every_container(compose, tmp_path):
    c = compose
    build = c.run("build", timeout=UP_TIMEOUT_S)
    assert build.returncode == 0, build.stderr[-3000:]
    out_path = tmp_path / "up.log"
    # On a terminal, as a user's Ctrl-C is: see the module's docstring. Plain progress, no
    # colours and no keyboard menu keep the terminal's text readable as lines.
    argv = ["docker", "compose", "--ansi", "never", "--progress", "plain",
            *c.argv("up", "--attach", "fleet", "--menu=false")[2:]]
    up, copier = _on_a_terminal(argv, out_path, env=c.env)
    try:
        def fleet_prints():
            assert up.poll() is None, f"up exited {up.returncode}:\n{out_path.read_text()[-3000:]}"
            lines = [x for x in out_path.read_text().splitlines() if x.startswith("fleet-1")]
            return len(lines) >= 3  # it printed its progress for a few seconds

        wait_for(fleet_prints, 240, "the fleet service's progress lines", poll=1.0)
        running = {x["Service"] for x in c.containers() if x["State"] == "running"}
        assert running == SERVICES, running
        t0 = time.monotonic()
        os.killpg(up.pid, signal.SIGINT)  # Ctrl-C at a terminal
        rc = up.wait(60)
        took = time.monotonic() - t0
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)
            up.wait()
        copier.join(10)
    states = {x["Service"]: (x["State"], x["ExitCode"]) for x in c.containers()}
    assert {s for s, (st, _) in states.items() if st == "running"} == set(), \
        f"left running after Ctrl-C: {states}\n{out_path.read_text()[-3000:]}"
    assert states == {s: ("exited", 0) for s in SERVICES | ONE_SHOT}, \
        f"{states}\n{out_path.read_text()[-3000:]}\n{c.logs(tail=10)}"
    assert rc in (0, 130), rc
    assert took < 2 * STOP_GRACE_S, f"stopping took {took:.1f} s"
    print(f"Ctrl-C: every container stopped in {took:.1f} s (compose exit code {rc})")


@pytest.mark.timeout(UP_TIMEOUT_S + 600)
def test_mesh_the_map_keeps_updating_when_either_router_dies(mesh, tmp_path):
    up = mesh.run("up", "-d", "--build", "--wait", "--wait-timeout", "180", "fleet",
                  timeout=UP_TIMEOUT_S)
    assert up.returncode == 0, f"docker compose up failed:\n{up.stderr[-4000:]}\n{mesh.logs()}"
    conf = mesh.host_conf(tmp_path / "credentials")
    with open_session(conf) as session:
        w = Watch(session)
        try:
            wait_for(lambda: confirmed(w.query_map()) or None, 240, "a confirmed box",
                     poll=1.0)
            t = time.monotonic()
            wait_for(w.waiting_back(ROBOTS, t), 20, "every robot across the mesh")
            for k in ("a", "b"):
                before = confirmed(w.query_map())
                kill = mesh.run("kill", f"router-{k}", timeout=60)
                assert kill.returncode == 0, kill.stderr
                t0 = time.monotonic()
                took = wait_for(w.waiting_back(ROBOTS, t0), 30,
                                f"the map updating without router-{k}")
                print(f"mesh: router-{k} killed: {w.breakdown(ROBOTS, t0)} s after the kill")
                assert took <= FAILOVER_S, (f"the map updating again {took:.2f} s after "
                                            f"router-{k} died\n{mesh.logs()}")
                check_boxes_kept(w, before, f"router-{k} kill")
                start = mesh.run("start", f"router-{k}", timeout=120)
                assert start.returncode == 0, start.stderr
                time.sleep(3.0)  # the routers link up again before the other one goes
        finally:
            w.close()
    states = {x["Service"]: x["State"] for x in mesh.containers()}
    assert all(states[s] == "running" for s in
               ("world", "coordinator", "robot-r1", "robot-r2", "robot-r3", "fleet")), states


def _docker(*args: str, timeout: float = 60.0):
    return subprocess.run(["docker", *args], capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)


def _attachment(c: Compose, service: str) -> tuple[str, str, dict]:
    """The container of ``service``, its one network's name and that network's settings
    (Aliases, IPAddress, ...), as ``docker inspect`` has them."""
    ps = c.run("ps", "-q", service, timeout=60)
    assert ps.returncode == 0 and ps.stdout.strip(), ps.stderr
    cid = ps.stdout.split()[0]
    out = _docker("inspect", "--format", "{{json .NetworkSettings.Networks}}", cid)
    assert out.returncode == 0, out.stderr
    nets = json.loads(out.stdout)
    assert len(nets) == 1, f"{service} is on {sorted(nets)}, expected the project's one network"
    (name, settings), = nets.items()
    return cid, name, settings


def _utc() -> str:
    return datetime.now(timezone.utc).strftime("%H:%M:%S.%f")[:-3]


def _resolves(c: Compose, service: str, host: str) -> str:
    """The address ``host`` resolves to inside ``service``'s container ('' if it does not)."""
    out = c.run("exec", "-T", service, "python", "-c",
                f"import socket; print(socket.gethostbyname({host!r}))", timeout=60)
    return out.stdout.strip() if out.returncode == 0 else ""


@pytest.mark.timeout(UP_TIMEOUT_S + 600)
def test_partitioned_robot_container_rejoins(compose, tmp_path):
    """robot-r3 off the network for 10 s: back within 2 s of the link's return (module doc)."""
    c = compose
    service = f"robot-{PARTITIONED}"
    up = c.run("up", "-d", "--build", "--wait", "--wait-timeout", "180", "fleet",
               timeout=UP_TIMEOUT_S)
    assert up.returncode == 0, f"docker compose up failed:\n{up.stderr[-4000:]}\n{c.logs()}"
    cid, network, settings = _attachment(c, service)
    router_ip = _resolves(c, service, "router")
    assert router_ip, f"{service} does not resolve the router before the partition"
    # The aliases compose gave it (its service name among them); docker adds the short id again.
    aliases = [a for a in settings.get("Aliases") or [] if not cid.startswith(a)]
    assert service in aliases, settings
    conf = c.host_conf(tmp_path / "credentials")
    with open_session(conf) as session:
        w = Watch(session)
        try:
            wait_for(lambda: confirmed(w.query_map()) or None, 240, "a confirmed box",
                     poll=1.0)
            wait_for(w.waiting_back(ROBOTS, time.monotonic()), 20, "every robot in the map")
            before = confirmed(w.query_map())
            cut = _docker("network", "disconnect", network, cid)
            assert cut.returncode == 0, cut.stderr
            t_cut, utc_cut = time.monotonic(), _utc()
            time.sleep(PARTITION_S)
            t_back, utc_back = time.monotonic(), _utc()
            join = _docker("network", "connect", *(f"--alias={a}" for a in aliases),
                           network, cid)
            connect_s = time.monotonic() - t_back
            assert join.returncode == 0, join.stderr
            took = wait_for(w.waiting_back([PARTITIONED], t_back), 30,
                            f"{PARTITIONED} back after the partition")
            print(f"\npartition: {PARTITIONED} cut off for {t_back - t_cut:.1f} s; back "
                  f"{took:.2f} s after `docker network connect` was run (which took "
                  f"{connect_s:.2f} s): {w.breakdown([PARTITIONED], t_back)}")
            others = [r for r in ROBOTS if r != PARTITIONED]
            t_mid = t_cut + PARTITION_S / 2
            print("partition: poses in the first and last half of the cut: " + ", ".join(
                f"{r} {w.poses_between(r, t_cut, t_mid)}+{w.poses_between(r, t_mid, t_back)}"
                for r in ROBOTS) + f"; the world's clock moved {w.clock_advance(t_cut, t_mid):.2f}"
                f"+{w.clock_advance(t_mid, t_back):.2f} sim s")
            _, _, now = _attachment(c, service)
            print(f"partition: {service} at {settings.get('IPAddress')} before, "
                  f"{now.get('IPAddress')} after; aliases {now.get('Aliases')}; cut "
                  f"{utc_cut}, link back {utc_back} UTC")
            assert _resolves(c, service, "router") == router_ip, \
                f"{service} does not resolve the router after the partition"
            assert took <= REJOIN_S, (f"{PARTITIONED} back {took:.2f} s after the link "
                                      f"returned\n{c.logs()}")
            for rid in others:  # the rest of the fleet carried on meanwhile
                n = w.poses_between(rid, t_mid, t_back)
                assert n >= 5, f"{rid} published {n} poses in the last 5 s of the partition"
            wait_for(w.waiting_back(ROBOTS, t_back), 10, "every robot after the partition")
            check_boxes_kept(w, before, "partition")
            assert w.errors.total == 0, dict(w.errors.counts)
        finally:
            w.close()
            try:  # the fleet's logs, timestamped, to line up with the cut's times printed above
                logs = c.run("logs", "--no-color", "--timestamps", timeout=120)
                (tmp_path / "compose.log").write_text(logs.stdout + logs.stderr)
                print(f"partition: the fleet's logs in {tmp_path / 'compose.log'}")
            except subprocess.TimeoutExpired:
                pass
    states = {x["Service"]: x["State"] for x in c.containers()}
    assert {s for s in SERVICES if states.get(s) != "running"} == set(), states
