"""``boxpush bench fusion [--json]``: accuracy and consistency of the fused box map.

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

import numpy as np

from coordinator.core import assemble
from coordinator.fusion import (CovarianceIntersectionFuser, FusionConfig, IndependentFuser,
                                SplitCIFuser)
from bench.synthetic import Score, SyntheticConfig, generate, score, without_shared
from protocol.stats import nees_band, quantile

CASES = ("dead-reckoning", "localised")
RATIO_TARGET = 0.7  # localised case: fused RMSE at most this times the best single robot's


def methods(case: str) -> tuple[tuple[str, type, bool], ...]:
    """``(name, fuser class, strip shared_covariance)`` of every method the case compares."""
    out = [("split-ci", SplitCIFuser, False)]
    if case == "localised":
        out.append(("all-shared", SplitCIFuser, True))
    return (*out, ("ci", CovarianceIntersectionFuser, False),
            ("independent", IndependentFuser, False))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=100, help="independent runs (default 100)")
    parser.add_argument("--robots", type=int, default=4, help="robots per run (default 4)")
    parser.add_argument("--boxes", type=int, default=6, help="boxes per run (default 6)")
    parser.add_argument("--duration", type=float, default=120.0, metavar="S",
                        help="sim seconds per run (default 120)")
    parser.add_argument("--p-no-face", type=float, default=0.3,
                        help="share of observations without a face colour (default 0.3)")
    parser.add_argument("--p-wrong-face", type=float, default=0.02,
                        help="share with the opposite face colour (default 0.02)")
    parser.add_argument("--seed", type=int, default=0, help="first run's seed (default 0)")
    parser.add_argument("--case", choices=CASES, default=CASES[0],
                        help="the robots' pose error (default dead-reckoning)")
    parser.add_argument("--q-xy", type=float, default=FusionConfig.q_xy_m2_s, metavar="M2_S",
                        help="the coordinator's position process noise (default %(default)g)")
    parser.add_argument("--q-theta", type=float, default=FusionConfig.q_theta_rad2_s,
                        metavar="RAD2_S",
                        help="the coordinator's heading process noise (default %(default)g)")
    parser.add_argument("--json", action="store_true", help="print one JSON document")


def _run(batches, truth, fuser, only: str | None = None) -> tuple[Score, list[float]]:
    core = assemble(fuser=fuser)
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
            fusion: FusionConfig = FusionConfig()) -> dict:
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
            s, t = _run(stripped if strip else scn.batches, scn.truth, cls(fusion))
            scores[name].append(s)
            times[name] += t
            fused = s if name == "split-ci" else fused
        best = None
        for r in range(cfg.n_robots):
            s, _ = _run(scn.batches, scn.truth, SplitCIFuser(fusion), f"r{r + 1}")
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
              "q_theta_rad2_s": fusion.q_theta_rad2_s, "messages": n_messages,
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


def run(args: argparse.Namespace) -> int:
    if args.trials < 1:
        raise SystemExit("--trials: must be >= 1")
    cfg = SyntheticConfig(n_robots=args.robots, n_boxes=args.boxes, duration_s=args.duration,
                          p_no_face=args.p_no_face, p_wrong_face=args.p_wrong_face,
                          localised=args.case == "localised")
    for flag, v in (("--q-xy", args.q_xy), ("--q-theta", args.q_theta)):
        if not (math.isfinite(v) and v >= 0.0):
            raise SystemExit(f"{flag}: must be finite and >= 0, got {v}")
    fusion = FusionConfig(q_xy_m2_s=args.q_xy, q_theta_rad2_s=args.q_theta)
    res = measure(cfg, args.trials, args.seed, fusion)
    print(json.dumps(res, indent=2) if args.json else table(res))
    return 0
