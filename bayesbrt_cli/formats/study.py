"""The simulated study's files (``bayesbrt simulate``, :mod:`bayesbrt_cli.stages.simulate`):
one results table per row (an interaction each) and its per-step table, both stamped with
the config hash, the bank and the run key; Tables I-III are written beside them."""

from __future__ import annotations

import pyarrow as pa

__all__ = ["RESULTS_SCHEMA", "STATE_COLUMNS", "STEPS_SCHEMA"]

STATE_COLUMNS = ["x_m", "y_m", "psi_rad", "v_mps"]  # each car's state in the step table


RESULTS_SCHEMA = pa.schema(
    [
        ("scene", pa.string()),
        ("human", pa.string()),
        ("monitor", pa.string()),
        ("interaction", pa.int64()),
        ("collided", pa.bool_()),
        ("collision_step", pa.int64()),
        ("override_rate", pa.float64()),  # share of steps, 0..1
        ("reward", pa.float64()),  # R_R of the executed trajectory (dimensionless)
        ("n_steps", pa.int64()),
        ("min_value_m", pa.float64()),
        ("level_m", pa.float64()),  # the level (a level field's maximum)
        ("seconds", pa.float64()),
    ]
)


STEPS_SCHEMA = pa.schema(
    [
        ("scene", pa.string()),
        ("human", pa.string()),
        ("monitor", pa.string()),
        ("interaction", pa.int64()),
        ("step", pa.int64()),
        ("time_s", pa.float64()),
        *[(f"robot_{c}", pa.float64()) for c in STATE_COLUMNS],
        *[(f"human_{c}", pa.float64()) for c in STATE_COLUMNS],
        ("robot_accel_mps2", pa.float64()),
        ("robot_steer_rad", pa.float64()),
        ("human_accel_mps2", pa.float64()),
        ("human_yaw_rate_radps", pa.float64()),
        ("px_m", pa.float64()),
        ("py_m", pa.float64()),
        ("psi_rel_rad", pa.float64()),
        ("v_r_mps", pa.float64()),
        ("v_h_mps", pa.float64()),
        ("value_m", pa.float64()),
        ("override", pa.bool_()),
        ("a_lo_mps2", pa.float64()),
        ("a_hi_mps2", pa.float64()),
        ("w_lo_radps", pa.float64()),
        ("w_hi_radps", pa.float64()),
        ("entry", pa.int64()),
        ("n_kept", pa.int64()),
        ("belief", pa.list_(pa.float64())),
    ]
)
