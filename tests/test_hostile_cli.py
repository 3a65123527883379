"""The command line under hostile use: options that are not what they say (a scheduler
address, a bank entry, a slice, a figure path), standard output that cannot be written,
SIGTERM, and worker counts far beyond the work or the machine. Each refusal is one message
naming the option, with the exit code of the README's table, before any work."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bayesbrt_cli.cli import app
from bayesbrt_cli.config import Config, load_config
from bayesbrt_cli.errors import UsageError
from bayesbrt_cli.processes import cap_workers, check_backend
from bayesbrt_cli.stages.ingest import ingest
from bayesbrt_cli.stages.replay import replay

from .conftest import one_error_line, synthetic_rows, write_csv

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"
TINY = REPO / "configs" / "tiny.toml"
NOT_AN_ADDRESS = "not a url!!"


def _cli(*args: str, timeout: float = 300, **popen) -> subprocess.CompletedProcess:
    """``bayesbrt ARGS`` in a fresh process, as a user runs it."""
    popen.setdefault("stdout", subprocess.PIPE)
    return subprocess.run(
        [sys.executable, "-m", "bayesbrt_cli", *args],
        stderr=subprocess.PIPE,
        text=True,
        timeout=timeout,
        cwd=REPO,
        **popen,
    )


@pytest.fixture(scope="module")
def sample_ingest(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """data/sample ingested once for the module (10 interactions)."""
    out = tmp_path_factory.mktemp("hostile_cli") / "ingest"
    ingest(
        [SAMPLE / "recorded_trackfiles"], out, Config(), maps_dir=SAMPLE / "maps", progress=False
    )
    return out


def _config(tmp_path: Path, extra: str) -> Path:
    """configs/tiny.toml with ``extra`` appended (a new section, or lines replacing
    [reach] keys of the same name)."""
    text = TINY.read_text()
    for line in extra.splitlines():
        key = line.split("=")[0].strip()
        if "=" in line:
            text = "\n".join(t for t in text.splitlines() if not t.startswith(f"{key} ="))
    path = tmp_path / "config.toml"
    path.write_text(text + "\n" + extra + "\n")
    return path


# --- the Dask scheduler address ---------------------------------------------------------


@pytest.mark.parametrize("stage", ["replay", "build-bank"])
def test_a_scheduler_address_that_is_not_one_exits_2_naming_the_option_before_any_work(
    stage: str, tmp_path: Path, sample_ingest: Path, tiny_bank_dir: Path
) -> None:
    out = tmp_path / "out"
    args = (
        [stage, str(sample_ingest), "--bank", str(tiny_bank_dir)]
        if stage == "replay"
        else [stage, "--config", str(TINY)]
    )
    proc = _cli(*args, "--out", str(out), "--backend", "dask", "--scheduler", NOT_AN_ADDRESS)
    assert proc.returncode == 2, proc.stderr
    message = one_error_line(proc.stderr)
    assert "--scheduler" in message and NOT_AN_ADDRESS in message and "HOST:PORT" in message
    assert not out.exists()  # refused before any work


def test_a_scheduler_without_the_dask_backend_is_refused_on_replay_as_on_build_bank(
    tmp_path: Path, sample_ingest: Path, tiny_bank_dir: Path
) -> None:
    out = tmp_path / "out"
    result = CliRunner().invoke(
        app,
        ["replay", str(sample_ingest), "--bank", str(tiny_bank_dir), "--out", str(out)]
        + ["--scheduler", "tcp://10.0.0.5:8786"],
    )
    assert result.exit_code == 2
    assert "--scheduler needs --backend dask" in result.stderr
    assert not out.exists()


@pytest.mark.parametrize(
    "address", ["tcp://10.0.0.5:8786", "scheduler.example.org:8786", "tls://[::1]:8786"]
)
def test_a_scheduler_address_of_the_usual_forms_is_accepted(address: str) -> None:
    check_backend("dask", address)


@pytest.mark.parametrize(
    "address", [NOT_AN_ADDRESS, "tcp://host", "tcp://host:99999", "ftp://host:21", "", ":8786"]
)
def test_a_scheduler_address_without_a_host_and_port_is_refused(address: str) -> None:
    with pytest.raises(UsageError, match="--scheduler"):
        check_backend("dask", address)


# --- bank-info's slice options ----------------------------------------------------------


def _bank_info(bank: Path, *args: str):
    return CliRunner().invoke(app, ["bank-info", str(bank), "--no-verify", *args])


@pytest.mark.parametrize("entry", ["9", "99", "-1", "-2"])
def test_an_entry_outside_the_bank_exits_2_naming_the_range_and_draws_nothing(
    entry: str, tmp_path: Path, tiny_bank_dir: Path
) -> None:
    plot = tmp_path / "slice.png"
    result = _bank_info(tiny_bank_dir, "--plot", str(plot), "--entry", entry)
    assert result.exit_code == 2, result.output
    assert f"--entry {entry}" in result.stderr and "9 entries, 0-8" in result.stderr
    assert "Traceback" not in result.output and not plot.exists()


@pytest.mark.parametrize(
    ("option", "value"),
    [("--psi", "nan"), ("--psi", "inf"), ("--v-r", "nan"), ("--v-r", "50"), ("--v-h", "-1")],
)
def test_a_slice_value_that_is_not_finite_or_not_on_the_grid_exits_2(
    option: str, value: str, tmp_path: Path, tiny_bank_dir: Path
) -> None:
    plot = tmp_path / "slice.png"
    result = _bank_info(tiny_bank_dir, "--plot", str(plot), option, value)
    assert result.exit_code == 2, result.output
    assert option in result.stderr and "Traceback" not in result.output
    assert not plot.exists()


def test_a_slice_option_without_plot_is_refused_rather_than_ignored(tiny_bank_dir: Path) -> None:
    result = _bank_info(tiny_bank_dir, "--entry", "3")
    assert result.exit_code == 2
    assert "--entry without --plot" in result.stderr


@pytest.mark.parametrize("name", ["slice.txt", "slice"])
def test_a_figure_name_without_a_known_format_exits_2_before_the_bank_is_read(
    name: str, tmp_path: Path
) -> None:
    # the bank does not even exist: the option is checked first
    result = _bank_info(tmp_path / "no_bank", "--plot", str(tmp_path / name))
    assert result.exit_code == 2, result.output
    assert "--plot" in result.stderr and ".png" in result.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_folder_given_as_the_figure_is_refused_and_nothing_is_written_beside_it(
    tmp_path: Path, tiny_bank_dir: Path
) -> None:
    folder = tmp_path / "figs"
    folder.mkdir()
    result = _bank_info(tiny_bank_dir, "--plot", str(folder))
    assert result.exit_code == 2
    assert "is a folder" in result.stderr and str(folder / "slice.png") in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figs"]
    assert list(folder.iterdir()) == []


def test_a_figure_in_a_missing_folder_creates_it_and_says_the_path_written(
    tmp_path: Path, tiny_bank_dir: Path
) -> None:
    plot = tmp_path / "new" / "deeper" / "slice.png"
    result = _bank_info(tiny_bank_dir, "--plot", str(plot), "--psi", "1e300")
    assert result.exit_code == 0, result.output
    assert f"wrote {plot}" in result.stderr
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in plot.parent.iterdir()] == ["slice.png"]  # no temporary left


def test_a_figure_that_cannot_be_written_exits_3_withone_error_line(
    tmp_path: Path, tiny_bank_dir: Path
) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("in the way\n")
    result = _bank_info(tiny_bank_dir, "--plot", str(blocker / "slice.png"))
    assert result.exit_code == 3, result.output
    assert one_error_line(result.stderr).startswith(f"error: {blocker}: cannot write")


# --- standard output ----------------------------------------------------------------------


def test_a_summary_that_cannot_be_printed_after_a_publish_exits_3_and_the_outputs_are_complete(
    tmp_path: Path,
) -> None:
    out = tmp_path / "ingest"
    with open("/dev/full", "w") as full:
        proc = _cli(
            "ingest", str(SAMPLE / "recorded_trackfiles"), "--maps", str(SAMPLE / "maps"),
            "--out", str(out), "--quiet", stdout=full,
        )  # fmt: skip
    assert proc.returncode == 3, proc.stderr
    message = one_error_line(proc.stderr)
    assert "standard output" in message and "complete" in message
    import pandas as pd

    assert len(pd.read_parquet(out / "interactions.parquet")) == 10
    again = ingest(
        [SAMPLE / "recorded_trackfiles"], out, Config(), maps_dir=SAMPLE / "maps", progress=False
    )
    assert again.report["files_reused_from_cache"] == 2  # a complete, current output


def test_a_reader_that_leaves_early_is_not_an_error(tiny_bank_dir: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "bayesbrt_cli", "bank-info", str(tiny_bank_dir), "--no-verify"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    proc.stdout.close()  # `| head -0`: the reader is gone before the manifest is printed
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 0, err
    assert "Traceback" not in err and "error" not in err and "Exception ignored" not in err


# --- SIGTERM is Ctrl-C --------------------------------------------------------------------


def _terminated(args: list[str], ready: Callable[[], bool], sig=signal.SIGTERM) -> tuple:
    """Start ``bayesbrt ARGS``, send ``sig`` once ``ready()``: (exit code, stderr)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "bayesbrt_cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
        # as at a terminal: a test run started in the background passes SIGINT on ignored
        preexec_fn=(lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        if sig == signal.SIGINT
        else None,
    )
    deadline = time.monotonic() + 120
    while not ready() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert proc.poll() is None, f"it ended before the signal: {proc.communicate()}"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    return proc.returncode, err


