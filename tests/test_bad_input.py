"""A corpus of malformed inputs, each written here: one clear message naming the file, the
place and the problem; the good parts kept; every rejection counted; documented exit codes;
never a traceback."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from bayesbrt_cli.cli import app
from bayesbrt_cli.config import Config
from bayesbrt_cli.datasets.interaction.reader import read_track_file
from bayesbrt_cli.errors import InputError, NothingUsableError
from bayesbrt_cli.stages.ingest import ingest

from .conftest import HEADER, synthetic_rows, write_csv

N_ROWS = 240  # synthetic_rows(): three cars x 80 frames


def _replace_field(row: str, index: int, value: str) -> str:
    fields = row.split(",")
    fields[index] = value
    return ",".join(fields)


def _run_ingest(tmp_path: Path, *inputs: Path, maps: Path | None = None):
    return ingest(list(inputs), tmp_path / "out", Config(), maps_dir=maps, progress=False)


def _report_for(summary, path: Path) -> dict:
    return next(f for f in summary.report["files"] if f["path"] == str(path))


# --- files that cannot be used at all -------------------------------------------------

UNUSABLE = {
    "empty file": (b"", "empty file"),
    "header only": ((HEADER + "\n").encode(), "header only"),
    "binary garbage": (bytes(range(256)) * 20, "binary content"),
    "wrong delimiter": (
        (
            HEADER.replace(",", ";")
            + "\n"
            + "\n".join(r.replace(",", ";") for r in synthetic_rows(5))
        ).encode(),
        "wrong delimiter",
    ),
    "missing column": (
        (
            b"track_id,frame_id,timestamp_ms,agent_type,x,y,vx,psi_rad,length,width\n1,1,100,car,1,2,3,0,4,2\n"
        ),
        "missing column(s) vy",
    ),
    "wrong header": (
        (HEADER.replace("track_id", "trackid") + "\n" + "\n".join(synthetic_rows(5))).encode(),
        "missing column(s) track_id",
    ),
}


@pytest.mark.parametrize("case", sorted(UNUSABLE))
def test_unusable_file_is_rejected_with_one_message_naming_it(tmp_path: Path, case: str) -> None:
    content, expected = UNUSABLE[case]
    path = tmp_path / "bad" / "vehicle_tracks_000.csv"
    path.parent.mkdir()
    path.write_bytes(content)
    with pytest.raises(InputError) as info:
        read_track_file(path)
    assert str(path) in str(info.value)
    assert expected in str(info.value)
    # through the stage: nothing usable -> NothingUsableError, report still written
    with pytest.raises(NothingUsableError):
        _run_ingest(tmp_path, path)
    report = json.loads((tmp_path / "out" / "ingest_report.json").read_text())
    assert report["files"][0]["status"] == "rejected"
    assert expected in report["files"][0]["error"]


def test_bad_file_beside_a_good_one_loses_nothing_of_the_good_one(
    tmp_path: Path, good_csv: Path
) -> None:
    bad = tmp_path / "other" / "vehicle_tracks_001.csv"
    bad.parent.mkdir()
    bad.write_bytes(b"\x00\x01garbage")
    summary = _run_ingest(tmp_path, good_csv, bad)
    assert _report_for(summary, good_csv)["rows_kept"] == N_ROWS
    assert _report_for(summary, bad)["status"] == "rejected"
    assert summary.n_interactions > 0
    assert any(str(bad) in m and "binary" in m for m in summary.messages)


# --- bad rows: rejected and counted, the rest kept -------------------------------------


def _corrupt(rows: list[str], index: int, new: str | None) -> list[str]:
    rows = list(rows)
    if new is None:
        del rows[index]
    else:
        rows[index] = new
    return rows


def _row_cases() -> dict:
    rows = synthetic_rows()
    # data row i is on line i + 2
    return {
        "non-numeric value": (
            _corrupt(rows, 3, _replace_field(rows[3], 4, "abc")),
            1,
            "line 5",
            "column x",
        ),
        "NaN value": (_corrupt(rows, 10, _replace_field(rows[10], 5, "nan")), 1, "line 12", "NaN"),
        "inf value": (
            _corrupt(rows, 11, _replace_field(rows[11], 6, "inf")),
            1,
            "line 13",
            "infinite",
        ),
        "empty value": (_corrupt(rows, 12, _replace_field(rows[12], 7, "")), 1, "line 14", "empty"),
        "extra field in a row": (
            _corrupt(rows, 20, rows[20] + ",9"),
            1,
            "line 22",
            "expected 11 fields, got 12",
        ),
        "missing field in a row": (
            _corrupt(rows, 21, rows[21].rsplit(",", 1)[0]),
            1,
            "line 23",
            "got 10",
        ),
        "duplicated (track, frame) row": (
            rows[:31] + [rows[30]] + rows[31:],
            1,
            "line 33",
            "duplicated",
        ),
        "negative timestamp": (
            _corrupt(rows, 5, _replace_field(rows[5], 2, "-600")),
            1,
            "line 7",
            "negative",
        ),
        "non-monotonic timestamp": (
            _corrupt(rows, 6, _replace_field(rows[6], 2, "100")),
            1,
            "line 8",
            "timestamp",
        ),
        "non-integer track id": (
            _corrupt(rows, 7, _replace_field(rows[7], 0, "1.5")),
            1,
            "line 9",
            "track_id",
        ),
        "not a vehicle": (
            _corrupt(rows, 8, _replace_field(rows[8], 3, "pedestrian")),
            1,
            "line 10",
            "not a car",
        ),
        "non-positive size": (
            _corrupt(rows, 9, _replace_field(rows[9], 9, "0")),
            1,
            "line 11",
            "length or width",
        ),
    }


ROW_CASES = _row_cases()


@pytest.mark.parametrize("case", sorted(ROW_CASES))
def test_bad_row_is_rejected_counted_and_named_while_the_rest_is_kept(
    tmp_path: Path, case: str
) -> None:
    rows, n_bad, place, words = ROW_CASES[case]
    path = write_csv(tmp_path / "SYN" / "vehicle_tracks_000.csv", rows)
    result = read_track_file(path)
    assert result.rejected_row_count == n_bad
    assert result.rows_kept == len(rows) - n_bad
    listed = [r for r in result.rejections if r.place == place]
    assert listed, f"no rejection at {place}: {[r.place for r in result.rejections]}"
    assert words.lower() in listed[0].message.lower()
    summary = _run_ingest(tmp_path, path)
    rep = _report_for(summary, path)
    assert sum(rep["rows_rejected"].values()) >= n_bad
    assert rep["rows_kept"] + sum(rep["rows_rejected"].values()) == rep["rows_read"] == len(rows)
    assert summary.n_interactions > 0
    assert any(str(path) in m and place in m for m in summary.messages)


def test_unsorted_rows_are_sorted_and_all_kept(tmp_path: Path) -> None:
    rows = synthetic_rows()
    shuffled = rows[::-1]
    path = write_csv(tmp_path / "SYN" / "vehicle_tracks_000.csv", shuffled)
    result = read_track_file(path)
    assert result.rows_kept == len(rows) and result.rejected_row_count == 0
    assert any("sorted" in n for n in result.notes)
    assert (result.table.frame_id[:80] == list(range(1, 81))).all()


def test_frame_gap_keeps_the_longest_contiguous_run_and_counts_the_rest(tmp_path: Path) -> None:
    rows = synthetic_rows()
    rows = rows[:60] + rows[65:]  # track 1 loses frames 61-65: runs of 60 and 15 frames
    path = write_csv(tmp_path / "SYN" / "vehicle_tracks_000.csv", rows)
    summary = _run_ingest(tmp_path, path)
    rep = _report_for(summary, path)
    assert rep["rows_rejected"] == {"frame gap": 15}
    assert rep["rows_kept"] == len(rows) - 15
    assert any("frame gap" in m for m in summary.messages)


def test_bom_and_extra_columns_are_accepted_with_a_note(tmp_path: Path) -> None:
    rows = [r + ",x" for r in synthetic_rows()]
    path = tmp_path / "SYN" / "vehicle_tracks_000.csv"
    path.parent.mkdir()
    path.write_bytes(b"\xef\xbb\xbf" + ("\n".join([HEADER + ",comment", *rows]) + "\n").encode())
    result = read_track_file(path)
    assert result.rows_kept == N_ROWS
    assert any("byte-order mark" in n for n in result.notes)
    assert any("extra column" in n and "comment" in n for n in result.notes)


def test_case_file_with_recorded_rows_mixed_in_rejects_the_short_rows(tmp_path: Path) -> None:
    rows = synthetic_rows(40)
    mixed = [f"1,{r}" for r in rows[:60]] + rows[60:]  # the tail lacks case_id
    path = write_csv(tmp_path / "SYN_Follow_val.csv", mixed, header="case_id," + HEADER)
    result = read_track_file(path)
    assert result.layout == "cases" and result.scenario == "SYN_Follow"
    assert result.rejected_row_counts["wrong number of fields"] == 60
    assert result.rows_kept == 60
    assert result.rejections[0].place == "line 62"


def test_case_file_and_recorded_file_of_one_scenario_never_pair_across_files(
    tmp_path: Path, good_csv: Path
) -> None:
    cases = write_csv(
        tmp_path / "SYN_Follow_val.csv",
        [f"{1.0},{r}" for r in synthetic_rows(40)],
        header="case_id," + HEADER,
    )
    summary = _run_ingest(tmp_path, good_csv, cases)
    table = pq.read_table(tmp_path / "out" / "interactions.parquet").to_pandas()
    assert set(table["source_file"]) == {str(good_csv), str(cases)}
    for _, group in table.groupby("source_file"):
        assert group["case_id"].nunique() == 1
    assert _report_for(summary, cases)["layout"] == "cases"


def test_pedestrian_file_is_recognised_and_not_paired(tmp_path: Path, good_csv: Path) -> None:
    ped = tmp_path / "SYN_Follow" / "pedestrian_tracks_000.csv"
    ped.write_text(
        "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy\n"
        + "\n".join(
            f"P{k},{f},{100 * f},pedestrian,{1000 + f * 0.1},{1001},{1.0},0"
            for k in (1, 2)
            for f in range(1, 30)
        )
        + "\n"
    )
    summary = _run_ingest(tmp_path, good_csv.parent)
    rep = _report_for(summary, ped)
    assert rep["status"] == "not_paired" and rep["pedestrian_tracks"] == 2
    assert any("pedestrian" in m and "not paired" in m for m in summary.messages)


def test_heading_flipped_track_is_corrected_and_counted(tmp_path: Path) -> None:
    rows = synthetic_rows()
    flipped = [_replace_field(r, 8, "3.142") if r.startswith("2,") else r for r in rows]
    path = write_csv(tmp_path / "SYN" / "vehicle_tracks_000.csv", flipped)
    summary = _run_ingest(tmp_path, path)
    rep = _report_for(summary, path)
    assert rep["tracks_corrected"] == {"full flip": 1}
    frames = pq.read_table(tmp_path / "out" / "frames.parquet").to_pandas()
    two = frames[frames["interaction_id"].str.endswith("/2-1")]
    assert len(two) and (np.cos(two["robot_psi_rad"]) > 0.9999).all()  # drives along +x again


def test_reversing_track_is_rejected_and_counted(tmp_path: Path) -> None:
    rows = synthetic_rows()
    # track 3 drives backwards for its second half: psi stays, velocity turns around smoothly
    out = []
    for r in rows:
        f = r.split(",")
        if f[0] == "3" and int(f[1]) > 40:
            f[7] = f"{-float(f[7]):.3f}"
        out.append(",".join(f))
    path = write_csv(tmp_path / "SYN" / "vehicle_tracks_000.csv", out)
    summary = _run_ingest(tmp_path, path)
    rep = _report_for(summary, path)
    assert rep["tracks_rejected"] == {"heading opposite to velocity while moving": 1}
    assert rep["tracks_kept"] == 2
    assert rep["rows_rejected"]["track rejected: heading opposite to velocity"] == 80


# --- maps -----------------------------------------------------------------------------

BOMB = """<?xml version="1.0"?>
<!DOCTYPE osm [
 <!ENTITY a "aaaaaaaaaa">
 <!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">
 <!ENTITY c "&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;">
 <!ENTITY d "&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;">
]>
<osm version="0.6"><node id="1" lat="0" lon="0"><tag k="x" v="&d;"/></node></osm>
"""


def test_entity_bomb_map_is_refused_and_tracks_fall_back_to_recorded_paths(
    tmp_path: Path, good_csv: Path
) -> None:
    maps = tmp_path / "maps"
    maps.mkdir()
    (maps / "SYN_Follow.osm").write_text(BOMB)
    summary = _run_ingest(tmp_path, good_csv, maps=maps)
    rep = _report_for(summary, good_csv)
    assert "entity" in rep["map"]["error"]
    assert str(maps / "SYN_Follow.osm") in rep["map"]["error"]
    table = pq.read_table(tmp_path / "out" / "interactions.parquet").to_pandas()
    assert (table["robot_path_source"] == "recorded").all()


def test_map_with_dangling_references_keeps_its_good_lanelets_and_warns(
    tmp_path: Path, good_csv: Path
) -> None:
    from bayesbrt_cli.interaction.lanelet_map import local_to_latlon

    def node(i: int, x: float, y: float) -> str:
        lat, lon = local_to_latlon(x, y)
        return f'<node id="{i}" lat="{float(lat):.11f}" lon="{float(lon):.11f}"/>'

    nodes = [node(1, 950, 1002), node(2, 1100, 1002), node(3, 950, 998), node(4, 1100, 998)]
    osm = f"""<?xml version="1.0"?>
