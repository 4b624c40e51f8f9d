"""``boxpush bench fleet``: how many robots the whole system holds at realtime factor 1, how
fast it runs flat out, and where the CPU goes.

Real processes on 127.0.0.1, started as ``boxpush fleet`` starts them (bench/latency.py
:func:`~bench.latency.run_system`): a router, the coordinator, one process per robot (each
subscribes to its camera, so every camera is rendered) and the world, which starts stepping
once everyone is up.

* **scale**: for each N of ``--robots``, a generated scenario (default.toml's physics, box and
  robot defaults; a 20 m x 16 m arena, 12 boxes of one size and face layout, N robots r1..rN on
  a 6 x 4 grid), run ``--duration`` sim seconds at realtime factor 1. The **factor** is sim time
  over wall time between the first tick at or after 1 s sim and the last one, as this process's
  own subscriber heard them (so start-up is not in it); the world's own ``measured_factor`` (a
  2 s window) is given too, as its median over the second half. N **holds real time** when the
  factor is >= 0.95. A run whose factor is low stops at a wall-time cap (twice the duration plus
  10 s) and its factor covers what it reached.
* **speed**: sim seconds per wall second at realtime factor 0 (the world as fast as its paced
  robots allow) for scenarios/default.toml and scenarios/dense.toml.
* **CPU**: per process, user + system seconds from /proc/<pid>/stat over the same window, just
  before the processes are ended, by role: world, coordinator, router, robots (mean and sum),
  and this bench's subscriber.

Target (issue): >= 16 robots at realtime factor 1. The world alone, in one process
(``boxpush bench world``), carried 24. ``--quick`` is a smoke run (2 and 4 robots, a few sim
seconds). The machine is shared: the load average is printed with the figures.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import tomllib
from pathlib import Path

from .latency import BenchError, run_system, sigterm_as_interrupt, system_doc

DEFAULT_ROBOTS = (4, 8, 12, 16, 20, 24)
QUICK_ROBOTS = (2, 4)
HOLDS = 0.95
TARGET_ROBOTS = 16
WORLD_ALONE_ROBOTS = 24
ARENA_M = (20.0, 16.0)
GRID = (6, 4)  # columns, rows: up to 24 robots
ROLES = ("world", "coordinator", "router")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", default=None, metavar="N,N,...",
                        help="robot counts for the scale runs (default "
                             f"{','.join(map(str, DEFAULT_ROBOTS))}; --quick: "
                             f"{','.join(map(str, QUICK_ROBOTS))})")
    parser.add_argument("--duration", type=float, default=None, metavar="SIM_S",
                        help="sim seconds per scale run (default 30; --quick: 6)")
    parser.add_argument("--speed-duration", type=float, default=None, metavar="SIM_S",
                        help="sim seconds per speed run at realtime factor 0 (default 60; "
                             "--quick: 5)")
    parser.add_argument("--robots-per-process", default="1", metavar="K,K,...",
                        help="robots per robot process for the scale runs, one series each "
                             "(default 1: a process per robot)")
    parser.add_argument("--quick", action="store_true",
                        help="a smoke run: 2 and 4 robots, a few sim seconds each")
    parser.add_argument("--json", action="store_true", help="print a JSON document")


# --- scenarios -------------------------------------------------------------------------------


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def _is_tables(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def dump_toml(doc: dict) -> str:
    """The subset of TOML the scenario files use: scalars, arrays, tables, arrays of tables."""
    lines: list[str] = []

    def table(prefix: str, d: dict) -> None:
        for k, v in d.items():
            if not isinstance(v, dict) and not _is_tables(v):
                lines.append(f"{k} = {_value(v)}")
        for k, v in d.items():
            if isinstance(v, dict):
                lines.append(f"\n[{prefix}{k}]")
                table(f"{prefix}{k}.", v)
            elif _is_tables(v):
                for item in v:
                    lines.append(f"\n[[{prefix}{k}]]")
                    table(f"{prefix}{k}.", item)

    table("", doc)
    return "\n".join(lines) + "\n"


def grid_robots(n: int) -> list[dict]:
    cols, rows = GRID
    if not 1 <= n <= cols * rows:
        raise ValueError(f"{n} robots: the grid holds 1 to {cols * rows}")
    w, d = ARENA_M
    dx, dy = (w - 3.2) / (cols - 1), (d - 4.0) / (rows - 1)
    out = []
    for i in range(n):
        c, r = i % cols, i // cols
        theta = math.remainder(0.5 + 0.9 * i, 2 * math.pi)
        out.append({"id": f"r{i + 1}",
                    "pose": [round(1.6 + c * dx, 3), round(2.0 + r * dy, 3), round(theta, 4)]})
    return out


def grid_boxes() -> list[dict]:
    """12 boxes between the robot rows, away from every robot's start."""
    w, d = ARENA_M
    out = []
    for r in range(3):
        for c in range(4):
            k = len(out)
            x, y = 3.3 + c * (w - 6.6) / 3, 4.0 + r * (d - 8.0) / 2
            out.append({"id": f"b{k + 1}", "pose": [round(x, 3), round(y, 3),
                                                    round(math.remainder(0.4 * k, math.pi), 4)]})
    return out


