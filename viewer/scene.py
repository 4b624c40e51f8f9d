"""The static part of the page: a scenario's arena, obstacles and robots, as one JSON-able dict.

The server sends it once to each page (``hello``, docs/view.md). Map frame, metres and radians.
``default_box_size_m`` is the size the page draws a map box with when no robot reported one
(the scenario's first box, as fleet/render.py does); ``face_layout`` is the face colours
``+x, +y, -x, -y`` shared by every box of the scenario (None when they differ: the page then
shows only which colours were seen); ``colours`` gives each label colour as CSS ``#rrggbb``, the
world's own (world_sim/scene.py).
"""

from __future__ import annotations

from world_sim.scenario import Scenario
from world_sim.scene import LABEL_COLOURS_BGR


def css_colour(bgr: tuple[int, int, int]) -> str:
    b, g, r = bgr
    return f"#{r:02x}{g:02x}{b:02x}"


def scenario_document(sc: Scenario) -> dict:
    """What the page needs of ``sc``; see the module docstring."""
    a = sc.arena
    layouts = {tuple(b.faces) for b in sc.boxes}
    first = sc.boxes[0] if sc.boxes else None
    return {
        "name": sc.name,
        "arena": {"origin": [float(a.origin[0]), float(a.origin[1])], "width_m": a.width_m,
                  "depth_m": a.depth_m},
        "obstacles": [[[float(x), float(y)] for x, y in ob.points] for ob in sc.obstacles],
        "robots": [{"id": r.robot_id, "radius_m": r.radius_m} for r in sc.robots],
        "default_box_size_m": ([first.length_m, first.width_m] if first is not None
                               else [1.0, 0.5]),
        "face_layout": list(layouts.pop()) if len(layouts) == 1 else None,
        "colours": {name: css_colour(bgr) for name, bgr in LABEL_COLOURS_BGR.items()},
    }
