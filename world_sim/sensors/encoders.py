"""Wheel encoders of a differential-drive robot, with slip noise and UMBmark systematic errors.

Conventions: SI units; wheel angles in rad, positive when the wheel rolls the robot forward;
rim speeds in m/s at the *nominal* wheel radius (what a robot commands and what its odometry
assumes); body twist ``(v, omega)``: forward speed (m/s) and CCW turn rate (rad/s).

Model. A wheel commanded at rim speed ``c`` turns at ``c / r_nominal`` rad/s. The ground moves
under it at ``turn * r_actual`` with ``r_actual = r_nominal * (1 + radius_error)`` per wheel, and
the body turns about a wheel separation ``b_actual = b_nominal * (1 + separation_error)``: the
UMBmark error model (unequal wheel diameters E_d, wrong wheelbase E_b); :func:`body_twist` gives
the true motion. The encoder counts the wheel's turn plus slip: for ``ds`` metres rolled (at the
nominal radius) the measured turn gains zero-mean Gaussian noise of variance
``slip_var_m2_per_m * |ds|`` (m^2, divided by ``r_nominal^2`` for rad^2), so the error grows with
the distance rolled, independently per wheel. Ticks are ``floor(angle * ticks_per_rev / 2 pi)``
of the cumulative measured angle (quantisation, no loss of ticks between readings).

Example (roll both wheels one metre; the tick counts are about 1 m / (2 pi 0.05 m) * 1024)::

    import numpy as np
    from world_sim.sensors.encoders import EncoderSpec, EncoderState, step_encoders
    spec = EncoderSpec(wheel_radius_m=0.05, ticks_per_rev=1024)
    turn = 1.0 / spec.wheel_radius_m
    state = step_encoders(EncoderState(), turn, turn, spec, np.random.default_rng(1))
    state.left_ticks, state.right_ticks    # ~ (3259, 3259)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.schema import Float, Int, Record, fld

_POS = Float(0.0, lo_open=True)
_NONNEG = Float(0.0)
_ERROR = Float(-0.5, 0.5, lo_open=True, hi_open=True)


@dataclass(frozen=True, eq=False, kw_only=True)
class EncoderSpec(Record):
    """Nominal wheel geometry, encoder resolution, slip noise and systematic (UMBmark) errors."""

    ticks_per_rev: int = fld(Int(lo=1), 1024, "encoder ticks per wheel revolution")
    wheel_radius_m: float = fld(_POS, 0.05, "nominal wheel radius")
    wheel_separation_m: float = fld(_POS, 0.3, "nominal distance between the wheels")
    slip_var_m2_per_m: float = fld(_NONNEG, 1e-5, "slip variance per metre rolled, per wheel")
    left_radius_error: float = fld(_ERROR, 0.0, "actual left radius is r (1 + this)")
    right_radius_error: float = fld(_ERROR, 0.0, "actual right radius is r (1 + this)")
    separation_error: float = fld(_ERROR, 0.0, "actual separation is b (1 + this)")
    rate_hz: float = fld(_POS, 50.0, "readings per sim second")
    # What the robot knows of its own calibration (1-sigma fractions); the world ignores them.
    radius_sigma: float = fld(_NONNEG, 0.0, "1-sigma of the radius errors, as the robot knows it")
    separation_sigma: float = fld(_NONNEG, 0.0, "1-sigma of the separation error")

    @property
    def rad_per_tick(self) -> float:
        return 2.0 * math.pi / self.ticks_per_rev

    @property
    def metres_per_tick(self) -> float:
        """Distance per tick at the nominal radius (what a robot's odometry uses)."""
        return self.rad_per_tick * self.wheel_radius_m


@dataclass(frozen=True)
class EncoderState:
    """Cumulative measured wheel angles (rad, with slip) and their tick counts."""

    left_rad: float = 0.0
    right_rad: float = 0.0
    left_ticks: int = 0
    right_ticks: int = 0


def body_twist(left_m_s: float, right_m_s: float, spec: EncoderSpec) -> tuple[float, float]:
    """True body ``(v, omega)`` for commanded rim speeds, with the actual radii and separation."""
    vl = left_m_s * (1.0 + spec.left_radius_error)
    vr = right_m_s * (1.0 + spec.right_radius_error)
    b = spec.wheel_separation_m * (1.0 + spec.separation_error)
    return 0.5 * (vl + vr), (vr - vl) / b


def wheel_rates(v_m_s: float, omega_rad_s: float, spec: EncoderSpec) -> tuple[float, float]:
    """Wheel turn rates (rad/s) that produce the true body twist ``(v, omega)`` (inverse of
    :func:`body_twist` followed by division by the nominal radius)."""
    b = spec.wheel_separation_m * (1.0 + spec.separation_error)
    vl = (v_m_s - 0.5 * b * omega_rad_s) / (1.0 + spec.left_radius_error)
    vr = (v_m_s + 0.5 * b * omega_rad_s) / (1.0 + spec.right_radius_error)
    return vl / spec.wheel_radius_m, vr / spec.wheel_radius_m


def step_encoders(state: EncoderState, d_left_rad: float, d_right_rad: float, spec: EncoderSpec,
                  rng: np.random.Generator) -> EncoderState:
    """Advance the encoders by the wheels' true turns ``d_left_rad``, ``d_right_rad`` since
    ``state``; slip noise is drawn from ``rng`` (two normals per call when enabled)."""
    dl, dr = float(d_left_rad), float(d_right_rad)
    if spec.slip_var_m2_per_m > 0:
        r = spec.wheel_radius_m
        sd = np.sqrt(spec.slip_var_m2_per_m * np.abs([dl * r, dr * r])) / r
        nl, nr = rng.normal(0.0, 1.0, 2) * sd
        dl, dr = dl + float(nl), dr + float(nr)
    left, right = state.left_rad + dl, state.right_rad + dr
    k = spec.ticks_per_rev / (2.0 * math.pi)
    return EncoderState(left, right, math.floor(left * k), math.floor(right * k))


def ticks_to_distances(d_left_ticks: int, d_right_ticks: int,
                       spec: EncoderSpec) -> tuple[float, float]:
    """Wheel distances (m) for tick increments, at the nominal radius (the odometry's view)."""
    m = spec.metres_per_tick
    return d_left_ticks * m, d_right_ticks * m
