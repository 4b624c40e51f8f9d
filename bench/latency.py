"""``boxpush bench latency``: how long a scan takes to become an observation and a map update.

Real processes on 127.0.0.1, as ``boxpush fleet`` starts them: a router on a free port, the
coordinator, one robot process per scenario robot, and the world (``--realtime-factor 1`` by
default; it waits for everyone, runs ``--duration`` sim seconds and holds). Beside them, a Zenoh
client in this process (explicit endpoint, multicast scouting off) records the wall receipt time
(``time.monotonic``) of

* every robot's scan (``world/robots/<id>/scan``), keyed by (robot, stamp);
* every BoxObservations (``robots/<id>/boxes``), keyed by (robot, stamp): its stamp is the stamp
  of the scan the fit was made on;
* every FusedBox update (``map/boxes/<box>``): its stamp is the sim time of the last observation
  fused and ``robots`` lists the contributors, so an update is matched to the observation with
  that stamp from one of them (the latest to arrive, if several robots share the stamp). Only
  the first update per (box, stamp) counts; later ones (a state change on the clock) are not
  caused by the observation, and an observation of k boxes is matched to k updates at most
  (so a track merge that republishes an old stamp does not count as a slow update).

Reported: p50, p99 and max, in wall ms, of scan -> observation (the robot: queueing behind its
other samples, the fit, the publication), observation -> map update (the coordinator: waiting
for every robot's ack of the stamp, fusion, publication) and scan -> map update (both), with
their counts. All three are measured from outside, at this subscriber, so they include the
router hops.

``--tls`` compares plain TCP with a secured fleet (docs/security.md: TLS with client
certificates, usrpwd and the router's ACL, each process its own identity) on the same machine
and from this same process: ``--runs`` runs of each, interleaved (plain, TLS, then TLS, plain,
...), so drift in the machine's load falls on both alike; it reports each path's median over the
runs of their p50 and p99 and the ratio TLS / plain (``--duration`` 30 s sim unless given).
Before them, the transport alone: tick -> ack round trips (the pacing handshake) between two
sessions of this process through a plain and a secured router, both up, one round trip over
each in turn.

``--busy N`` starts N CPU-bound processes (``python -c "while True: pass"``) beside the system
for the whole run. Every child this bench starts (busy processes included) is ended by pid,
SIGTERM then SIGKILL, also on an error or Ctrl-C, and the kernel sends it SIGTERM if this process
dies (PR_SET_PDEATHSIG).

Targets (issue): p50 <= 5 ms and p99 <= 20 ms, end to end. The machine is shared: the load
average is printed with the figures.

The launcher here (:func:`run_system`) is shared with ``boxpush bench fleet``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# Imported here, not in the forked child: an import between fork and exec could block on a lock
# a Zenoh callback thread held at the fork.
from fleet.launch import SECURITY_VARIABLES, die_with_parent

TARGETS_MS = {"p50": 5.0, "p99": 20.0}
# Measured from outside before the current change (the figures).
PREVIOUS_MS = {"idle": {"p50": 9.5, "p99": 13.4},
               "with 2 busy processes": {"p50": 8.8, "p99": 23.9}}
PATHS = ("scan -> observation", "observation -> map", "scan -> map")
BUSY_CODE = "while True: pass"
FLEET = "bench"
SETTLE_S = 2.0  # wall seconds after the end for the last observations to reach the map


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from world_sim.scenario import DEFAULT_SCENARIO

    parser.add_argument("--scenario", default=str(DEFAULT_SCENARIO), metavar="FILE",
                        help="scenario TOML (default scenarios/default.toml)")
    parser.add_argument("--duration", type=float, default=None, metavar="SIM_S",
                        help="sim seconds to run (default 120; 30 per run with --tls)")
    parser.add_argument("--realtime-factor", type=float, default=1.0, metavar="X",
                        help="the world's realtime factor (default 1; 0 = as fast as possible)")
    parser.add_argument("--busy", type=int, default=0, metavar="N",
                        help="CPU-bound busy processes to run beside the system (default 0)")
    parser.add_argument("--tls", action="store_true",
                        help="compare plain TCP with a secured fleet (TLS, mTLS, usrpwd, ACL): "
                             "interleaved runs, medians and the ratio")
    parser.add_argument("--runs", type=int, default=3, metavar="N",
                        help="with --tls: runs of each transport (default 3)")
    parser.add_argument("--json", action="store_true", help="print a JSON document")


# --- processes -----------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _port_open(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` (every thread), from /proc; None if gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            data = f.read()
    except OSError:
        return None
    fields_ = data[data.rindex(")") + 2:].split()  # after "pid (comm) "; field 3 is [0]
    return (int(fields_[11]) + int(fields_[12])) / os.sysconf("SC_CLK_TCK")


def machine_ticks() -> tuple[int, int]:
    """(busy, total) clock ticks of every CPU since boot, from /proc/stat (busy: not idle and
    not waiting for I/O), to tell this bench's load from everything else on the machine."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    total = sum(v[:8])  # user nice system idle iowait irq softirq steal (guest is in user)
    return total - v[3] - v[4], total