def _many_recordings(root: Path, n: int = 60) -> Path:
    """``n`` distinct synthetic recordings (one scenario each), enough for seconds of ingest."""
    for i in range(n):
        write_csv(root / f"SYN_Many{i:02d}" / "vehicle_tracks_000.csv", synthetic_rows(300 + i))
    return root


def _done_parts(out: Path) -> set[str]:
    return {p.parent.name for p in (out / "_parts").glob("*/report.json")}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["sigterm", "sigint"])
def test_sigterm_stops_an_ingest_like_ctrl_c_with_130_and_a_rerun_resumes(
    sig: signal.Signals, tmp_path: Path
) -> None:
    data, out = _many_recordings(tmp_path / "data"), tmp_path / "out"
    code, err = _terminated(
        ["ingest", str(data), "--out", str(out), "--quiet"],
        lambda: len(_done_parts(out)) >= 2,
    )
    assert code == 130, err
    assert "interrupted" in err and "Traceback" not in err, err
    kept = _done_parts(out)
    assert 2 <= len(kept) < 60
    summary = ingest([data], out, Config(), progress=False)
    assert summary.report["files_reused_from_cache"] >= len(kept)
    assert summary.report["totals"]["files"] == 60


def test_sigterm_stops_a_replay_with_130_and_a_rerun_reuses_the_finished_shards(
    tmp_path: Path, sample_ingest: Path, tiny_bank_dir: Path
) -> None:
    cfg = _config(tmp_path, "[replay]\ninteractions_per_shard = 1")
    out = tmp_path / "replay"
    shards = out / "shards"
    code, err = _terminated(  # one process runs the shards in order: once shard 1 is
        # being written, shard 0 is complete
        ["replay", str(sample_ingest), "--bank", str(tiny_bank_dir), "--out", str(out)]
        + ["--config", str(cfg), "--quiet"],
        lambda: (shards / "00001.steps.parquet").exists(),
    )
    assert code == 130, err
    assert "interrupted" in err and "Traceback" not in err, err
    assert len(list(shards.glob("*.results.parquet"))) < 10
    s = replay(sample_ingest, tiny_bank_dir, out, load_config(cfg), progress=False)
    assert s.n_shards == 10 and s.n_shards_reused >= 1
    assert s.n_replayed + s.n_skipped == s.n_interactions == 10