<osm version="0.6" generator="lanelet2">
{chr(10).join(nodes)}
<way id="10"><nd ref="1"/><nd ref="2"/></way>
<way id="11"><nd ref="3"/><nd ref="4"/></way>
<way id="12"><nd ref="3"/><nd ref="999"/></way>
<relation id="100"><member type="way" ref="10" role="left"/><member type="way" ref="11" role="right"/><tag k="type" v="lanelet"/></relation>
<relation id="101"><member type="way" ref="10" role="left"/><member type="way" ref="77" role="right"/><tag k="type" v="lanelet"/></relation>
</osm>
"""
    maps = tmp_path / "maps"
    maps.mkdir()
    (maps / "SYN_Follow.osm").write_text(osm)
    summary = _run_ingest(tmp_path, good_csv, maps=maps)
    rep = _report_for(summary, good_csv)
    assert rep["map"]["lanelets"] == 1
    warnings = " ".join(rep["map"]["warnings"])
    assert "way 12" in warnings and "relation 101" in warnings
    table = pq.read_table(tmp_path / "out" / "interactions.parquet").to_pandas()
    along_x = table[table["robot_track_id"].isin([1, 2]) & table["human_track_id"].isin([1, 2])]
    assert (along_x["robot_path_source"] == "map").all()


# --- the command line -------------------------------------------------------------------


@pytest.mark.parametrize("case", ["empty file", "binary garbage", "wrong delimiter"])
def test_cli_exits_1_with_one_line_and_no_traceback_when_nothing_is_usable(
    tmp_path: Path, case: str
) -> None:
    path = tmp_path / "bad" / "vehicle_tracks_000.csv"
    path.parent.mkdir()
    path.write_bytes(UNUSABLE[case][0])
    result = CliRunner().invoke(app, ["ingest", str(path), "--out", str(tmp_path / "o"), "--quiet"])
    assert result.exit_code == 1
    assert "Traceback" not in result.output
    assert str(path) in result.output and UNUSABLE[case][1] in result.output


def test_cli_exits_0_when_part_of_the_input_is_usable(tmp_path: Path, good_csv: Path) -> None:
    bad = tmp_path / "x" / "vehicle_tracks_009.csv"
    bad.parent.mkdir()
    bad.write_text("")
    result = CliRunner().invoke(
        app, ["ingest", str(good_csv), str(bad), "--out", str(tmp_path / "o"), "--quiet"]
    )
    assert result.exit_code == 0, result.output
    assert "empty file" in result.output and "interactions" in result.output


@pytest.mark.parametrize(
    "args",
    [
        ["ingest", "/definitely/not/here", "--out", "o"],
        ["ingest", "--out", "o"],
        ["ingest", ".", "--out", "o", "--config", "/no/such.toml"],
        ["no-such-command"],
    ],
)
def test_cli_usage_errors_exit_2_without_traceback(tmp_path: Path, args: list[str]) -> None:
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output


def test_invalid_config_values_are_usage_errors_quoting_the_value(
    tmp_path: Path, good_csv: Path
) -> None:
    cfg = tmp_path / "bad.toml"
    for text, quoted in (
        ("[ingest]\nmin_overlap_s = -4\n", "-4"),
        ("[ingest]\nno_such_key = 1\n", "no_such_key"),
        ("[nonsense]\n", "nonsense"),
        ("[ingest\n", "invalid TOML"),
        ('[ingest]\npair_rule = "random"\n', "'random'"),
    ):
        cfg.write_text(text)
        result = CliRunner().invoke(
            app, ["ingest", str(good_csv), "--out", str(tmp_path / "o"), "--config", str(cfg)]
        )
        assert result.exit_code == 2, (text, result.output)
        assert quoted in result.output and str(cfg) in result.output
        assert "Traceback" not in result.output


def test_commands_without_their_arguments_exit_2_with_the_usage() -> None:
    for command in ("replay", "report", "run"):
        result = CliRunner().invoke(app, [command])
        assert result.exit_code == 2, (command, result.output)
        assert "Usage" in result.output and "Traceback" not in result.output


def test_blank_lines_do_not_shift_the_line_numbers_of_bad_rows(tmp_path: Path) -> None:
    rows = synthetic_rows()
    rows = rows[:10] + [""] + rows[10:]  # a blank line 12; the bad row below is on line 17
    rows[15] = _replace_field(rows[15], 4, "oops")
    path = write_csv(tmp_path / "SYN" / "vehicle_tracks_000.csv", rows)
    result = read_track_file(path)
    assert [r.place for r in result.rejections] == ["line 17"]
    assert result.rows_kept == N_ROWS - 1
