"""Output folders, provenance and integrity against a hostile user (docs/RELIABILITY.md):
every stage refuses another stage's output folder or file before writing anything; a
replay shard edited by hand is recomputed, never reused; tables copied in from another
run are refused by the reader; a folder that cannot be locked is exit 3 naming it."""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from bayesbrt_cli.cli import app
from bayesbrt_cli.config import Config, load_config
from bayesbrt_cli.errors import InputError, OutputError, UsageError
from bayesbrt_cli.formats import files
from bayesbrt_cli.stages.build_bank import build_bank
from bayesbrt_cli.stages.fit_reward import fit_reward
from bayesbrt_cli.stages.ingest import ingest
from bayesbrt_cli.stages.replay import replay
from bayesbrt_cli.stages.report import report
from bayesbrt_cli.stages.simulate import simulate

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"
MERGE = SAMPLE / "recorded_trackfiles" / "SAMPLE_Merge"
ROUNDABOUT = SAMPLE / "recorded_trackfiles" / "SAMPLE_RoundaboutEntry"
TINY = REPO / "configs" / "tiny.toml"
SMALL_MODEL = (
    TINY.read_text()
    + "\n[human]\nn_accel_profiles = 8\nn_yaw_rate_profiles = 7\n"
    + "n_robot_accel_profiles = 5\nn_robot_steer_profiles = 3\n"
    + "\n[replay]\ninteractions_per_shard = 1\n"
    + "\n[report]\nbootstrap_samples = 200\nslice_interactions = 1\nslice_times = 1\n"
)
POSIX = pytest.mark.skipif(os.name != "posix", reason="locks and symlinks are POSIX here")


def _tree(folder: Path) -> dict[str, tuple[int, int]]:
    """Every entry under ``folder`` (links not followed): (size, mtime_ns) by path."""
    out = {}
    for root, dirs, names in os.walk(folder):
        for name in dirs + names:
            path = Path(root) / name
            st = path.lstat()
            out[str(path.relative_to(folder))] = (st.st_size, st.st_mtime_ns)
    return out


@pytest.fixture(scope="module")
def outputs(tmp_path_factory: pytest.TempPathFactory, tiny_bank_dir: Path) -> dict:
    """One output folder of each stage: two ingests, the shared tiny bank, two replays
    (one of them of one interaction per scenario), a report and a study's folder."""
    root = tmp_path_factory.mktemp("hostile_outputs")
    config = root / "small.toml"
    config.write_text(SMALL_MODEL)
    cfg = load_config(config)
    maps = SAMPLE / "maps"
    ingest([MERGE], root / "ingest", cfg, maps_dir=maps, progress=False)
    ingest([ROUNDABOUT], root / "ingest_other", cfg, maps_dir=maps, progress=False)
    replay(root / "ingest", tiny_bank_dir, root / "replay", cfg, progress=False)
    replay(root / "ingest", tiny_bank_dir, root / "replay_one", cfg, limit=1, progress=False)
    report(root / "replay", root / "report", progress=False)
    with files.folder_lock(root / "study", "simulate"):  # what simulate leaves: its .lock
        (root / "study" / "rows").mkdir()
    return {
        "root": root,
        "cfg": cfg,
        "config": config,
        "ingest": root / "ingest",
        "ingest_other": root / "ingest_other",
        "bank": tiny_bank_dir,
        "replay": root / "replay",
        "replay_one": root / "replay_one",
        "report": root / "report",
        "study": root / "study",
    }


def _run_stage(stage: str, out: Path, o: dict) -> None:
    """Run ``stage`` with ``out`` as its output (folder, or file for fit-reward)."""
    cfg = o["cfg"]
    if stage == "ingest":
        ingest([MERGE], out, cfg, maps_dir=SAMPLE / "maps", progress=False)
    elif stage == "build-bank":
        build_bank(load_config(TINY), out, progress=False)
    elif stage == "replay":
        replay(o["ingest"], o["bank"], out, cfg, progress=False)
    elif stage == "report":
        report(o["replay"], out, progress=False)
    elif stage == "simulate":
        simulate("roundabout", "modeled", None, out, cfg, bank_dir=o["bank"], n=1, progress=False)
    elif stage == "fit-reward":
        fit_reward(o["ingest"], out, cfg, progress=False)
    else:  # pragma: no cover
        raise AssertionError(stage)


