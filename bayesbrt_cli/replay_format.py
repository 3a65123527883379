"""The replay stage's output formats, shared by ``replay`` (writer) and ``report`` (reader).

A replay folder holds::

    manifest.json       config hash, bank folder and its hash, level (the constant, or the
                        calibrated field's maximum with level_kind "field"), monitors, counts
    steps/NNNNN.parquet one shard per chunk of interactions: STEPS_SCHEMA
    results.parquet     one row per interaction and monitor: RESULTS_SCHEMA
    skipped.parquet     interactions not replayed and why: SKIPPED_SCHEMA

Step rows are long: one row per (interaction, step, monitor). A monitor's rows stop at
its first breach (that step included); the others go on. ``belief`` holds the monitor's
posterior after the step's update, flattened role-major over ``roles x betas`` (labels in
the schema metadata, ``belief_labels``); monitors without a belief store null.
"""

from __future__ import annotations

import pyarrow as pa

MONITORS = ("full", "bayes", "lambda_only", "beta_no_game", "least_conservative")
ORACLE_MONITOR = "least_conservative"  # uses the human's true future: an oracle, not a monitor
REFERENCE_MONITOR = "full"

STEPS_SCHEMA = pa.schema(
    [
        pa.field("interaction_id", pa.string(), nullable=False),
        pa.field("scenario", pa.string(), nullable=False),
        pa.field("step", pa.int32(), nullable=False),  # 0 = first step with T of history
        pa.field("frame_id", pa.int64(), nullable=False),
        pa.field("time_s", pa.float64(), nullable=False),
        pa.field("monitor", pa.string(), nullable=False),
        # the recorded relative state at the step
        pa.field("px_m", pa.float64(), nullable=False),
        pa.field("py_m", pa.float64(), nullable=False),
        pa.field("psi_rel_rad", pa.float64(), nullable=False),
        pa.field("v_r_mps", pa.float64(), nullable=False),
        pa.field("v_h_mps", pa.float64(), nullable=False),
        # the human box the monitor asked for, and the bank entry it got (outward)
        pa.field("a_lo_mps2", pa.float64(), nullable=False),
        pa.field("a_hi_mps2", pa.float64(), nullable=False),
        pa.field("w_lo_radps", pa.float64(), nullable=False),
        pa.field("w_hi_radps", pa.float64(), nullable=False),
        pa.field("entry", pa.int32(), nullable=False),
        pa.field("entry_a_lo_mps2", pa.float64(), nullable=False),
        pa.field("entry_a_hi_mps2", pa.float64(), nullable=False),
        pa.field("entry_w_lo_radps", pa.float64(), nullable=False),
        pa.field("entry_w_hi_radps", pa.float64(), nullable=False),
        # V at the state (inf outside the grid's px/py extent), the level there (the
        # calibrated field's or the constant) and the (px, py) slice area of {V <= level}
        pa.field("value", pa.float64(), nullable=False),
        pa.field("level_m", pa.float64(), nullable=False),
        pa.field("area_m2", pa.float64(), nullable=False),
        pa.field("inside", pa.bool_(), nullable=False),  # value <= level_m: a breach
        # the bank entry's box does not contain the box of the controls the human applied
        # over the next T (the oracle's box): the BRT did not cover what the human did
        pa.field("box_miss", pa.bool_(), nullable=False),
        pa.field("belief", pa.list_(pa.float64()), nullable=True),
        pa.field("n_candidates_kept", pa.int32(), nullable=True),
    ]
)

RESULTS_SCHEMA = pa.schema(
    [
        pa.field("interaction_id", pa.string(), nullable=False),
        pa.field("scenario", pa.string(), nullable=False),
        pa.field("monitor", pa.string(), nullable=False),
        pa.field("n_steps_available", pa.int32(), nullable=False),  # steps the interaction has
        pa.field("n_steps", pa.int32(), nullable=False),  # replayed, up to and incl. the breach
        pa.field("violated", pa.bool_(), nullable=False),
        pa.field("breach_step", pa.int32(), nullable=True),
        pa.field("breach_time_s", pa.float64(), nullable=True),
        # over-conservatism against least_conservative, mean over the steps before the
        # breach whose least-conservative area is > 0; null when there is no such step
        pa.field("mean_overconservatism_pct", pa.float64(), nullable=True),
        pa.field("n_steps_scored", pa.int32(), nullable=False),
        pa.field("n_steps_lc_zero", pa.int32(), nullable=False),  # excluded, not divided by
        pa.field("mean_area_m2", pa.float64(), nullable=False),
        pa.field("n_steps_box_miss", pa.int32(), nullable=False),  # of the n_steps replayed
        # paired against full: mean over the steps before either one's breach (A_lc > 0) of
        # the monitor's over-conservatism minus full's, percentage points; null if none
        pa.field("paired_overconservatism_vs_full_pct", pa.float64(), nullable=True),
        pa.field("n_steps_paired", pa.int32(), nullable=False),
    ]
)

SKIPPED_SCHEMA = pa.schema(
    [
        pa.field("interaction_id", pa.string(), nullable=False),
        pa.field("scenario", pa.string(), nullable=False),
        pa.field("reason", pa.string(), nullable=False),
    ]
)
