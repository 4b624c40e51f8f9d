"""``boxpush bench fusion --fleet SCENARIO``: the fused map against single robots, closed loop.

One in-process run of the scenario (fleet/inprocess.py: the world, every robot localising against
the floor plan, the coordinator's core), ``--duration`` sim seconds. Its messages are then fed
again, on the loop's own schedule (:func:`fleet.inprocess.replay`), to fresh coordinator cores:

* ``fused``: every robot's observations (the closed loop's map rebuilt; ``live``, the run's own
  map, is reported beside it as a check that the replay is the same map);
* ``all-shared``: the same observations without ``shared_covariance``: the split a coordinator
  makes of a robot that does not give it (the whole robot pose part as its split-CI part);
* each robot alone, on its own observations.

Every map is scored against the truth at the end of the run (fleet.evaluate.score_map, confirmed
and stale boxes, one to one within 1 m). Reported per map: position RMSE (m), the mean NEES over
(x, y, theta) and the chi-square 95 % band of the mean of that many boxes
(``protocol.stats.nees_band``). Per robot, the same on the boxes both its map and the fused map
have, with the fused map's figures on those boxes. The best single robot is the one with the
lowest RMSE on those boxes; the ratio is the fused RMSE over its RMSE on the very same boxes
(and likewise for ``all-shared``). Per robot also its observations' position RMSE and mean
NEES against the true box nearest at their stamps (fleet.inprocess checks every one). Per box:
which robots the fused track heard and each map's error, so a missed target can be read box by
box. Every core, the run's own included, is assembled with the given fusion and track
configuration (``--confirm-hits``: a lone robot's map holds only the boxes it reported that many
times).

Targets (tracker): the fused map's mean NEES inside the band, and a fused RMSE of at most 0.7
times the best single robot's on the same boxes.
"""

from __future__ import annotations

import math
import time

import numpy as np

from bench.synthetic import without_shared
from coordinator.core import assemble
from coordinator.fusion import FusionConfig
from coordinator.tracks import TrackConfig
from fleet import inprocess
from fleet.evaluate import BoxError, MapScore, score_map
from protocol.stats import nees_band
from world_sim.scenario import load

RATIO_TARGET = 0.7  # fused RMSE at most this times the best single robot's, on the same boxes
STATES = ("confirmed", "stale")  # the boxes of a map that are scored (as fleet/belief.py does)


def stats(errors: list[BoxError]) -> dict:
    """RMSE (m), mean NEES and its chi-square(3) 95 % band over ``errors``."""
    n = len(errors)
    if not n:
        return {"rmse_m": math.nan, "mean_nees": math.nan, "nees_band": [math.nan, math.nan],
                "nees_inside_band": False, "boxes_scored": 0}
    mean = float(np.mean([e.nees for e in errors]))
    lo, hi = nees_band(n)
    return {"rmse_m": _rms([e.error_m for e in errors]), "mean_nees": mean,
            "nees_band": [float(lo), float(hi)], "nees_inside_band": bool(lo <= mean <= hi),
            "boxes_scored": n}


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else math.nan


def _by_truth(score: MapScore) -> dict[str, BoxError]:
    return {e.truth_id: e for e in score.matched}


def _map_summary(score: MapScore) -> dict:
    return {**stats(list(score.matched)), "missed": list(score.missed_truth),
            "extra": list(score.unmatched_boxes)}


def _box(e: BoxError | None) -> dict | None:
    if e is None:
        return None
    return {"error_m": e.error_m, "nees": e.nees, "n_observations": e.n_observations,
            "state": e.state, "robots": list(e.robots)}


def _best(per_robot: dict) -> str | None:
    """The robot with the lowest RMSE on the boxes it shares with the fused map."""
    have = [r for r, d in per_robot.items() if d["common"]["boxes_scored"]]
    return min(have, key=lambda r: (per_robot[r]["common"]["rmse_m"],
                                    -per_robot[r]["common"]["boxes_scored"], r), default=None)


def _versus(best: dict[str, BoxError], other: dict[str, BoxError], boxes: list[str]) -> dict:
    """``other``'s RMSE against the best robot's on those of ``boxes`` both have."""
    on = [i for i in boxes if i in other and i in best]
    b = stats([best[i] for i in on])["rmse_m"]
    o = stats([other[i] for i in on])["rmse_m"]
    return {"boxes": on, "best_rmse_m": b, "rmse_m": o,
            "ratio": o / b if on and b > 0 else math.nan}


def _maps(run: inprocess.InProcessRun, fusion: FusionConfig, tracking: TrackConfig):
    """Every map the run's messages make, scored: ``fused``, ``all-shared`` and ``live`` (the
    run's own), then each robot's alone (by robot id); and the wall time of the replays."""
    truth, w = run.truth(), run.world

    def mapped(batches) -> MapScore:
        core = assemble(fusion=fusion, tracking=tracking)
        bm = inprocess.replay(batches, w.steps, w.step_s, core)
        return score_map(bm.boxes if bm is not None else (), truth, states=STATES)

    t0 = time.perf_counter()
    out = {"fused": mapped(run.messages), "all-shared": mapped(without_shared(run.messages))}
    single = {r: mapped([b for b in run.messages if b.robot_id == r]) for r in run.cores}
    wall_s = time.perf_counter() - t0
    out["live"] = score_map(run.map.boxes if run.map is not None else (), truth, states=STATES)
    return out, single, wall_s