FOLDER_STAGES = ("ingest", "build-bank", "replay", "report", "simulate")
OWNERS = {
    "ingest": "ingest",
    "bank": "build-bank",
    "replay": "replay",
    "report": "report",
    "study": "simulate",
}


@POSIX
@pytest.mark.parametrize("stage", FOLDER_STAGES)
def test_every_stage_refuses_another_stages_folder_and_writes_nothing(stage, outputs) -> None:
    o = outputs
    for name, owner in OWNERS.items():
        if owner == stage:
            continue
        folder = o[name]
        before = _tree(folder)
        with pytest.raises(UsageError, match=f"output folder of `bayesbrt {owner}`"):
            _run_stage(stage, folder, o)
        assert _tree(folder) == before, (stage, name)


@POSIX
@pytest.mark.parametrize("stage", FOLDER_STAGES)
def test_every_stage_refuses_a_folder_inside_another_stages_folder(stage, outputs) -> None:
    o = outputs
    for inside, owner in (
        (o["replay"] / "steps", "replay"),  # a link into the published generation
        (o["ingest"] / "frames.parquet" / "mine", "ingest"),
        (o["report"] / "figures" / "more", "report"),
        (o["bank"] / "sub", "build-bank"),
    ):
        top = next(
            p
            for p in (o["replay"], o["ingest"], o["report"], o["bank"])
            if p in [inside, *inside.parents]
        )
        before = _tree(top)
        with pytest.raises(UsageError, match=f"inside the output folder of `bayesbrt {owner}`"):
            _run_stage(stage, inside, o)
        assert _tree(top) == before, (stage, inside)


@POSIX
def test_simulate_into_a_replay_folder_is_refused_and_the_report_still_reads_it(
    outputs, tmp_path: Path
) -> None:
    o = outputs
    steps_before = sorted(p.name for p in (o["replay"] / "steps").iterdir())
    runner = CliRunner()
    result = runner.invoke(
        app,
        ["simulate", "--scene", "roundabout", "--human", "modeled", "--out", str(o["replay"])]
        + ["--config", str(TINY), "--bank", str(o["bank"]), "--n", "1", "--quiet"],
    )
    assert result.exit_code == 2, result.output
    assert "output folder of `bayesbrt replay`" in result.output
    assert "Traceback" not in result.output
    assert sorted(p.name for p in (o["replay"] / "steps").iterdir()) == steps_before
    info = report(o["replay"], tmp_path / "report", progress=False)
    assert info.n_results_rows == len(pd.read_parquet(o["replay"] / "results.parquet"))


@POSIX
def test_the_report_reads_only_replays_own_step_files(outputs, tmp_path: Path) -> None:
    """Files another tool put into a published ``steps/`` (as simulate once did) are
    carried along but never read as steps."""
    o = outputs
    replayed = tmp_path / "replay"
    replay(o["ingest"], o["bank"], replayed, o["cfg"], limit=1, progress=False)
    pq.write_table(pa.table({"x": [1.0]}), replayed / "steps" / "roundabout__a__b.parquet")
    info = report(replayed, tmp_path / "report", progress=False)
    assert info.summary_parquet.exists()


@POSIX
def test_fit_reward_refuses_a_file_of_another_stage_or_one_it_did_not_write(
    outputs, tmp_path: Path
) -> None:
    o = outputs
    targets = {
        o["ingest"] / "interactions.parquet": "output folder of `bayesbrt ingest`",
        o["bank"] / "manifest.json": "output folder of `bayesbrt build-bank`",
        o["replay"] / "steps" / "w.toml": "bayesbrt replay",
        o["config"]: "not written by fit-reward",
    }
    for target, message in targets.items():
        before = target.read_bytes() if target.exists() else None
        with pytest.raises(UsageError, match=message):
            _run_stage("fit-reward", target, o)
        assert (target.read_bytes() if target.exists() else None) == before
    (tmp_path / "w_report.json").write_text('{"mine": true}')
    with pytest.raises(UsageError, match="w_report.json: exists and was not written"):
        _run_stage("fit-reward", tmp_path / "w.toml", o)
    assert not (tmp_path / "w.toml").exists()
    result = CliRunner().invoke(
        app,
        ["fit-reward", str(o["ingest"]), "--out", str(o["ingest"] / "interactions.parquet")]
        + ["--config", str(o["config"]), "--quiet"],
    )
    assert result.exit_code == 2 and "interactions.parquet" in result.output, result.output


