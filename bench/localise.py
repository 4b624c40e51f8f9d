"""``boxpush bench localise``: how well each robot knows where it is.

Every robot's published ``RobotPose`` is scored against its true pose at the pose's stamp
(fleet/pose_accuracy.py, every pose kept: fleet/pose_track.py), in three cases (``--cases``;
their worlds and runs: bench/localise_runs.py):

* **dense**: scenarios/dense.toml (8 robots; r8's wheel separation is 2 % off and one radius
  0.3 %, r7's scanner reads 2 cm long) for ``--duration`` sim s (default 300);
* **long**: the same world with every robot's wheels off (``localise_runs.worn_wheels``: each
  robot without errors gets a left and right radius and a separation error drawn uniformly
  within the 1-sigma its own file states, seed ``--seed``; r8 keeps its own) for
  ``--long-duration`` (default 1800);
* **kidnap**: the dense world with ``--kidnap-robot`` (r5) teleported at ``--kidnap-at`` (half the
  duration) to ``--kidnap-pose`` (open floor, checked free of walls, obstacles, boxes and robots
  at the start; the world checks again when it is due and may refuse it, which the table says).

By default world, robots and nothing else run in this process (fleet.inprocess.run, the very
code the robot processes run). With ``--processes`` the cases run as real processes on
127.0.0.1, started as ``boxpush bench fleet`` starts them (bench/latency.run_system: router,
coordinator, one process per robot, the world at realtime factor 0, paced by its robots), this
process watching as ``boxpush fleet`` does (fleet/observer.py); the world runs with
``--test-commands`` and the kidnap goes to it as a ``Teleport`` over Zenoh. The truth then comes
at 50 Hz and is interpolated to each pose's stamp.

Per robot (fleet/pose_track.figures): pose RMSE and max (m), heading RMSE (deg); the mean pose
NEES, checked against the chi-square(3) two-sided 95 % band for the mean of ``n_eff`` samples,
``n_eff`` being the number of poses over the integrated autocorrelation time of the NEES series
(consecutive poses are strongly correlated; the band for all ``n`` poses as if independent and
the one-sample band [0.216, 9.35] with the share of poses inside it are reported too); the
largest jump between consecutive published positions, leaving out a kidnapped robot's poses from
the kidnap to its recovery; the kidnapped robot's recovery time (until its position is within
5 cm of the truth and stays so to the end; null if never); the wall time of each
``RobotCore.on_scan`` call (median and p95 ms, in process only: the method is wrapped) and, for
a core that has ``localise_times_s`` (wall seconds per localisation update), their median and
p95 too.

Targets, printed PASS/FAIL (the exit code does not depend on them): RMSE <= 0.02 m, max <= 0.05 m,
heading RMSE <= 0.5 deg, mean NEES in its band, no jump > 0.10 m, kidnap recovery <= 3 sim s,
<= 3 ms per scan (the p95 of the localisation updates if the core reports them, else of
``on_scan``).

``--json [PATH]``: the JSON document on stdout instead of the table, or written to PATH beside the
table. ``--png PATH`` (default: PATH of ``--json`` with ``.png``): position and heading error
against sim time per robot, one row per case, the kidnap marked.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from .localise_runs import Run, cases, check_kidnap, run_inprocess, run_processes

CASES = ("dense", "long", "kidnap")
TARGETS = {"pose_rmse_m": 0.02, "pose_max_m": 0.05, "heading_rmse_deg": 0.5,
           "max_jump_m": 0.10, "recovery_s": 3.0, "scan_p95_ms": 3.0}
KIDNAP_ROBOT = "r5"
KIDNAP_POSE = (11.0, 1.3, 2.0)  # open floor in the dense world, between boxes b03 and b04


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from world_sim.scenario import DENSE_SCENARIO

    parser.add_argument("--cases", default=",".join(CASES), metavar="CASE,...",
                        help=f"cases to run, of {', '.join(CASES)} (default all)")
    parser.add_argument("--scenario", default=str(DENSE_SCENARIO), metavar="FILE",
                        help="the world of every case (default scenarios/dense.toml)")
    parser.add_argument("--duration", type=float, default=300.0, metavar="SIM_S",
                        help="sim seconds of the dense and kidnap cases (default 300)")
    parser.add_argument("--long-duration", type=float, default=1800.0, metavar="SIM_S",
                        help="sim seconds of the long case (default 1800)")
    parser.add_argument("--kidnap-robot", default=KIDNAP_ROBOT, metavar="ID",
                        help=f"the robot kidnapped (default {KIDNAP_ROBOT})")
    parser.add_argument("--kidnap-pose", default=",".join(map(str, KIDNAP_POSE)),
                        metavar="X,Y,THETA",
                        help="where it is put, map m and rad (default %(default)s)")
    parser.add_argument("--kidnap-at", type=float, default=None, metavar="SIM_S",
                        help="when (default half the duration)")
    parser.add_argument("--seed", type=int, default=1, help="of the long case's wheel errors")
    parser.add_argument("--processes", action="store_true",
                        help="run the cases as real processes over Zenoh instead of in process")
    parser.add_argument("--json", nargs="?", const="-", default=None, metavar="PATH",
                        help="the JSON document: on stdout instead of the table, or to PATH")
    parser.add_argument("--png", default=None, metavar="PATH",
                        help="error-over-time picture (default: the --json PATH with .png)")


# --- figures ---------------------------------------------------------------------------------


def timing_ms(seconds) -> dict | None:
    """Median and p95 of wall times given in seconds, in ms; None if there are none."""
    if seconds is None:
        return None
    a = np.asarray(list(seconds), float) * 1e3
    if not len(a):
        return {"n": 0, "median_ms": None, "p95_ms": None}
    return {"n": int(len(a)), "median_ms": float(np.median(a)),
            "p95_ms": float(np.percentile(a, 95))}


def checks(fig: dict, kidnapped: bool) -> dict:
    """Each target met (True/False), or None where the figure is missing."""
    def le(v, limit):
        return None if v is None else bool(v <= limit)

    t = TARGETS
    timing = fig.get("localise_ms") or fig.get("scan_ms")
    out = {"pose_rmse_m": le(fig["pose_rmse_m"], t["pose_rmse_m"]),
           "pose_max_m": le(fig["pose_max_m"], t["pose_max_m"]),
           "heading_rmse_deg": le(fig["heading_rmse_deg"], t["heading_rmse_deg"]),
           "nees_in_band": fig["nees"]["in_band"],
           "max_jump_m": le(fig["max_jump_m"], t["max_jump_m"]),
           "scan_p95_ms": le(timing["p95_ms"], t["scan_p95_ms"]) if timing else None}
    if kidnapped:
        rec = [k["recovery_s"] for k in fig["kidnaps"]]
        out["recovery_s"] = bool(rec) and all(r is not None and r <= t["recovery_s"] for r in rec)
    return out


def robot_figures(track, kidnaps_s, scan_s=None, localise_s=None) -> dict:
    from fleet.pose_track import figures

    fig = figures(track, kidnaps_s)
    fig["scan_ms"] = timing_ms(scan_s)
    fig["localise_ms"] = timing_ms(localise_s)
    fig["checks"] = checks(fig, bool(kidnaps_s))
    fig["pass"] = all(v is not False for v in fig["checks"].values())
    return fig


def series(run: Run) -> dict:
    """Per robot: sim time (s), position error (m), |heading error| (deg), arrays for the PNG."""
    out = {}
    for rid in run.robot_ids:
        tr = run.tracks.get(rid)
        if tr is not None and len(tr):
            t, d, h = tr.errors()
            out[rid] = (t, d, np.degrees(np.abs(h)))
    return out


def score(run: Run) -> dict:
    """A run's part of the JSON document: every robot's figures and checks."""
    from fleet.pose_track import PoseTrack

    robots = {}
    for rid in run.robot_ids:
        r = robots[rid] = robot_figures(run.tracks.get(rid, PoseTrack()), run.kidnaps_of(rid),
                                        None if run.scan_s is None else run.scan_s.get(rid, []),
                                        run.localise_s.get(rid))
        r["localisation"] = "localising" if rid in run.localise_s else "dead reckoning"
        if run.fleet_report is not None:
            r["fleet_report"] = run.fleet_report.get(rid)
            r["localisation"] = r["fleet_report"]["localisation"]
    c = run.case
    doc = {"case": c.name, "world": c.scenario.name, "duration_s": c.duration_s,
           "wall_s": run.wall_s, "kidnap": run.kidnap, "wheel_errors": c.wheel_errors,
           "robots": robots, "robots_passing": sum(r["pass"] for r in robots.values()),
           "pass": all(r["pass"] for r in robots.values())}
    if run.system is not None:
        doc["system"] = run.system
    return doc


def measure(names=CASES, scenario=None, duration_s: float = 300.0,
            long_duration_s: float = 1800.0, kidnap_robot: str = KIDNAP_ROBOT,
            kidnap_pose=KIDNAP_POSE, kidnap_at_s: float | None = None, seed: int = 1,
            processes: bool = False, log=None) -> tuple[dict, dict]:
    """Run the cases; the JSON document and, per case, the error series for the picture."""
    import tempfile

    from world_sim.scenario import DENSE_SCENARIO, load
    from world_sim.teleport import Teleport

    log = log or (lambda _msg: None)
    sc = load(scenario or DENSE_SCENARIO)
    at = duration_s / 2 if kidnap_at_s is None else kidnap_at_s
    tp = Teleport(at, kidnap_robot, tuple(kidnap_pose))
    if "kidnap" in names:
        check_kidnap(sc, tp)
    doc = {"mode": "processes" if processes else "in process", "scenario": sc.source,
           "cpu_count": os.cpu_count(), "loadavg_start": list(os.getloadavg()),
           "targets": TARGETS, "recovered_within_m": 0.05,
           "nees_check": "mean pose NEES inside the chi-square(3) two-sided 95 % band of the "
                         "mean of n_eff samples (n_eff: poses over the NEES series' integrated "
                         "autocorrelation time)",
           "cases": []}
    pictures = {}
    with tempfile.TemporaryDirectory(prefix="boxpush-bench-localise-") as tmp:
        for case in cases(names, sc, duration_s, long_duration_s, tp, seed):
            log(f"case {case.name}: {case.duration_s:g} s sim"
                + (" as real processes" if processes else " in process"))
            r = run_processes(case, Path(tmp)) if processes else run_inprocess(case)
            d = score(r)
            doc["cases"].append(d)
            pictures[case.name] = series(r)
            log(f"  {d['robots_passing']}/{len(d['robots'])} robots pass, {d['wall_s']:.0f} s wall")
    doc["loadavg_end"] = list(os.getloadavg())
    return doc, pictures


# --- output ------------------------------------------------------------------------------------


def _f(v, fmt: str, width: int) -> str:
    return f"{'-':>{width}}" if v is None else f"{v:{width}{fmt}}"


def _g(v, width: int) -> str:
    """A figure that may be huge (a lost robot's NEES) in ``width`` characters."""
    if v is None:
        return f"{'-':>{width}}"
    return f"{v:{width}.2f}" if abs(v) < 1e4 else f"{v:{width}.2e}"


def _ms(t) -> str:
    if not t or t["median_ms"] is None:
        return f"{'-':>11}"
    return f"{t['median_ms']:5.2f}/{t['p95_ms']:<5.2f}"


def table(doc: dict) -> str:
    t = TARGETS
    lines = [f"boxpush bench localise ({doc['mode']}): {Path(doc['scenario']).name}"]
    for c in doc["cases"]:
        kid = c["kidnap"]
        head = f"case {c['case']}: {c['duration_s']:g} s sim, {c['wall_s']:.0f} s wall"
        if c["wheel_errors"]:
            head += "; every robot's wheels off (wheel_errors in --json)"
        if kid:
            where = ", ".join(f"{v:g}" for v in kid["pose"])
            head += (f"; {kid['robot_id']} kidnapped to ({where}) at {kid['at_s']:g} s"
                     + ("" if kid["applied_s"] is not None else f": REFUSED ({kid['refused']})"))
        lines += ["", head,
                  f"{'robot':<6}{'poses':>6}{'rmse':>7}{'max':>7}{'head':>7}{'NEES':>9}"
                  f"{'band (n_eff)':>15}{'n_eff':>6}{'in 1':>5}{'jump':>6}{'recov':>6}"
                  f"{'scan ms':>12}{'loc ms':>12}  result",
                  f"{'':<6}{'':>6}{'m':>7}{'m':>7}{'deg':>7}{'mean':>9}{'':>15}{'':>6}"
                  f"{'%':>5}{'m':>6}{'s':>6}{'p50/p95':>12}{'p50/p95':>12}",
                  "-" * 110]
        for rid, r in c["robots"].items():
            n = r["nees"]
            band = ("-" if n["band_eff"] is None
                    else f"[{n['band_eff'][0]:.2f}, {n['band_eff'][1]:.2f}]")
            recov = "-"
            if r["kidnaps"]:
                rec = r["kidnaps"][0]["recovery_s"]
                recov = "never" if rec is None else f"{rec:.1f}"
            failed = [k for k, v in r["checks"].items() if v is False]
            result = "PASS" if r["pass"] else "FAIL " + ",".join(failed)
            lines.append(
                f"{rid:<6}{r['pose_samples']:>6}{_f(r['pose_rmse_m'], '.3f', 7)}"
                f"{_f(r['pose_max_m'], '.3f', 7)}{_g(r['heading_rmse_deg'], 7)}"
                f"{_g(n['mean'], 9)}{band:>15}{_f(n['n_eff'], '.0f', 6)}"
                f"{_f(None if n['inside_band_1'] is None else 100 * n['inside_band_1'], '.0f', 5)}"
                f"{_f(r['max_jump_m'], '.3f', 6)}{recov:>6} {_ms(r['scan_ms'])} "
                f"{_ms(r['localise_ms'])}  {result}")
        loc = sorted({r["localisation"] for r in c["robots"].values()})
        lines.append(f"case {c['case']}: {'PASS' if c['pass'] else 'FAIL'} "
                     f"({c['robots_passing']} of {len(c['robots'])} robots pass; "
                     f"localisation: {', '.join(loc)})")
    lines += ["",
              f"targets per robot: RMSE <= {t['pose_rmse_m']} m, max <= {t['pose_max_m']} m, "
              f"heading RMSE <= {t['heading_rmse_deg']} deg, mean NEES in its band, jump <= "
              f"{t['max_jump_m']} m, kidnap recovery (within 5 cm, staying) <= "
              f"{t['recovery_s']:g} s, p95 <= {t['scan_p95_ms']:g} ms per scan",
              "NEES band: chi-square(3) two-sided 95 % for the mean of n_eff poses (n_eff: "
              "poses over the NEES series'",
              "integrated autocorrelation time); 'in 1': share of poses inside the one-pose "
              "band [0.216, 9.35];",
              "jump: largest step between consecutive published positions (a kidnapped robot's "
              "left out until it",
              "recovers); scan ms: wall time of RobotCore.on_scan per call (in process only); "
              "loc ms: the core's",
              "localise_times_s if it has them (checked instead of on_scan)"]
    if doc["mode"] == "processes":
        lines.append("as real processes the time per scan is not measured: PASS means every "
                     "other target met")
    la0, la1 = doc["loadavg_start"], doc["loadavg_end"]
    lines.append(f"{doc['cpu_count']} CPUs; load average {la0[0]:.2f} {la0[1]:.2f} {la0[2]:.2f} "
                 f"at the start, {la1[0]:.2f} {la1[1]:.2f} {la1[2]:.2f} at the end")
    if doc.get("png"):
        lines.append(f"picture: {doc['png']}")
    return "\n".join(lines)


def picture(doc: dict, pictures: dict):
    """One row per case: position error (m) and |heading error| (deg) against sim time."""
    from .chart import grid, line_chart

    rows = []
    for c in doc["cases"]:
        s = pictures.get(c["case"], {})
        kid = c["kidnap"]
        marks = [(kid["applied_s"], f"{kid['robot_id']} kidnapped")] \
            if kid and kid["applied_s"] is not None else []
        pos = [(rid, t, d) for rid, (t, d, _) in s.items()]
        head = [(rid, t, h) for rid, (t, _, h) in s.items()]
        rows.append([
            line_chart(pos, f"{c['case']}: position error", "m", y_floor=1e-3,
                       levels=[(TARGETS["pose_max_m"], "5 cm")], marks=marks,
                       t_end=c["duration_s"]),
            line_chart(head, f"{c['case']}: heading error", "deg", y_floor=1e-2,
                       levels=[(TARGETS["heading_rmse_deg"], "0.5 deg")], marks=marks,
                       t_end=c["duration_s"])])
    return grid(rows)


def _pose(text: str) -> tuple[float, float, float]:
    from protocol.errors import SetupError

    try:
        x, y, th = (float(v) for v in text.split(","))
    except ValueError:
        raise SetupError(f"--kidnap-pose {text!r}: give x,y,theta (m, m, rad)") from None
    if not all(math.isfinite(v) for v in (x, y, th)):
        raise SetupError(f"--kidnap-pose {text!r}: must be finite")
    return x, y, th


def run(args: argparse.Namespace) -> int:
    from protocol.errors import SetupError
    from world_sim.render import write_png

    from .latency import BenchError, sigterm_as_interrupt

    names = [c.strip() for c in args.cases.split(",") if c.strip()]
    bad = [c for c in names if c not in CASES]
    if bad or not names:
        raise SetupError(f"--cases {args.cases!r}: give some of {', '.join(CASES)}")
    if not (args.duration > 0 and args.long_duration > 0):
        raise SetupError("--duration and --long-duration must be > 0")
    pose = _pose(args.kidnap_pose)
    png = args.png or (str(Path(args.json).with_suffix(".png"))
                       if args.json not in (None, "-") else None)
    for out in (png, None if args.json in (None, "-") else args.json):
        if out and not Path(out).resolve().parent.is_dir():
            raise SetupError(f"{out}: its directory does not exist")
    if args.processes:
        sigterm_as_interrupt()  # children are ended on SIGTERM too
    try:
        doc, pictures = measure(names, args.scenario, args.duration, args.long_duration,
                                args.kidnap_robot, pose, args.kidnap_at, args.seed,
                                args.processes,
                                log=lambda msg: print(f"bench localise: {msg}", file=sys.stderr,
                                                      flush=True))
    except (BenchError, ValueError) as e:
        print(f"boxpush bench localise: {e}", file=sys.stderr)
        return 1
    if png:
        doc["png"] = str(write_png(png, picture(doc, pictures)))
    text = json.dumps(doc, indent=2)
    if args.json == "-":
        print(text)
        return 0
    if args.json:
        Path(args.json).write_text(text + "\n", encoding="utf-8")
    print(table(doc))
    return 0