def start_ticks(pid: int) -> int | None:
    """When process ``pid`` started (clock ticks since boot, /proc/<pid>/stat field 22)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


def pid_running(pid: int, started: int | None = None) -> bool:
    """Process ``pid`` exists and is not a zombie; with ``started`` (:func:`start_ticks` at
    its start), only if it is that same process, not a later one that got the pid."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            rest = f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return False
    return rest[0] != "Z" and (started is None or int(rest[19]) == started)


@dataclass
class Child:
    name: str
    role: str  # busy, router, coordinator, robot, world
    proc: subprocess.Popen
    log_path: Path
    started: int | None = None  # start_ticks(pid)
    killed: bool = False  # needed SIGKILL

    def tail(self, n: int = 12) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""


class Children:
    """Processes started by this bench, each ended by its pid (SIGTERM, then SIGKILL)."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        self.items: list[Child] = []

    def start(self, name: str, role: str, argv: list[str]) -> Child:
        path = self.log_dir / f"{name}.log"
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        for k in ("ZENOH_CONFIG", "BOXPUSH_CONNECT", "BOXPUSH_LISTEN", *SECURITY_VARIABLES):
            env.pop(k, None)
        env.setdefault("BOXPUSH_LOG", "INFO")
        with open(path, "ab") as out:
            # Own session: a Ctrl-C at the terminal reaches only this bench, which ends them.
            proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, env=env, start_new_session=True,
                                    preexec_fn=die_with_parent)
        child = Child(name, role, proc, path, start_ticks(proc.pid))
        self.items.append(child)
        return child

    def boxpush(self, name: str, role: str, *args: str) -> Child:
        return self.start(name, role, [sys.executable, "-m", "fleet.cli", *args])

    def dead(self) -> list[Child]:
        return [c for c in self.items if c.proc.poll() is not None]

    def cpu(self) -> dict[str, float | None]:
        return {c.name: cpu_seconds(c.proc.pid) for c in self.items}

    def stop_all(self, timeout_s: float = 8.0) -> None:
        """SIGTERM every child still running (the world first, busy processes last), wait up
        to ``timeout_s``, then SIGKILL by pid whatever is left; reap them all."""
        order = sorted(self.items, key=lambda c: ("world", "view", "robot", "coordinator",
                                                  "router", "busy").index(c.role))
        for c in order:
            if c.proc.poll() is None:
                try:
                    os.kill(c.proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout_s
        for c in order:
            try:
                c.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.killed = True
                try:
                    os.kill(c.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                c.proc.wait()

    def summary(self) -> list[dict]:
        return [{"name": c.name, "role": c.role, "pid": c.proc.pid,
                 "started": c.started, "returncode": c.proc.returncode, "killed": c.killed}
                for c in self.items]


# --- what this process hears -------------------------------------------------------------------


class Recorder:
    """Zenoh subscriptions that only note (wall time, key, payload); decoding comes after the
    run, so a callback never delays the next sample's receipt time."""

    def __init__(self, session, fleet: str, robot_ids: list[str], latency: bool) -> None:
        import msgpack
        import zenoh

        from protocol import keys

        self.fleet = fleet
        self.lock = threading.Lock()
        self.ticks: list[tuple[float, float]] = []  # (wall, stamp) of the first robot's tick
        self.clocks: list[tuple[float, bytes]] = []
        self.scans: list[tuple[float, bytes]] = []
        self.boxes: list[tuple[float, bytes]] = []
        self.fused: list[tuple[float, bytes]] = []
        self.alive: set[str] = set()
        self.sim_time = -1.0
        put = zenoh.SampleKind.PUT

        def keep(into):
            def cb(sample) -> None:
                t = time.monotonic()
                if sample.kind == put:
                    into.append((t, sample.payload.to_bytes()))
            return cb

        def on_tick(sample) -> None:
            t = time.monotonic()
            try:
                stamp = float(msgpack.unpackb(sample.payload.to_bytes())["stamp"])
            except Exception:
                return
            self.ticks.append((t, stamp))
            self.sim_time = max(self.sim_time, stamp)

        def on_alive(sample) -> None:
            try:
                k = keys.parse(str(sample.key_expr))
            except keys.KeyError_:
                return
            with self.lock:
                (self.alive.add if sample.kind == put else self.alive.discard)(
                    f"{k.role}/{k.ident}")

        self.subs = [
            session.declare_subscriber(keys.tick(fleet, robot_ids[0]), on_tick),
            session.declare_subscriber(keys.clock(fleet), keep(self.clocks)),
            session.liveliness().declare_subscriber(keys.all_alive(fleet), on_alive,
                                                    history=True),
        ]
        if latency:
            self.subs += [
                session.declare_subscriber(f"boxpush/{fleet}/world/robots/*/scan",
                                           keep(self.scans)),
                session.declare_subscriber(keys.all_robots(fleet, "boxes"), keep(self.boxes)),
                session.declare_subscriber(keys.all_map_boxes(fleet), keep(self.fused)),
            ]

    def up(self) -> set[str]:
        with self.lock:
            return set(self.alive)

    def close(self) -> None:
        for s in self.subs:
            try:
                s.undeclare()
            except Exception:
                pass


