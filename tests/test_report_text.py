"""The report's words: what a newcomer reads in summary.md is true of the data it ran on."""

from __future__ import annotations

import math

import pandas as pd

from bayesbrt_cli.report.aggregate import ALL_SCENARIOS
from bayesbrt_cli.report.markdown import is_synthetic_sample
from bayesbrt_cli.stats import format_interval, format_number


def test_zero_prints_without_a_minus_sign_and_a_small_value_keeps_its_sign() -> None:
    assert format_number(-0.0) == "0.0"
    assert format_number(-1e-15) == "0.0"  # float noise about zero
    assert format_number(-0.04) == "-0.04"
    assert format_number(0.003) == "0.003"
    assert format_number(-0.05, 2) == "-0.05"
    assert format_number(-0.06) == "-0.1"
    assert format_number(-2e-6) == "-2.0e-06"
    # an interval that excludes 0 never reads as if it touched it
    assert format_interval(-2.3, -5.4, -0.02) == "-2.3 [-5.4, -0.02]"
    assert format_number(math.nan) == "n/a"


def test_only_the_embedded_samples_scenarios_count_as_synthetic() -> None:
    sample = pd.Series(["SAMPLE_Merge", "SAMPLE_RoundaboutEntry", ALL_SCENARIOS])
    assert is_synthetic_sample(sample)
    assert not is_synthetic_sample(pd.Series(["SAMPLE_Merge", "DR_USA_Roundabout_FT"]))
    assert not is_synthetic_sample(pd.Series([ALL_SCENARIOS]))
