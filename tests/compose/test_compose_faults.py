"""The compose fleet stops when asked, and the two-router mesh (compose.mesh.yaml) rides out
either router's death. Marked ``compose``; skipped without a Docker engine (a failure under
``CI=true``), like tests/compose/test_compose.py, whose helpers these share.

* ``docker compose up --attach fleet`` in the foreground, then SIGINT to its process group (what
  Ctrl-C at a terminal sends): compose stops every service, and no container of the project is
  left running, each having exited 0.
* ``docker compose -f compose.mesh.yaml up -d --wait fleet``; from the host, a client given both
  routers' published ports watches; ``docker compose kill router-a``: within 5 s every robot's
  poses arrive again and the coordinator's map (its sim clock moving on) has every robot alive;
  the router is
  started again and the same is done to router-b. No confirmed box is lost.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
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


@pytest.mark.timeout(UP_TIMEOUT_S + 300)
def test_ctrl_c_on_up_attach_fleet_stops_every_container(compose, tmp_path):
    c = compose
    build = c.run("build", timeout=UP_TIMEOUT_S)
    assert build.returncode == 0, build.stderr[-3000:]
    out_path = tmp_path / "up.log"
    with open(out_path, "w") as out:
        up = subprocess.Popen(c.argv("up", "--attach", "fleet"), stdout=out,
                              stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=c.env,
                              cwd=REPO, start_new_session=True)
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
    states = {x["Service"]: (x["State"], x["ExitCode"]) for x in c.containers()}
    assert {s for s, (st, _) in states.items() if st == "running"} == set(), \
        f"left running after Ctrl-C: {states}\n{out_path.read_text()[-3000:]}"
    assert states == {s: ("exited", 0) for s in SERVICES | ONE_SHOT}, states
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