@dataclass
class SystemRun:
    """What :func:`run_system` saw. Wall times are ``time.monotonic`` seconds."""

    scenario: str
    robot_ids: list[str]
    realtime_factor: float
    duration_s: float
    busy: int
    startup_wall_s: float = math.nan  # launch of the first role to the world's first tick
    reached_s: float = 0.0  # the newest tick stamp heard
    factor: float | None = None  # sim/wall between the first tick at >= warmup and the last
    factor_window: tuple[float, float] | None = None  # (sim s, wall s) of that window
    world_factor_median: float | None = None  # the clock's measured_factor, second half
    stalled: list[str] = field(default_factory=list)  # ever listed in Clock.stalled
    cpu_s: dict[str, float] = field(default_factory=dict)  # per child, over the window
    cpu_window_wall_s: float = 0.0
    bench_cpu_s: float = 0.0  # this process over the same window
    machine_busy: float | None = None  # every process on the machine, share of all CPUs
    truncated: bool = False  # stopped at the wall cap before --duration
    crashed: list[dict] = field(default_factory=list)
    children: list[dict] = field(default_factory=list)
    recorder: Recorder | None = None
    attached: object = None  # what ``attach(session)`` returned
    loadavg_start: list[float] = field(default_factory=list)
    loadavg_end: list[float] = field(default_factory=list)


class BenchError(RuntimeError):
    pass


