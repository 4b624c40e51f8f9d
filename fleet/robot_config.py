"""``boxpush robot-config SCENARIO --id r1 [--id r2 ...] [-o PATH]``: a simulated robot's own
configuration file (robots/config.py), written from a scenario.

What goes into it is what the robot's owner would know without the simulator: its start pose,
nominal wheels, the calibration and laser uncertainties the scenario states as the robot's belief
(``radius_sigma``, ``separation_sigma``, ``bias_sigma_m``), the laser's datasheet noise
(``sigma_m``) and a box catalogue with one entry per kind of box in the scenario (size, label size
and face layout). The world's systematic errors (``*_error``, ``bias_m``, mixed pixels,
dropouts) never go in: they are the reality the robot must cope with. ``--laser-sigma`` (and
the other belief options) override what the robot is told, for worlds where belief and reality
differ.

``-o DIR`` (or no ``-o`` with several ids) writes ``DIR/<id>.toml``; ``-o FILE`` one file; no
``-o`` with one id prints it.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from protocol.errors import SetupError
from robots.config import (GRAVITY_M_S2, NO_LABEL, BoxType, Laser, Outline, RobotDescription,
                           Wheels, dumps)


def catalogue(sc) -> tuple[BoxType, ...]:
    """One catalogue entry per distinct (length, width, label size, faces) of the scenario's
    boxes, named after its size (``1x0.5``, ``1x0.5-2`` for a second layout of that size). Its
    mass and floor friction are the largest of the boxes of that entry (a robot cannot tell
    boxes that look alike apart: it plans for the heaviest)."""
    out: dict[tuple, BoxType] = {}
    for b in sc.boxes:
        faces = tuple("none" if f in NO_LABEL else f for f in b.faces)
        key = (b.length_m, b.width_m, b.label_diameter_m, faces)
        if key in out:
            k = out[key]
            out[key] = k.replace(mass_kg=max(k.mass_kg, b.mass_kg),
                                 floor_friction=max(k.floor_friction, b.floor_friction))
            continue
        length, width = b.length_m, b.width_m  # the long side is x (the scenario checks it)
        base = f"{length:g}x{width:g}".replace(".", "_")
        name, k = base, 2
        while any(t.name == name for t in out.values()):
            name, k = f"{base}-{k}", k + 1
        out[key] = BoxType(name=name, length_m=length, width_m=width,
                           label_diameter_m=b.label_diameter_m, faces=faces,
                           mass_kg=b.mass_kg, floor_friction=b.floor_friction)
    return tuple(out.values()) or (BoxType(name="standard"),)


def floor_plan(sc) -> tuple[Outline, ...]:
    """The scenario's arena walls and static obstacles as a robot's floor plan (a surveyed map
    of the building; the boxes are not in it)."""
    a = sc.arena
    x0, y0 = a.origin
    arena = Outline(points=((x0, y0), (x0 + a.width_m, y0), (x0 + a.width_m, y0 + a.depth_m),
                            (x0, y0 + a.depth_m)))
    return (arena,) + tuple(Outline(points=tuple(ob.points)) for ob in sc.obstacles)


def describe(sc, robot_id: str, **belief: float) -> RobotDescription:
    """Robot ``robot_id`` of scenario ``sc`` as its own configuration (see the module doc).
    ``belief`` may override ``laser_sigma_m``, ``laser_bias_sigma_m``, ``radius_sigma``,
    ``separation_sigma``, ``slip_var_m2_per_m``."""
    r = sc.robot(robot_id)
    e = r.encoders
    desc = RobotDescription(
        id=robot_id, start_pose=tuple(r.start_pose), radius_m=r.radius_m,
        push_force_n=round(r.traction * r.mass_kg * GRAVITY_M_S2, 3),
        max_wheel_speed_m_s=r.max_wheel_speed_m_s,
        seed=sc.seed * 1000 + sc.robot_ids.index(robot_id),
        wheels=Wheels(radius_m=e.wheel_radius_m, separation_m=e.wheel_separation_m,
                      slip_var_m2_per_m=belief.get("slip_var_m2_per_m", e.slip_var_m2_per_m),
                      radius_sigma=belief.get("radius_sigma", e.radius_sigma),
                      separation_sigma=belief.get("separation_sigma", e.separation_sigma)),
        laser=Laser(sigma_m=belief.get("laser_sigma_m", max(r.laser.sigma_m, 1e-3)),
                    bias_sigma_m=belief.get("laser_bias_sigma_m", r.laser.bias_sigma_m)),
        boxes=catalogue(sc), floor_plan=floor_plan(sc))
    return desc


def write_configs(sc, robot_ids, out: Path, calibration: str = "", **belief: float) -> dict:
    """``{robot_id: path}`` of the files written to folder ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for rid in robot_ids:
        desc = dataclasses.replace(describe(sc, rid, **belief), camera_calibration=calibration)
        path = out / f"{rid}.toml"
        path.write_text(dumps(desc, _header(sc, rid)), encoding="utf-8")
        paths[rid] = path
    return paths