def _same(a: dict[str, BoxError], b: dict[str, BoxError]) -> bool:
    return set(a) == set(b) and all(abs(a[i].error_m - b[i].error_m) < 1e-9
                                    and abs(a[i].nees - b[i].nees) < 1e-6 for i in a)


def _robots(run: inprocess.InProcessRun, single: dict[str, MapScore],
            fused: dict[str, BoxError]) -> dict:
    """Per robot: its messages, its own map, and it against the fused map on their common boxes."""
    out = {}
    for r in run.cores:
        mine = _by_truth(single[r])
        common = sorted(set(mine) & set(fused))
        mine_msgs = [b for b in run.messages if b.robot_id == r]
        checks = [c for c in run.checks if c.robot_id == r]
        out[r] = {
            "messages": len(mine_msgs),
            "observations": sum(len(b.observations) for b in mine_msgs),
            "observation_rmse_m": _rms([c.error_m for c in checks]),
            "observation_mean_nees": float(np.mean([c.nees for c in checks])) if checks
            else math.nan,
            "own_map": _map_summary(single[r]),
            "common_boxes": common, "common": stats([mine[i] for i in common]),
            "fused_on_common": stats([fused[i] for i in common]),
        }
    return out


def measure(scenario, duration_s: float = 300.0, fusion: FusionConfig = FusionConfig(),
            tracking: TrackConfig = TrackConfig()) -> dict:
    """One closed-loop run of ``scenario`` (a path) and every map made of its messages, every
    coordinator core assembled with ``fusion`` and ``tracking``."""
    sc = load(scenario)
    t0 = time.perf_counter()
    run = inprocess.run(sc, duration_s=duration_s,
                        coordinator=assemble(fusion=fusion, tracking=tracking))
    loop_wall_s = time.perf_counter() - t0
    scores, single, replay_wall_s = _maps(run, fusion, tracking)
    errors = {name: _by_truth(s) for name, s in scores.items()}
    own = {r: _by_truth(s) for r, s in single.items()}
    per_robot = _robots(run, single, errors["fused"])
    best_id = _best(per_robot)
    best = own[best_id] if best_id else {}
    boxes = per_robot[best_id]["common_boxes"] if best_id else []
    vs_fused = _versus(best, errors["fused"], boxes)
    vs_shared = _versus(best, errors["all-shared"], boxes)
    ratio = vs_fused["ratio"]
    truth = run.truth()
    start = {b.box_id: np.asarray(b.pose, float) for b in sc.boxes}
    moved = max((math.hypot(*(t.pose.as_array()[:2] - start[t.box_id][:2])) for t in truth.boxes),
                default=0.0)
    fused = _map_summary(scores["fused"])
    return {
        "config": {
            "mode": "fleet", "scenario": sc.name, "scenario_path": str(scenario),
            "duration_s": duration_s, "reached_s": run.world.time, "robots": list(run.cores),
            "boxes": len(sc.boxes), "messages": len(run.messages),
            "observations": sum(d["observations"] for d in per_robot.values()),
            "map_states": list(STATES), "q_xy_m2_s": fusion.q_xy_m2_s,
            "q_theta_rad2_s": fusion.q_theta_rad2_s, "confirm_hits": tracking.confirm_hits,
            "boxes_moved_max_m": moved,
            "contacts": sum(run.contacts.values()), "loop_wall_s": loop_wall_s,
            "replay_wall_s": replay_wall_s,
        },
        "fused": fused,
        "all_shared": _map_summary(scores["all-shared"]),
        "live": {**_map_summary(scores["live"]),
                 "same_as_replay": _same(errors["live"], errors["fused"])},
        "robots": per_robot,
        "best_single_robot": {
            "robot_id": best_id, "boxes": vs_fused["boxes"], "boxes_scored": len(boxes),
            "rmse_m": vs_fused["best_rmse_m"], "fused_rmse_same_boxes_m": vs_fused["rmse_m"],
            "ratio_fused_to_best_single": ratio,
            "all_shared": {"boxes": vs_shared["boxes"], "best_rmse_m": vs_shared["best_rmse_m"],
                           "rmse_same_boxes_m": vs_shared["rmse_m"],
                           "ratio_to_best_single": vs_shared["ratio"]},
        },
        "boxes": [{"truth_id": t.box_id, "fused": _box(errors["fused"].get(t.box_id)),
                   "all_shared": _box(errors["all-shared"].get(t.box_id)),
                   "single": {r: _box(own[r].get(t.box_id)) for r in run.cores}}
                  for t in truth.boxes],
        "targets": {
            "fused_nees_inside_band": fused["nees_inside_band"],
            "fused_rmse_at_most_0.7_best_single": bool(ratio <= RATIO_TARGET),
            "fused_rmse_below_best_single": bool(ratio < 1.0),
        },
    }


