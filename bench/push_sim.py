"""``python -m bench.push_sim``: robots pushing boxes to goal poses, in one process.

The world (world_sim.world.World) and one :class:`robots.pusher.Pusher` per robot, with no
transport: each robot's wheel command goes through the fleet's :class:`CommandQueue` (effect at
its stamp plus ``DEFAULT_LAG_S``); a robot sees its own pose as the truth and its box as the
truth of the last 10 Hz laser frame (up to 0.1 s old) plus noise (5 mm, 0.5 deg, 1-sigma), and
the noise-free laser scan of the last frame as base-frame points. Control runs at 50 Hz.

Cases (``--case``):

* ``single``: the default world; per seed, three of the four boxes (drawn) each get the
  nearest free robot and a goal 2-4 m away with a heading change of up to 90 deg, drawn so
  that goals stay clear of walls, robots and every other box's start and goal, and that the
  straight lines from start to goal of boxes pushed at once keep 1.5 m apart (crossing pushes
  are for a dispatcher to order, not for a pusher to survive). All three push
  at once; the other boxes' start poses and goals, and robots without a task (as squares), are
  each planner's obstacles.
* ``dense``: the same in scenarios/dense.toml (14 m x 10 m, pillars and a partition; ``--boxes``
  boxes, 3 by default, each with the nearest free robot of the eight).
* ``heavy``: one 20 kg box (98 N to slide, a robot pushes at most 78 N) and two robots, a team
  (slots 0 and 1) started by ``go`` once both wait at their contact points on the same segment
  (``--latch-go``: go kept from then on, the robots no longer waiting for each other).

Per run: delivered (truth within 5 cm and 5 deg when the pusher says ``done``, else at the
end), sim time to ``done``, robot-robot contacts (a pair closer than touching + 5 mm, counted
once per touch), the planning times (ms, every plan and re-plan) and the pushing force (each
robot's box contact impulses over the physics step, N: mean over the steps in contact, and max,
which includes the knocks of docking).

Example::

    python -m bench.push_sim --case single --seeds 10
    python -m bench.push_sim --case heavy --seeds 5 --json out.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from fleet.robot_config import floor_plan
from protocol.frames import compose, wrap_angle
from robots.box_path import Rect, rect_signed_distance
from robots.floor_plan import FloorPlan
from robots.kinematics import wheel_speeds
from robots.pusher import DONE, FAILED, PUSH, STALLED, WAIT, PushJob, PushParams, Pusher
from world_sim import scenario as scn
from world_sim.pacing import DEFAULT_LAG_S, CommandQueue
from world_sim.sensors.laser import true_ranges
from world_sim.world import World

TOL_M, TOL_RAD = 0.05, math.radians(5.0)
CONTROL_EVERY = 2  # physics steps per control tick (100 Hz physics, 50 Hz control)
FRAME_S = 0.1  # box estimates and scans at 10 Hz


@dataclass
class Task:
    robot_id: str
    box_id: str
    target: tuple[float, float, float]
    slot: int = 0
    team_size: int = 1


@dataclass
class TaskResult:
    robot_id: str
    box_id: str
    target: tuple[float, float, float]
    phase: str = ""
    reason: str = ""
    delivered: bool = False
    error_m: float = math.nan
    error_deg: float = math.nan
    time_s: float = math.nan
    replans: int = 0
    plan_ms: list = field(default_factory=list)


@dataclass
class RunResult:
    case: str
    seed: int
    tasks: list
    robot_contacts: int
    force_mean_n: float
    force_max_n: float
    duration_s: float
    step_ms: list = field(default_factory=list)
    contact_log: list = field(default_factory=list)  # (t, robot, robot, phase, phase)


def heavy_scenario(seed: int) -> scn.Scenario:
    return scn.loads(f"""
