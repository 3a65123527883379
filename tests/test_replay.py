"""The replay stage end to end on generated data (the embedded sample, the tiny bank), and
on the shared real recordings where present: accounting, metrics recomputed from the step
records, the oracle inside the full box, determinism across jobs and backends, resuming,
and the bad inputs."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from bayesbrt_cli.cli import app
from bayesbrt_cli.config import load_config
from bayesbrt_cli.errors import BayesbrtError, NothingUsableError, OtherConfigError
from bayesbrt_cli.formats.bank import load_bank
from bayesbrt_cli.formats.replay import RESULTS_SCHEMA, STEPS_SCHEMA
from bayesbrt_cli.metrics import overconservatism_pct
from bayesbrt_cli.stages.build_bank import build_bank
from bayesbrt_cli.stages.ingest import ingest
from bayesbrt_cli.stages.replay import replay
from bayesbrt_cli.vocab import MONITORS
from tests.conftest import real_data_path

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"
TINY = REPO / "configs" / "tiny.toml"


@pytest.fixture(scope="module")
def cfg():
    """The tiny bank with smaller choice sets (the model's cost, not its logic, shrinks)."""
    tiny = load_config(TINY)
    small = dataclasses.replace(
        tiny.human,
        n_accel_profiles=8,
        n_yaw_rate_profiles=7,
        n_robot_accel_profiles=5,
        n_robot_steer_profiles=3,
    )
    return dataclasses.replace(tiny, human=small)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory, cfg, tiny_bank_dir: Path) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("replay_inputs")
    ingest(
        [SAMPLE / "recorded_trackfiles"],
        root / "ingest",
        cfg,
        maps_dir=SAMPLE / "maps",
        progress=False,
    )
    return {"ingest": root / "ingest", "bank": tiny_bank_dir}  # cfg's [reach] is tiny's


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory, inputs, cfg) -> Path:
    out = tmp_path_factory.mktemp("replay_ref") / "replay"
    replay(inputs["ingest"], inputs["bank"], out, cfg, progress=False)
    return out


