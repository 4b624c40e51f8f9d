"""``boxpush bench push``: how well the fleet delivers boxes to goals.

Cases (``--cases``), each a scenario with ``[[goals]]``:

* **default**: scenarios/push.toml, the default world (3 robots, 4 boxes) with a goal for
  every box, in at most 240 sim s;
* **dense**: scenarios/dense_push.toml, the dense world (8 robots) with goals for 10 boxes, in
  at most 600 sim s;
* **heavy**: scenarios/heavy.toml, a 20 kg box that needs two robots beside a light one, in at
  most 240 sim s;
* **kill**: scenarios/push.toml again, the first robot seen pushing killed at that moment (in
  process: its core is dropped and the dispatcher told it left, as liveliness tells it; its body
  stays where it stopped), in at most 300 sim s;
* **kill-late**: the same, the pusher killed 4 sim s into its push (its box has moved and may
  stand against the body);
* **kill-two**: scenarios/push.toml cut to r1, r2 and the goal of b1 (the world of the
  real-process test, tests/integration/test_push.py), the pusher killed 0.6 sim s into its
  push: its drive rolls it on with the box, unseen, before its command times out, and the
  survivor alone finishes the box; ``--kill-after S`` sets the delay of every kill case.

By default each case runs in this process (fleet.inprocess.run: world, robot cores, the
coordinator's core and its dispatcher, the very code the processes run) once per seed
(``--seeds``, from ``--seed``: the scenario's seed, so every sensor's noise and every robot's
search differ), ending when every goal is delivered or failed, or at the case's limit. With
``--processes`` each case runs once as real processes on 127.0.0.1 (router, coordinator, one
process per robot, the world at realtime factor 0), watched as ``boxpush fleet`` watches.

Figures per case: the fraction of goals delivered within their tolerances against the truth
at the end (pooled over seeds), sim time to deliver (median and max over delivered goals),
contacts counted from the truth (robot-robot, robot-wall, box-obstacle; fleet/contacts.py),
the wall time of each robot's task tick (pusher and tracker, ms: median, p95, max), that of
its avoidance (ORCA, robots/avoidance.py) per control tick, with how many commands it changed
and how often no velocity met every constraint, and the
force the robots pushed with (N, from the physics' contact impulses sampled at 5 Hz: median
and max while in contact, against their traction).

Targets, printed PASS/FAIL (the exit code does not depend on them): >= 95 % delivered within
tolerance in the case's limit (the kill cases: >= 90 %), 0 robot-robot contacts, <= 20 ms per
tick (p95; ``-`` and null in the JSON when no tick was measured, as in real processes).

``--json [PATH]``: the JSON document on stdout instead of the table, or written to PATH.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from world_sim.scenario import load

REPO = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Case:
    name: str
    path: Path
    limit_s: float
    kill: bool = False
    kill_after_s: float = 0.0  # sim s into the first push
    robots: tuple[str, ...] = ()  # the scenario cut to these robots and goals (empty: all)
    goals: tuple[str, ...] = ()

    def scenario(self):
        """The case's world (cut down when ``robots`` or ``goals`` say so)."""
        sc = load(self.path)
        if self.robots:
            sc = sc.replace(robots=tuple(r for r in sc.robots if r.robot_id in self.robots))
        if self.goals:
            kept = tuple(g for g in sc.goals if g.goal_id in self.goals)
            boxes = {g.box_id for g in kept}
            sc = sc.replace(boxes=tuple(b for b in sc.boxes if b.box_id in boxes), goals=kept)
        return sc


CASES = {
    "default": Case("default", REPO / "scenarios" / "push.toml", 240.0),
    "dense": Case("dense", REPO / "scenarios" / "dense_push.toml", 600.0),
    "heavy": Case("heavy", REPO / "scenarios" / "heavy.toml", 240.0),
    "kill": Case("kill", REPO / "scenarios" / "push.toml", 300.0, kill=True),
    "kill-late": Case("kill-late", REPO / "scenarios" / "push.toml", 300.0, kill=True,
                      kill_after_s=4.0),
    "kill-two": Case("kill-two", REPO / "scenarios" / "push.toml", 300.0, kill=True,
                     kill_after_s=0.6, robots=("r1", "r2"), goals=("g-b1",)),
}
TARGET_DELIVERED = 0.95
TARGET_DELIVERED_KILL = 0.90
TARGET_TICK_MS = 20.0


