"""Robots in a world worse than they were told (fleet/belief.py): laser sigma 1.5x the stated
one, a 5 mm range offset, 1 % mixed pixels, 1 % dropouts, one wheel 0.3 % off. Each robot learns
its range noise from its own fits; told only a datasheet's offset uncertainty and wheel tolerance,
its observations stay consistent, and the map has every box and no phantom."""

from __future__ import annotations

import pytest

from fleet.belief import Mismatch, consistency
from world_sim.scenario import DEFAULT_SCENARIO, load

TOLD = {"laser_bias_sigma_m": 0.005, "radius_sigma": 0.004}


@pytest.fixture(scope="module")
def runs():
    sc = load(DEFAULT_SCENARIO)
    return (consistency(sc, Mismatch(told=TOLD), 120.0),
            consistency(sc, Mismatch(), 120.0))


def test_observations_stay_consistent_and_the_map_complete(runs):
    told, _ = runs
    assert told["observations"] >= 20
    assert told["nees_ok"], told
    assert told["phantom"] == [] and told["missed"] == [] and told["mapped"] == told["boxes"]
    assert told["map_rmse_m"] < 0.02


def test_each_robot_learns_its_range_noise(runs):
    told, _ = runs
    true = told["laser_sigma_true_m"]
    assert true == pytest.approx(0.015)
    for rid, est in told["laser_sigma_estimate_m"].items():
        assert abs(est - true) < 0.1 * true, (rid, est)  # told 10 mm: moved to within 10 %


def test_the_world_is_harsh_enough_to_matter(runs):
    """Told nothing of the offset and the wheels, the same robots are overconfident: the
    consistency above is the belief's doing, not a lenient world's."""
    _, naive = runs
    assert naive["mean_nees"] > naive["nees_band"][1]
