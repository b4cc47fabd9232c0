"""malinv's own chi-square tail and t quantile against scipy's."""

from __future__ import annotations

import pytest
from scipy.special import gammaincc, gammainccinv, stdtrit

from malinv._special import chi2_sf, t_quantile


@pytest.mark.parametrize("k", [1, 2, 3, 10, 40, 400, 2400, 20000])
def test_chi2_tail(k):
    for q in (1e-12, 1e-6, 1e-3, 0.05, 0.5, 0.95, 0.999999):
        x = float(2 * gammainccinv(k / 2, q))
        assert chi2_sf(x, k) == pytest.approx(gammaincc(k / 2, x / 2), rel=1e-9, abs=1e-300)
    assert chi2_sf(0.0, k) == 1.0


@pytest.mark.parametrize("dof", [30, 33, 60, 100, 1000, 2397, 1e6])
def test_t_quantile(dof):
    for p in (0.95, 0.975, 0.995):
        assert t_quantile(dof, p) == pytest.approx(float(stdtrit(dof, p)), rel=2e-7)