def _ended(res) -> bool:
    st = res.goal_status
    return len(st) == len(res.goals) and all(s.state in ("delivered", "failed", "cancelled")
                                             for s in st.values())


def push_forces(world) -> list[float]:
    """The force (N) each robot now presses on boxes with: its contact impulses with boxes
    over the last step."""
    boxes = set(world.boxes.values())
    out = []
    for rb in world.robots.values():
        total = [0.0]

        def add(arb, total=total):
            if any(s.body in boxes for s in arb.shapes):
                total[0] += abs(arb.total_impulse)

        rb.body.each_arbiter(add)
        if total[0] > 0.0:
            out.append(total[0] / world.step_s)
    return out


def run_inprocess(case: Case, seed: int) -> dict:
    from fleet import inprocess

    sc = case.scenario().replace(seed=seed)
    ticks: list[float] = []
    avoids: list[float] = []
    forces: list[float] = []

    def instrument(cores):
        for core in cores.values():
            command = core.avoidance.command

            def timed_avoid(*a, command=command, **kw):
                t0 = time.perf_counter()
                try:
                    return command(*a, **kw)
                finally:
                    avoids.append(time.perf_counter() - t0)
            core.avoidance.command = timed_avoid
            step = core.tasks.step

            def timed(*a, step=step, **kw):
                t0 = time.perf_counter()
                try:
                    return step(*a, **kw)
                finally:
                    if core.tasks.pusher is not None:
                        ticks.append(time.perf_counter() - t0)
            core.tasks.step = timed

    killed: list[tuple[str, float]] = []
    pushed_at: list[float] = []

    def stop_when(res) -> bool:
        forces.extend(push_forces(res.world))
        if case.kill and not killed:
            pushing = [s for _, s in sorted(res.goal_status.items()) if s.state == "pushing"]
            if pushing and pushing[0].robots:
                pushed_at[:] = pushed_at or [res.world.time]
            if pushing and pushing[0].robots and res.world.time >= pushed_at[0] + case.kill_after_s:
                rid = pushing[0].robots[0]
                res.cores.pop(rid)
                res.dispatcher.robot_gone(rid, res.world.time)
                killed.append((rid, res.world.time))
        return _ended(res)

    wall0 = time.monotonic()
    res = inprocess.run(sc, duration_s=case.limit_s, coordinator=True, instrument=instrument,
                        stop_when=stop_when)
    wall = time.monotonic() - wall0
    rep = res.goal_report()
    for row in rep["goals"]:
        st = res.goal_status.get(row["goal_id"])
        row["state"] = st.state if st else "unknown"
        row["reason"] = st.reason if st else ""
        row["robots"] = list(st.robots) if st else []
    return {"case": case.name, "seed": seed, "sim_s": round(res.world.time, 2),
            "wall_s": round(wall, 1), "goals": rep["goals"],
            "delivered_fraction": rep["delivered_fraction"],
            "contacts": res.contact_counter.summary(),
            "contact_events": contact_events(res.contact_counter),
            "tick_s": ticks, "force_n": forces,
            "avoid_s": avoids,
            "avoided": {"changed": sum(c.avoidance.changed for c in res.cores.values()),
                        "infeasible": sum(c.avoidance.infeasible for c in res.cores.values())},
            "killed": [{"robot_id": r, "at_s": round(t, 2)} for r, t in killed]}