@POSIX
def test_run_into_another_stages_folder_is_refused_before_any_stage(
    outputs, tmp_path: Path
) -> None:
    o = outputs
    recipe = tmp_path / "recipe.toml"
    recipe.write_text(
        f'[pipeline]\nout = "{o["replay"]}"\nconfig = "{o["config"]}"\n\n'
        f'[ingest]\npaths = ["{MERGE}"]\nmaps = "{SAMPLE / "maps"}"\n'
    )
    before = _tree(o["replay"])
    result = CliRunner().invoke(app, ["run", str(recipe), "--quiet"])
    assert result.exit_code == 2, result.output
    assert "inside the output folder of `bayesbrt replay`" in result.output
    assert _tree(o["replay"]) == before


# ----------------------------------------------------------------------------- shards


@POSIX
def test_a_hand_edited_shard_with_its_run_key_kept_is_recomputed_not_reused(
    outputs, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    o = outputs
    out = tmp_path / "replay"
    first = replay(o["ingest"], o["bank"], out, o["cfg"], progress=False)
    reference = pd.read_parquet(out / "results.parquet")
    shard = next(
        p
        for p in sorted((out / "shards").glob("*.results.parquet"))
        if not pq.read_table(p).column("violated").to_pylist()[0]
    )
    table = pq.read_table(shard)
    forged = table.set_column(
        table.schema.get_field_index("violated"),
        "violated",
        pa.array([True] * table.num_rows),
    )
    pq.write_table(forged.replace_schema_metadata(table.schema.metadata), shard)
    assert pq.read_schema(shard).metadata[b"run_key"] == table.schema.metadata[b"run_key"]
    capsys.readouterr()
    again = replay(o["ingest"], o["bank"], out, o["cfg"], progress=False)
    assert again.n_shards_rebuilt_corrupt == 1
    assert again.n_shards_reused == first.n_shards - 1
    assert again.violations == first.violations
    assert "1 shard(s) unreadable or failing their checksums" in capsys.readouterr().err
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["n_shards_recomputed_damaged"] == 1 and manifest["messages"]
    pd.testing.assert_frame_equal(pd.read_parquet(out / "results.parquet"), reference)
    third = replay(o["ingest"], o["bank"], out, o["cfg"], progress=False)
    assert third.n_shards_reused == third.n_shards and third.n_shards_rebuilt_corrupt == 0


@POSIX
def test_a_published_steps_file_edited_in_place_is_refused_by_the_report(
    outputs, tmp_path: Path
) -> None:
    o = outputs
    out = tmp_path / "replay"
    replay(o["ingest"], o["bank"], out, o["cfg"], limit=1, progress=False)
    steps = out / "steps" / "00000.parquet"
    table = pq.read_table(steps)
    pq.write_table(table.slice(0, table.num_rows // 2), steps)  # metadata kept
    with pytest.raises(InputError, match=r"steps/00000.parquet: checksum"):
        report(out, tmp_path / "report", progress=False)
    assert not (tmp_path / "report").exists()
    again = replay(o["ingest"], o["bank"], out, o["cfg"], limit=1, progress=False)
    assert again.n_shards_rebuilt_corrupt == 1  # the link shares the shard's file
    report(out, tmp_path / "report", progress=False)


# ----------------------------------------------------------------------------- provenance


@POSIX
def test_a_report_over_results_copied_from_another_replay_is_refused(
    outputs, tmp_path: Path
) -> None:
    o = outputs
    mixed = tmp_path / "replay"
    replay(o["ingest"], o["bank"], mixed, o["cfg"], progress=False)
    shutil.copyfile(o["replay_one"] / "results.parquet", mixed / "results.parquet")
    with pytest.raises(InputError, match=r"results.parquet: checksum.*another run"):
        report(mixed, tmp_path / "report", progress=False)
    result = CliRunner().invoke(app, ["report", str(mixed), "--out", str(tmp_path / "r2")])
    assert result.exit_code == 1 and "results.parquet" in result.output, result.output
    assert not (tmp_path / "report").exists() and not (tmp_path / "r2").exists()
    # a folder without checksums (a copy): the manifest's counts decide
    copy = tmp_path / "copy"
    shutil.copytree(o["replay"], copy)
    shutil.copyfile(o["replay_one"] / "results.parquet", copy / "results.parquet")
    with pytest.raises(InputError, match="does not match the folder's manifest.*n_replayed"):
        report(copy, tmp_path / "report", progress=False)
    assert not (tmp_path / "report").exists()


@POSIX
def test_a_replay_over_interactions_copied_from_another_ingest_is_refused(
    outputs, tmp_path: Path
) -> None:
    o = outputs
    mixed = tmp_path / "ingest"
    ingest([MERGE], mixed, o["cfg"], maps_dir=SAMPLE / "maps", progress=False)
    shutil.copyfile(o["ingest_other"] / "interactions.parquet", mixed / "interactions.parquet")
    with pytest.raises(InputError, match=r"interactions.parquet: checksum"):
        replay(mixed, o["bank"], tmp_path / "replay", o["cfg"], progress=False)
    assert not (tmp_path / "replay").exists()
    # a folder without checksums (a copy): the ingest report's count decides
    copy = tmp_path / "copy"
    shutil.copytree(o["ingest"], copy)
    shutil.copyfile(o["ingest_other"] / "interactions.parquet", copy / "interactions.parquet")
    result = CliRunner().invoke(
        app,
        ["replay", str(copy), "--bank", str(o["bank"]), "--out", str(tmp_path / "replay")]
        + ["--config", str(o["config"]), "--quiet"],
    )
    assert result.exit_code == 1, result.output
    assert "ingest_report.json counts" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "replay").exists()


def test_a_published_generation_records_the_checksums_of_its_files(outputs) -> None:
    o = outputs
    seal = json.loads((o["replay"] / "current" / files.SEAL_FILE).read_text())
    assert seal["stage"] == "replay"
    names = set(seal["sha256"])
    assert {"manifest.json", "results.parquet", "skipped.parquet"} <= names
    assert any(n.startswith("steps/") for n in names)
    for name, digest in seal["sha256"].items():
        assert files.sha256_file(o["replay"] / "current" / name) == digest
    assert files.verify_generation(o["ingest"] / "current", ["interactions.parquet"])


# ----------------------------------------------------------------------------- locks


@POSIX
def test_a_rerun_into_a_read_only_folder_exits_3_naming_the_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "out"
    ingest([MERGE], out, Config(), maps_dir=SAMPLE / "maps", progress=False)
    before = _tree(out)
    if os.geteuid() == 0:  # root writes anyway: the lock file refuses as a read-only one
        opened = Path.open

        def read_only(self, mode="r", *args, **kwargs):
            if self.name == ".lock" and mode != "r":
                raise PermissionError(errno.EACCES, "Permission denied", str(self))
            return opened(self, mode, *args, **kwargs)

        monkeypatch.setattr(Path, "open", read_only)
    else:
        (out / ".lock").chmod(0o444)
        out.chmod(0o555)
    try:
        result = CliRunner().invoke(
            app, ["ingest", str(MERGE), "--out", str(out), "--maps", str(SAMPLE / "maps")]
        )
    finally:
        out.chmod(0o755)
        (out / ".lock").chmod(0o644)
    assert result.exit_code == 3, result.output
    assert str(out) in result.output and ".lock" in result.output
    assert "Traceback" not in result.output and "Errno" not in result.output
    assert _tree(out) == before


@POSIX
def test_a_folder_whose_lock_cannot_be_taken_for_any_os_reason_is_exit_3(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    not_a_file = tmp_path / "a"
    (not_a_file / ".lock").mkdir(parents=True)  # a .lock that is a folder
    with pytest.raises(OutputError, match=r"a: cannot write \(its lock file .lock"):
        with files.folder_lock(not_a_file, "ingest"):
            pass
    import fcntl

    def no_locks(handle, operation):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_locks)
    result = CliRunner().invoke(
        app, ["ingest", str(MERGE), "--out", str(tmp_path / "b"), "--maps", str(SAMPLE / "maps")]
    )
    assert result.exit_code == 3, result.output
    assert str(tmp_path / "b") in result.output and "No locks available" in result.output
    assert not (tmp_path / "b" / "interactions.parquet").exists()