def _tables(out: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    steps = (
        pd.read_parquet(out / "steps")
        .sort_values(["interaction_id", "monitor", "step"])
        .reset_index(drop=True)
    )
    results = (
        pd.read_parquet(out / "results.parquet")
        .sort_values(["interaction_id", "monitor"])
        .reset_index(drop=True)
    )
    return steps, results


def test_every_interaction_is_replayed_or_skipped_with_a_reason(reference: Path, inputs) -> None:
    ids = set(pd.read_parquet(inputs["ingest"] / "interactions.parquet")["interaction_id"])
    _, results = _tables(reference)
    skipped = pd.read_parquet(reference / "skipped.parquet")
    assert set(results["interaction_id"]) | set(skipped["interaction_id"]) == ids
    assert not set(results["interaction_id"]) & set(skipped["interaction_id"])
    assert (skipped["reason"].str.len() > 0).all()
    assert len(results) == results["interaction_id"].nunique() * len(MONITORS)
    manifest = json.loads((reference / "manifest.json").read_text())
    assert manifest["n_interactions"] == len(ids)
    assert manifest["n_replayed"] + manifest["n_skipped"] == len(ids)


def test_outputs_follow_the_published_schemas_with_the_config_hash(reference: Path) -> None:
    results = pq.read_table(reference / "results.parquet")
    assert results.schema.remove_metadata().equals(RESULTS_SCHEMA)
    assert b"config_hash" in results.schema.metadata
    for shard in (reference / "steps").iterdir():
        schema = pq.read_schema(shard)
        assert schema.remove_metadata().equals(STEPS_SCHEMA)
        assert b"config_hash" in schema.metadata


def test_a_constant_level_replaces_the_field_and_keys_its_own_shards(
    reference: Path, inputs, cfg, tmp_path: Path
) -> None:
    out = tmp_path / "raw"
    shutil.copytree(reference, out)  # same folder, another level: nothing may be reused
    s = replay(inputs["ingest"], inputs["bank"], out, cfg, level=0.0, progress=False)
    assert s.n_shards_reused == 0
    steps, _ = _tables(out)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["level_kind"] == "constant" and manifest["level"] == 0.0
    assert (steps["level_m"] == 0.0).all()
    np.testing.assert_array_equal(steps["inside"], steps["value"] <= 0.0)
    # the raw set lies inside the calibrated one: no monitor's area grows at level 0
    ref_steps, _ = _tables(reference)
    both = ref_steps.merge(steps, on=["interaction_id", "monitor", "step"], suffixes=("", "_raw"))
    assert len(both) and (both["area_m2_raw"] <= both["area_m2"] + 1e-9).all()


def test_metrics_recomputed_from_the_step_records_match_the_results(reference: Path) -> None:
    steps, results = _tables(reference)
    lc = steps[steps["monitor"] == "least_conservative"].set_index(["interaction_id", "step"])
    for row in results.itertuples(index=False):
        s = steps[
            (steps["interaction_id"] == row.interaction_id) & (steps["monitor"] == row.monitor)
        ]
        assert len(s) == row.n_steps
        inside = s["inside"].to_numpy()
        assert row.violated == bool(inside.any())
        if row.violated:  # the replay stops at the first breach, that step included
            assert inside[-1] and not inside[:-1].any()
            assert row.breach_step == s["step"].iloc[-1]
        else:
            assert row.n_steps == row.n_steps_available
        before = s.iloc[: len(s) - 1] if row.violated else s
        # the oracle's own area at those steps (it may have stopped earlier itself)
        lc_area = np.array(
            [lc["area_m2"].get((row.interaction_id, k), np.nan) for k in before["step"].to_numpy()]
        )
        known = np.isfinite(lc_area)
        pct = overconservatism_pct(before["area_m2"].to_numpy()[known], lc_area[known])
        finite = pct[np.isfinite(pct)]
        if lc_area.size == known.sum():  # every step has the oracle's area in the records
            assert row.n_steps_scored == finite.size
            if finite.size:
                assert row.mean_overconservatism_pct == pytest.approx(finite.mean(), rel=1e-12)
            else:
                assert pd.isna(row.mean_overconservatism_pct)
        assert row.mean_area_m2 == pytest.approx(s["area_m2"].mean(), rel=1e-12)


def test_inside_means_the_value_is_at_most_the_banks_level(reference: Path) -> None:
    steps, _ = _tables(reference)
    manifest = json.loads((reference / "manifest.json").read_text())
    np.testing.assert_array_equal(steps["inside"], steps["value"] <= steps["level_m"])
    # the level is the bank's calibrated field at the recorded state
    bank = load_bank(manifest["bank"])
    assert manifest["level_kind"] == "field" and manifest["level_key"] == bank.level.key
    states = steps[["px_m", "py_m", "psi_rel_rad", "v_r_mps", "v_h_mps"]].to_numpy()
    np.testing.assert_allclose(steps["level_m"], bank.level.at(bank.grid, states))
    assert manifest["level"] == bank.level.max_m


def test_looked_up_entries_contain_the_requested_boxes(reference: Path) -> None:
    steps, _ = _tables(reference)
    tol = 1e-6  # the model's boxes are float32: the full box's -0.6 is -0.6000000238
    assert (steps["entry_a_lo_mps2"] <= steps["a_lo_mps2"] + tol).all()
    assert (steps["entry_a_hi_mps2"] >= steps["a_hi_mps2"] - tol).all()
    assert (steps["entry_w_lo_radps"] <= steps["w_lo_radps"] + tol).all()
    assert (steps["entry_w_hi_radps"] >= steps["w_hi_radps"] - tol).all()


def test_the_oracle_box_is_inside_the_full_box_at_every_step(reference: Path, cfg) -> None:
    steps, _ = _tables(reference)
    a_lo, a_hi, w_lo, w_hi = cfg.reach.full_box
    tol = 1e-6  # float32 boxes
    for m in MONITORS:
        s = steps[steps["monitor"] == m]
        assert (s["a_lo_mps2"] >= a_lo - tol).all() and (s["a_hi_mps2"] <= a_hi + tol).all(), m
        assert (s["w_lo_radps"] >= w_lo - tol).all() and (s["w_hi_radps"] <= w_hi + tol).all(), m
        assert (s["a_lo_mps2"] <= s["a_hi_mps2"]).all() and (
            s["w_lo_radps"] <= s["w_hi_radps"]
        ).all()
    full = steps[steps["monitor"] == "full"]
    assert (
        (full[["a_lo_mps2", "a_hi_mps2", "w_lo_radps", "w_hi_radps"]] == [a_lo, a_hi, w_lo, w_hi])
        .all()
        .all()
    )


def test_a_monitor_that_looks_up_the_full_entry_has_the_full_area(reference: Path) -> None:
    steps, _ = _tables(reference)
    key = ["interaction_id", "step"]
    full = steps[steps["monitor"] == "full"].set_index(key)
    for m in ("bayes", "lambda_only", "beta_no_game", "least_conservative"):
        s = steps[steps["monitor"] == m].set_index(key)
        both = s.join(full.add_suffix("_full"), how="inner")
        same = both[both["entry"] == both["entry_full"]]
        np.testing.assert_array_equal(same["area_m2"], same["area_m2_full"])
        np.testing.assert_array_equal(same["value"], same["value_full"])
        # a wider box never has a smaller BRT area (bank monotonicity, level included)
        wider = both[
            (both["entry_a_lo_mps2_full"] <= both["entry_a_lo_mps2"])
            & (both["entry_a_hi_mps2_full"] >= both["entry_a_hi_mps2"])
        ]
        assert (wider["area_m2_full"] >= wider["area_m2"] - 1e-9).all()


def test_overconservatism_excludes_steps_whose_oracle_area_is_zero() -> None:
    pct = overconservatism_pct(np.array([10.0, 5.0, 3.0]), np.array([5.0, 0.0, 6.0]))
    assert pct[0] == 100.0 and np.isnan(pct[1]) and pct[2] == -50.0  # negative: not clipped


def test_results_are_identical_with_two_jobs(tmp_path: Path, inputs, cfg, reference) -> None:
    out = tmp_path / "replay"
    replay(inputs["ingest"], inputs["bank"], out, cfg, n_jobs=2, progress=False)
    for a, b in zip(_tables(out), _tables(reference), strict=True):
        pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_a_killed_run_rerun_ends_with_the_same_results(
    tmp_path: Path, inputs, cfg, reference
) -> None:
    small = dataclasses.replace(
        cfg, replay=dataclasses.replace(cfg.replay, interactions_per_shard=3)
    )
    out = tmp_path / "replay"
    first = replay(inputs["ingest"], inputs["bank"], out, small, progress=False)
    assert first.n_shards >= 3
    shards = sorted((out / "shards").glob("*.results.parquet"))
    shards[0].unlink()  # as if killed before the shard's last file was renamed into place
    (out / "steps" / "00001.parquet").write_bytes(b"truncated")  # a corrupted shard
    (out / "results.parquet").unlink()
    again = replay(inputs["ingest"], inputs["bank"], out, small, progress=False)
    assert again.n_shards_reused == first.n_shards - 2
    assert again.n_shards_rebuilt_corrupt == 1
    for a, b in zip(_tables(out), _tables(reference), strict=True):
        pd.testing.assert_frame_equal(a, b, check_exact=True)
    third = replay(inputs["ingest"], inputs["bank"], out, small, progress=False)
    assert third.n_shards_reused == third.n_shards


def test_the_dask_backend_gives_the_same_results(tmp_path: Path, inputs, cfg, reference) -> None:
    pytest.importorskip("dask.distributed")
    out = tmp_path / "replay"
    replay(inputs["ingest"], inputs["bank"], out, cfg, n_jobs=2, backend="dask", progress=False)
    for a, b in zip(_tables(out), _tables(reference), strict=True):
        pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_monitors_limit_and_scenarios_select(tmp_path: Path, inputs, cfg) -> None:
    out = tmp_path / "replay"
    s = replay(
        inputs["ingest"],
        inputs["bank"],
        out,
        cfg,
        monitors=("full", "least_conservative"),
        limit=1,
        scenarios=("SAMPLE_Merge",),
        progress=False,
    )
    assert s.n_interactions == 1
    _, results = _tables(out)
    assert set(results["monitor"]) <= {"full", "least_conservative"}
    assert set(results["scenario"]) <= {"SAMPLE_Merge"}


# ---------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------


def test_a_bank_from_another_config_is_refused_naming_the_fields(tmp_path: Path, inputs) -> None:
    other = load_config(REPO / "configs" / "demo.toml")
    with pytest.raises(BayesbrtError, match="n_px"):
        replay(inputs["ingest"], inputs["bank"], tmp_path / "r", other, progress=False)


def test_interactions_from_another_ingest_config_are_refused(tmp_path: Path, inputs, cfg) -> None:
    other = dataclasses.replace(cfg, ingest=dataclasses.replace(cfg.ingest, min_overlap_s=5.0))
    with pytest.raises(OtherConfigError, match="min_overlap_s"):
        replay(inputs["ingest"], inputs["bank"], tmp_path / "r", other, progress=False)


def test_an_empty_interaction_set_is_one_clear_error(tmp_path: Path, inputs, cfg) -> None:
    empty = tmp_path / "ingest"
    shutil.copytree(inputs["ingest"], empty)
    table = pq.read_table(empty / "interactions.parquet")
    pq.write_table(table.slice(0, 0), empty / "interactions.parquet")
    with pytest.raises(NothingUsableError, match="no interactions"):
        replay(empty, inputs["bank"], tmp_path / "r", cfg, progress=False)


def test_interactions_too_short_for_history_and_future_are_counted_skips(
    tmp_path: Path, inputs, cfg
) -> None:
    long_t = dataclasses.replace(cfg, human=dataclasses.replace(cfg.human, horizon_s=30.0))
    with pytest.raises(NothingUsableError, match="too short"):
        replay(inputs["ingest"], inputs["bank"], tmp_path / "r", long_t, progress=False)
    skipped = pd.read_parquet(tmp_path / "r" / "skipped.parquet")
    assert len(skipped) > 0 and skipped["reason"].str.startswith("too short").all()


def test_the_cli_replays_and_reports_and_maps_errors_to_exit_codes(tmp_path: Path, inputs) -> None:
    runner = CliRunner()
    out = tmp_path / "replay"
    config = tmp_path / "tiny_small_model.toml"
    config.write_text(
        TINY.read_text()
        + "\n[human]\nn_accel_profiles = 8\nn_yaw_rate_profiles = 7\n"
        + "n_robot_accel_profiles = 5\nn_robot_steer_profiles = 3\n"
    )
    result = runner.invoke(
        app,
        [
            "replay",
            str(inputs["ingest"]),
            "--config",
            str(config),
            "--limit",
            "2",
            "--bank",
            str(inputs["bank"]),
            "--out",
            str(out),
            "--monitors",
            "full,bayes,least_conservative",
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "replay:" in result.output
    result = runner.invoke(app, ["report", str(out), "--out", str(tmp_path / "report"), "--quiet"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "report" / "summary.md").exists()
    bad = runner.invoke(
        app, ["replay", str(tmp_path / "nowhere"), "--bank", str(inputs["bank"]), "--out", str(out)]
    )
    assert bad.exit_code == 2 and "interactions.parquet" in bad.output
    assert "Traceback" not in bad.output
    bad = runner.invoke(
        app,
        [
            "replay",
            str(inputs["ingest"]),
            "--bank",
            str(inputs["bank"]),
            "--out",
            str(out),
            "--monitors",
            "full,psychic",
        ],
    )
    assert bad.exit_code == 2 and "psychic" in bad.output


@pytest.mark.real_data
def test_real_recordings_every_interaction_accounted_for(tmp_path: Path, cfg) -> None:
    data = real_data_path("recorded_trackfiles")
    maps = real_data_path("maps")
    ingest([data], tmp_path / "ingest", cfg, maps_dir=maps, n_jobs=2, progress=False)
    build_bank(cfg, tmp_path / "bank", progress=False)
    s = replay(
        tmp_path / "ingest",
        tmp_path / "bank",
        tmp_path / "r",
        cfg,
        limit=3,
        n_jobs=2,
        progress=False,
    )
    assert s.n_interactions == 6  # 3 per scenario, two scenarios
    assert s.n_replayed + s.n_skipped == 6
    steps, results = _tables(tmp_path / "r")
    assert np.isfinite(steps["area_m2"]).all()
    assert (
        steps.loc[steps["monitor"] == "least_conservative", "a_lo_mps2"] >= cfg.reach.full_box[0]
    ).all()
