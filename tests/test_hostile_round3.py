"""A third hostile round: options given but naming nothing or one name twice, another
stage's folder given as the bank, output paths the OS or UTF-8 cannot take, file names with
bytes that are not UTF-8, configs with a byte-order mark or in UTF-16, recordings that are
compressed or UTF-16, a memory limit too small to start, simulate options a recipe would
ignore. Each is one message with the README's exit code, never a traceback, and nothing
good is dropped."""

from __future__ import annotations

import errno
import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bayesbrt_cli import cli
from bayesbrt_cli.cli import app
from bayesbrt_cli.config import load_config
from bayesbrt_cli.datasets.interaction.reader import read_track_file
from bayesbrt_cli.errors import ConfigError, InputError

from .conftest import one_error_line, synthetic_rows, write_csv

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "configs" / "tiny.toml"
runner = CliRunner()


def _cli(*args: str | bytes, timeout: float = 300) -> subprocess.CompletedProcess:
    """``bayesbrt ARGS`` in a fresh process (arguments may be bytes: names that are not
    UTF-8, as a shell passes them)."""
    return subprocess.run(
        [sys.executable, "-m", "bayesbrt_cli", *args],
        capture_output=True,
        timeout=timeout,
        cwd=REPO,
    )


@pytest.mark.parametrize(
    ("option", "value"),
    [("--monitors", ""), ("--monitors", ","), ("--scenarios", ""), ("--scenarios", " , ")],
)
def test_an_option_given_but_naming_nothing_is_refused_not_read_as_all(
    tmp_path: Path, option: str, value: str
) -> None:
    out = tmp_path / "replay"
    r = runner.invoke(
        app,
        ["replay", str(tmp_path / "ing"), "--bank", str(tmp_path / "bank")]
        + ["--config", str(TINY), "--out", str(out), option, value],
    )
    assert r.exit_code == 2, r.output
    assert f"{option} " in one_error_line(r.stderr) and "names nothing" in r.stderr
    assert not out.exists()  # refused before any work


def test_a_monitor_named_twice_is_refused_instead_of_replayed_twice(tmp_path: Path) -> None:
    out = tmp_path / "replay"
    r = runner.invoke(
        app,
        ["replay", str(tmp_path / "ing"), "--bank", str(tmp_path / "bank"), "--config"]
        + [str(TINY), "--out", str(out), "--monitors", "full,bayes", "--monitors", "full"],
    )
    assert r.exit_code == 2, r.output
    assert "--monitors names full more than once" in one_error_line(r.stderr)
    assert not out.exists()


def test_simulate_monitors_naming_nothing_is_refused_not_read_as_the_default(
    tmp_path: Path,
) -> None:
    out = tmp_path / "sim"
    args = ["simulate", "--scene", "roundabout", "--human", "modeled", "--out", str(out)]
    r = runner.invoke(app, [*args, "--config", str(TINY), "--monitors", ""])
    assert r.exit_code == 2, r.output
    assert "--monitors" in one_error_line(r.stderr) and "names nothing" in r.stderr
    assert not out.exists()


def test_simulate_n_beyond_its_declared_bounds_is_refused_before_any_work(
    tmp_path: Path,
) -> None:
    out = tmp_path / "sim"
    args = ["simulate", "--scene", "roundabout", "--human", "modeled", "--out", str(out)]
    r = runner.invoke(app, [*args, "--config", str(TINY), "--n", str(10**20)])
    assert r.exit_code == 2, r.output
    assert "--n must be an integer <= 100,000" in one_error_line(r.stderr)
    assert not out.exists()


@pytest.mark.parametrize(
    "extra", [["--scene", "roundabout"], ["--n", "3"], ["--config", str(TINY)]]
)
def test_simulate_options_a_recipe_would_ignore_are_refused(
    tmp_path: Path, extra: list[str]
) -> None:
    recipe = tmp_path / "study.toml"
    recipe.write_text("[simulation]\nout = 'x'\n")  # never read: the refusal comes first
    r = runner.invoke(app, ["simulate", "--recipe", str(recipe), *extra])
    assert r.exit_code == 2, r.output
    assert f"{extra[0]} with --recipe" in one_error_line(r.stderr)