def run_system(scenario: str | Path, *, realtime_factor: float, duration_s: float, busy: int = 0,
               latency: bool = False, warmup_s: float = 1.0, wall_cap_s: float | None = None,
               start_timeout_s: float = 240.0, fleet: str = FLEET,
               robots_per_process: int = 1, world_args=(), attach=None,
               secure: bool = False) -> SystemRun:
    """Start the busy processes, a router, this process's recorder, the coordinator, the robots
    and, once every one of them is up, the world; run to ``duration_s`` sim seconds (or the wall
    cap), read every child's CPU time, end every child (by pid, also on an error or Ctrl-C).
    ``res.children`` lists their pids and start times afterwards. ``world_args`` are added to
    the world's command line; ``attach(session)``, if given, is called with this process's
    session before any role starts (to subscribe or publish beside the recorder), its result
    kept in ``res.attached`` and closed (if it has ``close``) before the session. ``secure``
    runs it as ``boxpush fleet --secure`` does: credentials made in the run's temp dir, a TLS
    router with the fleet's ACL, each process its own identity (this one ``goals``)."""
    from protocol.session import make_config, open_session, resolve_credentials
    from fleet.launch import robot_configs
    from world_sim.scenario import load

    sc = load(scenario)
    robot_ids = list(sc.robot_ids)
    res = SystemRun(str(scenario), robot_ids, realtime_factor, duration_s, busy,
                    loadavg_start=list(os.getloadavg()))
    if wall_cap_s is None:
        wall_cap_s = (3.0 * duration_s / realtime_factor + 60.0 if realtime_factor > 0
                      else 20.0 * duration_s + 120.0)
    tmp = Path(tempfile.mkdtemp(prefix="boxpush-bench-"))
    kids = Children(tmp / "logs")
    keep_logs = False
    try:
        for i in range(busy):
            kids.start(f"busy-{i + 1}", "busy", [sys.executable, "-c", BUSY_CODE])
        port = free_port()
        ep = f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}"
        secured, creds = [], None
        if secure:
            from fleet.launch import secure_credentials

            folder = secure_credentials(tmp / "credentials", fleet, robot_ids)
            secured = ["--credentials", str(folder)]
            creds = resolve_credentials(credentials_dir=str(folder), identity="goals", env={})
        common = ["--connect", ep, "--fleet", fleet, *secured]
        t_launch = time.monotonic()
        kids.boxpush("router", "router", "router", "--listen", ep, "--fleet", fleet, *secured)
        deadline = time.monotonic() + 30.0
        while not _port_open(port):
            if kids.dead() or time.monotonic() > deadline:
                raise BenchError(f"the router did not come up on {ep}")
            time.sleep(0.05)
        with open_session(make_config(connect=[ep], connect_timeout_s=20.0, env={},
                                      credentials=creds)) as session:
            rec = res.recorder = Recorder(session, fleet, robot_ids, latency)
            if attach is not None:
                res.attached = attach(session)
            kids.boxpush("coordinator", "coordinator", "coordinator", *common)
            k = robots_per_process
            configs = robot_configs(sc, robot_ids, tmp / "robots")
            for group in (robot_ids[i:i + k] for i in range(0, len(robot_ids), k)):
                kids.boxpush("robot-" + "-".join(group), "robot", "robot",
                             *(str(configs[rid]) for rid in group), *common)
            # The world starts last, once everyone is up, so its --await returns at once and
            # the run does not depend on how long 24 Python processes take to start.
            wanted = {"coordinator/coordinator", *(f"robot/{r}" for r in robot_ids)}
            deadline = time.monotonic() + start_timeout_s
            while not wanted <= rec.up():
                if kids.dead() or time.monotonic() > deadline:
                    break
                time.sleep(0.1)
            awaited = ["--await", "coordinator/coordinator", "--await", "robot/*"]
            kids.boxpush("world", "world", "world", "--scenario", str(scenario),
                         "--realtime-factor", str(realtime_factor), "--duration", str(duration_s),
                         "--hold", "--await-timeout", str(start_timeout_s), *awaited,
                         *world_args, *common)
            cpu0 = wall0 = bench0 = None
            deadline = time.monotonic() + start_timeout_s
            cap = None
            while True:
                dead = kids.dead()
                if dead:
                    res.crashed = [{"name": c.name, "returncode": c.proc.returncode,
                                    "log_tail": c.tail()} for c in dead]
                    keep_logs = True
                    break
                now = time.monotonic()
                if rec.ticks and cap is None:
                    res.startup_wall_s = rec.ticks[0][0] - t_launch
                    cap = now + wall_cap_s
                if cpu0 is None and rec.sim_time >= min(warmup_s, duration_s / 2):
                    cpu0, wall0, bench0 = kids.cpu(), now, time.process_time()
                    mach0 = machine_ticks()
                if rec.sim_time >= duration_s - 1e-6:
                    break
                if cap is None and now > deadline:
                    keep_logs = True
                    raise BenchError(f"the world did not start stepping within "
                                     f"{start_timeout_s:g} s (logs in {kids.log_dir})")
                if cap is not None and now > cap:
                    res.truncated = True
                    break
                time.sleep(0.05)
            if cpu0 is not None:
                cpu1, wall1, bench1 = kids.cpu(), time.monotonic(), time.process_time()
                mach1 = machine_ticks()
                if mach1[1] > mach0[1]:
                    res.machine_busy = (mach1[0] - mach0[0]) / (mach1[1] - mach0[1])
                res.cpu_window_wall_s = wall1 - wall0
                res.cpu_s = {k: cpu1[k] - cpu0[k] for k in cpu1
                             if cpu1.get(k) is not None and cpu0.get(k) is not None}
                res.bench_cpu_s = bench1 - bench0
            if latency and not res.crashed:
                time.sleep(SETTLE_S)
            if hasattr(res.attached, "close"):
                res.attached.close()
            rec.close()
        _clock_figures(res, warmup_s)
    finally:
        if hasattr(res.attached, "close"):  # closed already unless the run failed
            try:
                res.attached.close()
            except Exception:
                pass
        kids.stop_all()
        res.children = kids.summary()
        res.loadavg_end = list(os.getloadavg())
        if keep_logs:
            print(f"bench: children's logs kept in {kids.log_dir}", file=sys.stderr)
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    return res


def _clock_figures(res: SystemRun, warmup_s: float) -> None:
    from protocol import codec
    from protocol import messages as m

    rec = res.recorder
    ticks = list(rec.ticks)
    if not ticks:
        return
    res.reached_s = max(s for _, s in ticks)
    start = next(((w, s) for w, s in ticks if s >= min(warmup_s, res.duration_s / 2)), ticks[0])
    end = max(ticks, key=lambda ws: ws[1])
    end = min((ws for ws in ticks if ws[1] == end[1]), key=lambda ws: ws[0])  # first receipt
    if end[0] > start[0]:
        res.factor = (end[1] - start[1]) / (end[0] - start[0])
        res.factor_window = (end[1] - start[1], end[0] - start[0])
    stalled, factors = set(), []
    for _, payload in rec.clocks:
        try:
            c = codec.decode(payload, m.Clock)
        except codec.DecodeError:
            continue
        stalled.update(c.stalled)
        if c.stamp >= res.reached_s / 2 and c.stamp > 0:
            factors.append(c.measured_factor)
    res.stalled = sorted(stalled)
    res.world_factor_median = float(np.median(factors)) if factors else None


# --- latency ---------------------------------------------------------------------------------


def _stats(values_s: list[float]) -> dict:
    if not values_s:
        return {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None, "mean_ms": None}
    a = np.asarray(values_s) * 1e3
    p50, p99 = np.percentile(a, [50, 99])
    return {"n": int(a.size), "p50_ms": float(p50), "p99_ms": float(p99),
            "max_ms": float(a.max()), "mean_ms": float(a.mean())}


