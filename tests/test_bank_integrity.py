"""A bank that is trustworthy against mixing, damage and impossible configs:
one identity in every piece, checked contents, a rebuilt manifest, a verifying bank-info,
up-front refusal of builds that cannot finish, and Ctrl-C that always stops a build."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from bayesbrt_cli.adapters import reach_problem
from bayesbrt_cli.cli import app
from bayesbrt_cli.config import load_config
from bayesbrt_cli.errors import BankError, ConfigError
from bayesbrt_cli.formats.bank import bank_config_hash, load_bank
from bayesbrt_cli.formats.files import sha256_file
from bayesbrt_cli.reach.plan import BYTES_PER_POINT, MEMORY_HEADROOM
from bayesbrt_cli.stages import build_bank as bank_module
from bayesbrt_cli.stages.build_bank import build_bank, build_estimate

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "configs" / "tiny.toml"


def _tiny(**reach):
    cfg = load_config(TINY)
    return dataclasses.replace(cfg, reach=dataclasses.replace(cfg.reach, **reach))


@pytest.fixture(scope="module")
def base(tiny_bank_dir: Path) -> Path:
    return tiny_bank_dir  # conftest: _tiny()'s bank, built once per run


@pytest.fixture(scope="module")
def other(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A bank of another config on the same grid (a shorter horizon: other BRTs)."""
    out = tmp_path_factory.mktemp("other") / "bank"
    build_bank(_tiny(horizon_s=0.5), out, progress=False)
    return out


def _copy(bank: Path, tmp_path: Path, name: str = "bank") -> Path:
    return Path(shutil.copytree(bank, tmp_path / name))


def _swap(source: Path, target: Path, *names: str) -> None:
    for name in names:
        shutil.copy2(source / name, target / name)


def _cli(*args: str):
    return CliRunner().invoke(app, list(args))


def _put_entry(folder: Path, k: int, values: np.ndarray) -> None:
    """Replace entry ``k`` by ``values`` with a *valid* checksum: its sidecar and the index
    list the new file's sha256 (what a tool rewriting the bank carelessly would leave)."""
    path = folder / "entries" / f"{k:04d}.npy"
    with path.open("wb") as f:
        np.save(f, values, allow_pickle=values.dtype == object)
    sha = sha256_file(path)
    meta = folder / "entries" / f"{k:04d}.json"
    meta.write_text(json.dumps({**json.loads(meta.read_text()), "sha256": sha}))
    table = pq.read_table(folder / "index.parquet")
    shas = table.column("sha256").to_pylist()
    shas[k] = sha
    table = table.set_column(table.schema.get_field_index("sha256"), "sha256", [shas])
    pq.write_table(table, folder / "index.parquet")


def test_every_piece_of_a_bank_carries_its_one_identity(base: Path) -> None:
    manifest = json.loads((base / "manifest.json").read_text())
    identity = {"bank_id": manifest["bank_id"], "config_hash": manifest["config_hash"]}
    assert len(identity["bank_id"]) == 16 and identity["config_hash"] == bank_config_hash(_tiny())
    meta = pq.read_schema(base / "index.parquet").metadata
    assert meta[b"bank_id"].decode() == identity["bank_id"]
    assert meta[b"config_hash"].decode() == identity["config_hash"]
    sidecars = [
        *sorted((base / "entries").glob("*.json")),
        base / "level_field.json",
        *sorted((base / "reference").glob("*.json")),
    ]
    assert len(sidecars) == 9 + 1 + 1
    for path in sidecars:
        info = json.loads(path.read_text())
        assert {k: info[k] for k in identity} == identity, path
        assert info["sha256"] == sha256_file(path.with_suffix(".npy")), path