@pytest.mark.parametrize("owner", ["replay", "ingest"])
def test_another_stages_folder_given_as_the_bank_is_named_for_what_it_is(
    tmp_path: Path, owner: str
) -> None:
    folder = tmp_path / owner
    folder.mkdir()
    (folder / ".lock").write_text(f"{owner}\n")
    (folder / "manifest.json").write_text("{}")  # a replay folder has one
    for args in (
        ["bank-info", str(folder)],
        ["replay", str(tmp_path / "ing"), "--bank", str(folder), "--out", str(tmp_path / "r")],
    ):
        r = runner.invoke(app, args)
        assert r.exit_code == 1, r.output
        message = one_error_line(r.stderr)
        assert f"output folder of `bayesbrt {owner}`, not a bank" in message
        assert "rebuild" not in message
    assert not (tmp_path / "r").exists()


def test_an_output_name_too_long_for_the_file_system_is_exit_3_naming_it(
    tmp_path: Path, good_csv: Path
) -> None:
    out = tmp_path / ("a" * 300)
    r = runner.invoke(app, ["ingest", str(good_csv), "--out", str(out), "--quiet"])
    assert r.exit_code == 3, r.output
    message = one_error_line(r.stderr)
    assert str(out) in message and "name too long" in message.lower()


@pytest.mark.skipif(sys.platform == "darwin", reason="macOS file systems refuse such names")
def test_an_output_name_that_is_not_utf8_is_refused_before_anything_is_written(
    tmp_path: Path, good_csv: Path
) -> None:
    out = os.fsencode(tmp_path) + b"/out\xff\xfe"
    r = _cli("ingest", str(good_csv), "--out", out, "--quiet")
    stderr = r.stderr.decode("utf-8", "replace")
    assert r.returncode == 2, stderr
    assert "not UTF-8 text" in one_error_line(stderr)
    assert not os.path.exists(out)


@pytest.mark.skipif(sys.platform == "darwin", reason="macOS file systems refuse such names")
def test_a_recording_whose_path_is_not_utf8_is_skipped_with_a_warning_and_the_rest_kept(
    tmp_path: Path,
) -> None:
    data = tmp_path / "data"
    write_csv(data / "SYN_Good" / "vehicle_tracks_000.csv", synthetic_rows())
    bad = os.fsencode(data) + b"/SYN_\xff"
    os.makedirs(bad)
    with open(bad + b"/vehicle_tracks_000.csv", "w") as f:
        f.write(
            "\n".join(
                [
                    "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width",
                    *synthetic_rows(),
                ]
            )
            + "\n"
        )
    out = tmp_path / "out"
    r = _cli("ingest", str(data), "--out", str(out), "--quiet")
    stderr = r.stderr.decode("utf-8", "replace")
    assert r.returncode == 0, stderr
    assert "Traceback" not in stderr
    assert "not UTF-8 text" in stderr and "skipped" in stderr
    report = json.loads((out / "ingest_report.json").read_text())
    assert report["totals"]["files"] == 1 and report["totals"]["files_ok"] == 1
    assert any("not UTF-8 text" in w for w in report["warnings"])
    t = report["totals"]
    assert t["rows_read"] == t["rows_kept"] + t["rows_rejected"] == len(synthetic_rows())


@pytest.mark.skipif(sys.platform == "darwin", reason="macOS file systems refuse such names")
def test_an_input_folder_that_is_not_utf8_is_one_message_in_every_stage(tmp_path: Path) -> None:
    folder = os.fsencode(tmp_path) + b"/ing\xfa"
    os.makedirs(folder)
    for args in (
        ["replay", folder, "--bank", str(tmp_path / "b"), "--config", str(TINY)],
        ["fit-reward", folder],
    ):
        r = _cli(*args, "--out", str(tmp_path / "o.toml"), "--quiet")
        stderr = r.stderr.decode("utf-8", "replace")
        assert r.returncode in (1, 2), stderr
        one_error_line(stderr)  # one message, no traceback


