"""Chi-square quantiles and NEES bands: the gates and consistency checks of every estimate.

A squared Mahalanobis distance ``e^T P^-1 e`` of a consistent ``dof``-dimensional Gaussian error is
chi-square(``dof``) distributed; the mean of ``n`` of them (the mean NEES) is chi-square(``n dof``)
over ``n``. Exact quantiles come from ``scipy.stats.chi2`` (imported on first use: the constants
below are written out so that importing this module costs nothing); ``quantile_999_fast`` is a
closed form for a hot loop.
"""

from __future__ import annotations

import math

# Association gates over (x, y, theta), as rounded from quantile(p, 3) (tests/protocol/test_stats.py).
CHI2_3_999 = 16.266  # chi-square(3) 99.9 % quantile
CHI2_3_9999 = 21.11  # chi-square(3) 99.99 % quantile


def quantile(p: float, dof: int) -> float:
    """The chi-square(``dof``) ``p`` quantile."""
    from scipy.stats import chi2

    return float(chi2.ppf(p, dof))


def nees_band(n: int, dof: int = 3, p: float = 0.95) -> tuple[float, float]:
    """The two-sided ``p`` band of the mean NEES of ``n`` consistent ``dof``-dim estimates."""
    from scipy.stats import chi2

    a = (1.0 - p) / 2.0
    return (chi2.ppf(a, n * dof) / n, chi2.ppf(1.0 - a, n * dof) / n)


def quantile_999_fast(dof: int) -> float:
    """The chi-square(``dof``) 99.9 % quantile by the Wilson-Hilferty approximation (within 1.2 %
    for dof >= 5), for a loop that cannot afford scipy's exact one."""
    a = 2.0 / (9.0 * dof)
    return dof * (1.0 - a + 3.0902 * math.sqrt(a)) ** 3
