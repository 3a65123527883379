"""The interval estimates (bayesbrt_cli.stats) against closed forms and their invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bayesbrt_cli.stats import (
    bootstrap_means,
    format_interval,
    format_number,
    percentile_interval,
    wilson_interval,
)


def test_the_wilson_interval_matches_its_closed_form_at_the_ends() -> None:
    z = 1.959963984540054  # the standard normal's 97.5 % quantile
    for n in (1, 20, 50, 700):
        lo, hi = wilson_interval(0, n)
        assert lo == pytest.approx(0.0, abs=1e-15) and hi == pytest.approx(z * z / (n + z * z))
        lo, hi = wilson_interval(n, n)
        assert hi == pytest.approx(1.0) and lo == pytest.approx(n / (n + z * z))
    # 0 collisions of 50 still allow up to 7.1 % (the reason for 50 initial conditions)
    assert wilson_interval(0, 50)[1] == pytest.approx(0.0713, abs=1e-4)


def test_the_wilson_interval_contains_the_rate_is_monotone_and_mirror_symmetric() -> None:
    n = 37
    previous = (-1.0, -1.0)
    for k in range(n + 1):
        lo, hi = wilson_interval(k, n)
        assert 0.0 <= lo <= k / n <= hi <= 1.0
        assert lo >= previous[0] and hi >= previous[1]
        previous = (lo, hi)
        m_lo, m_hi = wilson_interval(n - k, n)
        assert m_lo == pytest.approx(1.0 - hi, abs=1e-12)
        assert m_hi == pytest.approx(1.0 - lo, abs=1e-12)
    # wider at a higher confidence, narrower with more data at the same rate
    assert wilson_interval(5, 50, 0.99)[0] < wilson_interval(5, 50, 0.95)[0]
    assert np.diff(wilson_interval(50, 500)) < np.diff(wilson_interval(5, 50))
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(ValueError):
        wilson_interval(6, 5)


def test_the_bootstrap_interval_of_a_mean_covers_at_its_nominal_rate() -> None:
    # normal samples of 50: the 95 % percentile interval covers the true mean about 95 %
    # of the time (a binomial 3-sigma band over 400 trials: 91.7 %-98.3 %)
    rng = np.random.default_rng(5)
    covered = 0
    for _ in range(400):
        x = rng.normal(2.0, 3.0, 50)
        lo, hi = percentile_interval(bootstrap_means(x, rng, 2000), 0.95)
        covered += lo <= 2.0 <= hi
    assert 0.917 <= covered / 400 <= 0.983


def test_every_table_writes_an_estimate_and_its_interval_one_way() -> None:
    assert format_interval(12.345, 1.25, 30.0) == "12.3 [1.2, 30.0]"  # round half to even
    assert format_interval(0.0, 0.0, 7.1, 0) == "0 [0, 7]"
    assert format_interval(-36.7412, -92.1, 4.99, 2) == "-36.74 [-92.10, 4.99]"
    for missing in (math.nan, None, math.inf):
        assert format_interval(missing, 1.0, 2.0) == "n/a"  # no estimate: nothing else
        assert format_number(missing) == "n/a"
    assert format_interval(3.0, math.nan, 4.0) == "3.0 [n/a, 4.0]"  # one bound missing
    assert format_number(np.float32(2.5), 2) == "2.50"
