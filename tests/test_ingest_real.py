"""Ingest of the real recordings in ../shared/data/interaction (skipped where absent)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from bayesbrt_cli.config import Config
from bayesbrt_cli.formats.ingest import FRAMES_SCHEMA, INTERACTIONS_SCHEMA, PATHS_SCHEMA
from bayesbrt_cli.stages.ingest import ingest

from .conftest import real_data_path

pytestmark = pytest.mark.real_data

FT = ("recorded_trackfiles", "DR_USA_Roundabout_FT", "vehicle_tracks_000.csv")
EP0 = ("recorded_trackfiles", "DR_USA_Intersection_EP0", "vehicle_tracks_001.csv")
CASES = ("DR_USA_Roundabout_FT_val_sample.csv",)


@pytest.fixture(scope="module")
def ingested(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    root = real_data_path()
    out = tmp_path_factory.mktemp("real_ingest")
    summary = ingest([root], out, Config(), maps_dir=root / "maps", progress=False)
    return out, summary.report


def _file(report: dict, parts: tuple[str, ...]) -> dict:
    return next(f for f in report["files"] if f["path"].endswith("/".join(parts)))


@pytest.mark.parametrize("parts", [FT, EP0, CASES])
def test_every_row_of_every_real_file_is_accounted_for(ingested, parts) -> None:
    _, report = ingested
    rep = _file(report, parts)
    n_lines = sum(1 for _ in real_data_path(*parts).open()) - 1
    assert rep["rows_read"] == n_lines
    assert rep["rows_kept"] + sum(rep["rows_rejected"].values()) == n_lines
    assert rep["rows_kept"] >= 0.99 * n_lines


def test_real_pairs_have_plausible_counts_ranges_and_classes(ingested) -> None:
    out, report = ingested
    table = pd.read_parquet(out / "interactions.parquet")
    per_file = table.groupby("source_file").size()
    ft = per_file[[p for p in per_file.index if p.endswith("vehicle_tracks_000.csv")][0]]
    ep0 = per_file[[p for p in per_file.index if p.endswith("vehicle_tracks_001.csv")][0]]
    # FACTS.md: about 2,000 unordered pairs per recorded hour; FT_000 and EP0_001 are ~5 min
    assert 60 <= ft <= 600 and 60 <= ep0 <= 800, (ft, ep0)
    assert table["duration_s"].min() >= 4.0 - 1e-9
    assert table["min_distance_m"].between(2.0, 10.0).all()
    assert set(table["path_class"]) == {"following", "crossing", "merging", "none"}
    assert table.loc[table["path_class"] == "none", "pet_s"].isna().all()
    met = table[table["path_class"] != "none"]
    assert met["pet_s"].notna().mean() > 0.9
    # both role assignments of every pair are kept by default
    keys = set(
        zip(
            table["source_file"],
            table["case_id"],
            table["robot_track_id"],
            table["human_track_id"],
            strict=False,
        )
    )
    swapped = {(f, c, h, r) for f, c, r, h in keys}
    assert len(keys & swapped) >= 0.8 * len(keys)
    # the case split yields 4 s interactions (40 frames) inside single cases
    cases = table[table["case_id"] >= 0]
    assert len(cases) > 0 and (cases["duration_s"] <= 4.0 + 1e-9).all()


def test_real_relative_states_stay_in_the_domain_inside_the_window(ingested) -> None:
    out, _ = ingested
    frames = pd.read_parquet(out / "frames.parquet")
    w = frames[frames["in_window"]]
    assert (w["px_m"].abs() <= 20).all() and (w["py_m"].abs() <= 20).all()
    assert w["v_r_mps"].between(0, 20).all()
    assert w["psi_rel_rad"].between(-np.pi, np.pi).all()
    # relative state recomputed independently from the two cars' poses
    dx, dy = w["human_x_m"] - w["robot_x_m"], w["human_y_m"] - w["robot_y_m"]
    c, s = np.cos(w["robot_psi_rad"]), np.sin(w["robot_psi_rad"])
    np.testing.assert_allclose(w["px_m"], c * dx + s * dy, atol=1e-9)
    np.testing.assert_allclose(np.hypot(w["px_m"], w["py_m"]), w["distance_m"], atol=1e-9)


@pytest.mark.parametrize("parts", [FT, EP0])
def test_estimated_controls_agree_with_differences_of_the_recorded_velocities(
    ingested, parts
) -> None:
    out, _ = ingested
    raw = pd.read_csv(real_data_path(*parts))
    frames = pd.read_parquet(out / "frames.parquet")
    frames = frames[frames["interaction_id"].str.contains(parts[1])]
    car = frames[["robot_x_m", "robot_y_m", "robot_accel_mps2", "robot_yaw_rate_radps"]].copy()
    car["frame_id"] = frames["frame_id"]
    raw["speed"] = np.hypot(raw["vx"], raw["vy"])
    raw["accel_fd"] = raw.groupby("track_id")["speed"].transform(
        lambda v: (v.shift(-1) - v.shift(1)) / 0.2
    )
    raw["psi_u"] = raw.groupby("track_id")["psi_rad"].transform(lambda v: np.unwrap(v.to_numpy()))
    raw["yaw_fd"] = raw.groupby("track_id")["psi_u"].transform(
        lambda v: (v.shift(-1) - v.shift(1)) / 0.2
    )
    merged = car.merge(
        raw, left_on=["frame_id", "robot_x_m", "robot_y_m"], right_on=["frame_id", "x", "y"]
    ).dropna()
    assert len(merged) > 1000
    accel_err = (merged["robot_accel_mps2"] - merged["accel_fd"]).abs()
    yaw_err = (merged["robot_yaw_rate_radps"] - merged["yaw_fd"]).abs()
    assert accel_err.median() < 0.1 and yaw_err.median() < 0.02, (
        accel_err.median(),
        yaw_err.median(),
    )
    # smoothing removes noise, it does not bias: mean difference near zero
    assert abs((merged["robot_accel_mps2"] - merged["accel_fd"]).mean()) < 0.02


def test_map_reference_paths_follow_the_cars(ingested) -> None:
    out, _ = ingested
    table = pd.read_parquet(out / "interactions.parquet")
    assert (table["robot_path_source"] == "map").mean() > 0.9
    frames = pd.read_parquet(out / "frames.parquet")
    moving = frames[frames["robot_speed_mps"] > 1.0]
    offset = moving["robot_lateral_offset_m"].abs()
    assert offset.median() < 1.0 and offset.quantile(0.9) < 2.5, offset.describe()
    # arc length increases while the car moves
    for _, g in moving.groupby("interaction_id"):
        assert (np.diff(g["robot_arc_length_m"].to_numpy()) > -0.5).mean() > 0.95
        break
    paths = pd.read_parquet(out / "reference_paths.parquet")
    assert (paths["route_lanelet_ids"].map(len) > 0).mean() > 0.9


def test_parquet_outputs_round_trip_with_schema_units_and_config_hash(ingested) -> None:
    out, report = ingested
    for name, schema in (
        ("interactions", INTERACTIONS_SCHEMA),
        ("frames", FRAMES_SCHEMA),
        ("reference_paths", PATHS_SCHEMA),
    ):
        table = pq.read_table(out / f"{name}.parquet")
        assert table.schema.remove_metadata() == schema
        meta = table.schema.metadata
        assert (
            meta[b"config_hash"].decode()
            == report["config_hash"]
            == Config().section_hash("vehicle", "ingest")
        )
        assert "psi_rel_rad" in json.loads(meta[b"units"])
        files = (
            sorted((out / "frames.parquet").glob("part-*.parquet"))
            if name == "frames"
            else [out / f"{name}.parquet"]
        )
        for f in files:  # frames.parquet is a folder of per-recording parts, read as one table
            assert pq.ParquetFile(f).metadata.row_group(0).column(0).compression == "ZSTD"
            assert pq.read_schema(f).metadata[b"config_hash"] == meta[b"config_hash"]
        again = pq.read_table(out / f"{name}.parquet")
        assert again.equals(table)


def test_float_written_ids_in_the_case_split_give_the_same_interactions(
    tmp_path: Path, ingested
) -> None:
    src = real_data_path(*CASES)
    raw = pd.read_csv(src)
    for col in ("case_id", "track_id"):
        raw[col] = raw[col].astype(float)  # written as 1.0, 2.0, ... like other tools do
    float_ids = tmp_path / "DR_USA_Roundabout_FT_val.csv"
    raw.to_csv(float_ids, index=False)
    assert "1.0," in float_ids.read_text()[:200]
    summary = ingest([float_ids], tmp_path / "o", Config(), progress=False)
    out, _ = ingested
    original = pd.read_parquet(out / "interactions.parquet")
    original = original[original["case_id"] >= 0]
    again = pd.read_parquet(tmp_path / "o" / "interactions.parquet")
    assert summary.n_interactions == len(original)
    cols = ["case_id", "robot_track_id", "human_track_id", "start_time_s", "min_distance_m"]
    pd.testing.assert_frame_equal(
        again[cols].sort_values(cols[:3]).reset_index(drop=True),
        original[cols].sort_values(cols[:3]).reset_index(drop=True),
    )


def test_a_rerun_reuses_every_finished_file_and_writes_identical_tables(tmp_path: Path) -> None:
    root = real_data_path()
    out = tmp_path / "o"
    first = ingest([root / CASES[0]], out, Config(), progress=False)
    table1 = pq.read_table(out / "interactions.parquet")
    second = ingest([root / CASES[0]], out, Config(), progress=False)
    assert first.report["files_reused_from_cache"] == 0
    assert second.report["files_reused_from_cache"] == 1
    assert pq.read_table(out / "interactions.parquet").equals(table1)