def test_sigterm_stops_a_build_with_130_and_a_rerun_reuses_the_finished_entries(
    tmp_path: Path,
) -> None:
    # one entry per batch and a longer horizon: entries finish one by one
    cfg = _config(tmp_path, "horizon_s = 3.0\nmemory_budget_mb = 20.0")
    out = tmp_path / "bank"
    code, err = _terminated(
        ["build-bank", "--config", str(cfg), "--out", str(out), "--quiet"],
        lambda: len(list((out / "entries").glob("*.json"))) >= 1,
    )
    assert code == 130, err
    assert "interrupted" in err and "Traceback" not in err and "Exception ignored" not in err
    kept = len(list((out / "entries").glob("*.json")))
    assert 1 <= kept < 9
    from bayesbrt_cli.stages.build_bank import build_bank

    manifest = build_bank(load_config(cfg), out, progress=False).manifest
    assert manifest["timings"]["entries_reused"] >= kept


# --- the exit-code table ------------------------------------------------------------------


def _readme_codes() -> list[int]:
    text = (REPO / "README.md").read_text().split("## Exit codes", 1)[1].split("\n## ", 1)[0]
    return [int(m) for m in re.findall(r"^\| (\d+) \|", text, flags=re.M)]


def _code_0(tmp_path: Path, bank: Path) -> subprocess.CompletedProcess:
    return _cli("bank-info", str(bank), "--no-verify")


def _code_1(tmp_path: Path, bank: Path) -> subprocess.CompletedProcess:
    bad = tmp_path / "bad" / "SYN_Bad" / "vehicle_tracks_000.csv"
    bad.parent.mkdir(parents=True)
    bad.write_text("not,a,recording\n1,2,3\n")
    return _cli("ingest", str(bad.parent.parent), "--out", str(tmp_path / "o"), "--quiet")


def _code_2(tmp_path: Path, bank: Path) -> subprocess.CompletedProcess:
    return _cli(
        "build-bank", "--config", str(TINY), "--out", str(tmp_path / "b"), "--backend", "dask",
        "--scheduler", NOT_AN_ADDRESS,
    )  # fmt: skip


