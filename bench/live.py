"""A live fleet for the fuzz and soak benchmarks: real processes on 127.0.0.1, each ended by pid.

:class:`LiveFleet` starts what ``boxpush fleet`` starts (a router, the coordinator with a state
directory, one process per robot, the world once every robot and the coordinator are up) and,
optionally, ``boxpush view``; it runs until closed (the world has no ``--duration``). Every
child is one of bench/latency.py's :class:`~bench.latency.Children`: its own process group,
SIGTERM from the kernel if this process dies, and SIGTERM then SIGKILL by pid on
:meth:`LiveFleet.close`, which runs on any exit from the ``with`` block.

It holds a client session of its own (:attr:`session`) and says when every process answers its
stats key (docs/protocol.md, Statistics): :meth:`stats`, :meth:`wait_ready`.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from protocol import keys
from protocol.session import make_config, open_session, query_stats

from .latency import BenchError, Children, _port_open, free_port


class LiveFleet:
    """``with LiveFleet(...) as f:`` a running fleet; ``f.children`` has every process."""

    def __init__(self, scenario: str | Path, *, realtime_factor: float = 0.0,
                 fleet: str = "bench", view: bool = False, test_commands: bool = False,
                 start_timeout_s: float = 120.0) -> None:
        from world_sim.scenario import load

        self.scenario = str(scenario)
        self.robot_ids = list(load(scenario).robot_ids)
        self.rtf, self.fleet, self.view = realtime_factor, fleet, view
        self.test_commands = test_commands
        self.start_timeout_s = start_timeout_s
        self.tmp = Path(tempfile.mkdtemp(prefix="boxpush-live-"))
        self.children = Children(self.tmp / "logs")
        self.keep_logs = False
        self.session = None
        self._session_cm = None
        self.endpoint = ""

    # --- what answers -------------------------------------------------------------------------

    def stats_keys(self) -> dict[str, str]:
        """Child name -> its stats key (the router has none)."""
        out = {"world": keys.stats(self.fleet, "world", "world"),
               "coordinator": keys.stats(self.fleet, "coordinator", "coordinator")}
        for rid in self.robot_ids:
            out[f"robot-{rid}"] = keys.stats(self.fleet, "robot", rid)
        if self.view:
            out["view"] = keys.stats(self.fleet, "view", "view")
        return out

    def stats(self, timeout_s: float = 2.0) -> dict[str, dict]:
        """Child name -> its stats document, for those that answered."""
        docs = query_stats(self.session, keys.all_stats(self.fleet), timeout_s)
        return {name: docs[k] for name, k in self.stats_keys().items() if k in docs}

    def pids(self) -> dict[str, int]:
        return {c.name: c.proc.pid for c in self.children.items}

    def dead(self) -> list[dict]:
        return [{"name": c.name, "returncode": c.proc.returncode, "log_tail": c.tail()}
                for c in self.children.dead()]

    def wait_ready(self, timeout_s: float) -> None:
        """Until every process answers its stats key and the world's sim time moves."""
        deadline = time.monotonic() + timeout_s
        first = None
        while True:
            if self.children.dead():
                self.keep_logs = True
                raise BenchError(f"a process died at start: {self.dead()} (logs in "
                                 f"{self.children.log_dir})")
            docs = self.stats(timeout_s=1.0)
            t = docs.get("world", {}).get("sim_time_s")
            if len(docs) == len(self.stats_keys()) and t is not None:
                if first is None:
                    first = t
                elif t > first:
                    return
            if time.monotonic() > deadline:
                self.keep_logs = True
                raise BenchError(f"the fleet did not come up within {timeout_s:g} s: "
                                 f"answering {sorted(docs)} (logs in {self.children.log_dir})")
            time.sleep(0.2)

    # --- life ---------------------------------------------------------------------------------

    def __enter__(self) -> "LiveFleet":
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is not None:
            self.keep_logs = True
        self.close()

    def _start(self) -> None:
        from fleet.launch import robot_configs
        from world_sim.scenario import load

        kids, f = self.children, self.fleet
        port = free_port()
        self.endpoint = ep = f"tcp/127.0.0.1:{port}"
        common = ["--connect", ep, "--fleet", f]
        kids.boxpush("router", "router", "router", "--listen", ep, "--fleet", f)
        deadline = time.monotonic() + 30.0
        while not _port_open(port):
            if kids.dead() or time.monotonic() > deadline:
                raise BenchError(f"the router did not come up on {ep}")
            time.sleep(0.05)
        self._session_cm = open_session(make_config(connect=[ep], connect_timeout_s=20.0,
                                                    env={}))
        self.session = self._session_cm.__enter__()
        kids.boxpush("coordinator", "coordinator", "coordinator", "--state-dir",
                     str(self.tmp / "state"), *common)
        configs = robot_configs(load(self.scenario), self.robot_ids, self.tmp / "robots")
        for rid in self.robot_ids:
            kids.boxpush(f"robot-{rid}", "robot", "robot", str(configs[rid]), *common)
        if self.view:
            kids.boxpush("view", "view", "view", "--http", f"127.0.0.1:{free_port()}",
                         "--scenario", self.scenario, *common)
        world = ["--scenario", self.scenario, "--realtime-factor", str(self.rtf),
                 "--await", "coordinator/coordinator", "--await", "robot/*",
                 "--await-timeout", str(self.start_timeout_s), *common]
        if self.test_commands:
            world.append("--test-commands")
        kids.boxpush("world", "world", "world", *world)
        self.wait_ready(self.start_timeout_s)

    def close(self) -> None:
        if self._session_cm is not None:
            try:
                self._session_cm.__exit__(None, None, None)
            except Exception:
                pass
            self._session_cm = self.session = None
        self.children.stop_all()
        if self.keep_logs:
            print(f"bench: logs kept in {self.children.log_dir}", flush=True)
        else:
            shutil.rmtree(self.tmp, ignore_errors=True)
