"""A second dataset layout, registered from outside the package (bayesbrt_cli.datasets):
JSON-lines recordings, one object per row, read into the general track record and run
through ingest, replay (the tiny bank) and report without a change to any package file."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from bayesbrt_cli import datasets
from bayesbrt_cli.config import Config, load_config
from bayesbrt_cli.datasets import DatasetLayout, register_layout
from bayesbrt_cli.errors import ConfigError, InputError
from bayesbrt_cli.formats.keys import ingest_config_hash
from bayesbrt_cli.interaction.tracks import FileReadResult, TrackTable
from bayesbrt_cli.stages.ingest import ingest
from bayesbrt_cli.stages.replay import replay
from bayesbrt_cli.stages.report import report

from .conftest import HEADER, TINY_CONFIG, synthetic_rows

FIELDS = ("track", "frame", "t_ms", "x", "y", "vx", "vy", "heading", "length", "width")


def read_jsonl(path: Path, cfg: Config) -> FileReadResult:
    """A recording of one JSON object per line (FIELDS); its scenario is its folder."""
    del cfg  # no row bounds of its own: the transform's cleaning applies as to any layout
    try:
        rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    except (OSError, ValueError) as err:
        raise InputError(str(path), "file", f"not JSON lines ({err})") from None
    rows.sort(key=lambda r: (r["track"], r["frame"]))

    def column(name: str, dtype) -> np.ndarray:
        return np.array([r[name] for r in rows], dtype=dtype)

    n = len(rows)
    table = TrackTable(
        case_id=np.full(n, -1, dtype=np.int64),
        track_id=column("track", np.int64),
        frame_id=column("frame", np.int64),
        timestamp_ms=column("t_ms", np.int64),
        x_m=column("x", np.float64),
        y_m=column("y", np.float64),
        vx_mps=column("vx", np.float64),
        vy_mps=column("vy", np.float64),
        psi_rad=column("heading", np.float64),
        length_m=column("length", np.float64),
        width_m=column("width", np.float64),
        line=np.arange(1, n + 1, dtype=np.int64),
    )
    return FileReadResult(
        path=str(path), layout="jsonl", scenario=path.parent.name, rows_read=n, table=table
    )


TOY = DatasetLayout(
    name="toy_jsonl",
    read=read_jsonl,
    scenario=lambda path: path.parent.name,
    recording_suffix=".jsonl",
    map_suffix=".osm",
)


def write_jsonl(path: Path) -> Path:
    """The synthetic recording of conftest (three cars) as JSON lines."""
    names = HEADER.split(",")
    lines = []
    for row in synthetic_rows():
        cells = dict(zip(names, row.split(","), strict=True))
        lines.append(
            json.dumps(
                {
                    "track": int(cells["track_id"]),
                    "frame": int(cells["frame_id"]),
                    "t_ms": int(cells["timestamp_ms"]),
                    **{k: float(cells[c]) for k, c in zip(FIELDS[3:8], names[4:9], strict=True)},
                    "length": float(cells["length"]),
                    "width": float(cells["width"]),
                }
            )
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def toy_cfg() -> Config:
    register_layout(TOY)
    cfg = load_config(TINY_CONFIG)
    return dataclasses.replace(cfg, ingest=dataclasses.replace(cfg.ingest, layout=TOY.name))


def test_a_registered_layout_runs_through_ingest_replay_and_report(
    toy_cfg: Config, tiny_bank_dir: Path, tmp_path: Path
) -> None:
    data = tmp_path / "data"
    write_jsonl(data / "TOY_Follow" / "drive_000.jsonl")
    (data / "TOY_Follow" / "notes.csv").write_text("not a recording of this layout\n")
    summary = ingest([data], tmp_path / "ingest", toy_cfg, progress=False)
    assert summary.n_interactions > 0
    assert [f["path"] for f in summary.report["files"]] == [
        str(data / "TOY_Follow" / "drive_000.jsonl")
    ]
    rows = pq.read_table(tmp_path / "ingest" / "interactions.parquet")
    assert set(rows.column("scenario").to_pylist()) == {"TOY_Follow"}
    assert rows.column("interaction_id")[0].as_py().startswith("TOY_Follow/drive_000")
    meta = rows.schema.metadata
    assert json.loads(meta[b"config"])["ingest"]["layout"] == TOY.name  # not the default
    assert meta[b"config_hash"].decode() == ingest_config_hash(toy_cfg)

    s = replay(tmp_path / "ingest", tiny_bank_dir, tmp_path / "replay", toy_cfg, progress=False)
    assert s.n_replayed == summary.n_interactions
    out = report(tmp_path / "replay", tmp_path / "report", progress=False)
    assert Path(out.summary_md).read_text().strip()
    assert pq.read_table(out.summary_parquet).num_rows > 0


def test_the_default_layout_stays_out_of_the_hash_and_the_stored_config() -> None:
    cfg = Config()
    assert cfg.ingest.layout == "interaction"
    assert "layout" not in cfg.to_dict()["ingest"]
    toy = dataclasses.replace(cfg, ingest=dataclasses.replace(cfg.ingest, layout="toy_jsonl"))
    assert ingest_config_hash(toy) != ingest_config_hash(cfg)
    assert toy.to_dict()["ingest"]["layout"] == "toy_jsonl"


def test_an_unknown_layout_is_refused_and_a_name_is_registered_once(tmp_path: Path) -> None:
    cfg = Config()
    other = dataclasses.replace(cfg, ingest=dataclasses.replace(cfg.ingest, layout="nope"))
    with pytest.raises(ConfigError, match="'nope' is not a dataset layout"):
        ingest([tmp_path], tmp_path / "out", other, progress=False)
    assert "interaction" in datasets.layout_names()
    register_layout(TOY)  # the same layout again: no change
    with pytest.raises(ValueError, match="registered already"):
        register_layout(dataclasses.replace(TOY, recording_suffix=".json"))