def scenario_toml(n: int) -> str:
    """default.toml with a 20 m x 16 m arena, 12 boxes and ``n`` robots on a grid."""
    from world_sim.scenario import DEFAULT_SCENARIO

    doc = tomllib.loads(Path(DEFAULT_SCENARIO).read_text(encoding="utf-8"))
    doc["name"] = f"fleet{n}"
    doc["arena"] = {**doc.get("arena", {}), "width_m": ARENA_M[0], "depth_m": ARENA_M[1],
                    "origin": [0.0, 0.0]}
    doc["boxes"] = grid_boxes()
    doc["robots"] = grid_robots(n)
    return dump_toml(doc)


# --- runs --------------------------------------------------------------------------------------


def _cpu_roles(doc: dict) -> dict:
    cpu = doc["cpu_s"]
    robots = [v for k, v in cpu.items() if k.startswith("robot-")]
    out = {r: cpu.get(r) for r in ROLES}
    out["robots_mean"] = sum(robots) / doc["robots"] if robots else None  # per robot
    out["robots_sum"] = sum(robots) if robots else None
    out["bench"] = doc["bench_cpu_s"]
    out["total"] = sum(cpu.values()) + doc["bench_cpu_s"]
    out["wall_s"] = doc["cpu_window_wall_s"]
    win = doc["factor_window_s"]
    # CPU seconds per sim second: the cores real time would take if nothing else were in the way
    out["cores_for_realtime"] = out["total"] / win[0] if win and win[0] > 0 else None
    return out


def _one(scenario: str | Path, label: str, rtf: float, duration_s: float,
         wall_cap_s: float, robots_per_process: int = 1) -> dict:
    res = run_system(scenario, realtime_factor=rtf, duration_s=duration_s, wall_cap_s=wall_cap_s,
                     robots_per_process=robots_per_process)
    doc = system_doc(res)
    doc["label"] = label
    doc["cpu"] = _cpu_roles(doc)
    return doc


