"""``boxpush fleet``: the whole system on one machine, no docker.

It starts a router, the world, the coordinator and one process per robot as children on
127.0.0.1, watches them over Zenoh (sim time, robots alive, boxes in the map, the map's error
against the world's truth), and at the end (``--duration`` sim seconds, Ctrl-C, SIGTERM, or a
child that died) prints a report, writes a top-down PNG with ``--png``, and ends every child.
Children also get SIGTERM from the kernel if this process dies (PR_SET_PDEATHSIG), so none is
left behind.

``--attach`` starts nothing: it watches a system that runs elsewhere (the compose ``fleet``
service does this).

``--secure`` (docs/security.md) first makes the fleet's credentials with ``boxpush certs`` (in
``--credentials DIR``, else ``<state-dir>/credentials``; kept there if already made), then starts
the router on ``tls/127.0.0.1:<port>`` with mTLS, usrpwd and the ACL generated for the robots it
runs, and every child with ``--credentials DIR``, so each takes its own identity (the world
``world``, the coordinator ``coordinator``, each robot its id; with ``--robots-per-process`` K > 1
each robot in a process opens its own session with its own identity). This process watches and
puts the scenario's goals as ``goals``. The children get none of the ``BOXPUSH_*`` security
variables of this environment.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import logging
import os
import signal
import subprocess
import sys
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from protocol.errors import SetupError
from protocol.session import (Shutdown, add_zenoh_arguments, config_from_args,
                              credentials_from_args, open_session)

from .goal_cli import put_goals
from .observer import Observer

log = logging.getLogger("boxpush.fleet")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from world_sim.scenario import DEFAULT_SCENARIO

    add_zenoh_arguments(parser, identity="goals")
    parser.add_argument("--scenario", default=os.environ.get("BOXPUSH_SCENARIO",
                                                             str(DEFAULT_SCENARIO)),
                        help="scenario TOML file (env BOXPUSH_SCENARIO)")
    parser.add_argument("--robots", type=int, metavar="N",
                        help="run robot processes for the first N robots of the scenario")
    parser.add_argument("--duration", type=float, metavar="SIM_SECONDS",
                        help="stop after this much sim time (default: until Ctrl-C)")
    parser.add_argument("--realtime-factor", type=float, default=1.0,
                        help="sim seconds per wall second (0: as fast as possible)")
    parser.add_argument("--png", metavar="FILE", help="write a top-down PNG of the map at the end")
    parser.add_argument("--json", action="store_true", help="print the final report as JSON")
    parser.add_argument("--port", type=int, default=7447, help="router port on 127.0.0.1")
    parser.add_argument("--state-dir", help="coordinator state directory (default: a temp dir)")
    parser.add_argument("--log-dir", help="children's log files (default: a temp dir)")
    parser.add_argument("--attach", action="store_true",
                        help="start nothing; watch the system at --connect")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--no-goals", action="store_true",
                        help="do not put the scenario's [[goals]] (robots only map)")
    parser.add_argument("--robot-configs", metavar="DIR",
                        help="the robots' own configuration files, DIR/<id>.toml; those missing "
                             "are written there from the scenario (`boxpush robot-config`). "
                             "Default: written into a temp dir")
    parser.add_argument("--robots-per-process", type=int, default=1, metavar="K",
                        help="run K robots in each robot process (one Zenoh session each, or "
                             "one per robot with --secure); fewer processes fit more robots on "
                             "a small machine")
    parser.add_argument("--secure", action="store_true",
                        help="TLS with client certificates, passwords and the router's ACL: "
                             "credentials made in --credentials DIR (default "
                             "<state-dir>/credentials) if not there, one identity per process")


# The security settings a child must not inherit: each gets its own from --credentials.
SECURITY_VARIABLES = ("BOXPUSH_CREDENTIALS", "BOXPUSH_IDENTITY", "BOXPUSH_TLS_CA",
                      "BOXPUSH_TLS_CERT", "BOXPUSH_TLS_KEY", "BOXPUSH_USER", "BOXPUSH_PASSWORD",
                      "BOXPUSH_PASSWORD_FILE", "BOXPUSH_USERS_FILE", "BOXPUSH_ACL")


def child_environment() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in SECURITY_VARIABLES}
    return {**env, "PYTHONUNBUFFERED": "1"}


def secure_credentials(folder: Path, fleet: str, robot_ids: list[str]) -> Path:
    """The fleet's credentials in ``folder`` (`boxpush certs`: made if missing, kept if there;
    the ACL always for these robots, and for the third-party readers made there before)."""
    from protocol import acl, keys

    from .certs import FLEET_FILE, make_credentials

    try:
        readers = tuple(json.loads((folder / FLEET_FILE).read_text()).get("readers", ()))
    except (OSError, ValueError, AttributeError):
        readers = ()
    try:
        desc = acl.FleetDescription(fleet, tuple(robot_ids), readers)
    except keys.KeyError_ as e:
        raise SetupError(str(e)) from None
    make_credentials(folder, desc)
    return folder


def robot_configs(scenario, robot_ids, folder: Path) -> dict[str, Path]:
    """Each robot's configuration file in ``folder``: kept if there (it must load and name that
    robot), else written from the scenario. Raises SetupError naming the file."""
    from robots.config import ConfigError, load

    from .robot_config import write_configs

    have = {rid: folder / f"{rid}.toml" for rid in robot_ids if (folder / f"{rid}.toml").is_file()}
    for rid, path in have.items():
        try:
            got = load(path).id
        except ConfigError as e:
            raise SetupError(str(e)) from None
        if got != rid:
            raise SetupError(f"{path}: id: is {got!r}, but the file is robot {rid!r}'s")
    missing = [rid for rid in robot_ids if rid not in have]
    try:
        return {**have, **write_configs(scenario, missing, folder)} if missing else have
    except OSError as e:
        raise SetupError(f"cannot write the robots' configuration files into {folder}: "
                         f"{e.strerror or e}") from None


def die_with_parent() -> None:
    """Runs in the child before exec: SIGTERM it when the fleet process dies."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log_path: Path

    def tail(self, n: int = 8) -> str:
        try:
            lines = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n:])