def test_a_manifest_and_level_field_of_another_bank_are_refused_then_rebuilt(
    base: Path, other: Path, tmp_path: Path
) -> None:
    # the mix: replays read the other bank's level with these entries
    mixed = _copy(base, tmp_path)
    _swap(other, mixed, "manifest.json", "level_field.npy")
    with pytest.raises(BankError, match=r"index\.parquet: of another config .*two banks"):
        load_bank(mixed)
    result = _cli("bank-info", str(mixed))
    assert result.exit_code == 1 and "index.parquet" in result.output
    assert "Traceback" not in result.output and '"format"' not in result.output
    # the same config, another bank: the bank id tells them apart
    same = _copy(base, tmp_path, "same")
    manifest = json.loads((same / "manifest.json").read_text())
    (same / "manifest.json").write_text(json.dumps({**manifest, "bank_id": "0123456789abcdef"}))
    with pytest.raises(BankError, match=r"index\.parquet: of another bank"):
        load_bank(same)
    # build-bank keeps the entries (the folder's own) and rebuilds the foreign pieces
    built = build_bank(_tiny(), mixed, progress=False).manifest
    assert built["timings"]["entries_reused"] == 9 and built["timings"]["entries_solved"] == 0
    assert built["bank_id"] == json.loads((base / "manifest.json").read_text())["bank_id"]
    assert any("manifest.json: of another config" in m for m in built["messages"])
    bank = load_bank(mixed)
    assert bank.verify()["entries_verified"] == 9
    np.testing.assert_array_equal(bank.level.nodes_m, load_bank(base).level.nodes_m)


def test_an_entry_or_level_field_of_another_bank_is_refused_where_it_is_read(
    base: Path, other: Path, tmp_path: Path
) -> None:
    at_load = _copy(base, tmp_path, "load")
    _swap(other / "entries", at_load / "entries", "0003.npy", "0003.json")
    with pytest.raises(BankError, match=r"entries/0003\.json: of another config"):
        load_bank(at_load)
    first_use = _copy(base, tmp_path, "use")
    bank = load_bank(first_use)
    _swap(other / "entries", first_use / "entries", "0004.npy", "0004.json")
    with pytest.raises(BankError, match=r"entries/0004\.json: of another config"):
        bank.values(4)
    field = _copy(base, tmp_path, "field")
    _swap(other, field, "level_field.npy", "level_field.json")
    with pytest.raises(BankError, match=r"level_field\.json: level field sidecar of another"):
        _ = load_bank(field).level
    _swap(base, field, "level_field.json")  # this bank's sidecar, the other bank's field
    with pytest.raises(BankError, match=r"level_field\.npy: checksum mismatch"):
        _ = load_bank(field).level


def test_build_bank_rebuilds_entries_of_another_config_swapped_in_with_their_sidecars(
    base: Path, other: Path, tmp_path: Path
) -> None:
    folder = _copy(base, tmp_path)
    # same grid, other config
    _swap(other / "entries", folder / "entries", "0003.npy", "0003.json")
    # another grid (the broadcast crash of the issue): a 9 x 9 (px, py) entry, its sidecar
    small = np.zeros((12, 5, 5, 9, 9), dtype=np.float16)
    _put_entry(folder, 5, small)
    meta = folder / "entries" / "0005.json"
    info = json.loads((other / "entries" / "0005.json").read_text())
    meta.write_text(json.dumps({**info, "sha256": sha256_file(folder / "entries" / "0005.npy")}))
    built = build_bank(_tiny(), folder, progress=False).manifest
    assert built["timings"]["entries_rebuilt"] == 2 and built["timings"]["entries_reused"] == 7
    rebuilt = [m for m in built["messages"] if "solved again" in m]
    assert len(rebuilt) == 2 and all("of another config" in m for m in rebuilt)
    assert "0003.npy" in rebuilt[0] and "0005.npy" in rebuilt[1]
    bank = load_bank(folder)
    assert bank.verify()["entries_verified"] == 9
    assert bank.values(5).shape == tuple(built["grid"]["shape"])