def measure(robots=DEFAULT_ROBOTS, duration_s: float = 30.0, speed_duration_s: float = 60.0,
            log=None, per_process=(1,)) -> dict:
    from world_sim.scenario import DEFAULT_SCENARIO, DENSE_SCENARIO

    log = log or (lambda _msg: None)
    scale, speed = [], []
    with tempfile.TemporaryDirectory(prefix="boxpush-bench-fleet-") as tmp:
        for k in per_process:
            for n in robots:
                path = Path(tmp) / f"fleet{n}.toml"
                path.write_text(scenario_toml(n), encoding="utf-8")
                log(f"scale: {n} robots, {k} per process, {duration_s:g} s sim at realtime "
                    "factor 1")
                doc = _one(path, f"{n} robots", 1.0, duration_s, 2.0 * duration_s + 10.0, k)
                doc["robots_per_process"] = k
                doc["holds"] = bool(doc["factor"] is not None and doc["factor"] >= HOLDS
                                    and not doc["crashed"])
                scale.append(doc)
                log(f"  factor {doc['factor']}")
    for sc in (DEFAULT_SCENARIO, DENSE_SCENARIO):
        log(f"speed: {Path(sc).name}, {speed_duration_s:g} s sim at realtime factor 0")
        doc = _one(sc, Path(sc).stem, 0.0, speed_duration_s, 20.0 * speed_duration_s + 60.0)
        speed.append(doc)
        log(f"  factor {doc['factor']}")
    best_by_k = {k: max((d["robots"] for d in scale
                         if d["holds"] and d["robots_per_process"] == k), default=0)
                 for k in per_process}
    best = max(best_by_k.values(), default=0)
    # "holds" for N only if every smaller N tried (in the same series) held too
    below = [d["robots"] for d in scale if not d["holds"]
             and d["robots"] <= best_by_k[d["robots_per_process"]]]
    return {
        "cpu_count": os.cpu_count(), "loadavg_end": list(os.getloadavg()),
        "duration_s": duration_s, "speed_duration_s": speed_duration_s,
        "holds_threshold": HOLDS, "target_robots": TARGET_ROBOTS,
        "world_alone_robots": WORLD_ALONE_ROBOTS,
        "max_robots_realtime": best, "failed_below_max": below,
        "max_robots_realtime_by_per_process": {str(k): v for k, v in best_by_k.items()},
        "target_met": best >= TARGET_ROBOTS,
        "scale": scale, "speed": speed,
    }


# --- output ----------------------------------------------------------------------------------


def _f(v, fmt: str, width: int) -> str:
    return f"{'-':>{width}}" if v is None else f"{v:{width}{fmt}}"


