"""The report's summary table (``summary.parquet``, :mod:`bayesbrt_cli.stages.report`):
one row per scenario and monitor, percentages and areas with their bootstrap intervals,
stamped with the replay's config hash, the level and the bootstrap's settings."""

from __future__ import annotations

import pyarrow as pa

__all__ = ["LIST_COLUMNS", "SUMMARY_COLUMNS", "SUMMARY_SCHEMA"]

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
    # the box asked for, before rounding out to the bank's lattice
    "box_miss_requested_pct",
    "box_miss_requested_pct_ci_lo",
    "box_miss_requested_pct_ci_hi",
    "n_steps_box_miss_requested",
    # per sub-horizon, nearest first (lists; one element with one sub-horizon)
    "box_miss_by_sub_horizon_pct",
    "box_miss_requested_by_sub_horizon_pct",
    # -(paired vs full) / (full - oracle) x 100
    "headroom_recovered_pct",
    "headroom_recovered_pct_ci_lo",
    "headroom_recovered_pct_ci_hi",
    # the time-varying oracle against the paper's oracle
    "tv_oracle_overconservatism_pct",
    "tv_oracle_overconservatism_pct_ci_lo",
    "tv_oracle_overconservatism_pct_ci_hi",
    "n_steps",
    "n_steps_scored",
    "n_steps_lc_zero",
    "mean_area_m2",
    "override_pct",
]


# percent per sub-horizon: list<float64> columns
LIST_COLUMNS = ("box_miss_by_sub_horizon_pct", "box_miss_requested_by_sub_horizon_pct")

SUMMARY_SCHEMA = pa.schema(
    [
        pa.field(
            name,
            pa.list_(pa.float64())
            if name in LIST_COLUMNS
            else pa.string()
            if name in ("scenario", "monitor")
            else pa.int64()
            if name.startswith("n_")
            else pa.float64(),
            nullable=name not in ("scenario", "monitor") and not name.startswith("n_"),
        )
        for name in SUMMARY_COLUMNS
    ]
)
