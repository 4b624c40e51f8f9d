"""How well the goals were met, judged against the ground truth at the end of a run.

:func:`goal_results` takes the goals (a scenario's :class:`world_sim.scenario.GoalConfig`, or
wire :class:`protocol.messages.Goal` messages whose ``box_id`` the caller has resolved to a
truth box id), the final :class:`protocol.messages.Truth` and the sim time each goal was
reported delivered (or None), and returns one row per goal::

    {"goal_id": "g-b1", "box": "b1", "delivered": True, "error_m": 0.021,
     "heading_error_deg": 1.4, "time_s": 73.2}

``error_m`` is the true box centre's distance to the target, ``heading_error_deg`` the wrapped
heading difference (0..180; the faces are labelled, so a box turned by 180 degrees is 180 off),
both at the final truth. ``delivered`` is the final truth within both tolerances, whatever the
dispatcher said; ``time_s`` is the delivery time given, and None when the box is not delivered
at the end (or no time was given). Pure: no transport.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from protocol import messages as m
from protocol.frames import angle_diff


@dataclass(frozen=True)
class Target:
    """One goal as the report needs it: the truth box and the target with its tolerances."""

    goal_id: str
    box_id: str
    pose: tuple[float, float, float]
    tolerance_m: float
    tolerance_deg: float

    @classmethod
    def of(cls, goal, box_id: str | None = None) -> "Target":
        """From a scenario GoalConfig or a wire Goal; ``box_id`` (a truth id) overrides the
        goal's own (a wire Goal named by ``near`` has none)."""
        box = box_id if box_id is not None else getattr(goal, "box_id", "")
        if not box:
            raise ValueError(f"goal {goal.goal_id!r} names no truth box (a Goal named by "
                             "`near`: pass its truth box id)")
        p = goal.pose
        pose = (p.x, p.y, p.theta) if isinstance(p, m.Pose2D) else tuple(float(v) for v in p)
        return cls(goal.goal_id, box, pose, float(goal.tolerance_m), float(goal.tolerance_deg))


def goal_row(target: Target, truth: m.Truth, delivered_s: float | None = None) -> dict:
    """One goal's row (module docstring) against ``truth``."""
    for b in truth.boxes:
        if b.box_id == target.box_id:
            break
    else:
        raise ValueError(f"goal {target.goal_id!r}: no box {target.box_id!r} in the truth "
                         f"(boxes: {', '.join(b.box_id for b in truth.boxes) or 'none'})")
    x, y, th = target.pose
    error_m = math.hypot(b.pose.x - x, b.pose.y - y)
    heading_deg = abs(math.degrees(angle_diff(b.pose.theta, th)))
    delivered = error_m <= target.tolerance_m and heading_deg <= target.tolerance_deg
    return {"goal_id": target.goal_id, "box": target.box_id, "delivered": delivered,
            "error_m": error_m, "heading_error_deg": heading_deg,
            "time_s": None if not delivered or delivered_s is None else float(delivered_s)}


def goal_results(goals: Iterable, truth: m.Truth,
                 delivered_s: Mapping[str, float | None] | None = None,
                 box_ids: Mapping[str, str] | None = None) -> dict:
    """Every goal against the final ``truth``: ``{"goals": [row, ...], "delivered_fraction":
    f}`` (rows as in the module docstring, in the goals' order; the fraction of goals delivered,
    None when there are none). ``delivered_s`` maps a goal id to the sim time it was reported
    delivered (missing or None: not reported); ``box_ids`` maps a goal id to its truth box id,
    for wire Goals named by ``near``."""
    delivered_s = delivered_s or {}
    box_ids = box_ids or {}
    rows = []
    for g in goals:
        t = g if isinstance(g, Target) else Target.of(g, box_ids.get(g.goal_id))
        rows.append(goal_row(t, truth, delivered_s.get(t.goal_id)))
    seen: set[str] = set()
    for r in rows:
        if r["goal_id"] in seen:
            raise ValueError(f"goal {r['goal_id']!r} given twice")
        seen.add(r["goal_id"])
    done = sum(r["delivered"] for r in rows)
    return {"goals": rows, "delivered_fraction": done / len(rows) if rows else None}


def goal_table(results: dict) -> str:
    """The rows of :func:`goal_results` as a text table."""
    lines = [f"{'goal':<12s}{'box':<8s}{'delivered':<11s}{'error m':>9s}{'heading deg':>13s}"
             f"{'time s':>9s}"]
    for r in results["goals"]:
        t = "-" if r["time_s"] is None else f"{r['time_s']:.1f}"
        lines.append(f"{r['goal_id']:<12s}{r['box']:<8s}{'yes' if r['delivered'] else 'no':<11s}"
                     f"{r['error_m']:9.3f}{r['heading_error_deg']:13.1f}{t:>9s}")
    f = results["delivered_fraction"]
    lines.append(f"delivered: {'-' if f is None else f'{100 * f:.0f} %'}")
    return "\n".join(lines)
