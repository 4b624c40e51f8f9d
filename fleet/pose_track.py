"""One robot's published poses against the truth, kept as arrays, and the figures of how well it
knew where it was. Evaluation only; pure numpy.

A :class:`PoseTrack` holds, per published ``RobotPose`` scored by fleet/pose_accuracy.py: its
stamp ``t`` (sim s), the estimate and the true pose at that stamp (``[x, y, theta]``, map frame,
m and rad) and the pose NEES ``e^T P^-1 e`` of ``e = estimate - truth`` (heading wrapped)
against the pose's own covariance. :func:`figures` turns a track into:

* ``pose_rmse_m``, ``pose_max_m``: the position error ``|(x, y) - truth|``; ``heading_rmse_deg``;
* the mean pose NEES and its chi-square(3) two-sided 95 % bands: per sample ``[0.216, 9.35]``
  (with the share of samples inside it), for the mean of ``n`` independent samples
  (``nees_band_n``), and for the mean of ``n_eff`` samples (``nees_band_eff``), ``n_eff`` being
  ``n`` over the integrated autocorrelation time of the NEES series (:func:`effective_samples`):
  consecutive poses of one robot are far from independent, so the ``n`` band is much too narrow.
  ``nees_in_band`` uses the ``n_eff`` band;
* ``max_jump_m``: the largest distance between consecutive published positions, leaving out the
  poses from each kidnap instant to its recovery (the jump back to the truth is the recovery);
* per kidnap at ``at_s``, ``recovery_s``: sim time from it until the published position is within
  ``within_m`` of the truth and stays there to the end of the track (None if it never is).
"""

from __future__ import annotations

import math
from array import array

import numpy as np

NEES_BAND_1 = (0.2158, 9.3484)  # chi-square(3) 2.5 % and 97.5 % quantiles: one sample's band
RECOVERED_M = 0.05
_WIDTH = 8  # t, estimate (3), truth (3), nees


class PoseTrack:
    """Scored poses of one robot in arrival order (8 doubles each)."""

    def __init__(self) -> None:
        self._a = array("d")

    def __len__(self) -> int:
        return len(self._a) // _WIDTH

    def add(self, stamp: float, estimate, truth, nees: float) -> None:
        self._a.extend((float(stamp), *map(float, estimate), *map(float, truth), float(nees)))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``t`` (N,), ``estimate`` (N, 3), ``truth`` (N, 3), ``nees`` (N,)."""
        a = np.array(self._a, dtype=float).reshape(-1, _WIDTH)
        return a[:, 0], a[:, 1:4], a[:, 4:7], a[:, 7]

    def errors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``t`` (N,), the position error (N,) m and the heading error (N,) rad, wrapped."""
        t, est, true, _ = self.arrays()
        e = est - true
        return t, np.hypot(e[:, 0], e[:, 1]), np.remainder(e[:, 2] + math.pi, 2 * math.pi) - math.pi


def effective_samples(x) -> float:
    """``n / tau`` for the series ``x``, ``tau = 1 + 2 sum_k rho_k`` its integrated
    autocorrelation time, summed over the lags before the first non-positive autocorrelation;
    within ``[1, n]``."""
    x = np.asarray(x, float)
    n = len(x)
    if n < 3:
        return float(n)
    y = x - x.mean()
    var = float(y @ y) / n
    if not var > 0:
        return float(n)
    f = np.fft.rfft(y, 2 * n)
    rho = np.fft.irfft(f * np.conj(f))[:n] / (n * var)
    stop = np.nonzero(rho[1:] <= 0)[0]
    k = int(stop[0]) + 1 if len(stop) else n
    tau = 1.0 + 2.0 * float(rho[1:k].sum())
    return float(min(max(n / tau, 1.0), n))


def recovery_s(t, err_m, at_s: float, within_m: float = RECOVERED_M) -> float | None:
    """Sim time from ``at_s`` until ``err_m`` is within ``within_m`` and stays so to the end of
    the track (0 if it never left); None if it is not within at the end or nothing follows."""
    t, err_m = np.asarray(t, float), np.asarray(err_m, float)
    after = np.nonzero(t >= at_s - 1e-9)[0]
    if not len(after):
        return None
    bad = after[err_m[after] > within_m]
    if not len(bad):
        return float(t[after[0]] - at_s)
    last = int(bad[-1])
    return None if last == len(t) - 1 else float(t[last + 1] - at_s)


def max_jump(t, estimate, exclude=()) -> tuple[float | None, float | None]:
    """The largest distance (m) between consecutive positions of ``estimate`` (N, 3) and the
    stamp of the second of them, leaving out the steps that end within any ``(from_s, to_s)``
    of ``exclude`` (``to_s`` may be inf); ``(None, None)`` if no step is left."""
    t, est = np.asarray(t, float), np.asarray(estimate, float)
    if len(t) < 2:
        return None, None
    step = np.hypot(np.diff(est[:, 0]), np.diff(est[:, 1]))
    keep = np.ones(len(step), bool)
    for a, b in exclude:
        keep &= ~((t[1:] >= a - 1e-9) & (t[1:] <= b + 1e-9))
    if not keep.any():
        return None, None
    k = int(np.argmax(np.where(keep, step, -1.0)))
    return float(step[k]), float(t[k + 1])


def nees_figures(nees) -> dict:
    """The mean NEES of a series and its 95 % bands (per sample, ``n``, ``n_eff``)."""
    from protocol.stats import nees_band

    nees = np.asarray(nees, float)
    n = len(nees)
    if not n:
        return {"mean": None, "n": 0, "n_eff": None, "band_1": list(NEES_BAND_1),
                "inside_band_1": None, "band_n": None, "band_eff": None, "in_band": None}
    mean = float(nees.mean())
    n_eff = effective_samples(nees)
    lo, hi = nees_band(max(1, round(n_eff)))
    return {"mean": mean, "n": n, "n_eff": n_eff, "band_1": list(NEES_BAND_1),
            "inside_band_1": float(np.mean((nees >= NEES_BAND_1[0]) & (nees <= NEES_BAND_1[1]))),
            "band_n": list(nees_band(n)), "band_eff": [lo, hi], "in_band": bool(lo <= mean <= hi)}


def figures(track: PoseTrack, kidnaps_s=(), within_m: float = RECOVERED_M) -> dict:
    """Every figure of the module docstring for one robot; ``kidnaps_s``: the sim times it was
    teleported at."""
    t, err, head = track.errors()
    _, est, _, nees = track.arrays()
    n = len(t)
    out: dict = {"pose_samples": n}
    if not n:
        out.update({"pose_rmse_m": None, "pose_max_m": None, "heading_rmse_deg": None,
                    "nees": nees_figures(nees), "max_jump_m": None, "max_jump_at_s": None,
                    "kidnaps": [{"at_s": float(a), "recovery_s": None} for a in kidnaps_s]})
        return out
    kidnaps = [{"at_s": float(a), "recovery_s": recovery_s(t, err, a, within_m)}
               for a in kidnaps_s]
    exclude = [(k["at_s"], math.inf if k["recovery_s"] is None else k["at_s"] + k["recovery_s"])
               for k in kidnaps]
    jump, jump_at = max_jump(t, est, exclude)
    out.update({
        "pose_rmse_m": float(np.sqrt(np.mean(err ** 2))), "pose_max_m": float(err.max()),
        "heading_rmse_deg": math.degrees(float(np.sqrt(np.mean(head ** 2)))),
        "nees": nees_figures(nees), "max_jump_m": jump, "max_jump_at_s": jump_at,
        "kidnaps": kidnaps,
    })
    return out
