"""``boxpush bench fusion [--json [PATH]]``: accuracy and consistency of the fused box map.

``--fleet SCENARIO`` measures it in the closed loop instead (one in-process run of the scenario:
the fused map against each robot's own, with and without the observations' split;
bench/fusion_fleet.py). Without it, as follows.

Synthetic multi-robot runs (bench/synthetic.py): robots drive between viewpoints, stop and
scan; laser fit noise is independent; some faces are missing (heading ambiguous by pi) or wrong.
Two cases (``--case``) of the robots' pose error, reported honestly as their covariance:

* ``dead-reckoning`` (the default): a random walk shared by every observation a robot makes until
  it moves again; the observations do not split it (``shared_covariance`` not given);
* ``localised``: a robot matching the floor plan at every scan, its error a small constant offset
  (shared by all its observations) plus a larger part fresh at every scan; the observations give
  the offset's share as ``shared_covariance``.

Every run is fed, message by message, to the coordinator core with each fuser, and to one core
per robot alone:

* ``split-ci``: the coordinator's fuser (split covariance intersection, one part per robot: the
  shared part where the observations give it, else the whole robot pose part);
* ``all-shared`` (localised case only): the same fuser on the same messages without
  ``shared_covariance``, i.e. the coordinator as it treats a robot that does not split its error;
* ``ci``: plain covariance intersection (consistent, conservative);
* ``independent``: a Kalman update that counts every error as independent (the baseline that
  shows what ignoring the shared robot error does);
* ``best single robot``: per run, the robot whose own map (``split-ci``) has the lowest position
  RMSE, compared with the fused map on the same boxes.

Every fuser uses the coordinator's process noise (``--q-xy``, ``--q-theta``; the boxes here never
move, so any process noise makes the map more conservative, and more so the tighter the map).

Reported: position RMSE (m) over every matched box, its ratio to the best single robot's, the mean
NEES over (x, y, theta) against the chi-square 95 % band for the mean of n samples
(``protocol.stats.nees_band(n)``; boxes of one run share robot errors, so the band is, if
anything, too narrow), the share of NEES above the chi-square(3) 95 % quantile (5 % if
consistent), boxes seen but without a confirmed track (``missed``) and confirmed tracks matching
no box (``extra``), and the median core time per message with its ratio to the
``independent`` baseline measured in the same process. Targets: the fused map beats the best
single robot on its boxes and split-ci's mean NEES is inside the band; in the localised case also
a fused RMSE of at most 0.7 times the best single robot's.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from coordinator.core import assemble
from coordinator.tracks import TrackConfig
from coordinator.fusion import (CovarianceIntersectionFuser, FusionConfig, IndependentFuser,
                                SplitCIFuser)
from bench.synthetic import Score, SyntheticConfig, generate, score, without_shared
from protocol.stats import nees_band, quantile

CASES = ("dead-reckoning", "localised")
RATIO_TARGET = 0.7  # localised case: fused RMSE at most this times the best single robot's
DURATION_S = 120.0  # sim seconds per synthetic run
FLEET_DURATION_S = 300.0  # sim seconds of the closed-loop run (--fleet)
# The synthetic runs' options and their defaults (they do not apply to --fleet).
SYNTHETIC = {"trials": 100, "robots": 4, "boxes": 6, "p_no_face": 0.3, "p_wrong_face": 0.02,
             "seed": 0, "case": CASES[0]}


def methods(case: str) -> tuple[tuple[str, type, bool], ...]:
    """``(name, fuser class, strip shared_covariance)`` of every method the case compares."""
    out = [("split-ci", SplitCIFuser, False)]
    if case == "localised":
        out.append(("all-shared", SplitCIFuser, True))
    return (*out, ("ci", CovarianceIntersectionFuser, False),
            ("independent", IndependentFuser, False))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = SYNTHETIC
    parser.add_argument("--fleet", metavar="SCENARIO",
                        help="closed loop: one in-process run of this scenario (e.g. "
                             "default.toml), its fused map against each robot's own; the "
                             "synthetic options below do not apply")
    parser.add_argument("--trials", type=int, default=d["trials"],
                        help=f"independent runs (default {d['trials']})")
    parser.add_argument("--robots", type=int, default=d["robots"],
                        help=f"robots per run (default {d['robots']})")
    parser.add_argument("--boxes", type=int, default=d["boxes"],
                        help=f"boxes per run (default {d['boxes']})")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help=f"sim seconds per run (default {DURATION_S:.0f}; with --fleet "
                             f"{FLEET_DURATION_S:.0f})")
    parser.add_argument("--p-no-face", type=float, default=d["p_no_face"],
                        help=f"share of observations without a face colour "
                             f"(default {d['p_no_face']})")
    parser.add_argument("--p-wrong-face", type=float, default=d["p_wrong_face"],
                        help=f"share with the opposite face colour (default {d['p_wrong_face']})")
    parser.add_argument("--seed", type=int, default=d["seed"],
                        help=f"first run's seed (default {d['seed']})")
    parser.add_argument("--case", choices=CASES, default=d["case"],
                        help=f"the robots' pose error (default {d['case']})")
    parser.add_argument("--q-xy", type=float, default=FusionConfig.q_xy_m2_s, metavar="M2_S",
                        help="the coordinator's position process noise (default %(default)g)")
    parser.add_argument("--q-theta", type=float, default=FusionConfig.q_theta_rad2_s,
                        metavar="RAD2_S",
                        help="the coordinator's heading process noise (default %(default)g)")
    parser.add_argument("--confirm-hits", type=int, default=TrackConfig.confirm_hits, metavar="N",
                        help="observations that confirm a track, i.e. put a box in a map "
                             "(default %(default)d)")
    parser.add_argument("--json", nargs="?", const="-", metavar="PATH",
                        help="print one JSON document instead of the table; with PATH, write it "
                             "there and print the table")


def _run(batches, truth, fuser, only: str | None = None,
         tracking: TrackConfig = TrackConfig()) -> tuple[Score, list[float]]:
    core = assemble(fuser=fuser, tracking=tracking)
    times = []
    for b in batches:
        if only is not None and b.robot_id != only:
            continue
        t0 = time.perf_counter()
        core.process_batch(b)
        times.append(time.perf_counter() - t0)
    return score(list(core.tracks.values()), truth), times


def _summary(scores: list[Score], times: list[float], unseen: int) -> dict:
    pos = np.concatenate([s.pos_err_m for s in scores]) if scores else np.zeros(0)
    nees = np.concatenate([s.nees for s in scores]) if scores else np.zeros(0)
    n = len(nees)
    lo, hi = nees_band(n) if n else (math.nan, math.nan)
    mean_nees = float(nees.mean()) if n else math.nan
    return {
        "rmse_m": float(np.sqrt(np.mean(pos**2))) if n else math.nan,
        "mean_nees": mean_nees, "nees_band": [float(lo), float(hi)],
        "nees_inside_band": bool(lo <= mean_nees <= hi),
        "share_nees_above_chi2_95": float(np.mean(nees > quantile(0.95, 3))) if n else math.nan,
        "boxes_scored": n, "missed_seen": sum(s.missed for s in scores) - unseen,
        "extra": sum(s.extra for s in scores),
        "median_us_per_message": float(np.median(times) * 1e6) if times else math.nan,
    }


def measure(cfg: SyntheticConfig, trials: int, seed: int,
            fusion: FusionConfig = FusionConfig(), tracking: TrackConfig = TrackConfig()) -> dict:
    case = CASES[1] if cfg.localised else CASES[0]
    compared = methods(case)
    scores = {name: [] for name, _, _ in compared}
    times = {name: [] for name, _, _ in compared}
    best_se, fused_se_same, n_messages, unseen = [], [], 0, 0
    for k in range(trials):
        scn = generate(cfg, np.random.default_rng(seed + k))
        n_messages += len(scn.batches)
        unseen += int(np.sum(scn.views == 0))
        stripped = without_shared(scn.batches) if case == "localised" else scn.batches
        fused = None
        for name, cls, strip in compared:
            s, t = _run(stripped if strip else scn.batches, scn.truth, cls(fusion),
                        tracking=tracking)
            scores[name].append(s)
            times[name] += t
            fused = s if name == "split-ci" else fused
        best = None
        for r in range(cfg.n_robots):
            s, _ = _run(scn.batches, scn.truth, SplitCIFuser(fusion), f"r{r + 1}", tracking)
            if len(s.pos_err_m) and (best is None or np.mean(s.pos_err_m**2) < np.mean(best.pos_err_m**2)):
                best = s
        if best is None:
            continue
        mine = {i: e for (i, _), e in zip(fused.matched, fused.pos_err_m)}
        for (i, _), e in zip(best.matched, best.pos_err_m):
            if i in mine:
                best_se.append(e**2)
                fused_se_same.append(mine[i] ** 2)
    out = {name: _summary(scores[name], times[name], unseen) for name in scores}
    best_rmse = float(np.sqrt(np.mean(best_se))) if best_se else math.nan
    fused_same = float(np.sqrt(np.mean(fused_se_same))) if fused_se_same else math.nan
    base_us = out["independent"]["median_us_per_message"]
    for name in out:
        out[name]["time_ratio_vs_independent"] = out[name]["median_us_per_message"] / base_us
    ratio = fused_same / best_rmse if best_se else math.nan
    config = {"case": case, "trials": trials, "seed": seed, "robots": cfg.n_robots,
              "boxes": cfg.n_boxes, "duration_s": cfg.duration_s, "p_no_face": cfg.p_no_face,
              "p_wrong_face": cfg.p_wrong_face, "q_xy_m2_s": fusion.q_xy_m2_s,
              "q_theta_rad2_s": fusion.q_theta_rad2_s, "confirm_hits": tracking.confirm_hits,
              "messages": n_messages,
              "boxes_never_seen": unseen}
    targets = {"fused_rmse_below_best_single": bool(fused_same < best_rmse),
               "split_ci_nees_inside_band": out["split-ci"]["nees_inside_band"]}
    if case == "localised":
        config.update(shared_sigma_xy_m=cfg.shared_sigma_xy_m,
                      shared_sigma_theta_rad=cfg.shared_sigma_theta_rad,
                      fresh_sigma_xy_m=cfg.fresh_sigma_xy_m,
                      fresh_sigma_theta_rad=cfg.fresh_sigma_theta_rad)
        targets["fused_rmse_at_most_0.7_best_single"] = bool(ratio <= RATIO_TARGET)
    return {
        "config": config,
        "methods": out,
        "best_single_robot": {
            "rmse_m": best_rmse, "fused_rmse_same_boxes_m": fused_same,
            "ratio_fused_to_best_single": ratio, "boxes_scored": len(best_se),
        },
        "targets": targets,
    }


def table(res: dict) -> str:
    c = res["config"]
    head = f"fusion, {c['case']}"
    if c["case"] == "localised":
        head += (f" (offset {1e3 * c['shared_sigma_xy_m']:.0f} mm, "
                 f"{1e3 * c['shared_sigma_theta_rad']:.0f} mrad; fresh "
                 f"{1e3 * c['fresh_sigma_xy_m']:.0f} mm, "
                 f"{1e3 * c['fresh_sigma_theta_rad']:.0f} mrad; 1-sigma)")
    lines = [
        f"{head}: {c['trials']} runs x {c['robots']} robots x {c['boxes']} boxes, "
        f"{c['duration_s']:.0f} sim s each, {c['messages']} messages; "
        f"no face {c['p_no_face']:.0%}, wrong face {c['p_wrong_face']:.0%}; "
        f"{c['boxes_never_seen']} boxes never seen (not scored); process noise "
        f"q_xy {c['q_xy_m2_s']:g} m^2/s, q_theta {c['q_theta_rad2_s']:g} rad^2/s",
        f"{'method':<12} {'rmse_m':>8} {'mean_nees':>9} {'nees_band':>13} {'inside':>6} "
        f"{'>chi2_95':>8} {'missed':>6} {'extra':>5} {'us/msg':>7} {'x_indep':>7}",
    ]
    for name, m in res["methods"].items():
        lo, hi = m["nees_band"]
        lines.append(
            f"{name:<12} {m['rmse_m']:>8.4f} {m['mean_nees']:>9.2f} {f'[{lo:.2f}, {hi:.2f}]':>13} "
            f"{'yes' if m['nees_inside_band'] else 'no':>6} {m['share_nees_above_chi2_95']:>8.1%} "
            f"{m['missed_seen']:>6} {m['extra']:>5} {m['median_us_per_message']:>7.0f} "
            f"{m['time_ratio_vs_independent']:>7.2f}")
    b = res["best_single_robot"]
    lines.append(
        f"best single robot: rmse {b['rmse_m']:.4f} m; fused on the same boxes "
        f"{b['fused_rmse_same_boxes_m']:.4f} m; ratio {b['ratio_fused_to_best_single']:.2f} "
        f"({b['boxes_scored']} boxes)")
    t = res["targets"]
    met = {True: "met", False: "MISSED"}
    line = (f"targets: fused rmse below best single robot: "
            f"{met[t['fused_rmse_below_best_single']]}; "
            f"split-ci mean NEES inside the band: {met[t['split_ci_nees_inside_band']]}")
    if "fused_rmse_at_most_0.7_best_single" in t:
        line += f"; ratio <= {RATIO_TARGET}: {met[t['fused_rmse_at_most_0.7_best_single']]}"
    lines.append(line)
    return "\n".join(lines)


def emit(res: dict, text: str, json_path: str | None) -> None:
    """The table on stdout, or the JSON document (``--json``: on stdout; ``--json PATH``: written
    to PATH, and the table on stdout)."""
    if json_path == "-":
        print(json.dumps(res, indent=2))
        return
    if json_path:
        Path(json_path).write_text(json.dumps(res, indent=2) + "\n")
    print(text)


def run_fleet(args: argparse.Namespace, fusion: FusionConfig, tracking: TrackConfig) -> int:
    from bench import fusion_fleet
    from world_sim.scenario import load

    given = [f"--{k.replace('_', '-')}" for k, v in SYNTHETIC.items() if getattr(args, k) != v]
    if given:
        raise SystemExit(f"{', '.join(given)}: synthetic runs only, not with --fleet")
    duration = FLEET_DURATION_S if args.duration is None else args.duration
    if not (math.isfinite(duration) and duration > 0):
        raise SystemExit(f"--duration: must be finite and > 0, got {duration}")
    try:
        load(args.fleet)
    except (OSError, ValueError) as e:
        raise SystemExit(f"--fleet {args.fleet}: {e}") from None
    res = fusion_fleet.measure(args.fleet, duration, fusion, tracking)
    emit(res, fusion_fleet.table(res), args.json)
    return 0


def run(args: argparse.Namespace) -> int:
    for flag, v in (("--q-xy", args.q_xy), ("--q-theta", args.q_theta)):
        if not (math.isfinite(v) and v >= 0.0):
            raise SystemExit(f"{flag}: must be finite and >= 0, got {v}")
    fusion = FusionConfig(q_xy_m2_s=args.q_xy, q_theta_rad2_s=args.q_theta)
    try:
        tracking = TrackConfig(confirm_hits=args.confirm_hits)
    except ValueError as e:
        raise SystemExit(f"--{str(e).replace('_', '-')}") from None
    if args.fleet is not None:
        return run_fleet(args, fusion, tracking)
    if args.trials < 1:
        raise SystemExit("--trials: must be >= 1")
    cfg = SyntheticConfig(n_robots=args.robots, n_boxes=args.boxes,
                          duration_s=DURATION_S if args.duration is None else args.duration,
                          p_no_face=args.p_no_face, p_wrong_face=args.p_wrong_face,
                          localised=args.case == "localised")
    res = measure(cfg, args.trials, args.seed, fusion, tracking)
    emit(res, table(res), args.json)
    return 0