def _band(d: dict) -> str:
    lo, hi = d["nees_band"]
    return f"[{lo:.2f}, {hi:.2f}]"


def _mm(e: dict | None) -> str:
    return "-" if e is None else f"{1e3 * e['error_m']:.1f}"


def table(res: dict) -> str:
    c = res["config"]
    per = ", ".join(f"{r} {d['messages']}" for r, d in res["robots"].items())
    lines = [
        f"fusion, fleet {c['scenario']} ({c['scenario_path']}): {len(c['robots'])} robots, "
        f"{c['boxes']} boxes, {c['reached_s']:.0f} sim s in {c['loop_wall_s']:.0f} s wall "
        f"(replays {c['replay_wall_s']:.0f} s); {c['messages']} messages ({per}), "
        f"{c['observations']} observations; boxes moved at most {c['boxes_moved_max_m']:.3f} m; "
        f"process noise q_xy {c['q_xy_m2_s']:g} m^2/s, q_theta {c['q_theta_rad2_s']:g} rad^2/s; "
        f"scored: {'+'.join(c['map_states'])} boxes (confirm hits {c['confirm_hits']})",
        f"{'map':<12} {'rmse_m':>8} {'mean_nees':>9} {'nees_band':>13} {'inside':>6} "
        f"{'boxes':>5} {'missed':>6} {'extra':>5}",
    ]
    rows = [("fused", res["fused"]), ("all-shared", res["all_shared"]), ("live", res["live"])]
    rows += [(r, d["own_map"]) for r, d in res["robots"].items()]
    for name, d in rows:
        lines.append(f"{name:<12} {d['rmse_m']:>8.4f} {d['mean_nees']:>9.2f} {_band(d):>13} "
                     f"{'yes' if d['nees_inside_band'] else 'no':>6} {d['boxes_scored']:>5} "
                     f"{len(d['missed']):>6} {len(d['extra']):>5}")
    lines.append(f"live map the same as the replayed fused map: "
                 f"{'yes' if res['live']['same_as_replay'] else 'NO'}")
    lines.append("each robot on the boxes both its map and the fused map have:")
    lines.append(f"{'robot':<12} {'boxes':>5} {'rmse_m':>8} {'mean_nees':>9} {'nees_band':>13} "
                 f"{'inside':>6} {'fused_rmse_m':>12} | {'obs':>4} {'obs_rmse_m':>10} "
                 f"{'obs_nees':>8}")
    for r, d in res["robots"].items():
        k = d["common"]
        lines.append(f"{r:<12} {k['boxes_scored']:>5} {k['rmse_m']:>8.4f} {k['mean_nees']:>9.2f} "
                     f"{_band(k):>13} {'yes' if k['nees_inside_band'] else 'no':>6} "
                     f"{d['fused_on_common']['rmse_m']:>12.4f} | {d['observations']:>4} "
                     f"{d['observation_rmse_m']:>10.4f} {d['observation_mean_nees']:>8.2f}")
    b = res["best_single_robot"]
    a = b["all_shared"]
    lines.append(
        f"best single robot: {b['robot_id']}, rmse {b['rmse_m']:.4f} m on {b['boxes_scored']} "
        f"boxes; fused on the same boxes {b['fused_rmse_same_boxes_m']:.4f} m, ratio "
        f"{b['ratio_fused_to_best_single']:.2f}; all-shared {a['rmse_same_boxes_m']:.4f} m, "
        f"ratio {a['ratio_to_best_single']:.2f} ({len(a['boxes'])} boxes)")
    robots = list(res["robots"])
    lines.append("per box, position error (mm); robots: those the fused track heard, "
                 "obs: its observations:")
    lines.append(f"{'box':<6} {'fused':>6} {'nees':>6} {'all-sh':>6} "
                 + " ".join(f"{r:>6}" for r in robots) + "  obs robots")
    for x in res["boxes"]:
        f = x["fused"]
        lines.append(
            f"{x['truth_id']:<6} {_mm(f):>6} {('-' if f is None else format(f['nees'], '.2f')):>6} "
            f"{_mm(x['all_shared']):>6} " + " ".join(f"{_mm(x['single'][r]):>6}" for r in robots)
            + (f"  {f['n_observations']:>3} {','.join(f['robots'])}" if f else ""))
    t = res["targets"]
    met = {True: "met", False: "MISSED"}
    lines.append(f"targets: fused mean NEES inside the band: {met[t['fused_nees_inside_band']]}; "
                 f"ratio <= {RATIO_TARGET}: {met[t['fused_rmse_at_most_0.7_best_single']]}; "
                 f"fused below the best single robot: {met[t['fused_rmse_below_best_single']]}")
    return "\n".join(lines)
