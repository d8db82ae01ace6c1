"""hexa_offboard.stats.Histogram: the percentiles of summary.json and the status line."""

import math

import numpy as np
import pytest

from hexa_offboard.stats import Histogram


@pytest.mark.parametrize("q", [1, 50, 90, 99, 100])
def test_percentiles_match_numpys_to_the_bin_width(q):
    rng = np.random.default_rng(17)
    xs = np.exp(rng.uniform(math.log(1e-6), math.log(0.05), 20000))  # lateness- and age-like, us to tens of ms
    h = Histogram()
    for x in xs:
        h.add(float(x))
    exact = float(np.percentile(xs, q, method="inverted_cdf"))
    assert h.percentile(q) == pytest.approx(exact, rel=0.021)  # bins are 2 % wide
    assert h.n == xs.size and h.max == xs.max() and h.mean() == pytest.approx(xs.mean(), rel=1e-12)


def test_nan_is_ignored_and_non_positive_values_fall_in_the_first_bin():
    h = Histogram()
    assert math.isnan(h.percentile(50)) and math.isnan(h.mean())
    h.add(math.nan)
    assert h.n == 0
    for x in (-1.0, 0.0, 0.0):
        h.add(x)
    assert h.n == 3 and h.percentile(50) == 0.0 and h.max == 0.0
    h.add(1e9)  # past the last bin: counted there, the max kept exact
    assert h.percentile(100) == pytest.approx(100.0, rel=0.03) and h.max == 1e9
