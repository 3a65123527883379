"""The CSV reader's fast path: integer ids, the float-id fallback, block-wise streaming."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.csv as pacsv
import pytest

from bayesbrt_cli.datasets.interaction import reader
from bayesbrt_cli.datasets.interaction.reader import fast_parse, read_track_file

from .conftest import HEADER, synthetic_rows, write_csv


def _as_float_ids(row: str, columns: int = 3) -> str:
    fields = row.split(",")
    return ",".join([f"{float(v):.1f}" for v in fields[:columns]] + fields[columns:])


@pytest.mark.parametrize("float_rows", ["all", "from_row_50"])
def test_ids_written_as_floats_read_as_the_same_integers(tmp_path: Path, float_rows: str) -> None:
    """Ids are parsed as integers, and again as floats where a file writes ``1.0`` (the
    prediction split): from its first row, or only further down (a second parse)."""
    rows = synthetic_rows()
    first = 0 if float_rows == "all" else 50
    floats = rows[:first] + [_as_float_ids(r) for r in rows[first:]]
    plain = read_track_file(write_csv(tmp_path / "A" / "vehicle_tracks_000.csv", rows)).table
    table = read_track_file(write_csv(tmp_path / "B" / "vehicle_tracks_000.csv", floats)).table
    assert plain is not None and table is not None
    for name in ("case_id", "track_id", "frame_id", "timestamp_ms"):
        assert plain.__dict__[name].dtype == table.__dict__[name].dtype == np.int64
        np.testing.assert_array_equal(plain.__dict__[name], table.__dict__[name])
    np.testing.assert_array_equal(plain.x_m, table.x_m)
    assert list(plain.track_id[:3]) == [1, 1, 1] and list(plain.case_id[:1]) == [-1]


def test_streamed_blocks_grow_the_columns_and_keep_every_row(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Tiny blocks whose first rows are long (the row estimate is too small): the columns
    grow and hold exactly what one whole-file block reads."""
    rows = synthetic_rows()
    for i in range(20):  # x padded with 60 trailing zeros: same value, a longer line
        fields = rows[i].split(",")
        fields[4] += "0" * 60
        rows[i] = ",".join(fields)
    path = write_csv(tmp_path / "A" / "vehicle_tracks_000.csv", rows)
    names = HEADER.split(",")

    def parse(block_size: int) -> dict:
        options = pacsv.ReadOptions(column_names=names, skip_rows=1, block_size=block_size)
        columns = fast_parse(path, options, names)
        assert columns is not None
        return columns

    whole = parse(1 << 22)
    grown = []
    real_grown = reader.grown_buffer
    monkeypatch.setattr(
        reader, "grown_buffer", lambda a, n, c: grown.append(n) or real_grown(a, n, c)
    )
    blocks = parse(2048)
    assert any(n > 0 for n in grown)  # grown past the first estimate, keeping what was read
    assert len(blocks["x"]) == len(rows) == len(whole["x"])
    for name in whole:
        if name == "agent_type":
            assert blocks[name][0] == whole[name][0] == ["car"]
            np.testing.assert_array_equal(blocks[name][1], whole[name][1])
        else:
            assert blocks[name].dtype == whole[name].dtype
            np.testing.assert_array_equal(blocks[name], whole[name])
