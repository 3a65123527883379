"""The report's summary table (``summary.parquet``, :mod:`bayesbrt_cli.stages.report`):
one row per scenario and monitor, percentages and areas with their bootstrap intervals,
stamped with the replay's config hash, the level and the bootstrap's settings."""

from __future__ import annotations

import pyarrow as pa

__all__ = ["SUMMARY_COLUMNS", "SUMMARY_SCHEMA"]

SUMMARY_COLUMNS = [
    "scenario",
    "monitor",
    "n_interactions",
    "n_interactions_violated",
    "violation_pct",
    "violation_pct_ci_lo",
    "violation_pct_ci_hi",
    "n_interactions_scored",
    "n_interactions_unscored",
    "mean_overconservatism_pct",
    "mean_overconservatism_pct_ci_lo",
    "mean_overconservatism_pct_ci_hi",
    "overconservatism_vs_full_pct",
    "overconservatism_vs_full_pct_ci_lo",
    "overconservatism_vs_full_pct_ci_hi",
    "violation_vs_full_pct",
    "violation_vs_full_pct_ci_lo",
    "violation_vs_full_pct_ci_hi",
    "paired_overconservatism_vs_full_pct",
    "paired_overconservatism_vs_full_pct_ci_lo",
    "paired_overconservatism_vs_full_pct_ci_hi",
    "n_steps_paired",
    "box_miss_pct",
    "box_miss_pct_ci_lo",
    "box_miss_pct_ci_hi",
    "n_steps_box_miss",
    "n_steps",
    "n_steps_scored",
    "n_steps_lc_zero",
    "mean_area_m2",
    "override_pct",
]


SUMMARY_SCHEMA = pa.schema(
    [
        pa.field(
            name,
            pa.string()
            if name in ("scenario", "monitor")
            else pa.int64()
            if name.startswith("n_")
            else pa.float64(),
            nullable=name not in ("scenario", "monitor") and not name.startswith("n_"),
        )
        for name in SUMMARY_COLUMNS
    ]
)