def test_a_config_with_a_utf8_byte_order_mark_reads_as_the_same_config(tmp_path: Path) -> None:
    with_bom = tmp_path / "bom.toml"
    with_bom.write_bytes(b"\xef\xbb\xbf" + TINY.read_bytes())
    assert load_config(with_bom) == load_config(TINY)


def test_a_config_in_utf16_or_a_folder_is_named_for_what_it_is(tmp_path: Path) -> None:
    utf16 = tmp_path / "c.toml"
    utf16.write_bytes(TINY.read_text().encode("utf-16"))
    with pytest.raises(ConfigError, match="UTF-16 text; save it as UTF-8"):
        load_config(utf16)
    latin1 = tmp_path / "l.toml"
    latin1.write_bytes(b"# caf\xe9\n[reach]\n")
    with pytest.raises(ConfigError, match=r"not UTF-8 text \(byte 5"):
        load_config(latin1)
    with pytest.raises(ConfigError, match="is a folder; give the config file"):
        load_config(tmp_path)


def test_compressed_and_utf16_recordings_are_named_for_what_they_are(tmp_path: Path) -> None:
    text = "\n".join(
        ["track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"]
        + synthetic_rows()
    )
    cases = {
        "gz": (gzip.compress(text.encode()), "gzip-compressed"),
        "u16": (text.encode("utf-16"), "UTF-16 text, not UTF-8"),
        "u16be": (text.encode("utf-16-be"), "UTF-16 text, not UTF-8"),
    }
    for name, (data, expected) in cases.items():
        path = tmp_path / name / "vehicle_tracks_000.csv"
        path.parent.mkdir()
        path.write_bytes(data)
        with pytest.raises(InputError, match=expected):
            read_track_file(path)