def latencies(rec: Recorder) -> dict:
    """Match scans, observations and map updates (see the module docstring); the rows and the
    counts."""
    from protocol import codec
    from protocol import messages as m

    bad = defaultdict(int)

    def decoded(items, cls):
        for t, payload in items:
            try:
                yield t, codec.decode(payload, cls)
            except codec.DecodeError:
                bad[cls.__name__] += 1

    scan_at: dict[tuple[str, float], float] = {}
    for t, s in decoded(rec.scans, m.Scan):
        scan_at.setdefault((s.robot_id, round(s.stamp, 6)), t)
    obs_at: dict[float, list[tuple[float, str]]] = defaultdict(list)
    budget: dict[tuple[str, float], int] = defaultdict(int)  # box entries not yet matched
    scan_obs = []
    n_obs = no_scan = 0
    for t, b in decoded(rec.boxes, m.BoxObservations):
        n_obs += 1
        st = round(b.stamp, 6)
        obs_at[st].append((t, b.robot_id))
        budget[(b.robot_id, st)] += len(b.observations)
        ts = scan_at.get((b.robot_id, st))
        if ts is None:
            no_scan += 1
        else:
            scan_obs.append(t - ts)
    obs_map, scan_map = [], []
    seen: set[tuple[str, float]] = set()
    n_updates = repeats = no_obs = 0
    unmatched: list[dict] = []
    for t, f in sorted(decoded(rec.fused, m.FusedBox), key=lambda x: x[0]):
        n_updates += 1
        k = (f.box_id, round(f.stamp, 6))
        if k in seen:
            repeats += 1
            continue
        seen.add(k)
        cands = [(to, rid) for to, rid in obs_at.get(k[1], ())
                 if rid in f.robots and to <= t and budget[(rid, k[1])] > 0]
        if not cands:
            no_obs += 1
            if len(unmatched) < 20:
                unmatched.append({"box_id": f.box_id, "stamp": f.stamp, "state": f.state,
                                  "robots": list(f.robots), "seq": f.seq,
                                  "observations_at_stamp": [
                                      rid for _, rid in obs_at.get(k[1], ())]})
            continue
        to, rid = max(cands)
        budget[(rid, k[1])] -= 1
        obs_map.append(t - to)
        ts = scan_at.get((rid, k[1]))
        if ts is not None:
            scan_map.append(t - ts)
    rows = []
    for path, vals in zip(PATHS, (scan_obs, obs_map, scan_map)):
        r = {"path": path, **_stats(vals)}
        if r["n"]:
            r["met_p50"] = bool(r["p50_ms"] <= TARGETS_MS["p50"])
            r["met_p99"] = bool(r["p99_ms"] <= TARGETS_MS["p99"])
        rows.append(r)
    left = sorted(k for k, v in budget.items() if v > 0)
    counts = {"scans": len(scan_at), "observations": n_obs, "map_updates": n_updates,
              "observations_without_map_update": len(left),
              "map_updates_matched": len(obs_map), "map_updates_repeated": repeats,
              "map_updates_without_observation": no_obs, "observations_without_scan": no_scan,
              "decode_errors": dict(bad)}
    return {"rows": rows, "counts": counts, "unmatched_map_updates": unmatched,
            "observations_without_map_update": [{"robot": r, "stamp": st} for r, st in left[:20]]}


def _ours(res: SystemRun) -> float | None:
    """CPU time of the children and this process over the window, as a share of all CPUs."""
    if res.cpu_window_wall_s <= 0:
        return None
    cpu = sum(res.cpu_s.values()) + res.bench_cpu_s
    return cpu / (res.cpu_window_wall_s * (os.cpu_count() or 1))


def system_doc(res: SystemRun) -> dict:
    """The parts of a run every bench reports."""
    return {
        "scenario": res.scenario, "robots": len(res.robot_ids),
        "realtime_factor": res.realtime_factor, "duration_s": res.duration_s,
        "busy": res.busy, "reached_s": round(res.reached_s, 3), "factor": res.factor,
        "factor_window_s": list(res.factor_window) if res.factor_window else None,
        "world_factor_median": res.world_factor_median,
        "startup_wall_s": None if math.isnan(res.startup_wall_s) else res.startup_wall_s,
        "stalled": res.stalled, "truncated": res.truncated,
        "cpu_window_wall_s": res.cpu_window_wall_s, "cpu_s": res.cpu_s,
        "bench_cpu_s": res.bench_cpu_s, "machine_busy": res.machine_busy,
        "ours_busy": _ours(res), "crashed": res.crashed, "children": res.children,
        "loadavg_start": res.loadavg_start, "loadavg_end": res.loadavg_end,
    }


