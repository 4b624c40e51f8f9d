"""``boxpush bench accuracy``: the laser box fit against the Cramer-Rao bound and the 2008 method.

Monte Carlo on scans from the world's laser model (world_sim/sensors/laser.py: SICK LMS200
geometry, 361 beams at 0.5 deg, Gaussian range noise ``sigma``) of the 1.0 x 0.5 m box alone,
the laser at the map origin. One row per range, yaw and noise: the box centre at ``range`` and
bearing 0.2 rad, its red (+x) face turned ``yaw`` away from the laser (0: face-on, one face in
view; 30..60 deg: two faces). Each trial jitters the pose (2 cm, 1 deg) so that the beams fall
differently on the box, simulates a scan, and fits it with

* ``rect-ml`` (robots/laser_box.fit_box), given the face colour and bearing the camera gives;
* ``paper`` (robots/two_point.paper_two_point), the two-point baseline, on the same scan.

Columns: ``crlb`` the Cramer-Rao bound of the position (sqrt of the mean trace of the position
block, mm) and heading (deg) for the same scans (one face: the position along the face is not
observable from ranges, the bound is given across the face only, marked ``*``); ``ours`` and
``paper`` the RMSE; ``ours/crlb``; ``paper/ours`` (position); ``claimed`` the fit's own position
sd (sqrt of the mean trace); ``nees`` the mean NEES of the fit (3 when consistent; ``ok`` when
inside the chi-square(3) 95 % band for that many trials). Heading errors of the baseline are
taken modulo pi (it cannot tell front from back). The summary checks the targets of issue 4 on
the two-face rows at 10 mm (see :func:`summary`).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from protocol.frames import pose_error, relative
from protocol.messages import DEFAULT_FACE_COLOURS
from protocol.stats import nees_band
from robots.box_model import BoxShape, crlb, nearest_face
from robots.laser_box import fit_box
from robots.scan_outline import ScanView
from robots.two_point import paper_two_point
from world_sim.scene import Box, Scene
from world_sim.sensors.laser import LaserSpec, simulate_scan

BEARING = 0.2
SHAPE = BoxShape(length_m=1.0, width_m=0.5, faces=DEFAULT_FACE_COLOURS)  # the world's default box


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=200, help="scans per row (default 200)")
    parser.add_argument("--ranges", type=_floats, default=[1.5, 3.0, 4.5, 6.0],
                        help="box ranges, m (default 1.5,3,4.5,6)")
    parser.add_argument("--yaws", type=_floats, default=[0.0, 30.0, 45.0, 60.0],
                        help="face yaw from the line of sight, deg (default 0,30,45,60; 0: one face)")
    parser.add_argument("--sigmas", type=_floats, default=[0.01, 0.02],
                        help="range noise, m (default 0.01,0.02)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--belief-duration", type=float, default=120.0, metavar="SIM_S",
                        help="sim seconds of each mismatched-belief run (0: skip them)")
    parser.add_argument("--json", action="store_true", help="print a JSON document")


# The mismatched-belief rows: the default world's sensors worse than the robots are told (laser
# sigma 1.5x, a 5 mm range offset, 1 % mixed pixels, 1 % dropouts, a wheel 0.3 % off), the whole
# robot pipeline and the coordinator in one process (fleet/belief.py). "told" is what the robots'
# files add to the nominal scenario's belief: a datasheet's range offset uncertainty and wheel
# radius tolerance; the range noise the robots estimate from their own fits.
BELIEF_ROWS = (
    ("belief = reality", "NONE", {}),
    ("mismatched, told nothing more", "MISMATCH", {}),
    ("mismatched, told offset 5 mm, wheels 0.4 %", "MISMATCH",
     {"laser_bias_sigma_m": 0.005, "radius_sigma": 0.004}),
)


def belief_rows(duration_s: float) -> list[dict]:
    from fleet import belief
    from world_sim.scenario import DEFAULT_SCENARIO, load

    sc = load(DEFAULT_SCENARIO)
    out = []
    for name, which, told in BELIEF_ROWS:
        mis = belief.NONE if which == "NONE" else belief.Mismatch()
        mis = belief.Mismatch(**{**mis.__dict__, "told": told})
        out.append({"row": name, "told": told, **belief.consistency(sc, mis, duration_s)})
    return out


def belief_table(rows: list[dict]) -> str:
    lines = ["", "mismatched belief (default world, 3 robots, in one process; pooled observation "
                 "NEES, chi-square(3) 99 % band):",
             f"{'':44} {'obs':>4} {'NEES':>6} {'band':>13} {'ok':>3} {'sigma est mm':>13} "
             f"{'mapped':>6} {'phantom':>7} {'rmse mm':>7}"]
    for r in rows:
        est = r["laser_sigma_estimate_m"].values()
        lines.append(
            f"{r['row']:44} {r['observations']:4d} {r['mean_nees']:6.2f} "
            f"[{r['nees_band'][0]:.2f}, {r['nees_band'][1]:.2f}] "
            f"{'yes' if r['nees_ok'] else 'NO':>3} {1000 * min(est):6.1f}-{1000 * max(est):<6.1f}"
            f"{r['mapped']:3d}/{r['boxes']:<2d} {len(r['phantom']):7d} "
            f"{1000 * r['map_rmse_m']:7.1f}")
    lines.append(f"true range sigma {1000 * rows[-1]['laser_sigma_true_m']:.1f} mm in the "
                 "mismatched world; every robot is told 10 mm")
    return "\n".join(lines)


def camera_face(rel) -> tuple[str, float]:
    """The colour and bearing of the face the camera centres on, for a box at ``rel`` in the
    laser frame."""
    return nearest_face(rel, SHAPE)


def run_row(range_m: float, yaw_deg: float, sigma: float, trials: int, rng) -> dict:
    spec = LaserSpec(sigma_m=sigma)
    ang = spec.angles
    ours, paper, nees, bounds, claimed, faces, across = [], [], [], [], [], [], []
    fails = 0
    for _ in range(trials):
        b = BEARING + rng.uniform(-0.005, 0.005)
        r = range_m + rng.uniform(-0.02, 0.02)
        theta = b + math.pi + math.radians(yaw_deg + rng.uniform(-1.0, 1.0))
        box = (r * math.cos(b), r * math.sin(b), theta)
        truth = relative((0.0, 0.0, 0.0), box)
        ranges = simulate_scan((0.0, 0.0, 0.0), Scene(boxes=(Box(pose=box),)), spec, rng)
        colour, face_bearing = camera_face(truth)
        window = (b - 0.35, b + 0.35)
        view = ScanView(ranges, ang, sigma_r=sigma, range_max_m=spec.range_max_m)
        fit = fit_box(view, SHAPE, window, colour, face_bearing_rad=face_bearing)
        base = paper_two_point(view, SHAPE, window)
        if fit is None or base is None:
            fails += 1
            continue
        e = pose_error(fit.pose, truth)
        ours.append(e)
        nees.append(float(e @ np.linalg.solve(fit.covariance, e)))
        claimed.append(float(fit.covariance[0, 0] + fit.covariance[1, 1]))
        faces.append(fit.n_faces)
        pe = base.pose - truth
        paper.append([pe[0], pe[1], math.remainder(pe[2], math.pi)])
        bound = crlb(truth, ang, sigma, SHAPE, spec.range_max_m)
        bounds.append(bound)
        k = fit.faces_seen[0]  # across that face: its normal
        normal = np.array([math.cos(truth[2] + k * math.pi / 2), math.sin(truth[2] + k * math.pi / 2)])
        across.append(float(normal @ bound[:2, :2] @ normal))
    ours, paper, B = np.array(ours), np.array(paper), np.array(bounds)
    n = len(ours)
    one_face = int(np.median(faces)) == 1 if faces else False
    if one_face:  # the bound across the face only (the along-face direction is not observable)
        crlb_pos = math.sqrt(np.mean(across))
    else:
        crlb_pos = math.sqrt(np.mean(B[:, 0, 0] + B[:, 1, 1]))
    crlb_th = math.sqrt(np.mean(B[:, 2, 2]))
    ours_pos = math.sqrt(np.mean(ours[:, 0] ** 2 + ours[:, 1] ** 2))
    ours_th = math.sqrt(np.mean(ours[:, 2] ** 2))
    paper_pos = math.sqrt(np.mean(paper[:, 0] ** 2 + paper[:, 1] ** 2))
    paper_th = math.sqrt(np.mean(paper[:, 2] ** 2))
    lo, hi = nees_band(n)
    mean_nees = float(np.mean(nees))
    return {
        "range_m": range_m, "yaw_deg": yaw_deg, "sigma_m": sigma, "trials": n, "fails": fails,
        "faces": 1 if one_face else 2,
        "crlb_pos_mm": 1000 * crlb_pos, "ours_pos_mm": 1000 * ours_pos,
        "paper_pos_mm": 1000 * paper_pos, "claimed_pos_mm": 1000 * math.sqrt(np.mean(claimed)),
        "crlb_theta_deg": math.degrees(crlb_th), "ours_theta_deg": math.degrees(ours_th),
        "paper_theta_deg": math.degrees(paper_th),
        "ours_over_crlb_pos": ours_pos / crlb_pos, "ours_over_crlb_theta": ours_th / crlb_th,
        "paper_over_ours_pos": paper_pos / ours_pos,
        "nees": mean_nees, "nees_band": [lo, hi], "nees_ok": bool(lo <= mean_nees <= hi),
        "crlb_pos_note": "across the face only" if one_face else "",
    }


TARGET_SIGMA_M = 0.01  # the targets are stated for 10 mm range noise


def summary(rows: list[dict]) -> dict:
    """The targets, on the two-face rows at 10 mm (all two-face rows if there are none):
    ours/CRLB <= 1.2 (position and heading), paper/ours >= 5 (position), and the mean NEES of
    all their trials inside the chi-square(3) 95 % band (per row, ~5 % of rows fall outside it
    by chance alone, so the pooled mean is the test; the per-row count is reported too)."""
    two = [r for r in rows if r["faces"] == 2]
    target = [r for r in two if abs(r["sigma_m"] - TARGET_SIGMA_M) < 1e-12] or two
    out = {"two_face_rows": len(two), "one_face_rows": len(rows) - len(two),
           "target_rows": len(target), "target_sigma_m": target[0]["sigma_m"] if target else None}
    if target:
        n = sum(r["trials"] for r in target)
        pooled = sum(r["nees"] * r["trials"] for r in target) / n
        band = list(nees_band(n))
        out.update({
            "max_ours_over_crlb_pos": max(r["ours_over_crlb_pos"] for r in target),
            "max_ours_over_crlb_theta": max(r["ours_over_crlb_theta"] for r in target),
            "min_paper_over_ours_pos": min(r["paper_over_ours_pos"] for r in target),
            "median_paper_over_ours_pos": float(np.median([r["paper_over_ours_pos"] for r in target])),
            "pooled_nees": pooled, "pooled_nees_band": band,
            "nees_ok_rows": sum(r["nees_ok"] for r in target),
            "nees_ok_rows_all_two_face": sum(r["nees_ok"] for r in two),
        })
        out["targets_met"] = bool(out["max_ours_over_crlb_pos"] <= 1.2
                                  and out["max_ours_over_crlb_theta"] <= 1.2
                                  and out["min_paper_over_ours_pos"] >= 5.0
                                  and band[0] <= pooled <= band[1])
    return out


def table(res: dict) -> str:
    head = (f"{'range':>5} {'yaw':>4} {'sigma':>5} {'face':>4} | {'crlb':>6} {'ours':>6} "
            f"{'paper':>7} {'o/crlb':>6} {'p/o':>6} {'claim':>6} | {'crlb':>5} {'ours':>5} "
            f"{'paper':>6} {'o/crlb':>6} | {'nees':>5} {'ok':>3} {'fail':>4}")
    units = (f"{'m':>5} {'deg':>4} {'mm':>5} {'':>4} | {'pos mm':>6} {'':>6} {'':>7} {'':>6} "
             f"{'':>6} {'':>6} | {'deg':>5} {'':>5} {'':>6} {'':>6} |")
    lines = [head, units]
    rows = sorted(res["rows"], key=lambda r: (-r["faces"], r["sigma_m"], r["range_m"], r["yaw_deg"]))
    for i, r in enumerate(rows):
        if i == 0 or r["faces"] != rows[i - 1]["faces"]:
            lines.append(f"{'-' * 20} {'two faces in view' if r['faces'] == 2 else 'one face in view'} "
                         + "-" * (len(head) - 39))
        star = "*" if r["faces"] == 1 else " "
        lines.append(
            f"{r['range_m']:5.1f} {r['yaw_deg']:4.0f} {1000 * r['sigma_m']:5.0f} {r['faces']:4d} | "
            f"{r['crlb_pos_mm']:5.2f}{star} {r['ours_pos_mm']:6.2f} {r['paper_pos_mm']:7.1f} "
            f"{r['ours_over_crlb_pos']:6.2f} {r['paper_over_ours_pos']:6.1f} "
            f"{r['claimed_pos_mm']:6.2f} | {r['crlb_theta_deg']:5.3f} {r['ours_theta_deg']:5.3f} "
            f"{r['paper_theta_deg']:6.2f} {r['ours_over_crlb_theta']:6.2f} | {r['nees']:5.2f} "
            f"{'yes' if r['nees_ok'] else 'NO':>3} {r['fails']:4d}")
    s = res["summary"]
    lines.append("")
    lines.append("* one face in view: the bound is across the face only; along it the position "
                 "rests on the face's ends (see 'claim').")
    if s.get("target_rows"):
        lines.append(
            f"targets, two faces at sigma {1000 * s['target_sigma_m']:.0f} mm ({s['target_rows']} rows): "
            f"ours/CRLB <= {s['max_ours_over_crlb_pos']:.2f} (position), "
            f"<= {s['max_ours_over_crlb_theta']:.2f} (heading); paper/ours >= "
            f"{s['min_paper_over_ours_pos']:.1f} (median {s['median_paper_over_ours_pos']:.1f}); "
            f"pooled NEES {s['pooled_nees']:.3f} in [{s['pooled_nees_band'][0]:.3f}, "
            f"{s['pooled_nees_band'][1]:.3f}]; rows in their own band {s['nees_ok_rows']}/"
            f"{s['target_rows']} (all two-face rows: {s['nees_ok_rows_all_two_face']}/"
            f"{s['two_face_rows']}; ~5 % fall outside by chance)")
        lines.append(f"targets {'met' if s['targets_met'] else 'NOT met'}")
    return "\n".join(lines)


def measure(ranges, yaws, sigmas, trials: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    rows = [run_row(r, y, s, trials, rng) for s in sigmas for r in ranges for y in yaws]
    return {"trials": trials, "seed": seed, "rows": rows, "summary": summary(rows)}


def run(args: argparse.Namespace) -> int:
    if args.trials < 10:
        raise SystemExit("--trials: needs at least 10 scans per row")
    res = measure(args.ranges, args.yaws, args.sigmas, args.trials, args.seed)
    if args.belief_duration > 0:
        res["belief"] = belief_rows(args.belief_duration)
    text = table(res) + (belief_table(res["belief"]) if "belief" in res else "")
    print(json.dumps(res, indent=2) if args.json else text)
    return 0
