"""docs/foxglove-layout.json is the layout viewer/foxglove_layout.py makes, on topics the
recording and the live server log."""

from __future__ import annotations

import json

from support import REPO
from viewer.foxglove_layout import layout_text, main

DOC = REPO / "docs" / "foxglove-layout.json"


def test_the_documented_layout_is_the_generated_one():
    assert DOC.read_text() == layout_text(), (
        "docs/foxglove-layout.json is out of date: python -m viewer.foxglove_layout "
        "docs/foxglove-layout.json")


def test_the_layout_shows_the_derived_topics(tmp_path):
    out = tmp_path / "l.json"
    assert main([str(out), "--robots", "a,b"]) == 0
    doc = json.loads(out.read_text())
    scene, camera = (item["content"] for item in doc["content"]["items"])
    assert scene["panelType"] == "ThreeDee" and camera["panelType"] == "Image"
    topics = scene["config"]["topics"]
    assert {"/map/boxes", "/goals", "/robots/a/pose", "/robots/b/scan",
            "/robots/b/covariance"} <= set(topics)
    assert camera["config"]["imageMode"]["imageTopic"] == "/robots/a/camera"
    assert scene["config"]["followTf"] == "map"