@pytest.mark.parametrize(
    ("kind", "problem"),
    [
        ("shape", r"shape \(12, 5, 5, 17, 16\), expected \(12, 5, 5, 17, 17\)"),
        ("object", r"dtype object, expected float16"),
        ("nan", r"non-finite values"),
    ],
)
def test_an_entry_with_a_valid_checksum_but_bad_contents_is_refused_and_rebuilt(
    base: Path, tmp_path: Path, kind: str, problem: str
) -> None:
    folder = _copy(base, tmp_path)
    good = np.load(folder / "entries" / "0002.npy")
    bad = {
        "shape": good[..., :16],
        "object": np.array([{"not": "an entry"}, None], dtype=object),
        "nan": np.where(np.arange(good.size).reshape(good.shape) == 7, np.float16(np.nan), good),
    }[kind]
    _put_entry(folder, 2, bad)
    pattern = r"entries/0002\.npy: bank entry " + problem
    if kind == "nan":  # the header is fine: found on first use, and by bank-info's pass
        bank = load_bank(folder)
        with pytest.raises(BankError, match=pattern):
            bank.values(2)
    else:  # found from the header alone: never unpickled
        with pytest.raises(BankError, match=pattern):
            load_bank(folder)
    result = _cli("bank-info", str(folder))
    assert result.exit_code == 1 and "0002.npy" in result.output, result.output
    assert "Traceback" not in result.output
    built = build_bank(_tiny(), folder, progress=False).manifest
    assert built["timings"]["entries_rebuilt"] == 1 and built["timings"]["entries_reused"] == 8
    assert load_bank(folder).verify()["entries_verified"] == 9


