"""Chi-square quantiles, in one place: the gates, the seeds' consistency test and the NEES bounds.

The constants are ``scipy.stats.chi2.ppf(p, dof)`` at the digits each has always been used with
(``tests/test_chi2.py`` holds them against scipy); :func:`chi2_quantile` serves any other (p, dof)
without scipy at run time.
"""
from __future__ import annotations

from statistics import NormalDist

import numpy as np

__all__ = ["CHI2_3_99", "CHI2_6_95", "CHI2_6_99", "CHI2_6_999", "chi2_quantile"]

#: χ²(3) 99 %: the landmark residual gate of the offset estimator (and ``refine.gate_chi2``'s
#: default): a landmark's 3-D residual r with r^T (Σy + R Σx R^T)^-1 r beyond it is an outlier.
CHI2_3_99 = 11.345
#: χ²(6) 95 %: an honest 6-dof motion covariance has 95 % of its NEES values below it (report.json's
#: ``gt.motion_nees_below_95_share``, synth's ``nees_frac_below_95``, the figures' bound).
CHI2_6_95 = 12.591587243743977
#: χ²(6) 99 %: the support test of EM-SE(3)'s motion prior (METHOD section 5).
CHI2_6_99 = 16.812
#: χ²(6) 99.9 %: how far the bundle adjustment may land from the HEIV refit it starts from.
CHI2_6_999 = 22.458


def chi2_quantile(p: float, dof: int) -> float:
    """χ² quantile by the Wilson-Hilferty cube-root normal approximation, no scipy at run time.

    Against the exact quantile at p in [0.9, 0.9999]: within 1 % for dof >= 12 (the seeds'
    consistency test has 3k - 6 = 12 dof), 2 % for dof >= 6, 3.5 % for dof >= 3; worst at the
    high p and few dof.
    """
    z = NormalDist().inv_cdf(p)
    h = 2.0 / (9.0 * dof)
    return float(dof * (1.0 - h + z * np.sqrt(h)) ** 3)
