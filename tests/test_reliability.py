"""What a reader of an output folder can rely on (docs/RELIABILITY.md), on generated data:
reruns that fail, crash, are killed or run out of disk never destroy the previous good
output; a reader sees the old complete set or the new one, never a mix; the tool deletes
only what it wrote; bad options are refused before any work; workers die with their
parent."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from bayesbrt_cli.cli import app
from bayesbrt_cli.config import Config
from bayesbrt_cli.errors import NothingUsableError, OutputError, UsageError
from bayesbrt_cli.formats import files
from bayesbrt_cli.stages.ingest import ingest

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"
MERGE = SAMPLE / "recorded_trackfiles" / "SAMPLE_Merge"
ROUNDABOUT = SAMPLE / "recorded_trackfiles" / "SAMPLE_RoundaboutEntry"
POSIX = pytest.mark.skipif(os.name != "posix", reason="symlinks, signals and rlimits are POSIX")


def _ingest(out: Path, paths: list[Path], **kw):
    return ingest(paths, out, Config(), maps_dir=SAMPLE / "maps", progress=False, **kw)


def _snapshot(out: Path) -> dict:
    """The published tables as plain data (what a reader of OUT sees)."""
    return {
        "interactions": pd.read_parquet(out / "interactions.parquet"),
        "frames": pd.read_parquet(out / "frames.parquet"),
        "paths": pd.read_parquet(out / "reference_paths.parquet"),
        "report": json.loads((out / "ingest_report.json").read_text())["totals"],
    }


def _assert_same(a: dict, b: dict) -> None:
    for name in ("interactions", "frames", "paths"):
        pd.testing.assert_frame_equal(a[name], b[name], check_exact=True)
    assert a["report"] == b["report"]


def _consistent(out: Path) -> None:
    """The tables of OUT belong together: every frame's interaction is listed, once."""
    snap = _snapshot(out)
    ids = set(snap["interactions"]["interaction_id"])
    assert set(snap["frames"]["interaction_id"]) == ids
    assert not snap["frames"].duplicated(["interaction_id", "frame_id"]).any()
    assert snap["report"]["interactions"] == len(ids)


def _unusable_inputs(folder: Path) -> list[Path]:
    folder.mkdir()
    (folder / "empty.csv").write_bytes(b"")
    (folder / "wrong.csv").write_text("a,b,c\n1,2,3\n")
    return [folder]


@POSIX
def test_a_rerun_with_nothing_usable_leaves_the_previous_output_as_it_was(tmp_path: Path) -> None:
    out = tmp_path / "out"
    _ingest(out, [SAMPLE / "recorded_trackfiles"])
    before = _snapshot(out)
    assert len(before["interactions"]) == 10
    with pytest.raises(NothingUsableError, match="previous output is kept"):
        _ingest(out, _unusable_inputs(tmp_path / "bad"))
    _assert_same(_snapshot(out), before)
    failed = json.loads((out / "ingest_report.failed.json").read_text())
    assert failed["totals"]["files_rejected"] == 2
    # a later good run supersedes the failed run's report
    _ingest(out, [MERGE])
    assert not (out / "ingest_report.failed.json").exists()
    _consistent(out)


