"""Hostile recordings and maps: every row kept or counted, every oddity a message.

Quotes and line endings that once swallowed or killed a run, the same recording under two
folders, map ids past int64, folders and links that cannot be read, maps that do not fit
the tracks, velocities that contradict the positions, and extreme-but-accepted values
that must not turn into NaN."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from bayesbrt_cli.cli import app
from bayesbrt_cli.config import Config
from bayesbrt_cli.datasets.interaction.reader import read_track_file
from bayesbrt_cli.errors import MapError
from bayesbrt_cli.interaction.lanelet_map import load_lanelet_map
from bayesbrt_cli.stages.ingest import ingest

from .conftest import HEADER, REPO, synthetic_rows, write_csv

SAMPLE = REPO / "data" / "sample"
MERGE_CSV = SAMPLE / "recorded_trackfiles" / "SAMPLE_Merge" / "vehicle_tracks_000.csv"
ROUND_CSV = SAMPLE / "recorded_trackfiles" / "SAMPLE_RoundaboutEntry" / "vehicle_tracks_000.csv"
MERGE_MAP = SAMPLE / "maps" / "SAMPLE_Merge.osm"
MERGE_ROWS, ROUND_ROWS = 1264, 1105  # data rows of the two sample recordings


def _ingest(tmp_path: Path, *inputs: Path, maps: Path | None = None, out: str = "out"):
    return ingest(list(inputs), tmp_path / out, Config(), maps_dir=maps, progress=False)


def _file(summary, path: Path) -> dict:
    return next(f for f in summary.report["files"] if f["path"] == str(path))


def _accounted(rep: dict) -> bool:
    return rep["rows_read"] == rep["rows_kept"] + sum(rep["rows_rejected"].values())


def _copy_merge(folder: Path, transform=None) -> Path:
    """The sample merge recording under ``folder/SAMPLE_Merge/``, its bytes transformed."""
    path = folder / "SAMPLE_Merge" / "vehicle_tracks_000.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    data = MERGE_CSV.read_bytes()
    path.write_bytes(transform(data) if transform else data)
    return path


def _copy_round(folder: Path) -> Path:
    path = folder / "SAMPLE_RoundaboutEntry" / "vehicle_tracks_000.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(ROUND_CSV, path)
    return path


def _with_line(data: bytes, number: int, change) -> bytes:
    """``data`` with its 1-based line ``number`` replaced by ``change(line)``."""
    lines = data.split(b"\n")
    lines[number - 1] = change(lines[number - 1])
    return b"\n".join(lines)


# --- quotes and line endings -------------------------------------------------------------


def test_an_unbalanced_quote_rejects_one_row_and_keeps_the_rest(tmp_path: Path) -> None:
    clean = _ingest(tmp_path, _copy_merge(tmp_path / "clean"), out="clean_out")
    bad = _copy_merge(
        tmp_path / "bad", lambda d: _with_line(d, 601, lambda line: line.replace(b",", b',"', 1))
    )
    summary = _ingest(tmp_path, bad)
    rep = _file(summary, bad)
    assert rep["rows_read"] == MERGE_ROWS and _accounted(rep)
    assert rep["rejections"][0]["place"] == "line 601"
    assert rep["rows_rejected"]["unparseable line"] == 1
    assert "quote is not closed" in rep["rejections"][0]["message"]
    # the rows after it are kept: only the cut track's shorter part goes (counted)
    assert rep["rows_kept"] > MERGE_ROWS - 100
    assert summary.n_interactions == clean.n_interactions == 4
    assert any(f"{bad}: line 601: unparseable line" in m for m in summary.messages)


VARIANTS = {
    # name: (transform of the sample's bytes, rows kept, (place, reason) rejected first)
    "bare CR line endings": (lambda d: d.replace(b"\n", b"\r"), MERGE_ROWS, None),
    "mixed line endings": (
        lambda d: b"".join(
            line + (b"\r", b"\r\n", b"\n")[i % 3] for i, line in enumerate(d.split(b"\n")[:-1])
        ),
        MERGE_ROWS,
        None,
    ),
    "quoted header names": (
        lambda d: d.replace(b"track_id,frame_id", b'"track_id","frame_id"', 1),
        MERGE_ROWS,
        None,
    ),
    "a stray quote inside a field": (
        lambda d: _with_line(d, 101, lambda line: line.replace(b",car,", b',c"ar,')),
        None,
        ("line 101", "not a vehicle"),
    ),
    "text after a closing quote": (
        lambda d: _with_line(d, 101, lambda line: line.replace(b",car,", b',"car"x,')),
        None,
        ("line 101", "unparseable line"),
    ),
    "a NUL byte early in the file": (
        lambda d: _with_line(d, 101, lambda line: line.replace(b",car,", b",c\x00ar,")),
        None,
        ("line 101", "not a vehicle"),
    ),
    "a carriage return inside a row": (
        lambda d: _with_line(d, 51, lambda line: line.replace(b",car,", b",c\rar,")),
        None,
        ("line 51", "wrong number of fields"),
    ),
}


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_line_ending_and_quoting_variants_are_read_or_rejected_by_line(
    tmp_path: Path, name: str
) -> None:
    transform, kept, first = VARIANTS[name]
    odd = _copy_merge(tmp_path / "in", transform)
    good = _copy_round(tmp_path / "in")
    summary = _ingest(tmp_path, tmp_path / "in")
    rep = _file(summary, odd)
    assert _accounted(rep)
    assert _file(summary, good)["rows_kept"] == ROUND_ROWS  # the good file beside it
    if kept is not None:
        assert rep["rows_kept"] == kept and not rep["rows_rejected"]
    else:
        place, reason = first
        assert rep["rejections"][0]["place"] == place
        assert rep["rejections"][0]["reason"] == reason
        assert any(f"{odd}: {place}: {reason}" in m for m in summary.messages)


def test_bare_carriage_returns_are_noted_and_their_lines_numbered(tmp_path: Path) -> None:
    rows = synthetic_rows()
    rows[9] = rows[9].replace(",car,", ",bike,")
    path = tmp_path / "SYN" / "vehicle_tracks_000.csv"
    path.parent.mkdir()
    path.write_bytes(("\r".join([HEADER, *rows]) + "\r").encode())
    result = read_track_file(path)
    assert [r.place for r in result.rejections] == ["line 11"]
    assert any("bare carriage return" in n for n in result.notes)


def test_an_unclosed_quote_in_the_header_rejects_the_file_by_its_first_line(
    tmp_path: Path,
) -> None:
    odd = _copy_merge(tmp_path / "in", lambda d: b'"' + d)
    good = _copy_round(tmp_path / "in")
    summary = _ingest(tmp_path, tmp_path / "in")
    rep = _file(summary, odd)
    assert rep["status"] == "rejected"
    assert f"{odd}: line 1: the header cannot be read as CSV" in rep["error"]
    assert _file(summary, good)["rows_kept"] == ROUND_ROWS


# --- the same recording under two folders ------------------------------------------------


def test_one_recording_name_under_two_folders_gives_unique_ids(tmp_path: Path) -> None:
    a = _copy_merge(tmp_path / "in" / "a")
    b = _copy_merge(tmp_path / "in" / "b", lambda d: b"\n".join(d.split(b"\n")[:700]) + b"\n")
    alone = {p: _ingest(tmp_path, p, out=f"alone_{p.parts[-3]}").n_interactions for p in (a, b)}
    summary = _ingest(tmp_path, tmp_path / "in")
    table = pq.read_table(summary.out_dir / "interactions.parquet")
    ids = table.column("interaction_id").to_pylist()
    assert len(ids) == len(set(ids)) == alone[a] + alone[b]
    assert {_file(summary, a)["recording"], _file(summary, b)["recording"]} == {
        "SAMPLE_Merge/a/SAMPLE_Merge/vehicle_tracks_000",
        "SAMPLE_Merge/b/SAMPLE_Merge/vehicle_tracks_000",
    }
    frames = pq.read_table(summary.out_dir / "frames.parquet")
    per_id = frames.group_by("interaction_id").aggregate([("frame_id", "count")])
    assert per_id.num_rows == len(ids)
    again = _ingest(tmp_path, tmp_path / "in")  # from the cache: the same ids
    assert again.report["files_reused_from_cache"] == 2
    again_ids = pq.read_table(again.out_dir / "interactions.parquet").column("interaction_id")
    assert sorted(again_ids.to_pylist()) == sorted(ids)


def test_an_identical_copy_under_another_folder_is_ingested_once(tmp_path: Path) -> None:
    a = _copy_merge(tmp_path / "in" / "a")
    b = _copy_merge(tmp_path / "in" / "b")
    result = CliRunner().invoke(app, ["ingest", str(tmp_path / "in"), "--out", str(tmp_path / "o")])
    assert result.exit_code == 0, result.output
    assert f"{b}: file: the same content as {a}" in result.output
    report = json.loads((tmp_path / "o" / "ingest_report.json").read_text())
    assert report["totals"]["interactions"] == 4 and report["totals"]["files_rejected"] == 1
    assert report["files"][0]["recording"] == "SAMPLE_Merge/vehicle_tracks_000"


# --- maps ---------------------------------------------------------------------------------


def test_a_map_id_beyond_int64_is_a_map_error_naming_file_and_element(tmp_path: Path) -> None:
    osm = tmp_path / "maps" / "SAMPLE_Merge.osm"
    osm.parent.mkdir()
    huge = "9" * 30
    osm.write_text(MERGE_MAP.read_text().replace('relation id="30000"', f'relation id="{huge}"'))
    with pytest.raises(MapError) as info:
        load_lanelet_map(osm)
    assert str(osm) in str(info.value) and f"relation {huge}" in str(info.value)
    summary = _ingest(tmp_path, _copy_merge(tmp_path / "in"), maps=osm.parent)
    assert summary.n_interactions == 4  # recorded paths instead
    assert any("map unusable" in m and "64-bit" in m for m in summary.messages)


def _map_variant(tmp_path: Path, change) -> Path:
    maps = tmp_path / "maps"
    maps.mkdir(exist_ok=True)
    (maps / "SAMPLE_Merge.osm").write_text(change(MERGE_MAP.read_text()))
    return maps


def _shift_lat(text: str) -> str:
    return re.sub(r'lat="([-0-9.e]+)"', lambda m: f'lat="{float(m.group(1)) + 45:.13f}"', text)


def _swap_bounds(text: str) -> str:
    return (
        text.replace('role="left"', 'role="L"')
        .replace('role="right"', 'role="left"')
        .replace('role="L"', 'role="right"')
    )


MAP_MISFITS = {
    "a map shifted by 45 degrees of latitude": (_shift_lat, "does not fit the tracks"),
    "another scenario's map": (
        lambda _: (SAMPLE / "maps" / "SAMPLE_RoundaboutEntry.osm").read_text(),
        "does not fit the tracks",
    ),
    "left and right bounds swapped": (_swap_bounds, "run against the traffic"),
}


@pytest.mark.parametrize("name", sorted(MAP_MISFITS))
def test_a_map_that_does_not_fit_the_tracks_is_warned_about(tmp_path: Path, name: str) -> None:
    change, words = MAP_MISFITS[name]
    csv = _copy_merge(tmp_path / "in")
    summary = _ingest(tmp_path, csv, maps=_map_variant(tmp_path, change))
    fit = _file(summary, csv)["map"]
    assert fit["rows_tested"] > 1000 and summary.report["totals"]["warnings"] == 1
    assert any(f"{csv}: warning:" in m and words in m for m in summary.messages)


def test_the_frames_on_the_map_are_counted_per_file_and_in_the_summary(tmp_path: Path) -> None:
    csv = _copy_merge(tmp_path / "in")
    result = CliRunner().invoke(
        app,
        ["ingest", str(csv), "--out", str(tmp_path / "o"), "--maps", str(SAMPLE / "maps")],
    )
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "o" / "ingest_report.json").read_text())
    fit = report["files"][0]["map"]
    assert fit["rows_tested"] == fit["rows_on_lanelet"] == fit["rows_along_lanelet"] > 1000
    assert report["totals"]["warnings"] == 0
    t = report["totals"]
    assert f"maps: {t['map_rows_on_lanelet']} of {t['map_rows_tested']} moving rows" in (
        result.output
    )


def test_a_maps_folder_without_the_scenarios_map_is_warned_about(tmp_path: Path) -> None:
    maps = tmp_path / "maps"
    maps.mkdir()
    shutil.copyfile(SAMPLE / "maps" / "SAMPLE_RoundaboutEntry.osm", maps / "Other.osm")
    summary = _ingest(tmp_path, _copy_merge(tmp_path / "in"), maps=maps)
    assert summary.report["warnings"] == [
        f"{maps}: no map SAMPLE_Merge.osm for scenario SAMPLE_Merge (1 file(s)): its cars "
        "keep their recorded paths"
    ]
    assert summary.messages[0].startswith("warning: ") and summary.report["totals"]["warnings"]


def _relation_bounds(text: str, relation: str) -> tuple[str, str]:
    block = re.search(rf'<relation id="{relation}".*?</relation>', text, re.S).group(0)
    left = re.search(r'ref="(\d+)" role="left"', block).group(1)
    right = re.search(r'ref="(\d+)" role="right"', block).group(1)
    return left, right


def test_a_lanelet_whose_left_bound_is_its_right_is_skipped_by_id(tmp_path: Path) -> None:
    text = MERGE_MAP.read_text()
    left, right = _relation_bounds(text, "30000")
    text = text.replace(f'ref="{right}" role="right"', f'ref="{left}" role="right"', 1)
    lmap = load_lanelet_map(_map_variant(tmp_path, lambda _: text) / "SAMPLE_Merge.osm")
    assert 30000 not in [ll.lanelet_id for ll in lmap.lanelets]
    assert len(lmap.warnings) == 1
    assert "relation 30000" in lmap.warnings[0] and "no width" in lmap.warnings[0]


def test_a_lanelet_whose_outline_crosses_itself_is_counted_and_noted(tmp_path: Path) -> None:
    text = MERGE_MAP.read_text()
    _, right = _relation_bounds(text, "30000")
    way = re.search(rf'<way id="{right}".*?</way>', text, re.S).group(0)
    refs = re.findall(r'<nd ref="(\d+)"', way)
    # the right bound's last node moved across the left bound: the outline crosses itself
    node = re.search(rf'<node id="{refs[-1]}"[^>]*>', text).group(0)
    lat = float(re.search(r'lat="([-0-9.e]+)"', node).group(1))
    moved = re.sub(r'lat="[-0-9.e]+"', f'lat="{lat + 0.0002:.13f}"', node)
    maps = _map_variant(tmp_path, lambda _: text.replace(node, moved))
    lmap = load_lanelet_map(maps / "SAMPLE_Merge.osm")
    assert 30000 in lmap.self_intersecting and 30000 in [ll.lanelet_id for ll in lmap.lanelets]
    csv = _copy_merge(tmp_path / "in")
    summary = _ingest(tmp_path, csv, maps=maps)
    assert 30000 in _file(summary, csv)["map"]["self_intersecting_lanelets"]
    assert any("crosses itself" in m and "30000" in m for m in summary.messages)


def test_the_sample_maps_have_no_degenerate_lanelet() -> None:
    for osm in sorted((SAMPLE / "maps").glob("*.osm")):
        lmap = load_lanelet_map(osm)
        assert lmap.warnings == () and lmap.self_intersecting == ()


# --- folders, links and files that cannot be read ------------------------------------------


def _deny(monkeypatch: pytest.MonkeyPatch, denied: Path, what: str) -> None:
    """``chmod 000`` on ``denied``; where that does not bind (root), the same refusal
    from the call the stage makes (``os.scandir`` for a folder, ``Path.open`` for a file)."""
    denied.chmod(0)
    if os.geteuid() != 0:
        return
    if what == "folder":
        real = os.scandir

        def scandir(path="."):
            if Path(path) == denied:
                raise PermissionError(13, "Permission denied", str(path))
            return real(path)

        monkeypatch.setattr(os, "scandir", scandir)
    else:
        real_open = Path.open

        def open_(self, *args, **kwargs):
            if self == denied:
                raise PermissionError(13, "Permission denied", str(self))
            return real_open(self, *args, **kwargs)

        monkeypatch.setattr(Path, "open", open_)


def test_unreadable_folders_and_broken_links_are_warned_and_counted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = tmp_path / "in"
    good = _copy_merge(root)
    locked = root / "locked"
    _copy_round(locked)
    (root / "SAMPLE_Merge" / "vehicle_tracks_009.csv").symlink_to(tmp_path / "nowhere.csv")
    (root / "SAMPLE_Merge" / "a.csv").symlink_to("b.csv")
    (root / "SAMPLE_Merge" / "b.csv").symlink_to("a.csv")
    _deny(monkeypatch, locked, "folder")
    try:
        result = CliRunner().invoke(app, ["ingest", str(root), "--out", str(tmp_path / "o")])
    finally:
        locked.chmod(0o755)
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "o" / "ingest_report.json").read_text())
    assert [f["path"] for f in report["files"]] == [str(good)]
    assert report["totals"]["warnings"] == len(report["warnings"]) == 4
    for words in (f"{locked}: cannot read the folder", "vehicle_tracks_009.csv: a symbolic link"):
        assert any(words in w for w in report["warnings"]), report["warnings"]
    assert sum("loop of links" in w for w in report["warnings"]) == 2
    assert result.output.count("warning: ") >= 4 and "4 warning(s)" in result.output


def test_an_unreadable_file_is_one_rejected_file_and_the_good_ones_are_kept(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    bad = _copy_merge(tmp_path / "in")
    good = _copy_round(tmp_path / "in")
    _deny(monkeypatch, bad, "file")
    runner = CliRunner()
    try:
        both = runner.invoke(app, ["ingest", str(tmp_path / "in"), "--out", str(tmp_path / "o")])
        alone = runner.invoke(app, ["ingest", str(bad), "--out", str(tmp_path / "o2")])
    finally:
        bad.chmod(0o644)
    assert both.exit_code == 0, both.output
    assert f"{bad}: file: cannot read (Permission denied)" in both.output
    assert "Errno" not in both.output and "Traceback" not in both.output
    report = json.loads((tmp_path / "o" / "ingest_report.json").read_text())
    files = {f["path"]: f for f in report["files"]}
    assert files[str(bad)]["status"] == "rejected" and files[str(good)]["rows_kept"] == ROUND_ROWS
    assert alone.exit_code == 1, alone.output
    assert f"{bad}: file: cannot read (Permission denied)" in alone.output


# --- velocities that contradict the positions ----------------------------------------------


def test_a_zero_velocity_while_the_car_moves_is_flagged_and_counted(tmp_path: Path) -> None:
    rows = synthetic_rows()
    fields = [r.split(",") for r in rows]
    for f in fields:
        if f[0] == "1":
            f[6] = f[7] = "0"  # vx = vy = 0 while x grows by 0.6 m a frame (6 m/s)
    path = write_csv(tmp_path / "SYN" / "vehicle_tracks_000.csv", [",".join(f) for f in fields])
    summary = _ingest(tmp_path, path)
    rep = _file(summary, path)
    reason = "recorded velocity differs from the positions' change"
    assert rep["rows_flagged"] == {reason: 80} and rep["tracks_flagged"] == {reason: 1}
    assert rep["rows_kept"] == 240  # flagged, not rejected
    assert summary.report["totals"]["rows_flagged"] == 80
    assert summary.report["tracks_flagged_by_reason"] == {reason: 1}
    assert any(f"{path}: warning: 80 row(s) of 1 track(s)" in m for m in summary.messages)


def test_recordings_whose_velocity_matches_their_positions_are_not_flagged(
    tmp_path: Path,
) -> None:
    summary = _ingest(tmp_path, _copy_merge(tmp_path / "in"), _copy_round(tmp_path / "in"))
    assert summary.report["totals"]["rows_flagged"] == 0
    assert summary.report["totals"]["warnings"] == 0


# --- extreme but accepted values ------------------------------------------------------------


def _float_values(table: pa.Table) -> list[np.ndarray]:
    out = []
    for column in table.columns:
        kind = column.type
        if pa.types.is_list(kind) or pa.types.is_large_list(kind):
            column = pa.chunked_array([c.flatten() for c in column.chunks], kind.value_type)
            kind = kind.value_type
        if pa.types.is_floating(kind):
            out.append(column.drop_null().to_numpy())
    return out


def test_extreme_but_accepted_values_reach_no_output_as_nan(tmp_path: Path) -> None:
    """Positions near the 1e7 m bound, sizes at both ends of their bounds, headings at
    4 pi, a speed near the bound: every float in every output is finite (null PETs are
    nulls, not NaN)."""
    ic = Config().ingest
    x0 = ic.max_abs_position_m - 2000.0
    rows = []
    cars = [  # x, y, heading, speed, length, width
        (x0, -x0, 0.0, 6.0, ic.max_length_m, ic.max_width_m),
        (x0 - 9.0, -x0, 0.0, 6.0, ic.min_length_m, ic.min_width_m),
        (x0 + 30.0, -x0 - 25.0, math.pi / 2, 5.0, ic.max_length_m, ic.min_width_m),
        (x0 - 400.0, -x0 + 3.0, 0.0, 0.95 * ic.max_speed_mps, ic.min_length_m, ic.max_width_m),
    ]
    for track, (x, y, heading, speed, length, width) in enumerate(cars, start=1):
        psi = heading - 4 * math.pi + 1e-4  # |psi| just inside 4 pi, the same direction
        for f in range(1, 81):
            t = (f - 1) * 0.1
            px, py = x + speed * t * math.cos(heading), y + speed * t * math.sin(heading)
            vx, vy = speed * math.cos(heading), speed * math.sin(heading)
            rows.append(
                f"{track},{f},{100 * f},car,{px:.3f},{py:.3f},{vx:.4f},{vy:.4f},"
                f"{psi:.6f},{length:g},{width:g}"
            )
    path = write_csv(tmp_path / "SYN" / "vehicle_tracks_000.csv", rows)
    summary = _ingest(tmp_path, path)
    rep = _file(summary, path)
    assert rep["rows_kept"] == 320 and not rep["rows_rejected"]
    assert summary.n_interactions > 0
    out = summary.out_dir
    for name in ("interactions.parquet", "frames.parquet", "reference_paths.parquet"):
        table = pq.read_table(out / name)
        assert table.num_rows > 0, name
        for values in _float_values(table):
            assert np.isfinite(values).all(), name