def measure(scenario: str | Path, duration_s: float = 120.0, realtime_factor: float = 1.0,
            busy: int = 0, secure: bool = False) -> dict:
    res = run_system(scenario, realtime_factor=realtime_factor, duration_s=duration_s, busy=busy,
                     latency=True, secure=secure)
    doc = {**system_doc(res), **latencies(res.recorder), "cpu_count": os.cpu_count(),
           "targets_ms": TARGETS_MS, "previous_ms": PREVIOUS_MS, "secure": secure}
    return doc


TRANSPORTS = ("plain", "tls")
PING_SIZES = (100, 16384)  # bytes: an ack or a clock tick; a scan with room to spare
PING_COUNT = 1000


def _ping_router(kids: Children, tmp: Path, secure: bool, fleet: str):
    """A router child over one transport and the world's and robot r1's session configs."""
    from protocol.session import make_config, resolve_credentials

    port = free_port()
    ep = f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}"
    secured, creds = [], {"world": None, "r1": None}
    if secure:
        from fleet.launch import secure_credentials

        folder = secure_credentials(tmp / "credentials", fleet, ["r1"])
        secured = ["--credentials", str(folder)]
        creds = {i: resolve_credentials(credentials_dir=str(folder), identity=i, env={})
                 for i in creds}
    kids.boxpush(f"router-{'tls' if secure else 'plain'}", "router", "router", "--listen", ep,
                 "--fleet", fleet, *secured)
    deadline = time.monotonic() + 30.0
    while not _port_open(port):
        if kids.dead() or time.monotonic() > deadline:
            raise BenchError(f"the router did not come up on {ep}")
        time.sleep(0.05)
    return ep, {i: make_config(connect=[ep], connect_timeout_s=20.0, env={}, credentials=c)
                for i, c in creds.items()}


class _Pinger:
    """The pacing handshake between two sessions of this process: the world's puts a tick on
    ``world/robots/r1/tick``, robot r1's answers on ``robots/r1/ack`` from its callback."""

    def __init__(self, world, robot, fleet: str, ep: str) -> None:
        from protocol import keys

        tick, ack = keys.tick(fleet, "r1"), keys.ack(fleet, "r1")
        self.echo = robot.declare_publisher(ack)
        self.subs = [robot.declare_subscriber(tick, lambda s: self.echo.put(s.payload))]
        self.got = threading.Event()
        self.subs.append(world.declare_subscriber(ack, lambda _s: self.got.set()))
        self.pub = world.declare_publisher(tick)
        deadline = time.monotonic() + 10.0
        while not (self.pub.matching_status.matching and self.echo.matching_status.matching):
            if time.monotonic() > deadline:
                raise BenchError(f"round trips: the two sessions never matched on {ep}")
            time.sleep(0.02)

    def once(self, payload: bytes) -> float | None:
        """One round trip, wall s (None: no answer within 1 s)."""
        self.got.clear()
        t0 = time.perf_counter()
        self.pub.put(payload)
        return time.perf_counter() - t0 if self.got.wait(1.0) else None


def round_trips(sizes=PING_SIZES, count: int = PING_COUNT, fleet: str = FLEET) -> dict:
    """Tick -> ack round trips through a plain and a secured router child, both up at once,
    one round trip over each in turn (the order swapped every time), so both see the same
    machine. Per size and transport: p50, p99 (wall ms) and how many got no answer."""
    from protocol.session import open_session

    tmp = Path(tempfile.mkdtemp(prefix="boxpush-ping-"))
    kids = Children(tmp / "logs")
    try:
        routers = {t: _ping_router(kids, tmp, t == "tls", fleet) for t in TRANSPORTS}
        with contextlib.ExitStack() as stack:
            pingers = {}
            for t, (ep, confs) in routers.items():
                world = stack.enter_context(open_session(confs["world"]))
                robot = stack.enter_context(open_session(confs["r1"]))
                pingers[t] = _Pinger(world, robot, fleet, ep)
            out = {}
            for size in sizes:
                payload = bytes(size)
                rtts = {t: [] for t in TRANSPORTS}
                lost = dict.fromkeys(TRANSPORTS, 0)
                for i in range(count + 20):  # the first 20 warm up
                    for t in (TRANSPORTS if i % 2 == 0 else TRANSPORTS[::-1]):
                        dt = pingers[t].once(payload)
                        if dt is None:
                            lost[t] += 1
                        elif i >= 20:
                            rtts[t].append(dt)
                out[str(size)] = {t: {**_stats(rtts[t]), "lost": lost[t]} for t in TRANSPORTS}
        return out
    finally:
        kids.stop_all()
        shutil.rmtree(tmp, ignore_errors=True)


def _median(values: list) -> float | None:
    vs = [v for v in values if v is not None]
    return float(np.median(vs)) if vs else None


