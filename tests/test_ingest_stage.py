"""The ingest stage on generated data: resuming, parallel files, atomic outputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest

from bayesbrt_cli.config import Config
from bayesbrt_cli.stages.ingest import ingest

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"


def _ingest(out: Path, n_jobs: int = 1, paths=None):
    return ingest(
        paths or [SAMPLE / "recorded_trackfiles"],
        out,
        Config(),
        maps_dir=SAMPLE / "maps",
        n_jobs=n_jobs,
        progress=False,
    )


def _tables(out: Path) -> dict[str, pd.DataFrame]:
    frames = (
        pd.read_parquet(out / "frames.parquet")
        .sort_values(["interaction_id", "frame_id"])
        .reset_index(drop=True)
    )
    return {
        "interactions": pd.read_parquet(out / "interactions.parquet"),
        "frames": frames,
        "paths": pd.read_parquet(out / "reference_paths.parquet"),
    }


def _assert_same(a: dict, b: dict) -> None:
    for name in a:
        pd.testing.assert_frame_equal(a[name], b[name], check_exact=True)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = tmp_path_factory.mktemp("ref")
    _ingest(out)
    return _tables(out)


def test_parallel_files_give_identical_tables(tmp_path: Path, reference: dict) -> None:
    _ingest(tmp_path / "o", n_jobs=2)
    _assert_same(_tables(tmp_path / "o"), reference)


def test_an_interrupted_run_resumes_with_only_the_unfinished_file_and_the_same_tables(
    tmp_path: Path, reference: dict
) -> None:
    out = tmp_path / "o"
    _ingest(out)
    parts = sorted((out / "_parts").iterdir())
    assert len(parts) == 2
    # as if killed while the second file was being written: its report (written last) is
    # missing and a temporary file lies around
    (parts[1] / "report.json").unlink()
    (parts[1] / ".frames.parquet.tmp-999").write_bytes(b"half")
    (out / "interactions.parquet").unlink()
    summary = _ingest(out)
    assert summary.report["files_reused_from_cache"] == 1
    _assert_same(_tables(out), reference)


def test_a_damaged_cache_part_is_redone_not_trusted(tmp_path: Path, reference: dict) -> None:
    out = tmp_path / "o"
    _ingest(out)
    part = sorted((out / "_parts").iterdir())[0]
    (part / "interactions.arrow").write_bytes(b"not arrow")
    summary = _ingest(out)
    assert summary.report["files_reused_from_cache"] == 1
    _assert_same(_tables(out), reference)


def test_changing_the_inputs_leaves_no_stale_frames(tmp_path: Path) -> None:
    out = tmp_path / "o"
    _ingest(out)
    one = SAMPLE / "recorded_trackfiles" / "SAMPLE_Merge"
    _ingest(out, paths=[one])
    frames = pd.read_parquet(out / "frames.parquet")
    assert set(frames["interaction_id"].str.split("/").str[0]) == {"SAMPLE_Merge"}
    assert len(list((out / "frames.parquet").glob("*.parquet"))) == 1


def test_a_different_config_does_not_reuse_parts(tmp_path: Path) -> None:
    out = tmp_path / "o"
    _ingest(out)
    cfg = Config()
    import dataclasses

    other = dataclasses.replace(
        cfg, ingest=dataclasses.replace(cfg.ingest, max_closest_distance_m=5.0)
    )
    summary = ingest(
        [SAMPLE / "recorded_trackfiles"], out, other, maps_dir=SAMPLE / "maps", progress=False
    )
    assert summary.report["files_reused_from_cache"] == 0
    meta = pq.read_schema(out / "interactions.parquet").metadata
    assert meta[b"config_hash"].decode() == other.section_hash("vehicle", "ingest")
    assert (pd.read_parquet(out / "interactions.parquet")["min_distance_m"] <= 5.0).all()


def test_one_per_pair_keeps_the_lower_id_as_robot(tmp_path: Path, reference: dict) -> None:
    import dataclasses

    cfg = Config()
    one = dataclasses.replace(
        cfg, ingest=dataclasses.replace(cfg.ingest, pair_rule="lower_id_robot")
    )
    ingest(
        [SAMPLE / "recorded_trackfiles"],
        tmp_path / "o",
        one,
        maps_dir=SAMPLE / "maps",
        progress=False,
    )
    table = pd.read_parquet(tmp_path / "o" / "interactions.parquet")
    both = reference["interactions"]
    assert (table["robot_track_id"] < table["human_track_id"]).all()
    assert len(table) == (both["robot_track_id"] < both["human_track_id"]).sum()


def test_no_output_is_left_half_written(tmp_path: Path) -> None:
    out = tmp_path / "o"
    _ingest(out)
    leftovers = [p for p in out.rglob("*") if ".tmp-" in p.name]
    assert leftovers == []
    report = json.loads((out / "ingest_report.json").read_text())
    assert report["totals"]["files"] == 2


def test_frames_keep_the_window_and_two_seconds_of_context(reference: dict) -> None:
    frames, inter = reference["frames"], reference["interactions"]
    for _, row in inter.iterrows():
        f = frames[frames["interaction_id"] == row["interaction_id"]]
        w = f[f["in_window"]]
        assert w["time_s"].min() == pytest.approx(row["start_time_s"])
        assert w["time_s"].max() == pytest.approx(row["end_time_s"])
        assert (
            f["time_s"].min() >= max(row["overlap_start_time_s"], row["start_time_s"] - 2.0) - 1e-9
        )
        assert f["time_s"].max() <= min(row["overlap_end_time_s"], row["end_time_s"] + 2.0) + 1e-9
        assert len(f) == row["n_frames"]
        assert (f["frame_id"].diff().dropna() == 1).all()


def test_shutil_copy_of_the_output_folder_is_self_contained(tmp_path: Path) -> None:
    out = tmp_path / "o"
    _ingest(out)
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    shutil.rmtree(out)
    assert len(pd.read_parquet(copy / "frames.parquet")) > 0


def test_a_single_file_frames_table_in_the_output_folder_is_replaced(
    tmp_path: Path, reference: dict
) -> None:
    out = tmp_path / "o"
    out.mkdir()
    (out / "frames.parquet").write_bytes(b"an older single-file frames table")
    _ingest(out)
    _assert_same(_tables(out), reference)


def test_a_worker_without_threads_writes_the_same_frame_files(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from bayesbrt_cli.formats.ingest import read_arrow
    from bayesbrt_cli.interaction import transform
    from bayesbrt_cli.stages import ingest as stage

    # small row groups: several chunks dealt round-robin to the two files of a part
    monkeypatch.setattr(transform, "FRAME_ROWS_PER_GROUP", 100)
    csv = SAMPLE / "recorded_trackfiles" / "SAMPLE_Merge" / "vehicle_tracks_000.csv"
    tables = {}
    for threads in (True, False):
        out = tmp_path / str(threads)
        part_dir, report = stage.run_one_file(csv, Config(), None, out, out / "part", threads)
        assert len(report["_frames_files"]) == 2
        # a part's frame files lie in its own folder (each published generation links them)
        tables[threads] = [pq.read_table(part_dir / name) for name in report["_frames_files"]]
        assert pq.ParquetFile(part_dir / report["_frames_files"][0]).num_row_groups > 1
        assert read_arrow(out / "part" / "interactions.arrow").num_rows > 0
    for a, b in zip(tables[True], tables[False], strict=True):
        assert a.equals(b, check_metadata=True)


def test_small_passes_and_threads_give_the_same_tables(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The map projection's passes (on two threads) and the domain scan's chunks (likewise)
    change nothing: each file alone in this process, as a single large recording runs."""
    from bayesbrt_cli.interaction import pairs, transform

    files = sorted((SAMPLE / "recorded_trackfiles").rglob("*.csv"))
    for k, csv in enumerate(files):
        _ingest(tmp_path / f"whole{k}", paths=[csv])
    monkeypatch.setattr(transform, "PROJECTED_ROWS_PER_PASS", 97)
    real_find = pairs.find_interactions
    chunked = []

    def find_in_small_chunks(*args, **kwargs):
        chunked.append(kwargs.get("n_threads"))
        return real_find(*args, **{**kwargs, "max_rows_per_chunk": 300})

    monkeypatch.setattr(transform, "find_interactions", find_in_small_chunks)
    for k, csv in enumerate(files):
        _ingest(tmp_path / f"passes{k}", paths=[csv])
        _assert_same(_tables(tmp_path / f"passes{k}"), _tables(tmp_path / f"whole{k}"))
    assert len(chunked) == len(files) and all(n == 2 for n in chunked)


def test_worker_count_follows_n_jobs_and_the_number_of_files() -> None:
    import os

    from bayesbrt_cli.errors import UsageError
    from bayesbrt_cli.processes import worker_count

    assert worker_count(1, 10) == 1
    assert worker_count(2, 10) == min(2, os.cpu_count() or 1)  # capped by the cores
    assert worker_count(4, 1) == 1
    assert worker_count(-1, 1000) == (os.cpu_count() or 1)
    with pytest.raises(UsageError):
        worker_count(0, 3)


def test_workers_are_spawned_not_forked_once_jax_is_loaded(monkeypatch) -> None:
    import sys
    import types

    from bayesbrt_cli.processes import worker_pool

    monkeypatch.delitem(sys.modules, "jax", raising=False)
    pool = worker_pool(1)
    expected = "fork" if sys.platform.startswith("linux") else "spawn"
    assert pool._mp_context.get_start_method() == expected
    pool.shutdown()
    monkeypatch.setitem(sys.modules, "jax", types.ModuleType("jax"))
    pool = worker_pool(1)
    assert pool._mp_context.get_start_method() == "spawn"  # JAX's threads: no fork
    pool.shutdown()
