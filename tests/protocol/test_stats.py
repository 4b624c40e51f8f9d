"""Chi-square quantiles and NEES bands against scipy."""

from __future__ import annotations

import pytest
from scipy.stats import chi2

from protocol import stats


def test_the_written_out_gates_are_the_rounded_quantiles():
    assert stats.CHI2_3_999 == round(chi2.ppf(0.999, 3), 3)
    assert stats.CHI2_3_9999 == round(chi2.ppf(0.9999, 3), 2)
    assert stats.quantile(0.999, 3) == chi2.ppf(0.999, 3)


def test_nees_band_is_the_chi_square_band_of_the_mean():
    lo, hi = stats.nees_band(100)
    assert lo == pytest.approx(chi2.ppf(0.025, 300) / 100)
    assert hi == pytest.approx(chi2.ppf(0.975, 300) / 100)
    assert lo < 3.0 < hi


@pytest.mark.parametrize("dof", [5, 10, 50, 300])
def test_the_fast_quantile_is_close_from_five_dof(dof):
    assert stats.quantile_999_fast(dof) == pytest.approx(chi2.ppf(0.999, dof), rel=0.012)
