"""The two distribution functions a fit needs, without importing scipy.

``malinv fit`` answers from the command line in well under a second; importing
``scipy.special`` alone costs about a tenth of that. Both functions are checked
against scipy in the tests (``tests/test_special.py``).
"""

from __future__ import annotations

import math
from statistics import NormalDist

_EPS = 1e-15


def chi2_sf(x: float, k: float) -> float:
    """P(chi-square with ``k`` degrees of freedom > ``x``): the regularised upper
    incomplete gamma function Q(k/2, x/2), by its series below ``a + 1`` and its
    continued fraction (modified Lentz) above."""
    a, z = 0.5 * k, 0.5 * x
    if z <= 0:
        return 1.0
    log_front = a * math.log(z) - z - math.lgamma(a)
    if z < a + 1.0:
        term = total = 1.0 / a
        n = a
        while abs(term) > abs(total) * _EPS:
            n += 1.0
            term *= z / n
            total += term
        return max(0.0, 1.0 - total * math.exp(log_front))
    b = z + 1.0 - a
    c = 1.0 / 1e-300
    d = 1.0 / b
    h = d
    for i in range(1, 10_000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = 1e-300 if abs(d) < 1e-300 else d
        c = b + an / c
        c = 1e-300 if abs(c) < 1e-300 else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < _EPS:
            break
    return min(1.0, h * math.exp(log_front))


def t_quantile(dof: float, p: float = 0.975) -> float:
    """Student-t quantile by the Cornish-Fisher expansion in 1/dof to fourth order.

    Relative error below 2e-8 at the 97.5% point, and 2e-7 at 99.5%, for
    ``dof >= 30`` (a fit has at least 33: twenty samples, two coordinates, seven
    parameters at most).
    """
    z = NormalDist().inv_cdf(p)
    z2 = z * z
    g1 = (z2 + 1.0) * z / 4.0
    g2 = ((5.0 * z2 + 16.0) * z2 + 3.0) * z / 96.0
    g3 = (((3.0 * z2 + 19.0) * z2 + 17.0) * z2 - 15.0) * z / 384.0
    g4 = ((((79.0 * z2 + 776.0) * z2 + 1482.0) * z2 - 1920.0) * z2 - 945.0) * z / 92160.0
    v = float(dof)
    return z + g1 / v + g2 / v**2 + g3 / v**3 + g4 / v**4
