"""The report's words: what a newcomer reads in summary.md is true of the data it ran on."""

from __future__ import annotations

import math

import pandas as pd

from bayesbrt_cli.report.aggregate import ALL_SCENARIOS
from bayesbrt_cli.report.markdown import is_synthetic_sample
from bayesbrt_cli.stats import format_interval, format_number


def test_a_value_that_rounds_to_zero_prints_without_a_minus_sign() -> None:
    assert format_number(-0.04) == "0.0"
    assert format_number(-0.0) == "0.0"
    assert format_number(-0.05, 2) == "-0.05"
    assert format_number(-0.06) == "-0.1"
    assert format_interval(-0.01, -5.4, -0.02) == "0.0 [-5.4, 0.0]"
    assert format_number(math.nan) == "n/a"


def test_only_the_embedded_samples_scenarios_count_as_synthetic() -> None:
    sample = pd.Series(["SAMPLE_Merge", "SAMPLE_RoundaboutEntry", ALL_SCENARIOS])
    assert is_synthetic_sample(sample)
    assert not is_synthetic_sample(pd.Series(["SAMPLE_Merge", "DR_USA_Roundabout_FT"]))
    assert not is_synthetic_sample(pd.Series([ALL_SCENARIOS]))
