"""Hostile input to the ingest stage: physically impossible values, a line too
long for csv or for a pyarrow block, bytes that are not UTF-8, a map that is a folder, and
files that are not recordings. Each is refused or rejected by name, place and reason and
counted; the rest is kept; nothing overflows, raises a traceback or echoes a foreign file."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bayesbrt_cli.cli import app
from bayesbrt_cli.config import Config, IngestConfig, config_from_dict
from bayesbrt_cli.datasets.interaction import reader
from bayesbrt_cli.datasets.interaction.reader import QUOTE_CHARS, read_track_file
from bayesbrt_cli.errors import ConfigError, InputError, MapError, NothingUsableError
from bayesbrt_cli.interaction.lanelet_map import load_lanelet_map
from bayesbrt_cli.stages.ingest import ingest

from .conftest import HEADER, synthetic_rows, write_csv

N_ROWS = 240  # synthetic_rows(): three cars x 80 frames; data row i is on line i + 2


def _with_field(row: str, index: int, value: str) -> str:
    fields = row.split(",")
    fields[index] = value
    return ",".join(fields)


def _ingest(tmp_path: Path, *inputs: Path, maps: Path | None = None, cfg: Config | None = None):
    return ingest(list(inputs), tmp_path / "out", cfg or Config(), maps_dir=maps, progress=False)


def _report_for(summary, path: Path) -> dict:
    return next(f for f in summary.report["files"] if f["path"] == str(path))


def _write_bytes(path: Path, content: bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(content)
    return path


# --- (A) physical bounds ----------------------------------------------------------------


@pytest.mark.filterwarnings("error::RuntimeWarning")  # no numpy overflow warning
def test_x_of_1e308_in_every_row_rejects_every_row_and_makes_no_interaction(
    tmp_path: Path,
) -> None:
    rows = [_with_field(r, 4, "1e308") for r in synthetic_rows()]
    path = write_csv(tmp_path / "SYN" / "vehicle_tracks_000.csv", rows)
    with pytest.raises(NothingUsableError):
        _ingest(tmp_path, path)
    report = json.loads((tmp_path / "out" / "ingest_report.json").read_text())
    assert report["totals"]["interactions"] == 0
    assert report["files"][0]["rows_rejected"] == {"position out of bounds": N_ROWS}


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_x_of_1e308_in_every_7th_row_rejects_those_rows_without_overflow(tmp_path: Path) -> None:
    rows = [_with_field(r, 4, "1e308") if i % 7 == 0 else r for i, r in enumerate(synthetic_rows())]
    path = write_csv(tmp_path / "SYN" / "vehicle_tracks_000.csv", rows)
    rep = _report_for(_ingest(tmp_path, path), path)
    assert rep["rows_rejected"]["position out of bounds"] == len(range(0, N_ROWS, 7))
    assert rep["rows_kept"] + sum(rep["rows_rejected"].values()) == rep["rows_read"] == N_ROWS


BOUND_CASES = {  # column index, value, reason; all far from the bounds (no rounding matters)
    "speed": (6, "150", "speed out of bounds"),
    "length": (9, "40", "size out of bounds"),
    "tiny length": (9, "0.2", "size out of bounds"),
    "width": (10, "6.5", "size out of bounds"),
    "heading": (8, "100", "heading out of bounds"),
    "heading 1e308": (8, "1e308", "heading out of bounds"),
    "far from the median": (4, "51000", "position far from the recording"),
    "beyond any map": (5, "-5e7", "position out of bounds"),
    "frame id": (1, "1e20", "id out of range"),
}


@pytest.mark.filterwarnings("error::RuntimeWarning")
@pytest.mark.parametrize("case", sorted(BOUND_CASES))
def test_a_row_outside_physical_bounds_is_rejected_counted_and_named(
    tmp_path: Path, case: str
) -> None:
    column, value, reason = BOUND_CASES[case]
    rows = synthetic_rows()
    rows[20] = _with_field(rows[20], column, value)
    result = read_track_file(write_csv(tmp_path / "SYN" / "vehicle_tracks_000.csv", rows))
    assert dict(result.rejected_row_counts) == {reason: 1}
    assert result.rows_kept == N_ROWS - 1
    assert [r.place for r in result.rejections] == ["line 22"]


def test_the_bounds_come_from_the_ingest_config(tmp_path: Path) -> None:
    path = write_csv(tmp_path / "SYN" / "vehicle_tracks_000.csv", synthetic_rows())
    result = read_track_file(path, IngestConfig(max_speed_mps=5.5))  # cars 1, 2 drive 6 m/s
    assert dict(result.rejected_row_counts) == {"speed out of bounds": 160}
    assert result.rows_kept == 80


@pytest.mark.parametrize(
    ("values", "quoted"),
    [
        ({"max_speed_mps": -100.0}, "-100.0"),
        ({"max_abs_position_m": float("nan")}, "nan"),
        ({"max_offset_from_median_m": 0.0}, "0.0"),
        ({"position_jump_slack_m": -2.0}, "-2.0"),
        ({"min_length_m": 40.0}, "40.0"),
        ({"max_width_m": 0.4}, "0.4"),
        ({"max_abs_heading_rad": 1.0}, "1.0"),
        ({"max_abs_heading_rad": math.inf}, "inf"),
    ],
)
def test_bad_bounds_are_config_errors_quoting_the_value(values: dict, quoted: str) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_dict({"ingest": values}, source="bad.toml")
    assert quoted in str(info.value) and "bad.toml" in str(info.value)


def test_a_track_that_jumps_is_cut_at_the_jump_and_counted(tmp_path: Path) -> None:
    rows = synthetic_rows()
    for i in range(50, 80):  # car 1 from frame 51 on: 500 m further along x
        x = float(rows[i].split(",")[4])
        rows[i] = _with_field(rows[i], 4, f"{x + 500:.3f}")
    path = write_csv(tmp_path / "SYN" / "vehicle_tracks_000.csv", rows)
    summary = _ingest(tmp_path, path)
    rep = _report_for(summary, path)
    assert rep["rows_rejected"] == {"position jump": 30}
    assert rep["tracks_corrected"] == {"cut at a position jump": 1}
    assert rep["rows_kept"] == N_ROWS - 30 and rep["tracks_kept"] == 3
    assert rep["rejections"][0]["place"] == "line 52"
    assert any("line 52" in m and "position jump" in m for m in summary.messages)
    assert any("cut at a position jump" in m for m in summary.messages)
    assert summary.n_interactions > 0  # cars 2 and 3 and the first 5 s of car 1 remain


# --- (B) a very long line ---------------------------------------------------------------


LONG_CASES = {  # value of x on one line, pyarrow's block size, why the line is rejected
    "over csv's field limit": ("z" * 200_000, None, "line too long"),
    "5 MiB of digits": ("7" * (5 << 20), None, "non-finite value"),  # pyarrow: inf
    "straddling two blocks": ("7" * 20_000, 4096, "non-finite value"),  # slow path: inf
}


@pytest.mark.parametrize("case", sorted(LONG_CASES))
def test_a_very_long_line_is_rejected_alone_and_the_run_goes_on(
    tmp_path: Path, good_csv: Path, monkeypatch: pytest.MonkeyPatch, case: str
) -> None:
    value, block_bytes, reason = LONG_CASES[case]
    if block_bytes is not None:
        monkeypatch.setattr(reader, "BLOCK_BYTES", block_bytes)
        slow = []
        real_slow = reader.slow_parse
        monkeypatch.setattr(
            reader, "slow_parse", lambda *a, **k: slow.append(1) or real_slow(*a, **k)
        )
    rows = synthetic_rows()
    rows[200] = _with_field(rows[200], 4, value)
    path = write_csv(tmp_path / "LONG" / "vehicle_tracks_000.csv", rows)
    result = read_track_file(path)
    assert dict(result.rejected_row_counts) == {reason: 1}
    assert result.rows_kept == N_ROWS - 1
    assert [r.place for r in result.rejections] == ["line 202"]
    if block_bytes is not None:
        assert slow  # pyarrow refused the straddling line: the line-by-line path read the file
    result = CliRunner().invoke(
        app, ["ingest", str(good_csv), str(path), "--out", str(tmp_path / "o"), "--quiet"]
    )
    assert result.exit_code == 0, result.output[-2000:]
    assert "Traceback" not in result.output and len(result.output) < 5000
    assert f"{path}: line 202: {reason}" in result.output
    report = json.loads((tmp_path / "o" / "ingest_report.json").read_text())
    files = {f["path"]: f for f in report["files"]}
    assert files[str(good_csv)]["rows_kept"] == N_ROWS
    assert files[str(path)]["rows_rejected"][reason] == 1  # and a frame gap in car 3


def test_a_pedestrian_file_with_a_line_over_a_block_is_still_counted(tmp_path: Path) -> None:
    lines = [f"P{k},{f},{100 * f},pedestrian,1000,1001,1.0,0" for k in (1, 2) for f in (1, 2, 3)]
    lines[2] += "9" * (5 << 20)
    path = write_csv(
        tmp_path / "SYN" / "pedestrian_tracks_000.csv",
        lines,
        header="track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy",
    )
    result = read_track_file(path)
    assert result.layout == "pedestrian" and result.pedestrian_tracks == 2


def test_a_nul_byte_late_in_the_file_rejects_its_line_only(tmp_path: Path) -> None:
    rows = synthetic_rows()
    rows[200] = rows[200][:5] + "\x00" + rows[200][5:]  # past the first 8 KiB checked for binary
    result = read_track_file(write_csv(tmp_path / "SYN" / "vehicle_tracks_000.csv", rows))
    assert result.rejected_row_count == 1 and result.rows_kept == N_ROWS - 1
    assert [r.place for r in result.rejections] == ["line 202"]


# --- (C) bytes that are not UTF-8 -------------------------------------------------------


def test_one_bad_byte_rejects_its_row_only(tmp_path: Path) -> None:
    rows = [r.encode() for r in synthetic_rows()]
    rows[10] = rows[10].replace(b",car,", b",c\xffr,")
    path = _write_bytes(
        tmp_path / "SYN" / "vehicle_tracks_000.csv", b"\n".join([HEADER.encode(), *rows]) + b"\n"
    )
    result = read_track_file(path)
    assert dict(result.rejected_row_counts) == {"not UTF-8 text": 1}
    assert [r.place for r in result.rejections] == ["line 12"]
    assert result.rows_kept == N_ROWS - 1
    summary = _ingest(tmp_path, path)
    assert any(f"{path}: line 12: not UTF-8 text" in m for m in summary.messages)


def test_a_latin1_header_with_the_right_names_is_read(tmp_path: Path) -> None:
    header = (HEADER + ",Länge").encode("latin-1")
    rows = [(r + ",1").encode() for r in synthetic_rows()]
    path = _write_bytes(
        tmp_path / "SYN" / "vehicle_tracks_000.csv", b"\n".join([header, *rows]) + b"\n"
    )
    result = read_track_file(path)
    assert result.rows_kept == N_ROWS and result.rejected_row_count == 0
    assert any("not UTF-8" in n for n in result.notes)
    assert any("extra column" in n for n in result.notes)


def test_a_latin1_header_of_other_columns_is_not_a_recording(tmp_path: Path) -> None:
    path = _write_bytes(tmp_path / "x.csv", "Straße,Größe\nA,1\n".encode("latin-1"))
    with pytest.raises(InputError, match="not an INTERACTION recording"):
        read_track_file(path)


# --- (D) a map that is a folder ---------------------------------------------------------


def test_a_map_that_is_a_folder_is_refused_by_name(tmp_path: Path, good_csv: Path) -> None:
    folder = tmp_path / "maps" / "SYN_Follow.osm"
    folder.mkdir(parents=True)
    with pytest.raises(MapError) as info:
        _ingest(tmp_path, good_csv, maps=tmp_path / "maps")
    assert str(folder) in str(info.value) and "is a folder, not a file" in str(info.value)
    with pytest.raises(MapError, match="is a folder, not a file"):
        load_lanelet_map(folder)
    result = CliRunner().invoke(
        app,
        ["ingest", str(good_csv), "--maps", str(tmp_path / "maps"), "--out", str(tmp_path / "o")],
    )
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert f"{folder}: is a folder, not a file" in result.output


# --- (E) foreign files: refused by name and reason, never echoed --------------------------

FOREIGN = {
    "passwd": b"root:x:0:0:root:/root:/bin/bash\ndaemon:x:1:1:daemon:/usr/sbin:/usr/sbin/nologin\n",
    "another csv": b"name,email,token\nalice,alice@example.com,hunter2\n",
    "semicolons": b"name;email;token\nalice;alice@example.com;hunter2\n",
    "duplicated names": b"token,token,x,y\nhunter2,1,2,3\n",
}
SECRETS = ("root:x", "daemon", "alice", "hunter2", "token", "email")


@pytest.mark.parametrize("case", sorted(FOREIGN))
def test_a_file_that_is_not_a_recording_is_refused_without_echoing_it(
    tmp_path: Path, good_csv: Path, case: str
) -> None:
    path = _write_bytes(tmp_path / "etc" / "passwd", FOREIGN[case])
    with pytest.raises(InputError) as info:
        read_track_file(path)
    assert str(path) in str(info.value)
    assert "not an INTERACTION recording: its header lacks the columns" in str(info.value)
    result = CliRunner().invoke(
        app, ["ingest", str(good_csv), str(path), "--out", str(tmp_path / "o"), "--quiet"]
    )
    assert result.exit_code == 0, result.output
    report = (tmp_path / "o" / "ingest_report.json").read_text()
    assert "not an INTERACTION recording" in result.output and str(path) in result.output
    for secret in SECRETS:
        assert secret not in result.output and secret not in report


def test_cells_and_names_of_a_recording_are_quoted_short(tmp_path: Path) -> None:
    long = "A" * 1000
    rows = [r + ",1" for r in synthetic_rows()]
    rows[5] = _with_field(rows[5], 4, long)  # non-numeric: the line-by-line path quotes it
    rows[6] = _with_field(rows[6], 3, "q" * 500)  # agent_type: not a vehicle
    path = write_csv(tmp_path / "SYN" / "vehicle_tracks_000.csv", rows, HEADER + "," + "c" * 500)
    result = read_track_file(path)
    assert result.rejected_row_counts == {"non-numeric value": 1, "not a vehicle": 1}
    texts = [r.message for r in result.rejections] + result.notes
    assert all(len(t) < 200 for t in texts), texts
    assert any("A" * QUOTE_CHARS in t for t in texts) and not any("A" * 41 in t for t in texts)
    # a recording's header missing a column names it, without echoing the whole header
    header = HEADER.replace(",vy,", "," + "v" * 300 + ",")
    path = write_csv(tmp_path / "B" / "vehicle_tracks_000.csv", synthetic_rows(3), header)
    with pytest.raises(InputError) as info:
        read_track_file(path)
    assert "missing column(s) vy" in str(info.value) and len(str(info.value)) < 400