def compare_tls(scenario: str | Path, runs: int = 3, duration_s: float = 30.0,
                realtime_factor: float = 1.0, busy: int = 0, progress=None) -> dict:
    """``runs`` runs over plain TCP and as many secured, interleaved (plain, tls, tls, plain,
    ...); per path the median over runs of each run's p50 and p99, and TLS / plain."""
    order = [t for i in range(runs) for t in (TRANSPORTS if i % 2 == 0 else TRANSPORTS[::-1])]
    if progress:
        progress(f"round trips: {PING_COUNT} per size over each transport, alternating")
    rt = []
    for size, by in round_trips().items():
        row = {"bytes": int(size), **by}
        for q in ("p50_ms", "p99_ms"):
            a, b = row["plain"][q], row["tls"][q]
            row[f"ratio_{q[:3]}"] = b / a if a and b is not None else None
        rt.append(row)
    docs = []
    for n, transport in enumerate(order, start=1):
        if progress:
            progress(f"fleet run {n}/{len(order)}: {transport}")
        docs.append(measure(scenario, duration_s, realtime_factor, busy, transport == "tls"))
    rows = []
    for path in PATHS:
        row = {"path": path}
        for t in TRANSPORTS:
            mine = [next(r for r in d["rows"] if r["path"] == path) for d in docs
                    if d["secure"] == (t == "tls")]
            row[t] = {"p50_ms": _median([r["p50_ms"] for r in mine]),
                      "p99_ms": _median([r["p99_ms"] for r in mine]),
                      "n": sum(r["n"] for r in mine)}
        for q in ("p50_ms", "p99_ms"):
            a, b = row["plain"][q], row["tls"][q]
            row[f"ratio_{q[:3]}"] = b / a if a and b is not None else None
        rows.append(row)
    return {"scenario": str(scenario), "runs": runs, "duration_s": duration_s,
            "realtime_factor": realtime_factor, "busy": busy, "order": order, "rows": rows,
            "round_trips": rt, "ping_count": PING_COUNT,
            "crashed": [c for d in docs for c in d["crashed"]],
            "per_run": [{"transport": t, "rows": d["rows"], "loadavg_start": d["loadavg_start"],
                         "truncated": d["truncated"]} for t, d in zip(order, docs)],
            "cpu_count": os.cpu_count()}


def tls_table(doc: dict) -> str:
    lines = [f"boxpush bench latency --tls: {Path(doc['scenario']).name}, {doc['runs']} runs of "
             f"each transport of {doc['duration_s']:g} s sim at realtime factor "
             f"{doc['realtime_factor']:g}, interleaved ({' '.join(doc['order'])})",
             "plain: TCP, no authentication; tls: TLS with client certificates, usrpwd, ACL",
             "medians over the runs of each run's p50 and p99, wall ms",
             "",
             f"{'path':<20}{'plain p50':>10}{'tls p50':>9}{'ratio':>7}"
             f"{'plain p99':>11}{'tls p99':>9}{'ratio':>7}",
             "-" * 73]

    def ratio(v):
        return f"{v:7.2f}" if v is not None else f"{'-':>7}"
    for r in doc["round_trips"]:
        lost = r["plain"]["lost"] + r["tls"]["lost"]
        lines.append(f"{'tick -> ack ' + str(r['bytes']) + ' B':<20}"
                     f"{_ms(r['plain']['p50_ms']):>10}{_ms(r['tls']['p50_ms']):>9}"
                     f"{ratio(r['ratio_p50'])}{_ms(r['plain']['p99_ms']):>11}"
                     f"{_ms(r['tls']['p99_ms']):>9}{ratio(r['ratio_p99'])}"
                     + (f"  ({lost} lost)" if lost else ""))
    for r in doc["rows"]:
        lines.append(f"{r['path']:<20}{_ms(r['plain']['p50_ms']):>10}{_ms(r['tls']['p50_ms']):>9}"
                     f"{ratio(r['ratio_p50'])}{_ms(r['plain']['p99_ms']):>11}"
                     f"{_ms(r['tls']['p99_ms']):>9}{ratio(r['ratio_p99'])}")
    lines += ["", f"tick -> ack: {doc['ping_count']} round trips per size over each transport, "
                  "one over each in turn (world and robot sessions in this process, a plain and "
                  "a secured router child); the other paths: the fleet's runs, as `boxpush "
                  "bench latency` measures them",
              "each fleet run, scan -> map p50 / p99 ms:"]
    for run in doc["per_run"]:
        r = next(x for x in run["rows"] if x["path"] == "scan -> map")
        lines.append(f"       {run['transport']:<6} {_ms(r['p50_ms'])} {_ms(r['p99_ms'])}  "
                     f"(n {r['n']}, load {run['loadavg_start'][0]:.2f})"
                     + ("  STOPPED at the wall cap" if run["truncated"] else ""))
    for cr in doc["crashed"]:
        lines.append(f"CRASHED: {cr['name']} (exit code {cr['returncode']})")
    return "\n".join(lines)


def _ms(v) -> str:
    return f"{v:8.2f}" if v is not None else f"{'-':>8}"


