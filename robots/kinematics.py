"""Differential-drive kinematics, the inverse of odometry's: wheel speeds for a body twist.

``v_m_s`` forward speed, ``omega_rad_s`` turn rate (counter-clockwise positive, REP-103), wheel
separation ``d``: ``left = v - omega d / 2``, ``right = v + omega d / 2``; when either wheel would
exceed the speed limit both are scaled down together, so the path's curvature is kept.
"""

from __future__ import annotations


def wheel_speeds(v_m_s: float, omega_rad_s: float, separation_m: float,
                 max_wheel_speed_m_s: float) -> tuple[float, float]:
    half = 0.5 * separation_m
    left = v_m_s - omega_rad_s * half
    right = v_m_s + omega_rad_s * half
    scale = max(1.0, abs(left) / max_wheel_speed_m_s, abs(right) / max_wheel_speed_m_s)
    return left / scale, right / scale