name = "heavy"
seed = {seed}
[[boxes]]
id = "h1"
pose = [4.0, 4.0, 0.0]
mass_kg = 20.0
[[robots]]
id = "r1"
pose = [2.5, 2.5, 0.0]
[[robots]]
id = "r2"
pose = [5.5, 2.5, 3.14159]
""", "heavy")


def _goal_ok(pose, L, W, plan: FloorPlan, others, margin=0.35) -> bool:
    from robots.box_path import perimeter_samples
    pts = perimeter_samples(L, W, 0.05)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    xy = np.column_stack([pose[0] + c * pts[:, 0] - s * pts[:, 1],
                          pose[1] + s * pts[:, 0] + c * pts[:, 1]])
    if not plan.inside(xy).all() or np.abs(plan.nearest(xy).distance).min() < margin:
        return False
    for o in others:
        if rect_signed_distance(xy, o.pose, o.length_m, o.width_m).min() < 0.6:
            return False
    return True


def _seg_gap(a, b, c, d) -> float:
    """Distance between the segments a-b and c-d (2D points)."""
    a, b, c, d = (np.asarray(v, float) for v in (a, b, c, d))

    def pt(p, q, r):
        e = r - q
        u = float(np.clip((p - q) @ e / max(e @ e, 1e-12), 0.0, 1.0))
        return float(np.linalg.norm(p - (q + u * e)))

    def side(o, p, q):
        return (p[0] - o[0]) * (q[1] - o[1]) - (p[1] - o[1]) * (q[0] - o[0])

    if side(a, b, c) * side(a, b, d) < 0 and side(c, d, a) * side(c, d, b) < 0:
        return 0.0
    return min(pt(a, c, d), pt(b, c, d), pt(c, a, b), pt(d, a, b))


def draw_tasks(sc: scn.Scenario, rng: np.random.Generator, n_boxes: int = 3) -> list[Task]:
    """Goals 2-4 m away, heading change up to 90 deg, for ``n_boxes`` boxes each with the
    nearest free robot."""
    plan = FloorPlan.from_outlines(floor_plan(sc))
    boxes = list(sc.boxes)
    pick = sorted(rng.choice(len(boxes), size=min(n_boxes, len(boxes), len(sc.robots)),
                             replace=False))
    taken: list[Rect] = [Rect(tuple(b.pose), b.length_m, b.width_m) for b in boxes]
    taken += [Rect(tuple(r.start_pose), 2 * r.radius_m, 2 * r.radius_m) for r in sc.robots]
    free = [r.robot_id for r in sc.robots]
    tasks = []
    lanes: list[tuple[int, tuple]] = []
    for k in pick:
        b = boxes[k]
        for _ in range(500):
            d = rng.uniform(2.0, 4.0)
            a = rng.uniform(-math.pi, math.pi)
            th = wrap_angle(b.pose[2] + rng.uniform(-math.pi / 2, math.pi / 2))
            goal = (b.pose[0] + d * math.cos(a), b.pose[1] + d * math.sin(a), th)
            others = [t for t in taken if t.pose != tuple(b.pose)]
            # Boxes pushed at once must not meet on the way (a dispatcher would order them):
            # the straight lines from start to goal keep 1.5 m apart.
            if _goal_ok(goal, b.length_m, b.width_m, plan, others) and all(
                    _seg_gap(b.pose[:2], goal[:2], boxes[j].pose[:2], g[:2]) >= 1.5
                    for j, g in lanes):
                break
        else:
            continue
        lanes.append((k, goal))
        taken.append(Rect(goal, b.length_m, b.width_m))
        rid = min(free, key=lambda r: math.dist(sc.robot(r).start_pose[:2], b.pose[:2]))
        free.remove(rid)
        tasks.append(Task(rid, b.box_id, goal))
    return tasks


def _arbiter_forces(world: World) -> dict[str, float]:
    """Per robot: its contact impulses with boxes over the last step, over the step (N)."""
    boxes = {id(b) for b in world.boxes.values()}
    out = {}
    for rid, rb in world.robots.items():
        acc = [0.0]

        def visit(arb, acc=acc) -> None:
            a, b = arb.bodies
            if id(a) in boxes or id(b) in boxes:
                acc[0] += abs(arb.total_impulse)

        rb.body.each_arbiter(visit)
        out[rid] = acc[0] / world.step_s
    return out


def run_case(sc: scn.Scenario, tasks: list[Task], seed: int, duration_s: float = 240.0,
             params: PushParams | None = None, case: str = "",
             go_after_s: float = 0.0, latch_go: bool = False) -> RunResult:
    """Run ``tasks`` in a world of ``sc`` for up to ``duration_s`` sim seconds (until every
    task is done, failed or stalled). A team gets ``go`` once all its members wait or push on
    the same segment, and not before ``go_after_s``; with ``latch_go`` it keeps ``go`` from the
    first time on (as a dispatcher that only forms the team does)."""
    params = params or PushParams()
    world = World(sc)
    rng = np.random.default_rng([seed, 99])
    plan = FloorPlan.from_outlines(floor_plan(sc))
    queue = CommandQueue(DEFAULT_LAG_S, world.step_s)
    boxes = {b.box_id: b for b in sc.boxes}
    results = {t.robot_id: TaskResult(t.robot_id, t.box_id, t.target) for t in tasks}
    pushers: dict[str, Pusher] = {}
    est: dict[str, np.ndarray] = {}
    scans: dict[str, np.ndarray] = {}
    team_boxes = {t.box_id for t in tasks if t.team_size > 1}
    first: dict[str, np.ndarray] = {}
    latched: dict[str, bool] = {}
    for t in tasks:
        b = boxes[t.box_id]
        obstacles = [Rect(tuple(o.pose), o.length_m, o.width_m) for o in sc.boxes
                     if o.box_id != t.box_id]
        obstacles += [Rect(tuple(o.target), boxes[o.box_id].length_m, boxes[o.box_id].width_m)
                      for o in tasks if o.box_id != t.box_id]
        busy = {o.robot_id for o in tasks}  # robots with no task stand still: squares round them
        obstacles += [Rect(tuple(r.start_pose), 2 * r.radius_m, 2 * r.radius_m)
                      for r in sc.robots if r.robot_id not in busy]
        p = Pusher(params, sc.robot(t.robot_id).radius_m, plan)
        # A team starts from one estimate (the dispatcher's map), so its members plan alike.
        pose0 = first.setdefault(t.box_id, np.asarray(b.pose) + _noise(rng))
        why = p.start(PushJob(b.length_m, b.width_m, t.target, slot=t.slot,
                              team_size=t.team_size), pose0, obstacles, now=0.0)
        pushers[t.robot_id] = p
        if why:
            results[t.robot_id].phase, results[t.robot_id].reason = FAILED, why
    contacts = 0
    step_ms: list[float] = []
    contact_log: list[tuple] = []
    touching: dict[tuple[str, str], bool] = {}
    forces: list[float] = []
    next_frame = 0.0
    steps = 0
    sep = {r.robot_id: r.encoders.wheel_separation_m for r in sc.robots}
    vmax = {r.robot_id: r.max_wheel_speed_m_s for r in sc.robots}
    while world.time < duration_s - 1e-9:
        now = world.time
        if now >= next_frame - 1e-9:
            next_frame += FRAME_S
            scene = world.scene()
            for t in tasks:
                est[t.robot_id] = np.asarray(world.box_pose(t.box_id)) + _noise(rng)
                base = world.robot_pose(t.robot_id)
                cfg = sc.robot(t.robot_id)
                rr = true_ranges(compose(base, cfg.laser_mount), scene, cfg.laser)
                a = cfg.laser.angles
                ok = np.isfinite(rr)
                pts = np.column_stack([cfg.laser_mount[0] + rr[ok] * np.cos(a[ok]),
                                       rr[ok] * np.sin(a[ok])])
                scans[t.robot_id] = pts[np.hypot(pts[:, 0], pts[:, 1]) > cfg.radius_m + 0.02]
        if steps % CONTROL_EVERY == 0:
            go_team = {}
            for bid in team_boxes:
                team = [pushers[t.robot_id] for t in tasks if t.box_id == bid]
                go_team[bid] = (now >= go_after_s and all(p.phase in (WAIT, PUSH) for p in team)
                                and len({p.segment for p in team}) == 1) or (
                                    latch_go and latched.get(bid, False))
                latched[bid] = go_team[bid]
            for t in tasks:
                p = pushers[t.robot_id]
                res = results[t.robot_id]
                if res.phase == FAILED and res.reason:
                    continue
                go = go_team.get(t.box_id, True)
                t0 = time.perf_counter()
                st = p.step(now, world.robot_pose(t.robot_id), est[t.robot_id], go=go,
                            points_base=scans.get(t.robot_id))
                step_ms.append(1e3 * (time.perf_counter() - t0))
                if st.phase in (DONE, FAILED, STALLED) and not res.phase:
                    res.phase, res.reason, res.time_s = st.phase, st.reason, now
                left, right = wheel_speeds(st.command.v_m_s, st.command.omega_rad_s,
                                           sep[t.robot_id], vmax[t.robot_id])
                queue.push(t.robot_id, now, steps, left, right, now)
        for rid, (left, right) in queue.due(world.time).items():
            world.command(rid, left, right)
        world.step()
        steps += 1
        for f in _arbiter_forces(world).values():
            if f > 1.0:  # in contact
                forces.append(f)
        ids = list(world.robots)
        for i in range(len(ids)):
            for j in range(i + 1, len(ids)):
                a, b = world.robot_pose(ids[i]), world.robot_pose(ids[j])
                near = math.dist(a[:2], b[:2]) < (world.robots[ids[i]].cfg.radius_m
                                                 + world.robots[ids[j]].cfg.radius_m + 0.005)
                key = (ids[i], ids[j])
                if near and not touching.get(key, False):
                    contacts += 1
                    contact_log.append((round(world.time, 2), ids[i], ids[j],
                                        pushers[ids[i]].phase if ids[i] in pushers else "idle",
                                        pushers[ids[j]].phase if ids[j] in pushers else "idle"))
                touching[key] = near
        if all(results[t.robot_id].phase for t in tasks):
            break
    for t in tasks:
        res = results[t.robot_id]
        p = pushers[t.robot_id]
        truth = world.box_pose(t.box_id)
        res.error_m = math.dist(truth[:2], t.target[:2])
        res.error_deg = math.degrees(abs(wrap_angle(truth[2] - t.target[2])))
        res.delivered = res.error_m <= TOL_M and res.error_deg <= math.degrees(TOL_RAD)
        if not res.phase:
            res.phase, res.reason = p.phase, p.reason or "time out"
        res.replans = p.replans
        res.plan_ms = [round(v, 2) for v in p.plan_ms]
    return RunResult(case, seed, [results[t.robot_id] for t in tasks], contacts,
                     float(np.mean(forces)) if forces else 0.0,
                     float(np.max(forces)) if forces else 0.0, world.time, step_ms, contact_log)


def _noise(rng) -> np.ndarray:
    return np.array([rng.normal(0, 0.005), rng.normal(0, 0.005),
                     rng.normal(0, math.radians(0.5))])


def single_run(seed: int, duration_s: float = 240.0, n_boxes: int = 3,
               world: str = "default", params: PushParams | None = None) -> RunResult:
    """``n_boxes`` boxes of the ``world`` scenario, one robot each, pushed at once."""
    sc = scn.load(scn.DEFAULT_SCENARIO if world == "default" else scn.DENSE_SCENARIO)
    tasks = draw_tasks(sc, np.random.default_rng(seed), n_boxes)
    return run_case(sc, tasks, seed, duration_s, params,
                    case="single" if world == "default" else world)


def heavy_run(seed: int, duration_s: float = 240.0, params: PushParams | None = None,
              latch_go: bool = False) -> RunResult:
    sc = heavy_scenario(seed)
    rng = np.random.default_rng(seed)
    b = sc.boxes[0]
    d, a = rng.uniform(2.0, 3.0), rng.uniform(-math.pi, math.pi)
    goal = (b.pose[0] + d * math.cos(a), b.pose[1] + d * math.sin(a),
            wrap_angle(b.pose[2] + rng.uniform(-math.pi / 2, math.pi / 2)))
    tasks = [Task("r1", "h1", goal, 0, 2), Task("r2", "h1", goal, 1, 2)]
    return run_case(sc, tasks, seed, duration_s, params, case="heavy", latch_go=latch_go)


def summary(runs: list[RunResult]) -> dict:
    tasks = [t for r in runs for t in r.tasks]
    plan = [v for t in tasks for v in t.plan_ms]
    times = [t.time_s for t in tasks if t.delivered and math.isfinite(t.time_s)]
    return {
        "tasks": len(tasks),
        "delivered": sum(t.delivered for t in tasks),
        "delivered_fraction": (sum(t.delivered for t in tasks) / len(tasks)) if tasks else 0.0,
        "time_s_median": float(np.median(times)) if times else None,
        "time_s_max": float(np.max(times)) if times else None,
        "robot_contacts": sum(r.robot_contacts for r in runs),
        "plan_ms_median": float(np.median(plan)) if plan else None,
        "plan_ms_p95": float(np.percentile(plan, 95)) if plan else None,
        "plan_ms_max": float(np.max(plan)) if plan else None,
        "step_ms_p95": float(np.percentile([v for r in runs for v in r.step_ms], 95)),
        "step_ms_max": float(np.max([v for r in runs for v in r.step_ms])),
        "force_mean_n": float(np.mean([r.force_mean_n for r in runs])) if runs else 0.0,
        "force_max_n": float(np.max([r.force_max_n for r in runs])) if runs else 0.0,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.push_sim", description=__doc__.split("\n")[0])
    ap.add_argument("--case", choices=("single", "heavy", "dense"), default="single")
    ap.add_argument("--boxes", type=int, default=3, help="boxes pushed at once (single, dense)")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=240.0)
    ap.add_argument("--latch-go", action="store_true",
                    help="heavy: keep go once given (no waiting for each other between segments)")
    ap.add_argument("--json", default="")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    runs = []
    for s in range(a.first_seed, a.first_seed + a.seeds):
        if a.case == "heavy":
            r = heavy_run(s, a.duration, latch_go=a.latch_go)
        else:
            r = single_run(s, a.duration, a.boxes, "default" if a.case == "single" else "dense")
        runs.append(r)
        for t in r.tasks:
            print(f"seed {s} {t.robot_id}->{t.box_id} {t.phase:9s} "
                  f"{'OK ' if t.delivered else 'MISS'} err {t.error_m * 100:5.1f} cm "
                  f"{t.error_deg:4.1f} deg t {t.time_s:6.1f} s replans {t.replans} "
                  f"plan ms {max(t.plan_ms) if t.plan_ms else float('nan'):.1f} {t.reason}",
                  flush=True)
        for c in r.contact_log:
            print(f"seed {s}: contact at {c[0]:.2f} s: {c[1]} ({c[3]}) - {c[2]} ({c[4]})")
        print(f"seed {s}: robot contacts {r.robot_contacts}, force mean {r.force_mean_n:.1f} N "
              f"max {r.force_max_n:.1f} N, sim {r.duration_s:.1f} s", flush=True)
    s = summary(runs)
    print(json.dumps(s, indent=1))
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"case": a.case, "summary": s,
                       "runs": [{"seed": r.seed, "contacts": r.robot_contacts,
                                 "tasks": [t.__dict__ for t in r.tasks]} for r in runs]}, f,
                      indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