def table(doc: dict) -> str:
    la0, la1 = doc["loadavg_start"], doc["loadavg_end"]
    busy = doc["busy"]
    lines = [f"boxpush bench latency: {Path(doc['scenario']).name} ({doc['robots']} robots), "
             f"{doc['duration_s']:g} s sim at realtime factor {doc['realtime_factor']:g}, "
             f"{busy} busy process{'' if busy == 1 else 'es'}",
             "",
             f"{'path':<20}{'n':>5}{'p50':>8}{'p99':>8}{'max':>8}{'mean':>8}"
             f"  {'target p50/p99':>14}  {'met p50/p99':>11}",
             f"{'':<20}{'':>5}{'ms':>8}{'ms':>8}{'ms':>8}{'ms':>8}{'ms':>16}",
             "-" * 87]
    tp50, tp99 = doc["targets_ms"]["p50"], doc["targets_ms"]["p99"]
    for r in doc["rows"]:
        met = "-" if not r["n"] else (
            f"{'yes' if r['met_p50'] else 'NO'} / {'yes' if r['met_p99'] else 'NO'}")
        lines.append(f"{r['path']:<20}{r['n']:>5}{_ms(r['p50_ms'])}{_ms(r['p99_ms'])}"
                     f"{_ms(r['max_ms'])}{_ms(r['mean_ms'])}"
                     f"  {f'{tp50:g} / {tp99:g}':>14}  {met:>11}")
    c = doc["counts"]
    lines += ["",
              f"heard: {c['scans']} scans, {c['observations']} observations, "
              f"{c['map_updates']} map updates",
              f"       updates: {c['map_updates_matched']} matched, "
              f"{c['map_updates_repeated']} repeating a stamp, "
              f"{c['map_updates_without_observation']} without an observation",
              f"       observations: {c['observations_without_map_update']} without a map "
              f"update, {c['observations_without_scan']} without their scan",
              "previous figures (from outside, before the current change):"]
    for k, v in doc["previous_ms"].items():
        lines.append(f"       p50 {v['p50']} ms, p99 {v['p99']} ms {k}")
    f = doc["factor"]
    lines.append(f"reached {doc['reached_s']:.1f} s sim, factor "
                 f"{'-' if f is None else f'{f:.3f}'} (the world's own "
                 f"{doc['world_factor_median'] or 0:.3f}); stalled robots: "
                 f"{', '.join(doc['stalled']) or 'none'}")
    lines.append(f"{doc['cpu_count']} CPUs; load average {la0[0]:.2f} {la0[1]:.2f} {la0[2]:.2f} "
                 f"at the start, {la1[0]:.2f} {la1[1]:.2f} {la1[2]:.2f} at the end")
    lines.append(busy_line(doc))
    if doc["truncated"]:
        lines.append("STOPPED at the wall-time cap before the duration")
    for cr in doc["crashed"]:
        lines.append(f"CRASHED: {cr['name']} (exit code {cr['returncode']})")
    return "\n".join(lines)


def busy_line(doc: dict) -> str:
    """How busy the CPUs were while the run was measured, and how much of it was not ours."""
    allb, ours = doc.get("machine_busy"), doc.get("ours_busy")
    if allb is None or ours is None:
        return "CPU use during the run: not measured"
    return (f"CPUs busy during the run: {100 * allb:.0f}% (this bench and its children "
            f"{100 * ours:.0f}%, everything else {100 * max(0.0, allb - ours):.0f}%)")


def sigterm_as_interrupt() -> None:
    """SIGTERM ends a bench the way Ctrl-C does, so its children are ended too."""
    def handler(_sig, _frame):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, handler)


def run(args: argparse.Namespace) -> int:
    from protocol.errors import SetupError

    if args.duration is None:
        args.duration = 30.0 if args.tls else 120.0
    if not args.duration > 0:
        raise SetupError("--duration must be > 0")
    if args.runs < 1:
        raise SetupError("--runs must be >= 1")
    if args.realtime_factor < 0:
        raise SetupError("--realtime-factor must be >= 0")
    if args.busy < 0:
        raise SetupError("--busy must be >= 0")
    from world_sim.scenario import load

    try:
        load(args.scenario)
    except (OSError, ValueError) as e:
        raise SetupError(f"scenario {args.scenario}: {e}") from None
    sigterm_as_interrupt()
    try:
        if args.tls:
            doc = compare_tls(args.scenario, args.runs, args.duration, args.realtime_factor,
                              args.busy, progress=lambda t: print(f"bench: {t}", file=sys.stderr,
                                                                  flush=True))
        else:
            doc = measure(args.scenario, args.duration, args.realtime_factor, args.busy)
    except BenchError as e:
        print(f"boxpush bench latency: {e}", file=sys.stderr)
        return 1
    print(json.dumps(doc, indent=2) if args.json else tls_table(doc) if args.tls else table(doc))
    return 1 if doc["crashed"] else 0
