"""The command line as a user meets it: help, version, the demo job on the sample."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from bayesbrt_cli import __version__
from bayesbrt_cli.cli import app

REPO = Path(__file__).resolve().parents[1]


def test_help_lists_every_stage_with_one_line_each() -> None:
    result = CliRunner().invoke(app, ["--help"])
    assert result.exit_code == 0
    for command in ("ingest", "build-bank", "replay", "report", "run"):
        assert command in result.output


def test_version_is_the_package_version() -> None:
    result = CliRunner().invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.strip() == f"bayesbrt {__version__}"


def test_the_demo_ingest_of_the_embedded_sample_finds_the_scripted_encounters(
    tmp_path: Path,
) -> None:
    sample = REPO / "data" / "sample"
    out = tmp_path / "ingest"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "bayesbrt_cli",
            "ingest",
            str(sample / "recorded_trackfiles"),
            "--maps",
            str(sample / "maps"),
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    report = json.loads((out / "ingest_report.json").read_text())
    assert report["totals"]["files_ok"] == 2 and report["totals"]["rows_rejected"] == 0
    import pandas as pd

    table = pd.read_parquet(out / "interactions.parquet")
    pairs = set(
        zip(table["scenario"], table["robot_track_id"], table["human_track_id"], strict=True)
    )
    # the encounters data/sample/README.md describes (merging cars and the roundabout entry)
    for pair in [
        ("SAMPLE_Merge", 1, 2),
        ("SAMPLE_Merge", 4, 5),
        ("SAMPLE_RoundaboutEntry", 3, 1),
        ("SAMPLE_RoundaboutEntry", 5, 4),
    ]:
        assert pair in pairs, pair
    assert (table["robot_path_source"] == "map").all()
    assert set(table["path_class"]) <= {"following", "crossing", "merging", "none"}