@POSIX
def test_a_crash_while_combining_leaves_the_old_set_and_no_duplicated_frames(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from bayesbrt_cli.stages import ingest as stage

    out = tmp_path / "out"
    _ingest(out, [SAMPLE / "recorded_trackfiles"])
    before = _snapshot(out)

    def crash(*args, **kwargs):
        raise RuntimeError("crash while writing the tables")

    monkeypatch.setattr(stage, "_combine", crash)
    with pytest.raises(RuntimeError):
        _ingest(out, [MERGE])
    _assert_same(_snapshot(out), before)
    assert not [p for p in (out / files.GENERATIONS_FOLDER).iterdir() if p.name.startswith(".")]
    monkeypatch.undo()
    _ingest(out, [MERGE])
    _consistent(out)
    assert set(_snapshot(out)["interactions"]["scenario"]) == {"SAMPLE_Merge"}


_KILL_AT = textwrap.dedent(
    """
    import os, signal, sys
    from pathlib import Path
    from bayesbrt_cli.formats import files
    from bayesbrt_cli.config import Config
    from bayesbrt_cli.stages import ingest as stage

    where, out, inputs, maps = sys.argv[1], Path(sys.argv[2]), sys.argv[3], sys.argv[4]
    publish = files.publish_generation

    def killed(folder, staged, names, owned, keep=2):
        if where == "before-switch":
            os.kill(os.getpid(), signal.SIGKILL)
        published = publish(folder, staged, names, owned, keep=10)
        os.kill(os.getpid(), signal.SIGKILL)  # after the switch, before the old ones go

    stage.publish_generation = killed
    stage.ingest([inputs], out, Config(), maps_dir=maps, progress=False)
    """
)


@POSIX
@pytest.mark.parametrize("where", ["before-switch", "after-switch"])
def test_a_kill_9_at_any_point_leaves_a_complete_set_and_the_next_run_tidies(
    tmp_path: Path, where: str
) -> None:
    out = tmp_path / "out"
    _ingest(out, [SAMPLE / "recorded_trackfiles"])
    before = _snapshot(out)
    done = subprocess.run(
        [sys.executable, "-c", _KILL_AT, where, str(out), str(MERGE), str(SAMPLE / "maps")],
        cwd=REPO,
        capture_output=True,
        timeout=120,
    )
    assert done.returncode == -signal.SIGKILL, done.stderr.decode()
    _consistent(out)
    after = _snapshot(out)
    if where == "before-switch":
        _assert_same(after, before)
        leftovers = [p for p in (out / files.GENERATIONS_FOLDER).iterdir() if p.name[0] == "."]
        assert leftovers  # the unpublished staging folder of the killed run
    else:
        assert set(after["interactions"]["scenario"]) == {"SAMPLE_Merge"}
    (out / "_parts" / ".report.json.tmp-99999").write_text("half")  # a killed write
    _ingest(out, [SAMPLE / "recorded_trackfiles"])
    _assert_same(_snapshot(out), before)
    generations = list((out / files.GENERATIONS_FOLDER).iterdir())
    assert all(not p.name.startswith(".") for p in generations) and len(generations) <= 2
    assert not list((out / "_parts").glob(".*.tmp-*"))


@POSIX
def test_a_reader_sees_the_old_or_the_new_complete_set_never_a_mix(tmp_path: Path) -> None:
    """A reader that resolves `current` once reads one consistent generation, while
    another ingest publishes new ones back to back."""
    from bayesbrt_cli.formats.ingest import ingest_generation

    out = tmp_path / "out"
    _ingest(out, [SAMPLE / "recorded_trackfiles"])
    stop, seen, errors = threading.Event(), set(), []

    def read() -> None:
        while not stop.is_set():
            try:
                gen = ingest_generation(out)
                ids = set(pq.read_table(gen / "interactions.parquet")["interaction_id"].to_pylist())
                frame_ids = set(
                    pq.read_table(gen / "frames.parquet", columns=["interaction_id"])
                    .column(0)
                    .to_pylist()
                )
                report = json.loads((gen / "ingest_report.json").read_text())
                assert frame_ids == ids and report["totals"]["interactions"] == len(ids)
                seen.add(len(ids))
            except FileNotFoundError:
                pass  # a generation removed two publications after it was resolved
            except Exception as err:  # noqa: BLE001 - reported below
                errors.append(repr(err))

    reader = threading.Thread(target=read)
    reader.start()
    try:
        for paths in ([MERGE], [SAMPLE / "recorded_trackfiles"]) * 3:
            _ingest(out, paths)
    finally:
        stop.set()
        reader.join()
    assert not errors, errors[:3]
    assert seen  # the reader did read


@POSIX
def test_a_second_writer_is_refused_while_the_first_holds_the_folder(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with files.folder_lock(out, "ingest"), pytest.raises(UsageError, match="another ingest"):
        _ingest(out, [MERGE])


def test_a_folder_of_another_stage_or_a_file_is_refused_as_the_output(tmp_path: Path) -> None:
    out = tmp_path / "out"
    _ingest(out, [MERGE])
    before = sorted(p.name for p in out.iterdir())
    with (
        pytest.raises(UsageError, match="output folder of `bayesbrt ingest`"),
        files.folder_lock(out, "replay"),
    ):
        pass
    bank_like = tmp_path / "bank"
    (bank_like / "entries").mkdir(parents=True)
    with pytest.raises(UsageError, match="output folder of `bayesbrt build-bank`"):
        _ingest(bank_like, [MERGE])
    assert sorted(p.name for p in bank_like.iterdir()) == ["entries"]
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    with pytest.raises(UsageError, match="must be a folder"):
        _ingest(a_file, [MERGE])
    assert sorted(p.name for p in out.iterdir()) == before


@POSIX
def test_files_the_tool_did_not_write_are_kept_and_stay_visible(tmp_path: Path) -> None:
    out = tmp_path / "out"
    _ingest(out, [SAMPLE / "recorded_trackfiles"])
    (out / "notes.txt").write_text("mine")
    (out / "frames.parquet" / "README.txt").write_text("mine too")
    for paths in ([MERGE], [ROUNDABOUT], [MERGE]):  # three generations: the first ones go
        _ingest(out, paths)
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "frames.parquet" / "README.txt").read_text() == "mine too"


@POSIX
def test_an_older_layout_is_replaced_by_generations_and_reads_the_same(tmp_path: Path) -> None:
    """An output folder of the layout before generations (real files, frames.parquet/ a
    real folder) becomes a generation on the next run, losing nothing of the user's."""
    out = tmp_path / "out"
    _ingest(out, [SAMPLE / "recorded_trackfiles"])
    reference = _snapshot(out)
    old = tmp_path / "old"
    old.mkdir()
    for name in ("interactions.parquet", "reference_paths.parquet", "ingest_report.json"):
        (old / name).write_bytes((out / name).read_bytes())
    (old / "frames.parquet").mkdir()
    for f in (out / "frames.parquet").iterdir():
        (old / "frames.parquet" / f.name).write_bytes(f.read_bytes())
    (old / "frames.parquet" / "user.txt").write_text("mine")
    _ingest(old, [SAMPLE / "recorded_trackfiles"])
    assert (old / "frames.parquet").is_symlink()
    assert (old / "frames.parquet" / "user.txt").read_text() == "mine"
    (old / "frames.parquet" / "user.txt").unlink()
    _assert_same(_snapshot(old), reference)


def test_a_failed_write_names_the_file_and_leaves_the_old_one(tmp_path: Path) -> None:
    target = tmp_path / "table.json"
    target.write_text("old")

    def full_disk(tmp: Path) -> None:
        tmp.write_text("partial")
        raise OSError(28, "No space left on device")  # errno's ENOSPC, as a full disk gives

    with pytest.raises(OutputError) as info:
        files.write_atomic(target, full_disk)
    assert str(target) in str(info.value) and "no space left" in str(info.value)
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["table.json"]
    short = OSError("86700 requested and 73664 written")  # numpy's short write
    assert "disk full" in files.describe_os_error(short)


_FILE_LIMIT = textwrap.dedent(
    """
    import resource, signal, sys
    from bayesbrt_cli.cli import main

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), int(sys.argv[1])))
    sys.argv = ["bayesbrt", *sys.argv[2:]]
    main()
    """
)


@POSIX
def test_a_disk_that_fills_up_mid_run_is_one_message_and_the_old_output_stays(
    tmp_path: Path,
) -> None:
    """RLIMIT_FSIZE stands in for a full disk: every write past 4 kB fails (EFBIG), as the
    first table that does not fit on a full disk would."""
    out = tmp_path / "out"
    _ingest(out, [MERGE])
    before = _snapshot(out)
    done = subprocess.run(
        [sys.executable, "-c", _FILE_LIMIT, "4096", "ingest", str(SAMPLE / "recorded_trackfiles")]
        + ["--maps", str(SAMPLE / "maps"), "--out", str(out), "--quiet"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 3, done.stderr
    assert "Traceback" not in done.stderr
    message = done.stderr.strip().splitlines()[-1]
    assert message.startswith("error: ") and str(out) in message and "cannot write" in message
    _assert_same(_snapshot(out), before)
    _ingest(out, [SAMPLE / "recorded_trackfiles"])  # with room again: a normal run
    _consistent(out)


def test_bad_options_are_refused_before_any_work(tmp_path: Path) -> None:
    runner = CliRunner()
    cores = os.cpu_count() or 1
    result = runner.invoke(
        app,
        ["ingest", str(MERGE), "--out", str(tmp_path / "i"), "--workers", str(-(cores + 1))],
    )
    assert result.exit_code == 2 and "--workers" in result.output, result.output
    assert not (tmp_path / "i").exists()
    for level in ("nan", "inf", "-inf"):
        result = runner.invoke(
            app,
            ["replay", str(tmp_path / "i"), "--bank", str(tmp_path / "b")]
            + [
                "--out",
                str(tmp_path / "r"),
                "--level",
                level,
                "--config",
                str(REPO / "configs" / "tiny.toml"),
            ],
        )
        assert result.exit_code == 2 and "--level" in result.output, result.output
        assert "Traceback" not in result.output
    assert not (tmp_path / "r").exists()
    for workers in ("0", "-2"):
        result = runner.invoke(
            app,
            ["build-bank", "--config", str(REPO / "configs" / "tiny.toml")]
            + ["--out", str(tmp_path / "b"), "--workers", workers, "--quiet"],
        )
        assert result.exit_code == 2 and "--workers" in result.output, result.output
    assert not (tmp_path / "b").exists()


# ---------------------------------------------------------------------------------------
# replay
# ---------------------------------------------------------------------------------------

TINY_SMALL_MODEL = (
    (REPO / "configs" / "tiny.toml").read_text()
    + "\n[human]\nn_accel_profiles = 8\nn_yaw_rate_profiles = 7\n"
    + "n_robot_accel_profiles = 5\nn_robot_steer_profiles = 3\n"
    + "\n[replay]\ninteractions_per_shard = 1\n"
    + "\n[report]\nbootstrap_samples = 200\nslice_interactions = 1\nslice_times = 1\n"
)


@pytest.fixture(scope="module")
def replay_inputs(tmp_path_factory: pytest.TempPathFactory, tiny_bank_dir: Path) -> dict[str, Path]:
    from bayesbrt_cli.config import load_config

    root = tmp_path_factory.mktemp("reliability_replay")
    config = root / "tiny_small_model.toml"
    config.write_text(TINY_SMALL_MODEL)
    cfg = load_config(config)
    ingest([MERGE], root / "ingest", cfg, maps_dir=SAMPLE / "maps", progress=False)
    # the small model changes [human] only: tiny's bank (conftest, built once per run)
    return {"ingest": root / "ingest", "bank": tiny_bank_dir, "config": config, "cfg": cfg}


def test_replay_into_the_ingest_or_the_bank_folder_is_refused_and_changes_nothing(
    replay_inputs,
) -> None:
    from bayesbrt_cli.stages.replay import replay

    i = replay_inputs
    for folder in (i["ingest"], i["bank"]):
        before = {p: p.stat().st_mtime_ns for p in folder.rglob("*")}
        with pytest.raises(UsageError, match="give replay a folder of its own"):
            replay(i["ingest"], i["bank"], folder, i["cfg"], progress=False)
        assert {p: p.stat().st_mtime_ns for p in folder.rglob("*")} == before


def test_replay_never_deletes_what_it_did_not_write(tmp_path: Path, replay_inputs) -> None:
    from bayesbrt_cli.stages.replay import replay

    i = replay_inputs
    out = tmp_path / "replay"
    replay(i["ingest"], i["bank"], out, i["cfg"], progress=False)
    (out / "steps" / "keep.txt").write_text("mine")
    (out / "shards" / "notes.md").write_text("mine too")
    (out / "mine.csv").write_text("a,b\n")
    for limit in (1, 2, 1):  # smaller and larger selections: stale shards go, nothing else
        replay(i["ingest"], i["bank"], out, i["cfg"], limit=limit, progress=False)
    assert (out / "steps" / "keep.txt").read_text() == "mine"
    assert (out / "shards" / "notes.md").read_text() == "mine too"
    assert (out / "mine.csv").exists()
    results = pd.read_parquet(out / "results.parquet")
    assert results["interaction_id"].nunique() == 1
    assert len(list((out / "steps").glob("*.parquet"))) == 1


@POSIX
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads child processes from /proc")
def test_replay_workers_exit_when_their_parent_is_killed(tmp_path: Path, replay_inputs) -> None:
    i = replay_inputs
    proc = subprocess.Popen(
        [sys.executable, "-m", "bayesbrt_cli", "replay", str(i["ingest"]), "--bank", str(i["bank"])]
        + ["--config", str(i["config"]), "--out", str(tmp_path / "r"), "--n-jobs", "2", "--quiet"],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    _kill_and_check_workers(proc)


@POSIX
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads child processes from /proc")
def test_ingest_workers_exit_when_their_parent_is_killed(tmp_path: Path) -> None:
    inputs = tmp_path / "in" / "SAMPLE_RoundaboutEntry"
    inputs.mkdir(parents=True)
    source = (ROUNDABOUT / "vehicle_tracks_000.csv").read_bytes()
    for k in range(200):  # enough work that the workers are busy when the parent dies
        (inputs / f"vehicle_tracks_{k:03d}.csv").write_bytes(source)
    proc = subprocess.Popen(
        [sys.executable, "-m", "bayesbrt_cli", "ingest", str(inputs), "--n-jobs", "2"]
        + ["--maps", str(SAMPLE / "maps"), "--out", str(tmp_path / "o"), "--quiet"],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    _kill_and_check_workers(proc)


def _kill_and_check_workers(proc: subprocess.Popen) -> None:
    """Wait for two worker processes of ``proc`` (not counting the resource trackers that
    multiprocessing and loky start beside them), kill -9 it, and check that every child it
    had is gone within 3 s."""
    children: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
            children = _children(proc.pid)
            if sum(not _is_resource_tracker(c) for c in children) >= 2:
                break
        if proc.poll() is not None:
            pytest.skip("the run finished before its workers could be seen")
        assert sum(not _is_resource_tracker(c) for c in children) >= 2, "no workers appeared"
        time.sleep(0.5)  # the workers are busy
        children = sorted({*children, *_children(proc.pid)})
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and any(_alive(c) for c in children):
            time.sleep(0.1)
        assert not [c for c in children if _alive(c)], "workers outlived their parent by 3 s"
    finally:
        if proc.poll() is None:
            proc.kill()
        for c in {*children, *_children(proc.pid)}:  # none is left behind, even on failure
            if _alive(c):
                os.kill(c, signal.SIGKILL)


def _is_resource_tracker(pid: int) -> bool:
    try:
        return b"resource_tracker" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited (its new parent reaps it)


def test_a_failed_report_rerun_leaves_the_previous_report(
    tmp_path: Path, replay_inputs, monkeypatch: pytest.MonkeyPatch
) -> None:
    from bayesbrt_cli.report import figures
    from bayesbrt_cli.stages.replay import replay
    from bayesbrt_cli.stages.report import report

    i = replay_inputs
    replayed, out = tmp_path / "replay", tmp_path / "report"
    replay(i["ingest"], i["bank"], replayed, i["cfg"], limit=1, progress=False)
    first = report(replayed, out, progress=False)
    assert all(p.exists() for p in first.figures) and first.summary_md.exists()
    before = {p.name: p.read_bytes() for p in (out / "figures").iterdir()}
    summary = (out / "summary.md").read_text()
    (out / "figures" / "my_notes.txt").write_text("mine")

    def broken(*args, **kwargs):
        raise RuntimeError("a figure failed half way")

    monkeypatch.setattr(figures, "belief_figure", broken)
    with pytest.raises(RuntimeError):
        report(replayed, out, progress=False)
    assert (out / "summary.md").read_text() == summary
    assert {p.name: p.read_bytes() for p in (out / "figures").iterdir() if p.suffix != ".txt"} == (
        before
    )
    monkeypatch.undo()
    report(replayed, out, progress=False)
    assert (out / "figures" / "my_notes.txt").read_text() == "mine"
    with pytest.raises(UsageError, match="output folder of `bayesbrt replay`"):
        report(replayed, replayed, progress=False)
