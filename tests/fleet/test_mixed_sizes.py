"""Boxes of three sizes and label layouts (scenarios/mixed.toml), three robots and the
coordinator's core in one process: every box mapped as the kind it is, none fused across kinds."""

from __future__ import annotations

import pytest

from fleet import inprocess
from fleet.evaluate import score_map
from protocol.stats import quantile
from world_sim.scenario import SCENARIO_DIR, load


@pytest.fixture(scope="module")
def mixed():
    sc = load(SCENARIO_DIR / "mixed.toml")
    run = inprocess.run(sc, duration_s=240.0, coordinator=True)
    return sc, run, score_map(run.map.boxes, run.truth(), states=("confirmed", "stale"))


def test_every_box_is_mapped_with_its_size(mixed):
    sc, run, score = mixed
    assert score.missed_truth == () and score.unmatched_boxes == ()
    size = {b.box_id: (b.length_m, b.width_m) for b in sc.boxes}
    fused = {b.box_id: b for b in run.map.boxes}
    for e in score.matched:
        b = fused[e.box_id]
        assert (b.size.length_m, b.size.width_m) == size[e.truth_id], e
        assert e.error_m < 0.05, e
    assert len({e.truth_id for e in score.matched}) == len(sc.boxes)


def test_each_observation_names_the_kind_of_the_box_it_measured(mixed):
    sc, run, _ = mixed
    size = {b.box_id: (b.length_m, b.width_m) for b in sc.boxes}
    kinds = {(c.obs.size.length_m, c.obs.size.width_m) for c in run.checks}
    assert kinds == set(size.values())  # all three kinds were measured
    wrong = [c for c in run.checks if (c.obs.size.length_m, c.obs.size.width_m) != size[c.truth_id]]
    assert wrong == []
    gate = quantile(0.999, 3)
    outliers = [c for c in run.checks if c.nees > gate]
    assert len(outliers) <= 0.02 * len(run.checks) + 1, outliers
