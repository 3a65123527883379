"""The ingest stage's output formats, shared by ``ingest`` (writer) and the stages that read
it (``replay``, ``fit-reward``, ``run``).

An ingest folder holds (see docs/ingest.md, "Outputs")::

    interactions.parquet     one row per ordered (robot, human) interaction: INTERACTIONS_SCHEMA
    frames.parquet/          one row per interaction and frame, both cars: FRAMES_SCHEMA
    reference_paths.parquet  one row per paired track, its reference path: PATHS_SCHEMA
    route_hypotheses.parquet the map's successor chains from every lanelet a human is
                             matched to: ROUTES_SCHEMA (empty without maps)

Every table carries ``schema_version``, the config hash and the config in its metadata.
"""

from __future__ import annotations

import pyarrow as pa

__all__ = [
    "CAR_COLUMNS",
    "FRAMES_SCHEMA",
    "INTERACTIONS_SCHEMA",
    "PATHS_SCHEMA",
    "ROUTES_SCHEMA",
    "SCHEMA_VERSION",
    "UNITS",
]

# 2: causal (one-sided) estimates of acceleration and yaw rate beside the centred ones;
# 3: the human's lanelet per frame and the map's route hypotheses from each lanelet
SCHEMA_VERSION = "3"

INTERACTIONS_SCHEMA = pa.schema(
    [
        ("interaction_id", pa.string()),
        ("scenario", pa.string()),
        ("source_file", pa.string()),
        ("case_id", pa.int64()),
        ("robot_track_id", pa.int64()),
        ("human_track_id", pa.int64()),
        ("start_time_s", pa.float64()),
        ("end_time_s", pa.float64()),
        ("duration_s", pa.float64()),
        ("overlap_start_time_s", pa.float64()),
        ("overlap_end_time_s", pa.float64()),
        ("min_distance_m", pa.float64()),
        ("min_distance_time_s", pa.float64()),
        ("path_class", pa.string()),
        ("pet_s", pa.float64()),
        ("robot_length_m", pa.float64()),
        ("robot_width_m", pa.float64()),
        ("human_length_m", pa.float64()),
        ("human_width_m", pa.float64()),
        ("robot_path_source", pa.string()),
        ("human_path_source", pa.string()),
        ("n_frames", pa.int64()),
    ]
)

CAR_COLUMNS = (
    ("x_m", pa.float64()),
    ("y_m", pa.float64()),
    ("psi_rad", pa.float64()),
    ("speed_mps", pa.float64()),
    ("accel_mps2", pa.float64()),
    ("yaw_rate_radps", pa.float64()),
    ("accel_causal_mps2", pa.float64()),
    ("yaw_rate_causal_radps", pa.float64()),
    ("steer_rad", pa.float64()),
    ("arc_length_m", pa.float64()),
    ("lateral_offset_m", pa.float64()),
)

FRAMES_SCHEMA = pa.schema(
    [
        ("interaction_id", pa.string()),
        ("frame_id", pa.int64()),
        ("time_s", pa.float64()),
        ("in_window", pa.bool_()),
        *[(f"robot_{n}", t) for n, t in CAR_COLUMNS],
        *[(f"human_{n}", t) for n, t in CAR_COLUMNS],
        # the lanelet the human is in at this frame, matched from this frame's position and
        # heading alone (-1: none, or no map); its route hypotheses: ROUTES_SCHEMA
        ("human_lanelet_id", pa.int64()),
        ("px_m", pa.float64()),
        ("py_m", pa.float64()),
        ("psi_rel_rad", pa.float64()),
        ("v_r_mps", pa.float64()),
        ("v_h_mps", pa.float64()),
        ("distance_m", pa.float64()),
    ]
)

PATHS_SCHEMA = pa.schema(
    [
        ("scenario", pa.string()),
        ("source_file", pa.string()),
        ("case_id", pa.int64()),
        ("track_id", pa.int64()),
        ("path_source", pa.string()),
        ("route_lanelet_ids", pa.list_(pa.int64())),
        ("x_m", pa.list_(pa.float64())),
        ("y_m", pa.list_(pa.float64())),
    ]
)

ROUTES_SCHEMA = pa.schema(
    [
        ("scenario", pa.string()),
        ("source_file", pa.string()),
        ("lanelet_id", pa.int64()),  # the lanelet a hypothesis starts from
        ("hypothesis", pa.int32()),  # 0, 1, ...: the successor chains in map order
        ("lanelet_ids", pa.list_(pa.int64())),  # the chain, starting with lanelet_id
        ("x_m", pa.list_(pa.float64())),  # its centreline, m
        ("y_m", pa.list_(pa.float64())),
    ]
)

UNITS = {
    "time_s": "s",
    "x_m": "m (dataset's local frame)",
    "psi_rad": "rad, unwrapped per track",
    "speed_mps": "m/s",
    "accel_mps2": "m/s^2 (Savitzky-Golay derivative of speed)",
    "yaw_rate_radps": "rad/s (Savitzky-Golay derivative of unwrapped psi)",
    "accel_causal_mps2, yaw_rate_causal_radps": (
        "the same from the frame and the window before it only (one-sided: what a monitor "
        "running online can know); the centred columns also use the next half window"
    ),
    "steer_rad": "rad, kinematic-bicycle front steering angle",
    "px_m, py_m": "m, human centre in the robot's frame (x along robot heading)",
    "psi_rel_rad": "rad in [-pi, pi), human heading minus robot heading",
    "arc_length_m, lateral_offset_m": "m along / left of the car's reference path",
}