def table(doc: dict) -> str:
    lines = [f"scale: realtime factor 1, {doc['duration_s']:g} s sim per run; K robots per "
             "robot process, every camera rendered", "",
             f"{'robots':>6}{'K':>4}{'reached':>9}{'factor':>8}{'world':>8}{'start-up':>10}"
             f"{'holds':>7}  stalled",
             f"{'':>6}{'':>4}{'sim s':>9}{'':>8}{'median':>8}{'wall s':>10}{'>=0.95':>7}",
             "-" * 64]
    for d in doc["scale"]:
        flags = ", ".join(d["stalled"]) or "-"
        if d["truncated"]:
            flags += " (wall cap)"
        if d["crashed"]:
            flags += " CRASHED: " + ", ".join(c["name"] for c in d["crashed"])
        lines.append(f"{d['robots']:>6}{d.get('robots_per_process', 1):>4}"
                     f"{d['reached_s']:>9.1f}{_f(d['factor'], '.3f', 8)}"
                     f"{_f(d['world_factor_median'], '.3f', 8)}"
                     f"{_f(d['startup_wall_s'], '.1f', 10)}{'yes' if d['holds'] else 'NO':>7}"
                     f"  {flags}")
    best = doc["max_robots_realtime"]
    lines.append("")
    by_k = ", ".join(f"{v} with K={k}" for k, v in doc["max_robots_realtime_by_per_process"]
                     .items())
    lines.append(f"holds real time (factor >= {doc['holds_threshold']}): up to {best} robots "
                 f"({by_k}); target >= {doc['target_robots']} robots: "
                 f"{'met' if doc['target_met'] else 'NOT met'}")
    lines.append(f"  (the world alone, in one process, bench world: {doc['world_alone_robots']} "
                 "robots at factor >= 1)")
    if doc["failed_below_max"]:
        lines.append(f"  but not at {', '.join(map(str, doc['failed_below_max']))} robots")
    lines += ["", f"speed: realtime factor 0, {doc['speed_duration_s']:g} s sim each", "",
              f"{'scenario':<10}{'robots':>7}{'reached':>9}{'wall':>8}{'sim/wall':>10}"
              f"{'start-up':>10}  stalled",
              f"{'':<10}{'':>7}{'sim s':>9}{'s':>8}{'':>10}{'wall s':>10}", "-" * 60]
    for d in doc["speed"]:
        win = d["factor_window_s"]
        lines.append(f"{d['label']:<10}{d['robots']:>7}{d['reached_s']:>9.1f}"
                     f"{_f(win[1] if win else None, '.1f', 8)}{_f(d['factor'], '.2f', 10)}"
                     f"{_f(d['startup_wall_s'], '.1f', 10)}  {', '.join(d['stalled']) or '-'}")
    lines += ["", "CPU seconds per process over the measured window (user + system, /proc)", "",
              f"{'run':<10}{'wall':>7}{'world':>8}{'coord':>8}{'router':>8}{'robot':>8}"
              f"{'robots':>8}{'bench':>7}{'total':>8}{'ours':>6}{'others':>7}{'cores':>7}",
              f"{'':<10}{'s':>7}{'':>8}{'':>8}{'':>8}{'mean':>8}{'sum':>8}{'':>7}{'':>8}"
              f"{'%':>6}{'%':>7}{'for x1':>7}", "-" * 93]
    for d in doc["scale"] + doc["speed"]:
        c = d["cpu"]
        label = d["label"] + (f"/{d['robots_per_process']}" if d.get("robots_per_process", 1) > 1
                              else "")
        ours, allb = d["ours_busy"], d["machine_busy"]
        others = None if ours is None or allb is None else 100 * max(0.0, allb - ours)
        lines.append(f"{label:<10}{c['wall_s']:>7.1f}{_f(c['world'], '.1f', 8)}"
                     f"{_f(c['coordinator'], '.1f', 8)}{_f(c['router'], '.1f', 8)}"
                     f"{_f(c['robots_mean'], '.2f', 8)}{_f(c['robots_sum'], '.1f', 8)}"
                     f"{_f(c['bench'], '.1f', 7)}{_f(c['total'], '.1f', 8)}"
                     f"{_f(None if ours is None else 100 * ours, '.0f', 6)}"
                     f"{_f(others, '.0f', 7)}{_f(c['cores_for_realtime'], '.2f', 7)}")
    la = doc["loadavg_end"]
    lines.append("")
    lines.append("ours: this bench and its children, % of all CPUs over the window; others: "
                 "every other")
    lines.append("process on the machine (/proc/stat); cores for x1: CPU seconds per sim second "
                 "(what")
    lines.append("realtime factor 1 would take if it scaled)")
    lines.append("")
    lines.append(f"{doc['cpu_count']} CPUs; load average at the end {la[0]:.2f} {la[1]:.2f} "
                 f"{la[2]:.2f}; per-run load averages in --json")
    return "\n".join(lines)


def _counts(text: str) -> list[int]:
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        out = []
    if not out or any(not 1 <= n <= GRID[0] * GRID[1] for n in out):
        from protocol.errors import SetupError

        raise SetupError(f"--robots {text!r}: give counts from 1 to {GRID[0] * GRID[1]}, "
                         "comma-separated")
    return out


def run(args: argparse.Namespace) -> int:
    from protocol.errors import SetupError

    robots = _counts(args.robots) if args.robots else list(
        QUICK_ROBOTS if args.quick else DEFAULT_ROBOTS)
    duration = args.duration or (6.0 if args.quick else 30.0)
    speed = args.speed_duration or (5.0 if args.quick else 60.0)
    if not (duration > 0 and speed > 0):
        raise SetupError("--duration and --speed-duration must be > 0")
    sigterm_as_interrupt()
    try:
        doc = measure(robots, duration, speed,
                      log=lambda msg: print(f"bench fleet: {msg}", file=sys.stderr, flush=True),
                      per_process=_counts(args.robots_per_process))
    except BenchError as e:
        print(f"boxpush bench fleet: {e}", file=sys.stderr)
        return 1
    print(json.dumps(doc, indent=2) if args.json else table(doc))
    crashed = any(d["crashed"] for d in doc["scale"] + doc["speed"])
    return 1 if crashed else 0