class _Watch:
    """The bench's view of a real fleet: an Observer, and the scenario's goals put once the
    coordinator answers (from a thread: the coordinator starts after this attaches)."""

    def __init__(self, session, fleet: str, sc) -> None:
        import threading

        from fleet.goal_cli import put_goals
        from fleet.observer import Observer

        self.observer = Observer(session, fleet, scenario=sc)
        self.thread = threading.Thread(target=put_goals, args=(session, fleet, sc),
                                       kwargs={"timeout_s": 240.0}, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.observer.close()


def run_processes(case: Case, tmp: Path) -> dict:
    from .latency import BenchError, run_system

    sc = load(case.path)
    wall0 = time.monotonic()
    res = run_system(case.path, realtime_factor=0.0, duration_s=case.limit_s, fleet="pushbench",
                     attach=lambda session: _Watch(session, "pushbench", sc))
    wall = time.monotonic() - wall0
    if res.crashed:
        raise BenchError(f"case {case.name}: " + ", ".join(
            f"{c['name']} exited with {c['returncode']}:\n{c['log_tail']}" for c in res.crashed))
    obs = res.attached.observer
    rep = obs.goal_report()
    return {"case": case.name, "seed": sc.seed, "sim_s": round(obs.sim_time, 2),
            "wall_s": round(wall, 1), "goals": rep["goals"],
            "delivered_fraction": rep["delivered_fraction"],
            "contacts": obs.contacts.summary() if obs.contacts else None,
            "contact_events": contact_events(obs.contacts), "tick_s": [],
            "force_n": []}


def contact_events(counter) -> list[dict]:
    """Each contact's onset from the truth, for a run's JSON: who touched what, when (sim s)."""
    if counter is None:
        return []
    return [{"kind": c.kind, "a": c.a, "b": c.b, "at_s": round(c.stamp, 2)}
            for c in counter.events]


def _ms(values, q) -> float | None:
    return round(1e3 * float(np.quantile(values, q)), 3) if len(values) else None


def summarise(case: Case, runs: list[dict]) -> dict:
    rows = [g for r in runs for g in r["goals"]]
    done = [g for g in rows if g["delivered"]]
    times = [g["time_s"] for g in done if g["time_s"] is not None]
    ticks = [t for r in runs for t in r["tick_s"]]
    forces = [f for r in runs for f in r["force_n"]]
    contacts = {k: sum((r["contacts"] or {}).get(k, 0) for r in runs)
                for k in ("robot_robot", "robot_wall", "box_obstacle")}
    frac = len(done) / len(rows) if rows else None
    tick_p95 = _ms(ticks, 0.95)
    avoids = [t for r in runs for t in r.get("avoid_s", ())]
    return {
        "case": case.name, "limit_s": case.limit_s,
        "kill_after_s": case.kill_after_s if case.kill else None,
        "runs": len(runs), "goals": len(rows),
        "delivered": len(done), "delivered_fraction": frac,
        "time_to_deliver_s": {"median": float(np.median(times)) if times else None,
                              "max": max(times) if times else None},
        "contacts": contacts,
        "tick_ms": {"median": _ms(ticks, 0.5), "p95": tick_p95,
                    "max": _ms(ticks, 1.0), "n": len(ticks)},
        "avoid_ms": {"median": _ms(avoids, 0.5), "p95": _ms(avoids, 0.95),
                     "max": _ms(avoids, 1.0), "n": len(avoids),
                     "changed": sum(r.get("avoided", {}).get("changed", 0) for r in runs),
                     "infeasible": sum(r.get("avoided", {}).get("infeasible", 0) for r in runs)},
        "force_n": {"median": float(np.median(forces)) if forces else None,
                    "max": float(np.max(forces)) if forces else None},
        "failed": sorted({f"{g['goal_id']}: {g.get('reason') or g.get('state')}"
                          for g in rows if not g["delivered"]})[:20],
        "pass": {"delivered": frac is not None and frac >= (TARGET_DELIVERED_KILL if case.kill
                                                           else TARGET_DELIVERED),
                 "robot_robot": contacts["robot_robot"] == 0,
                 "tick": None if tick_p95 is None else tick_p95 <= TARGET_TICK_MS},
        "wall_s": round(sum(r["wall_s"] for r in runs), 1),
    }


def table(summaries: list[dict]) -> str:
    out = [f"{'case':<9s}{'runs':>5s}{'goals':>6s}{'delivered':>11s}{'t median':>10s}"
           f"{'t max':>8s}{'r-r':>5s}{'r-wall':>7s}{'box-obs':>8s}{'tick p95':>10s}"
           f"{'tick max':>10s}{'force med':>10s}{'force max':>10s}  targets"]
    for s in summaries:
        t, c, k, f = s["time_to_deliver_s"], s["contacts"], s["tick_ms"], s["force_n"]
        fmt = lambda v, spec: (format("-", ">" + spec.split(".")[0]) if v is None  # noqa: E731
                               else format(v, spec))
        ok = " ".join(f"{n}:{'-' if v is None else 'PASS' if v else 'FAIL'}"
                      for n, v in s["pass"].items())
        out.append(f"{s['case']:<9s}{s['runs']:>5d}{s['goals']:>6d}"
                   f"{fmt(100 * s['delivered_fraction'] if s['delivered_fraction'] is not None else None, '10.1f')}%"
                   f"{fmt(t['median'], '10.1f')}{fmt(t['max'], '8.1f')}{c['robot_robot']:>5d}"
                   f"{c['robot_wall']:>7d}{c['box_obstacle']:>8d}{fmt(k['p95'], '10.2f')}"
                   f"{fmt(k['max'], '10.2f')}{fmt(f['median'], '10.1f')}{fmt(f['max'], '10.1f')}"
                   f"  {ok}")
        a = s.get("avoid_ms") or {}
        if a.get("n"):
            out.append(f"    avoidance (ORCA) per control tick: median {a['median']:.3f} ms, "
                       f"p95 {a['p95']:.3f} ms, max {a['max']:.2f} ms over {a['n']} ticks; "
                       f"{a['changed']} commands changed, {a['infeasible']} infeasible")
        for why in s["failed"]:
            out.append(f"    not delivered: {why}")
    return "\n".join(out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cases", default="default,dense,heavy,kill,kill-late,kill-two",
                        help=f"comma-separated cases: {', '.join(CASES)}")
    parser.add_argument("--seeds", type=int, default=20, help="runs per case, in process")
    parser.add_argument("--seed", type=int, default=1, help="the first seed")
    parser.add_argument("--kill-after", type=float, metavar="S",
                        help="kill cases: kill the pusher S sim s into its push (kill: 0, "
                             "kill-late: 4, kill-two: 0.6)")
    parser.add_argument("--processes", action="store_true",
                        help="one run per case as real processes instead")
    parser.add_argument("--json", nargs="?", const="-", metavar="PATH",
                        help="the JSON document on stdout, or written to PATH")


def run(args: argparse.Namespace) -> int:
    import tempfile

    from protocol.errors import SetupError

    names = [c.strip() for c in args.cases.split(",") if c.strip()]
    bad = [n for n in names if n not in CASES]
    if bad or not names:
        raise SetupError(f"--cases: unknown {', '.join(bad) or '(none)'}; one of "
                         f"{', '.join(CASES)}")
    if args.seeds < 1:
        raise SetupError(f"--seeds {args.seeds}: must be >= 1")
    if args.kill_after is not None and not (math.isfinite(args.kill_after)
                                            and args.kill_after >= 0.0):
        raise SetupError(f"--kill-after {args.kill_after}: must be a finite number >= 0")
    doc = {"bench": "push", "mode": "processes" if args.processes else "inprocess",
           "cases": [], "runs": []}
    for name in names:
        case = CASES[name]
        if case.kill and args.kill_after is not None:
            case = dataclasses.replace(case, kill_after_s=args.kill_after)
        if args.processes and case.kill:
            print(f"{name}: in process only (real processes: tests/integration/test_push.py "
                  "kills a pusher with SIGKILL)", file=sys.stderr)
            continue
        if args.processes:
            with tempfile.TemporaryDirectory(prefix="boxpush-push-") as tmp:
                runs = [run_processes(case, Path(tmp))]
        else:
            runs = []
            for seed in range(args.seed, args.seed + args.seeds):
                r = run_inprocess(case, seed)
                runs.append(r)
                if args.json != "-":
                    print(f"{name} seed {seed}: {r['delivered_fraction']:.2f} delivered in "
                          f"{r['sim_s']:.0f} sim s ({r['wall_s']:.0f} wall s)", file=sys.stderr,
                          flush=True)
        doc["cases"].append(summarise(case, runs))
        for r in runs:
            r = dict(r)
            r["tick_ms_median"] = _ms(r.pop("tick_s"), 0.5)
            r["avoid_ms_median"] = _ms(r.pop("avoid_s", []), 0.5)
            forces = r.pop("force_n")
            r["force_n_max"] = float(max(forces)) if forces else None
            doc["runs"].append(r)
    text = json.dumps(doc, indent=2, default=lambda v: None if isinstance(v, float)
                      and not math.isfinite(v) else v)
    if args.json == "-":
        print(text)
    else:
        print(table(doc["cases"]))
        if args.json:
            Path(args.json).write_text(text + "\n", encoding="utf-8")
    return 0