def test_a_recording_beside_a_compressed_one_is_kept_and_counted(tmp_path: Path) -> None:
    data = tmp_path / "data"
    write_csv(data / "SYN_Good" / "vehicle_tracks_000.csv", synthetic_rows())
    good = (data / "SYN_Good" / "vehicle_tracks_000.csv").read_bytes()
    (data / "SYN_Zip").mkdir()
    (data / "SYN_Zip" / "vehicle_tracks_000.csv").write_bytes(gzip.compress(good))
    out = tmp_path / "out"
    r = runner.invoke(app, ["ingest", str(data), "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    assert "gzip-compressed" in r.stderr
    totals = json.loads((out / "ingest_report.json").read_text())["totals"]
    assert totals["files"] == 2 and totals["files_ok"] == 1
    assert totals["rows_read"] == totals["rows_kept"] + totals["rows_rejected"]


@pytest.mark.parametrize(
    "error",
    [
        MemoryError(),
        ImportError("libx.so: failed to map segment from shared object"),
    ],
)
def test_a_memory_limit_too_small_is_one_message_not_a_traceback(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture, error: Exception
) -> None:
    def app_out_of_memory() -> None:
        raise error

    monkeypatch.setattr(cli, "app", app_out_of_memory)
    with pytest.raises(SystemExit) as stop:
        cli.main()
    assert stop.value.code == 1
    assert capsys.readouterr().err.startswith("error: out of memory")


def test_an_import_error_that_is_not_memory_is_not_hidden(monkeypatch: pytest.MonkeyPatch) -> None:
    def app_broken() -> None:
        raise ImportError("No module named 'missing'")

    monkeypatch.setattr(cli, "app", app_broken)
    with pytest.raises(ImportError):
        cli.main()


def test_an_os_error_no_stage_named_names_its_file(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    def app_failing() -> None:
        raise OSError(errno.ENAMETOOLONG, "File name too long", "/some/path")

    monkeypatch.setattr(cli, "app", app_failing)
    with pytest.raises(SystemExit) as stop:
        cli.main()
    assert stop.value.code == 2
    assert capsys.readouterr().err.strip() == "error: /some/path: File name too long"


def test_simulate_prints_rip_without_a_bayes_row_as_not_available(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import bayesbrt_cli.stages.simulate as simulate_stage

    nan = float("nan")
    row = dict(scene="roundabout", human="modeled", monitor="full", interactions=1)
    row.update(cr_pct=0.0, cr_lo_pct=0.0, cr_hi_pct=79.0, sor_pct=3.8, sor_lo_pct=3.8)
    row.update(sor_hi_pct=3.8, rip_pairs=0, rip_mean_pct=nan, rip_lo_pct=nan, rip_hi_pct=nan)
    summary = simulate_stage.SimulateSummary(
        (row,), tmp_path / "sim" / "summary.parquet", tmp_path / "sim" / "summary.md", ()
    )
    monkeypatch.setattr(simulate_stage, "simulate", lambda *a, **k: summary)
    r = runner.invoke(
        app,
        ["simulate", "--scene", "roundabout", "--human", "modeled", "--monitors", "full"]
        + ["--out", str(tmp_path / "sim"), "--config", str(TINY)],
    )
    assert r.exit_code == 0, r.output
    assert "RIP(full) n/a" in r.stdout and "nan" not in r.stdout


def test_report_prints_its_headline_one_readable_line_per_monitor(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import bayesbrt_cli.stages.report as report_stage

    headline = {"full": {"violation_pct": 50.0, "headroom_recovered_pct": -0.0, "n": 2}}
    summary = report_stage.ReportSummary(
        tmp_path / "s.parquet", tmp_path / "s.md", (), (), headline, 2, 0, ()
    )
    monkeypatch.setattr(report_stage, "report", lambda *a, **k: summary)
    r = runner.invoke(app, ["report", str(tmp_path / "rep"), "--out", str(tmp_path / "rpt")])
    assert r.exit_code == 0, r.output
    assert "  full: violation_pct 50, headroom_recovered_pct 0, n 2" in r.stdout.splitlines()
    assert "{" not in r.stdout and "-0" not in r.stdout


def test_a_bank_whose_manifest_config_or_grid_was_edited_is_refused(
    tiny_bank_dir: Path, tmp_path: Path
) -> None:
    import shutil

    from bayesbrt_cli.errors import BankError
    from bayesbrt_cli.formats.bank import load_bank

    load_bank(tiny_bank_dir)  # the untouched bank reads
    for edit, said in (
        (lambda m: m["config"]["reach"].update(n_px=m["config"]["reach"]["n_px"] + 2), "hashes"),
        (lambda m: m["grid"].update(shape=[s + 2 for s in m["grid"]["shape"]]), "grid"),
    ):
        bank = tmp_path / said
        shutil.copytree(tiny_bank_dir, bank, symlinks=True)
        manifest = json.loads((bank / "manifest.json").read_text())
        edit(manifest)
        (bank / "manifest.json").write_text(json.dumps(manifest))
        with pytest.raises(BankError, match=said):
            load_bank(bank)
        r = runner.invoke(app, ["bank-info", str(bank)])
        assert r.exit_code == 1 and "the manifest was edited" in one_error_line(r.stderr)


def test_a_constant_level_outside_the_banks_values_is_refused(
    tiny_bank_dir: Path, tmp_path: Path
) -> None:
    from bayesbrt_cli.config import Config
    from bayesbrt_cli.stages.ingest import ingest

    data = tmp_path / "data" / "SYN_Merge"
    write_csv(data / "vehicle_tracks_000.csv", synthetic_rows())
    ingest([tmp_path / "data"], tmp_path / "ing", Config(), progress=False)
    for level in ("-1e300", "1e300"):
        r = runner.invoke(
            app,
            ["replay", str(tmp_path / "ing"), "--bank", str(tiny_bank_dir), "--config", str(TINY),
             "--out", str(tmp_path / "r"), "--level", level],
        )  # fmt: skip
        assert r.exit_code == 2, r.output
        assert "outside the bank's values" in one_error_line(r.stderr)
    assert not (tmp_path / "r").exists()
