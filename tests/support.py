"""Helpers for tests that start real boxpush processes.

Every process is started in its own process group and tracked by pid; :class:`Procs` ends them
all (SIGTERM, then SIGKILL) even when the test fails.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout} s")


def robot_config_files(folder: Path, scenario, *robot_ids: str, **belief: float) -> list[str]:
    """Each robot's own configuration file, written from ``scenario`` (a path or a Scenario) as
    `boxpush robot-config` does, for `boxpush robot FILE ...`."""
    from fleet.robot_config import write_configs
    from world_sim.scenario import load

    sc = load(scenario) if isinstance(scenario, (str, Path)) else scenario
    return [str(p) for p in write_configs(sc, robot_ids or sc.robot_ids, Path(folder),
                                          **belief).values()]


def child_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("ZENOH_CONFIG", None)
    env.pop("BOXPUSH_CONNECT", None)
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("BOXPUSH_LOG", "INFO")
    env.update(extra)
    return env


class Procs:
    """Starts processes and guarantees they end."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> subprocess.Popen:
        log = open(self.log_dir / f"{name}.log", "ab")
        p = subprocess.Popen(
            argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env=env or child_env(), cwd=REPO, start_new_session=True,
        )
        log.close()
        self.procs.append((name, p))
        return p

    def boxpush(self, name: str, *args: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        return self.start(name, [sys.executable, "-m", "fleet.cli", *args], env)

    def log(self, name: str) -> str:
        path = self.log_dir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    @staticmethod
    def stop(p: subprocess.Popen, timeout: float = 5.0) -> int:
        if p.poll() is None:
            try:
                os.kill(p.pid, signal.SIGTERM)
                return p.wait(timeout)
            except subprocess.TimeoutExpired:
                pass
            except ProcessLookupError:
                return p.wait()
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        return p.wait()

    def stop_all(self) -> None:
        for _, p in reversed(self.procs):
            self.stop(p)


def router_endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


# --- `boxpush fleet` as a child (tests/integration) ----------------------------------


def children_of(port: int) -> list[int]:
    """Pids of processes whose command line names the fleet's endpoint."""
    out = subprocess.run(["ps", "-ww", "-eo", "pid=,args="], capture_output=True,
                         text=True).stdout
    return [int(line.split()[0]) for line in out.splitlines()
            if f"127.0.0.1:{port}" in line and "fleet.cli" in line and " fleet " not in line]


def end_fleet_children(port: int, timeout_s: float = 10.0) -> list[int]:
    """After a `boxpush fleet` on ``port`` was stopped: wait for its children to end, SIGKILL
    any left (by pid), and return the pids that had to be killed (a test asserts there were
    none)."""
    deadline = time.monotonic() + timeout_s
    while children_of(port) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = children_of(port)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return left


def start_fleet(port, *args):
    return subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", "fleet", "--port", str(port), *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=child_env())


def finish(p, timeout=120):
    try:
        return p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:  # failed or timed out: stop it as a user would, so that it
            p.terminate()     # stops every process it started (SIGKILL would orphan them)
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


class LocalFleet:
    """A fleet of real processes on 127.0.0.1 started role by role by a test (router, coordinator
    with a state dir, robots from their own files), each by name in ``p``; every process is ended
    by ``procs.stop_all()``."""

    def __init__(self, tmp: Path, scenario: str, robots=("r1", "r2", "r3")) -> None:
        self.procs = Procs(tmp / "logs")
        self.port = free_port()
        self.ep = f"tcp/127.0.0.1:{self.port}"
        self.state_dir = str(tmp / "state")
        self.configs = dict(zip(robots, robot_config_files(tmp / "robots", scenario, *robots)))
        self.p: dict = {}

    def start(self, name, *args):
        self.p[name] = self.procs.boxpush(name, *args)
        return self.p[name]

    def start_router(self):
        self.start("router", "router", "--listen", self.ep)
        wait_port(self.port)

    def start_coordinator(self):
        self.start("coordinator", "coordinator", "--state-dir", self.state_dir,
                   "--connect", self.ep)

    def robot_endpoint(self, rid: str) -> str:
        return self.ep

    def start_robot(self, rid):
        self.start(f"robot-{rid}", "robot", self.configs[rid], "--connect",
                   self.robot_endpoint(rid))

    def alive_or_log(self, *names):
        for n in names or tuple(self.p):
            assert self.p[n].poll() is None, f"{n} died:\n{self.procs.log(n)[-3000:]}"
