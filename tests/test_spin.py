"""SpinMargin (hexa_offboard.spin): the fine wait's spin learnt from select()'s overshoot."""

import pytest

from hexa_offboard.spin import SpinMargin


def test_starts_at_the_fixed_margin_and_learns_the_ninetieth_percentile():
    m = SpinMargin(lo=10e-6, hi=80e-6, window=10)
    assert m.value == 80e-6
    for k in range(10):  # overshoots 1..10 us: the 90th percentile is 10 us, plus 5 us headroom
        m.observe((k + 1) * 1e-6)
    assert m.value == pytest.approx(15e-6)


def test_stays_within_its_bounds():
    m = SpinMargin(lo=10e-6, hi=80e-6, window=4)
    for _ in range(4):
        m.observe(-3e-6)  # woke early
    assert m.value == 10e-6
    for _ in range(4):
        m.observe(5e-3)  # a busy machine: never more than the fixed margin
    assert m.value == 80e-6
    with pytest.raises(ValueError):
        SpinMargin(lo=0.0)
