"""Encoder model: quantisation, slip noise growing with distance, UMBmark systematic errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from world_sim.sensors.encoders import (
    EncoderSpec,
    EncoderState,
    body_twist,
    step_encoders,
    ticks_to_distances,
    wheel_rates,
)


def test_ticks_are_floor_of_the_turn_and_accumulate_without_loss():
    spec = EncoderSpec(ticks_per_rev=1000, slip_var_m2_per_m=0.0)
    rng = np.random.default_rng(0)
    s = step_encoders(EncoderState(), 2 * math.pi * 1.2345, -2 * math.pi * 0.5, spec, rng)
    assert (s.left_ticks, s.right_ticks) == (1234, -500)
    small = EncoderState()
    for _ in range(1000):  # 1000 steps of 0.0012345 rev give the same count as one step
        small = step_encoders(small, 2 * math.pi * 0.0012345, 0.0, spec, rng)
    assert small.left_ticks == 1234
    dl, dr = ticks_to_distances(1000, 0, spec)
    assert dl == pytest.approx(2 * math.pi * spec.wheel_radius_m) and dr == 0.0


def test_slip_variance_grows_with_distance_rolled():
    spec = EncoderSpec(ticks_per_rev=10**6, slip_var_m2_per_m=1e-4)
    rng = np.random.default_rng(1)
    r = spec.wheel_radius_m
    for dist in (0.5, 2.0):
        errs = []
        for _ in range(2000):
            s = step_encoders(EncoderState(), dist / r, 0.0, spec, rng)
            errs.append(s.left_rad * r - dist)
        var = np.var(errs)
        assert var == pytest.approx(1e-4 * dist, rel=0.1)
        assert abs(np.mean(errs)) < 4 * math.sqrt(1e-4 * dist / 2000)


def test_umbmark_errors_bend_a_straight_command_and_wheel_rates_invert_body_twist():
    exact = EncoderSpec()
    assert body_twist(0.3, 0.3, exact) == (pytest.approx(0.3), pytest.approx(0.0))
    v, w = body_twist(-0.1, 0.1, exact)
    assert v == pytest.approx(0.0) and w == pytest.approx(0.2 / exact.wheel_separation_m)
    bent = EncoderSpec(left_radius_error=-0.01, right_radius_error=0.01, separation_error=0.05)
    v, w = body_twist(0.3, 0.3, bent)
    assert v == pytest.approx(0.3) and w == pytest.approx(0.006 / (0.3 * 1.05))
    wl, wr = wheel_rates(v, w, bent)
    assert_allclose([wl * bent.wheel_radius_m, wr * bent.wheel_radius_m], [0.3, 0.3])


def test_bad_spec_names_the_field():
    with pytest.raises(ValueError, match="ticks_per_rev"):
        EncoderSpec(ticks_per_rev=0)
    with pytest.raises(ValueError, match="separation_error"):
        EncoderSpec(separation_error=0.9)
