"""A metric added from outside the package, through the registry alone: the mean human
speed over a monitor's replayed steps, computed by replay per interaction, aggregated by
the report with its bootstrap interval, and defined in summary.md."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from bayesbrt_cli.config import load_config
from bayesbrt_cli.formats.replay import RESULTS_SCHEMA, results_schema
from bayesbrt_cli.formats.report import SUMMARY_SCHEMA, summary_schema
from bayesbrt_cli.metrics import (
    Metric,
    ResultColumn,
    interval_cell,
    mean_and_interval,
    register_metric,
    unregister_metric,
)
from bayesbrt_cli.stages.ingest import ingest
from bayesbrt_cli.stages.replay import replay
from bayesbrt_cli.stages.report import report

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"
DEFINITION = (
    "human speed: the mean over interactions of the human's mean speed over the steps replayed."
)

HUMAN_SPEED = Metric(
    "human_speed",
    summary=tuple(
        pa.field(n, pa.float64())
        for n in (
            "mean_human_speed_mps",
            "mean_human_speed_mps_ci_lo",
            "mean_human_speed_mps_ci_hi",
        )
    ),
    aggregate=lambda g: mean_and_interval(
        g, "mean_human_speed_mps", g.column("mean_human_speed_mps")
    ),
    per_interaction=(
        ResultColumn(
            "mean_human_speed_mps",
            pa.float64(),
            False,
            lambda s: float(s.states[s.replayed, 4].mean()),
            "m/s, the human's speed (v_h_mps) averaged over the replayed steps",
        ),
    ),
    unit="m/s",
    definition=DEFINITION,
    table=(interval_cell("human speed m/s", "mean_human_speed_mps"),),
)


@pytest.fixture
def human_speed():
    register_metric(HUMAN_SPEED)
    try:
        yield HUMAN_SPEED
    finally:
        unregister_metric(HUMAN_SPEED.name)


def test_a_registered_metric_goes_through_replay_and_report(
    human_speed, tmp_path: Path, tiny_bank_dir: Path
) -> None:
    cfg = load_config(REPO / "configs" / "tiny.toml")
    cfg = dataclasses.replace(
        cfg,
        human=dataclasses.replace(
            cfg.human,
            n_accel_profiles=8,
            n_yaw_rate_profiles=7,
            n_robot_accel_profiles=5,
            n_robot_steer_profiles=3,
        ),
    )
    # the schemas grow by the metric's columns, after the others
    assert results_schema().names == [*RESULTS_SCHEMA.names, "mean_human_speed_mps"]
    assert summary_schema().names[: len(SUMMARY_SCHEMA)] == SUMMARY_SCHEMA.names
    ingest(
        [SAMPLE / "recorded_trackfiles"],
        tmp_path / "ingest",
        cfg,
        maps_dir=SAMPLE / "maps",
        progress=False,
    )
    out = tmp_path / "replay"
    replay(tmp_path / "ingest", tiny_bank_dir, out, cfg, limit=1, progress=False)

    # replay: one value per interaction and monitor, the mean of its step records' v_h
    results = pq.read_table(out / "results.parquet")
    assert results.schema.remove_metadata() == results_schema().remove_metadata()
    steps = pd.read_parquet(out / "steps")
    expected = steps.groupby(["interaction_id", "monitor"])["v_h_mps"].mean()
    got = results.to_pandas().set_index(["interaction_id", "monitor"])["mean_human_speed_mps"]
    pd.testing.assert_series_equal(
        got.sort_index(), expected.rename("mean_human_speed_mps").sort_index(), rtol=1e-12
    )

    # report: the mean over interactions per scenario and monitor, with its interval
    info = report(out, tmp_path / "report", progress=False)
    summary = pq.read_table(info.summary_parquet)
    assert summary.schema.names == [*SUMMARY_SCHEMA.names, *(f.name for f in HUMAN_SPEED.summary)]
    assert b"mean_human_speed_mps" in summary.schema.metadata[b"units"]
    rows = results.to_pandas()
    for row in summary.to_pandas().itertuples(index=False):
        mine = rows[rows["monitor"] == row.monitor]
        if row.scenario != "all":
            mine = mine[mine["scenario"] == row.scenario]
        assert row.mean_human_speed_mps == pytest.approx(mine["mean_human_speed_mps"].mean())
        assert row.mean_human_speed_mps_ci_lo <= row.mean_human_speed_mps
        assert row.mean_human_speed_mps <= row.mean_human_speed_mps_ci_hi

    # summary.md: its column in the table and its definition among the others
    text = info.summary_md.read_text(encoding="utf-8")
    header = next(line for line in text.splitlines() if line.startswith("| scenario | monitor"))
    assert header.endswith("| override % | human speed m/s |")
    assert f"- {DEFINITION}" in text
    assert text.index(f"- {DEFINITION}") < text.index("- intervals:")


def test_unregistering_restores_the_formats_own_columns(human_speed) -> None:
    unregister_metric(human_speed.name)
    try:
        assert results_schema() == RESULTS_SCHEMA
        assert summary_schema() == SUMMARY_SCHEMA
    finally:
        register_metric(human_speed)  # the fixture removes it again


def test_a_metric_whose_column_exists_is_refused() -> None:
    taken = dataclasses.replace(
        HUMAN_SPEED, name="again", summary=(pa.field("box_miss_pct", pa.float64()),)
    )
    with pytest.raises(ValueError, match="box_miss_pct"):
        register_metric(taken)