def _header(sc, rid: str) -> str:
    return (f"boxpush robot configuration of {rid}, written by `boxpush robot-config` from\n"
            f"scenario {sc.name!r}: what the robot knows of itself (docs/robot.md). Edit freely.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario TOML file")
    parser.add_argument("--id", action="append", default=[], dest="ids",
                        help="robot id (repeat; default every robot of the scenario)")
    parser.add_argument("-o", "--output", default=None,
                        help="a folder (one <id>.toml each) or, with one id, a file; default "
                             "standard output for one id")
    parser.add_argument("--calibration", default="",
                        help="camera calibration file the configs name (default: the packaged "
                             "one)")
    for name, what in (("laser-sigma", "laser range noise (m)"),
                       ("laser-bias-sigma", "laser range offset uncertainty (m)"),
                       ("radius-sigma", "wheel radius error (fraction, 1 sigma)"),
                       ("separation-sigma", "wheel separation error (fraction, 1 sigma)")):
        parser.add_argument(f"--{name}", type=float, default=None,
                            help=f"what the robot believes of its {what}, instead of the "
                                 "scenario's value")


def belief_of(args) -> dict[str, float]:
    names = {"laser_sigma": "laser_sigma_m", "laser_bias_sigma": "laser_bias_sigma_m",
             "radius_sigma": "radius_sigma", "separation_sigma": "separation_sigma"}
    return {k: getattr(args, a) for a, k in names.items() if getattr(args, a, None) is not None}


def run(args: argparse.Namespace) -> int:
    from world_sim.scenario import ScenarioError, load

    try:
        sc = load(args.scenario)
    except ScenarioError as e:
        raise SetupError(str(e)) from None
    ids = list(dict.fromkeys(args.ids)) or list(sc.robot_ids)
    unknown = [i for i in ids if i not in sc.robot_ids]
    if unknown:
        raise SetupError(f"no robot {unknown[0]!r} in {args.scenario} "
                         f"(robots: {', '.join(sc.robot_ids)})")
    try:
        belief = belief_of(args)
        if args.output is None and len(ids) == 1:
            desc = dataclasses.replace(describe(sc, ids[0], **belief),
                                       camera_calibration=args.calibration)
            sys.stdout.write(dumps(desc, _header(sc, ids[0])))
            return 0
        out = Path(args.output or ".")
        if len(ids) == 1 and out.suffix == ".toml":
            desc = dataclasses.replace(describe(sc, ids[0], **belief),
                                       camera_calibration=args.calibration)
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(dumps(desc, _header(sc, ids[0])), encoding="utf-8")
            print(out)
            return 0
        for path in write_configs(sc, ids, out, args.calibration, **belief).values():
            print(path)
    except ValueError as e:  # a belief override out of range
        raise SetupError(str(e)) from None
    return 0
