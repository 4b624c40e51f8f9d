"""The Foxglove layout of a boxpush fleet (docs/foxglove-layout.json), made with the SDK's layout
types so it stays in step with the topics recording/derive.py logs.

A 3D panel looking down on the map frame (map boxes, goals, every robot's pose, covariance
ellipse and scan; the truth there but hidden) beside one robot's camera. Open it
in Foxglove (Layouts, Import from file) with a recording (`boxpush record`) or the live server
(`boxpush view --foxglove`).

``python -m viewer.foxglove_layout FILE [--robots r1,r2,r3]`` writes it; a test checks that the
file under docs/ is what this module makes.
"""

from __future__ import annotations

import argparse
import json
import sys

import foxglove.layouts as fl

from recording.derive import GOALS, MAP_BOXES, TRUTH, topic_of

ROBOTS = ("r1", "r2", "r3")  # the default world's


def layout(robots: tuple[str, ...] = ROBOTS) -> fl.Layout:
    topics: dict = {
        MAP_BOXES: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        GOALS: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        TRUTH: fl.BaseRendererSceneUpdateTopicSettings(visible=False),
    }
    for r in robots:
        topics[topic_of(r, "pose")] = fl.BaseRendererPoseTopicSettings(visible=True)
        topics[topic_of(r, "covariance")] = fl.BaseRendererSceneUpdateTopicSettings(visible=True)
        topics[topic_of(r, "scan")] = fl.BaseRendererLaserScanTopicSettings(visible=True,
                                                                            point_size=3)
    scene = fl.ThreeDeePanel(title="map", config=fl.ThreeDeeConfig(
        follow_tf="map", fixed_frame="map", follow_mode="follow-none", topics=topics,
        camera_state=fl.ThreeDeeCameraState(perspective=False, distance=14.0,
                                            target=(5.0, 4.0, 0.0))))
    camera = fl.ImagePanel(title=f"{robots[0]} camera", config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(image_topic=topic_of(robots[0], "camera"))))
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=scene),
        fl.SplitItem(proportion=2, content=camera),
    ]))


def layout_text(robots: tuple[str, ...] = ROBOTS) -> str:
    """The layout as the file holds it: indented JSON and a final newline."""
    return json.dumps(json.loads(layout(robots).to_json()), indent=2, sort_keys=True) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m viewer.foxglove_layout", description=__doc__)
    p.add_argument("file")
    p.add_argument("--robots", default=",".join(ROBOTS), help="robot ids, comma-separated")
    args = p.parse_args(argv)
    robots = tuple(r for r in args.robots.split(",") if r)
    if not robots:
        p.error("--robots: at least one robot id")
    with open(args.file, "w") as f:
        f.write(layout_text(robots))
    return 0


if __name__ == "__main__":
    sys.exit(main())