def test_a_half_written_manifest_is_refused_by_readers_and_rebuilt_from_the_entries(
    base: Path, tmp_path: Path
) -> None:
    folder = _copy(base, tmp_path)
    text = (folder / "manifest.json").read_text()
    (folder / "manifest.json").write_text(text[: len(text) // 2])
    with pytest.raises(BankError, match=r"manifest\.json: damaged .*rerun build-bank"):
        load_bank(folder)
    result = _cli("bank-info", str(folder))
    assert result.exit_code == 1 and "rerun build-bank" in result.output
    reference = next((folder / "reference").glob("*.npy"))
    solved = reference.stat().st_mtime_ns
    built = build_bank(_tiny(), folder, progress=False).manifest
    assert built["timings"]["entries_reused"] == 9 and built["timings"]["entries_solved"] == 0
    assert built["bank_id"] == json.loads(text)["bank_id"]  # the entries' identity
    assert any("manifest.json: not valid JSON" in m for m in built["messages"])
    assert reference.stat().st_mtime_ns == solved  # the calibration's reference reused
    assert load_bank(folder).verify()["entries_verified"] == 9


def test_bank_info_verifies_what_it_prints(base: Path, tmp_path: Path) -> None:
    result = _cli("bank-info", str(base))
    assert result.exit_code == 0 and "verified: 9 stored entries" in result.output
    flipped = _copy(base, tmp_path, "flipped")
    data = bytearray((flipped / "entries" / "0006.npy").read_bytes())
    data[-5] ^= 0xFF
    (flipped / "entries" / "0006.npy").write_bytes(bytes(data))
    result = _cli("bank-info", str(flipped))
    assert result.exit_code == 1 and "0006.npy: checksum mismatch" in result.output
    assert '"format"' not in result.output  # nothing printed from a damaged bank
    # --no-verify reads no data (documented), but still every identity, sidecar and header
    assert _cli("bank-info", str(flipped), "--no-verify").exit_code == 0
    missing = _copy(base, tmp_path, "missing")
    (missing / "entries" / "0007.npy").unlink()
    result = _cli("bank-info", str(missing), "--no-verify")
    assert result.exit_code == 1 and "0007.npy: bank entry missing" in result.output
    sidecar = _copy(base, tmp_path, "sidecar")
    (sidecar / "entries" / "0001.json").write_text("{")
    result = _cli("bank-info", str(sidecar), "--no-verify")
    assert result.exit_code == 1 and "0001.json: bank entry sidecar not valid JSON" in result.output


def test_a_bank_written_before_identities_is_refused_then_adopted(
    base: Path, tmp_path: Path
) -> None:
    folder = _copy(base, tmp_path)
    manifest = json.loads((folder / "manifest.json").read_text())
    old_id = manifest.pop("bank_id")
    (folder / "manifest.json").write_text(json.dumps(manifest))
    table = pq.read_table(folder / "index.parquet")
    meta = {k: v for k, v in table.schema.metadata.items() if k != b"bank_id"}
    pq.write_table(table.replace_schema_metadata(meta), folder / "index.parquet")
    for path in (folder / "entries").glob("*.json"):
        info = json.loads(path.read_text())
        path.write_text(json.dumps({k: v for k, v in info.items() if k != "bank_id"}))
    for path in [folder / "level_field.json", *(folder / "reference").glob("*.json")]:
        path.unlink()
    with pytest.raises(BankError, match="before bank identities; rerun build-bank"):
        load_bank(folder)
    reference = next((folder / "reference").glob("*.npy"))
    solved = reference.stat().st_mtime_ns
    built = build_bank(_tiny(), folder, progress=False).manifest
    assert built["timings"]["entries_reused"] == 9 and built["bank_id"] != old_id
    assert reference.stat().st_mtime_ns == solved
    assert any("before bank identities" in m for m in built["messages"])
    assert load_bank(folder).verify()["entries_verified"] == 9


def _config(tmp_path: Path, extra: str) -> Path:
    path = tmp_path / "bank.toml"
    text = TINY.read_text()
    for line in extra.splitlines():
        key = line.split("=")[0].strip()
        text = "\n".join(t for t in text.splitlines() if not t.startswith(f"{key} ="))
    path.write_text(text + "\n" + extra + "\n")
    return path


def test_a_grid_too_large_for_the_machine_is_refused_before_anything_is_written(
    tmp_path: Path,
) -> None:
    cfg = _config(tmp_path, "n_px = 1000000")  # 5.1e9 nodes: 1.5 TB while solving
    result = _cli("build-bank", "--config", str(cfg), "--out", str(tmp_path / "b"))
    assert result.exit_code == 2, result.output
    assert "GiB of memory at its peak" in result.output and "available" in result.output
    assert "memory_budget_mb" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "b").exists()  # refused from the estimate: nothing allocated or written


def test_a_horizon_beyond_the_step_bound_is_refused_before_any_work(tmp_path: Path) -> None:
    cfg = _config(tmp_path, "horizon_s = 1000000.0")
    result = _cli("build-bank", "--config", str(cfg), "--out", str(tmp_path / "b"))
    assert result.exit_code == 2, result.output
    assert "time steps in the calibration reference" in result.output
    assert "reach.max_time_steps = 10,000" in result.output and not (tmp_path / "b").exists()
    bad = _config(tmp_path, "max_time_steps = 0")
    result = _cli("build-bank", "--config", str(bad), "--out", str(tmp_path / "b"))
    assert result.exit_code == 2 and "max_time_steps must be an integer >= 1" in result.output
    # the bound is no part of a bank's identity
    assert bank_config_hash(_tiny(max_time_steps=20)) == bank_config_hash(_tiny())


def test_the_estimate_counts_the_solvers_steps_and_its_stated_memory(base: Path) -> None:
    manifest = json.loads((base / "manifest.json").read_text())
    est = build_estimate(_tiny())
    assert est["n_steps"] == manifest["solver"]["n_steps"] == 83
    assert est["dt_s"] == manifest["solver"]["dt_s"]
    grid = reach_problem(_tiny()).grid
    n = grid.size
    assert (
        est["batch_size"] == 8
        and est["memory_bytes"]["solve"] == 8 * n * (BYTES_PER_POINT + 4) + 6 * n
    )
    assert est["memory_bytes"]["calibration"] == 2 * n * (BYTES_PER_POINT + 5 + 24)
    assert est["peak_memory_bytes"] == max(est["memory_bytes"].values())
    assert est["disk_bytes"] == 9 * n * 2 + 2 * n * 4
    # less memory available: smaller batches, then a refusal
    assert build_estimate(_tiny(), available=120 * 2**20)["batch_size"] == 4
    # two workers: the reference in the entries' queue, each worker holding either
    assert not est["references_with_entries"]
    two = build_estimate(_tiny(), workers=2)
    per_member, per_reference = n * (BYTES_PER_POINT + 4), 2 * n * BYTES_PER_POINT
    assert two["references_with_entries"] and two["reference_workers"] == 1
    assert two["memory_bytes"]["solve"] == 2 * max(8 * per_member, per_reference) + 6 * n
    # memory for the reference, not for it beside the other worker's batch: it is solved
    # after the entries
    available = math.ceil(1.5 * per_reference / MEMORY_HEADROOM)
    tight = build_estimate(_tiny(), workers=2, available=available)
    assert tight["batch_size"] == 1 and not tight["references_with_entries"]
    assert tight["peak_memory_bytes"] <= available * MEMORY_HEADROOM


def test_builds_beyond_the_available_memory_or_disk_are_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(bank_module, "available_memory", lambda: (40 * 2**20, "test"))
    with pytest.raises(ConfigError, match=r"peak \(calibration.*40 MiB available \(test\)"):
        build_bank(_tiny(), tmp_path / "b", progress=False)
    monkeypatch.undo()
    monkeypatch.setattr(bank_module, "free_disk", lambda folder: 1000)
    with pytest.raises(ConfigError, match=r"needs about [\d.]+ MiB on disk.* 1000 B free"):
        build_bank(_tiny(), tmp_path / "b", progress=False)
    assert not (tmp_path / "b").exists()


def _interrupted(
    cfg: Path, out: Path, ready: Callable[[], bool], extra: tuple[str, ...] = ()
) -> tuple[int, float, str]:
    """Start ``bayesbrt build-bank``, send SIGINT once ``ready()``; (exit code, seconds
    from the signal to the exit, "exit code; stderr; stdout" for the messages)."""
    proc = subprocess.Popen(
        # -X faulthandler: a crash of the interpreter (not a user error) says where it was
        [sys.executable, "-X", "faulthandler", "-m", "bayesbrt_cli", "build-bank"]
        + ["--config", str(cfg)]
        + ["--out", str(out), "--quiet", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # as at a terminal: a test run started in the background (``make test &``, a CI
        # runner) passes SIGINT on ignored, and the build then rightly keeps going (nohup)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 120
    while not ready() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert proc.poll() is None, f"the build ended before the interrupt: {proc.communicate()}"
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out_text, err = proc.communicate(timeout=60)
    detail = f"exit {proc.returncode}; stderr: {err!r}; stdout: {out_text!r}"
    return proc.returncode, time.monotonic() - t0, detail


def test_ctrl_c_always_stops_a_build_with_130_and_a_rerun_resumes(tmp_path: Path) -> None:
    # the base config with a longer horizon and one entry per batch: entries finish one by
    # one and the calibration's reference takes seconds
    cfg = _config(tmp_path, "horizon_s = 3.0\nmemory_budget_mb = 20.0")
    out = tmp_path / "bank"
    entries, reference = out / "entries", out / "reference"

    def finished() -> dict[str, float]:
        return {p.name: json.loads(p.read_text())["seconds"] for p in entries.glob("*.json")}

    tries = [  # each waits for a sign of this try's own progress (its handler is installed)
        lambda before: entries.is_dir(),  # compiling or solving the first batch
        lambda before: len(finished()) > len(before),  # between entries
        lambda before: reference.is_dir(),  # calibrating
    ]
    kept: dict[str, float] = {}
    for phase, ready in enumerate(tries):
        assert not reference.exists()
        code, seconds, err = _interrupted(cfg, out, lambda ready=ready, before=kept: ready(before))
        assert code == 130, f"phase {phase}: {err}"
        assert seconds < 2.5, f"phase {phase}: {seconds:.2f} s to stop"
        assert "interrupted" in err and "Traceback" not in err, f"phase {phase}: {err}"
        assert "Exception ignored" not in err, f"phase {phase}: {err}"
        now = finished()
        assert {name: now[name] for name in kept} == kept  # finished entries are not solved again
        kept = now
    assert len(kept) == 9  # the calibration runs after every entry
    manifest = build_bank(load_config(cfg), out, progress=False).manifest
    assert manifest["timings"]["entries_reused"] == 9 and manifest["timings"]["entries_solved"] == 0
    assert load_bank(out).verify()["entries_verified"] == 9


def test_ctrl_c_stops_a_build_on_worker_processes_and_a_rerun_resumes(tmp_path: Path) -> None:
    """With --workers 2 the batches are solved in loky workers and written here: Ctrl-C
    between entries exits 130, the workers go with the build, and a rerun reuses what was
    written."""
    cfg = _config(tmp_path, "horizon_s = 3.0\nmemory_budget_mb = 20.0")
    out = tmp_path / "bank"
    entries = out / "entries"
    code, seconds, err = _interrupted(
        cfg, out, lambda: len(list(entries.glob("*.json"))) >= 1, ("--workers", "2")
    )
    assert code == 130, err
    assert seconds < 10, f"{seconds:.2f} s to stop"
    assert "interrupted" in err and "Traceback" not in err, err
    kept = {p.name: json.loads(p.read_text())["sha256"] for p in entries.glob("*.json")}
    assert 1 <= len(kept) < 9
    manifest = build_bank(load_config(cfg), out, workers=2, progress=False).manifest
    assert manifest["timings"]["entries_reused"] == len(kept)
    assert load_bank(out).verify()["entries_verified"] == 9


def test_a_ctrl_c_dropped_where_the_handler_cannot_tell_is_not_printed_and_still_raised(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A KeyboardInterrupt that lands in a weakref callback (importlib's module-lock
    callback in one CI run: "Exception ignored in ... cb") is dropped by Python. During a
    build, after a request, the build's unraisable hook prints nothing and the next
    check raises it; any other dropped exception still reaches the previous hook, which
    is restored at the end. The import system's own frames are left alone by the
    handler (an exception there could leave the import lock held)."""
    import signal
    import weakref

    from bayesbrt_cli.processes import GracefulInterrupt

    dropped: list = []
    monkeypatch.setattr(sys, "unraisablehook", dropped.append)
    before = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, signal.default_int_handler)

    class Owner:
        pass

    def drop(error: type[BaseException]) -> None:
        def callback(ref) -> None:
            raise error

        owner = Owner()
        ref = weakref.ref(owner, callback)
        del owner  # the callback runs here; Python drops what it raises
        assert ref() is None

    try:
        with GracefulInterrupt() as interrupt:
            assert interrupt.installed
            interrupt.requested = True  # what the SIGINT handler records first
            drop(KeyboardInterrupt)
            assert not dropped
            drop(ValueError)
            assert [d.exc_type for d in dropped] == [ValueError]
            with pytest.raises(KeyboardInterrupt):
                interrupt.check()
        assert sys.unraisablehook == dropped.append
        frames: dict = {}
        code = compile(
            "import sys; frame = sys._getframe()", "<frozen importlib._bootstrap>", "exec"
        )
        exec(code, frames)
        with GracefulInterrupt() as interrupt:
            handler = signal.getsignal(signal.SIGINT)
            handler(signal.SIGINT, frames["frame"])  # in the import system: recorded only
            assert interrupt.requested
            with pytest.raises(KeyboardInterrupt):
                handler(signal.SIGINT, sys._getframe())  # anywhere else: raised
    finally:
        signal.signal(signal.SIGINT, before if before is not None else signal.SIG_DFL)


def test_a_ctrl_c_that_lands_in_a_gc_callback_is_raised_at_the_next_check(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """JAX runs a gc callback; a KeyboardInterrupt raised inside one goes to
    sys.unraisablehook ("Exception ignored", printed) and is dropped. The build's handler
    records the request there without raising, and the next check raises it."""
    import gc
    import os
    import signal
    import threading

    from bayesbrt_cli.processes import GracefulInterrupt

    dropped: list = []
    monkeypatch.setattr(sys, "unraisablehook", dropped.append)
    # from Python's own SIGINT handler, whatever an earlier test in this worker process
    # left (one full run found the build's handler not installed here), restored after
    before = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with GracefulInterrupt() as interrupt:
            assert interrupt.installed, (threading.current_thread().name, before)

            def callback(phase: str, info: dict) -> None:
                if phase == "start" and not interrupt.requested:
                    os.kill(os.getpid(), signal.SIGINT)
                    for _ in range(10_000):  # bytecodes: the handler runs in here
                        pass

            gc.callbacks.append(callback)
            try:
                gc.collect()
            finally:
                gc.callbacks.remove(callback)
            assert interrupt.requested
            assert not dropped, [d.exc_type for d in dropped]
            with pytest.raises(KeyboardInterrupt):
                interrupt.check()
    finally:
        signal.signal(signal.SIGINT, before if before is not None else signal.SIG_DFL)