class Children:
    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.items: list[Child] = []

    def start(self, name: str, *args: str) -> Child:
        path = self.log_dir / f"{name}.log"
        with open(path, "ab") as out:
            proc = subprocess.Popen(
                [sys.executable, "-m", "fleet.cli", *args], stdout=out, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, preexec_fn=die_with_parent,
                # Own process group: a Ctrl-C at the terminal reaches only the fleet, which
                # takes its report first and then ends the children itself.
                start_new_session=True, env=child_environment())
        child = Child(name, proc, path)
        self.items.append(child)
        return child

    def dead(self) -> list[Child]:
        return [c for c in self.items if c.proc.poll() is not None]

    def stop_all(self, timeout: float = 5.0) -> None:
        for c in reversed(self.items):
            if c.proc.poll() is None:
                c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        for c in reversed(self.items):
            try:
                c.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait()


def _port_free(port: int) -> bool:
    """Nothing listens on 127.0.0.1:``port``. Connections of an earlier run still in TIME_WAIT
    do not count (SO_REUSEADDR, which the router's listener sets too)."""
    import socket

    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _settle(obs: Observer, duration_s: float, stop: Shutdown, timeout_s: float = 20.0) -> bool:
    """After the world held at ``duration_s``: wait until the coordinator has fused everything
    the robots made up to then (its map's stamp reaches it). False if it did not in time."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not stop.is_set():
        obs.refresh_map(timeout_s=1.0)
        with obs.lock:
            stamp = obs.map.stamp if obs.map is not None else -1.0
        if stamp >= duration_s - 1e-6:
            return True
        stop.wait(0.1)
    return False


def run(args: argparse.Namespace) -> int:
    from world_sim.scenario import load

    logging.basicConfig(level=os.environ.get("BOXPUSH_LOG", "WARNING").upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    stop = Shutdown().install()
    scenario, robot_ids = None, []
    if not args.attach or args.png:
        try:
            scenario = load(args.scenario)
        except (OSError, ValueError) as e:
            raise SetupError(f"scenario {args.scenario}: {e}") from None
        robot_ids = [r.robot_id for r in scenario.robots]
    elif Path(args.scenario).is_file():  # attached: the scenario, if here, scores goals
        try:
            scenario = load(args.scenario)
        except (OSError, ValueError) as e:
            print(f"fleet: scenario {args.scenario} not used: {e}", file=sys.stderr)
    if args.png:
        folder = Path(args.png).resolve().parent
        if not folder.is_dir() or not os.access(folder, os.W_OK):
            raise SetupError(f"--png {args.png}: cannot write into {folder}")
    if args.robots_per_process < 1:
        raise SetupError(f"--robots-per-process {args.robots_per_process}: must be >= 1")
    if args.robots is not None and not args.attach:
        if not 0 <= args.robots <= len(robot_ids):
            raise SetupError(f"--robots {args.robots}: the scenario has {len(robot_ids)} robots")
        robot_ids = robot_ids[: args.robots]

    if args.attach and args.secure and not credentials_from_args(args).secured:
        raise SetupError("--attach --secure: give this process's credentials (--credentials "
                         "DIR, docs/security.md)")
    children = None
    tmp = None
    secured: list[str] = []
    if not args.attach:
        if not _port_free(args.port):
            raise SetupError(f"port {args.port} on 127.0.0.1 is in use: pass --port or stop "
                             "whatever listens there")
        endpoint = f"{'tls' if args.secure else 'tcp'}/127.0.0.1:{args.port}"
        args.connect = [endpoint]
        tmp = Path(tempfile.mkdtemp(prefix="boxpush-fleet-"))
        log_dir = Path(args.log_dir or tmp / "logs")
        log_dir.mkdir(parents=True, exist_ok=True)
        state_dir = args.state_dir or str(tmp / "state")
        if args.secure:
            cred_dir = Path(args.credentials or Path(state_dir) / "credentials")
            secure_credentials(cred_dir, args.fleet, robot_ids)
            secured = ["--credentials", str(cred_dir)]
            args.credentials, args.identity = str(cred_dir), None
            for name in ("tls_ca", "tls_cert", "tls_key", "user", "password_file"):
                setattr(args, name, None)  # this process is `goals`, from DIR alone
        common = ["--connect", endpoint, "--fleet", args.fleet, *secured]
        configs = robot_configs(scenario, robot_ids, Path(args.robot_configs or tmp / "robots"))
        children = Children(log_dir)
        children.start("router", "router", "--listen", endpoint, "--fleet", args.fleet,
                       *secured)
        children.start("coordinator", "coordinator", "--state-dir", state_dir, *common)
        k = args.robots_per_process
        for group in (robot_ids[i:i + k] for i in range(0, len(robot_ids), k)):
            files = [str(configs[rid]) for rid in group]
            children.start("robot-" + "-".join(group), "robot", *files, *common)
    crashed: list[dict] = []
    try:
        conf = config_from_args(args, env=child_environment() if secured else None)
        with open_session(conf) as session:
            obs = Observer(session, args.fleet, scenario=scenario)
            if children is not None:
                # The world starts after the observer subscribed (so the report counts every
                # observation), steps once the coordinator and every robot are up (so a run
                # does not depend on who started first), and holds at --duration.
                awaited = ["--await", "coordinator/coordinator"]
                for rid in robot_ids:
                    awaited += ["--await", f"robot/{rid}"]
                until = [] if args.duration is None else ["--duration", str(args.duration),
                                                          "--hold"]
                children.start("world", "world", "--scenario", args.scenario,
                               "--realtime-factor", str(args.realtime_factor), *awaited, *until,
                               *common)
                if scenario.goals and not args.no_goals:
                    put_goals(session, args.fleet, scenario, timeout_s=60.0)
                if not args.quiet:
                    how = f" (secured, credentials in {secured[1]})" if secured else ""
                    print(f"fleet: {len(robot_ids)} robots on {endpoint}{how}; logs in {log_dir}",
                          file=sys.stderr, flush=True)
            last_print = 0.0
            while not stop.is_set():
                stop.wait(0.2)
                if children is not None:
                    dead = children.dead()
                    if dead:
                        crashed = [{"name": c.name, "returncode": c.proc.returncode,
                                    "log_tail": c.tail()} for c in dead]
                        break
                if args.duration is not None and obs.sim_time >= args.duration:
                    break
                if not args.quiet and time.monotonic() - last_print >= 1.0:
                    last_print = time.monotonic()
                    print(obs.progress_line(), file=sys.stderr, flush=True)
            settled = None
            if args.duration is not None and not crashed and obs.sim_time >= args.duration:
                settled = _settle(obs, args.duration, stop)
            obs.refresh_map()
            report = obs.report(robot_ids)
            if settled is not None:
                report["settled"] = settled
            report["crashed"] = crashed
            if args.png:
                from .render import render_map_png

                render_map_png(args.png, scenario, obs)
                report["png"] = args.png
            obs.close()
    finally:
        if children is not None:
            children.stop_all()
        if tmp is not None and not crashed:
            shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(Observer.report_text(report))
    if crashed:
        for c in crashed:
            print(f"fleet: {c['name']} exited with code {c['returncode']}; its last lines "
                  f"(whole log in {children.log_dir}):\n{c['log_tail']}", file=sys.stderr)
        return 1
    return 0