def _code_3(tmp_path: Path, bank: Path) -> subprocess.CompletedProcess:
    with open("/dev/full", "w") as full:
        return _cli("bank-info", str(bank), "--no-verify", stdout=full)


def _code_130(tmp_path: Path, bank: Path) -> subprocess.CompletedProcess:
    data, out = _many_recordings(tmp_path / "data", 40), tmp_path / "out"
    code, err = _terminated(
        ["ingest", str(data), "--out", str(out), "--quiet"], lambda: len(_done_parts(out)) >= 1
    )
    return subprocess.CompletedProcess([], code, "", err)


REAL_COMMANDS = {0: _code_0, 1: _code_1, 2: _code_2, 3: _code_3, 130: _code_130}


def test_the_readme_and_the_help_list_every_exit_code_the_commands_give() -> None:
    assert sorted(_readme_codes()) == sorted(REAL_COMMANDS)
    text = " ".join(CliRunner().invoke(app, ["--help"]).output.split())
    listed = re.search(r"Exit codes: (.*?)\.", text)
    assert listed, text
    assert [int(c) for c in re.findall(r"(?:^|; )(\d+) ", listed.group(1))] == sorted(REAL_COMMANDS)


@pytest.mark.parametrize("code", sorted(REAL_COMMANDS))
def test_each_row_of_the_exit_code_table_is_what_a_real_command_gives(
    code: int, tmp_path: Path, tiny_bank_dir: Path
) -> None:
    proc = REAL_COMMANDS[code](tmp_path, tiny_bank_dir)
    assert proc.returncode == code, proc.stderr
    assert "Traceback" not in proc.stderr
    if code:
        assert proc.stderr.strip(), "a non-zero exit says why"


# --- worker counts ------------------------------------------------------------------------


def test_a_worker_count_is_capped_by_the_work_and_the_cores_in_one_line() -> None:
    said: list[str] = []
    assert cap_workers(100000, 1, "--workers", ("shard", "shards"), cores=2, say=said.append) == 1
    assert cap_workers(100000, 9, "--workers", ("entry", "entries"), 2, said.append) == 2
    assert cap_workers(2, 9, "--workers", ("entry", "entries"), 4, said.append) == 2
    assert cap_workers(3, 0, "--workers", ("file", "files"), 4, said.append) == 1
    assert said == [
        "--workers 100000 capped to 1 (2 cores, 1 shard)",
        "--workers 100000 capped to 2 (2 cores, 9 entries)",
    ]


def test_replay_with_100000_jobs_and_one_interaction_starts_no_pool_and_says_so(
    tmp_path: Path, sample_ingest: Path, tiny_bank_dir: Path
) -> None:
    t0 = time.monotonic()
    proc = _cli(
        "replay", str(sample_ingest), "--bank", str(tiny_bank_dir), "--out", str(tmp_path / "r"),
        "--workers", "100000", "--limit", "1", "--scenarios", "SAMPLE_Merge", "--quiet",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "--workers 100000 capped to 1 (" in proc.stderr and "1 shard to run)" in proc.stderr
    assert time.monotonic() - t0 < 120


def test_build_bank_with_100000_workers_is_capped_not_refused_for_memory(
    tmp_path: Path, tiny_bank_dir: Path
) -> None:
    bank = tmp_path / "bank"
    shutil.copytree(tiny_bank_dir, bank)  # a complete bank: the rerun reuses every entry
    proc = _cli("build-bank", "--config", str(TINY), "--out", str(bank), "--workers", "100000")
    assert proc.returncode == 0, proc.stderr
    cores = min(os.cpu_count() or 1, 9)
    assert re.search(rf"--workers 100000 capped to {cores} \(\d+ cores?, 9 entries\)", proc.stderr)
    assert "coarsen" not in proc.stderr and "9 reused" in proc.stdout


def test_ingest_with_100000_jobs_uses_one_worker_per_file_at_most_and_says_so(
    tmp_path: Path,
) -> None:
    proc = _cli(
        "ingest", str(SAMPLE / "recorded_trackfiles"), "--out", str(tmp_path / "o"),
        "-j", "100000", "--quiet",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    count = min(os.cpu_count() or 1, 2)
    assert re.search(rf"--workers 100000 capped to {count} \(\d+ cores?, 2 files\)", proc.stderr)


def test_simulate_caps_its_workers_by_the_interactions_before_any_work(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    from bayesbrt_cli.stages import simulate as simulate_module

    class Started(Exception):
        pass

    def started(*args, **kwargs):
        raise Started

    monkeypatch.setattr(simulate_module, "open_study_bank", started)
    with pytest.raises(Started):
        simulate_module.simulate(
            "roundabout", "modeled", None, tmp_path / "s", Config(), n=3, workers=100000
        )
    assert "--workers 100000 capped to " in capsys.readouterr().err
