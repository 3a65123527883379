"""The bank: lattice, outward lookup, queries, build/resume/checksums, config refusal."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from bayesbrt_cli.cli import app
from bayesbrt_cli.config import load_config
from bayesbrt_cli.errors import BankError, UsageError
from bayesbrt_cli.formats.bank import load_bank
from bayesbrt_cli.formats.files import sha256_file
from bayesbrt_cli.reach.grid import Grid, relative_grid
from bayesbrt_cli.reach.levels import Level
from bayesbrt_cli.reach.query import (
    interpolate,
    lattice_boxes,
    outward_box,
    slice_area,
    slice_areas,
    slice_planes,
)
from bayesbrt_cli.stages.build_bank import build_bank

REPO = Path(__file__).resolve().parents[1]
A_LEVELS = (-4.0, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0)
W_LEVELS = (-0.6, -0.3, -0.1, 0.1, 0.3, 0.6)


def test_the_lattice_has_every_box_with_lo_below_hi_and_the_full_box_first() -> None:
    boxes = lattice_boxes(A_LEVELS, W_LEVELS)
    assert len(boxes) == math.comb(8, 2) * math.comb(6, 2) == 420
    assert tuple(boxes[0]) == (-4.0, 3.0, -0.6, 0.6)
    assert (boxes[:, 0] < boxes[:, 1]).all() and (boxes[:, 2] < boxes[:, 3]).all()
    assert len({tuple(b) for b in boxes}) == len(boxes)


@settings(max_examples=300, deadline=None)
@given(st.floats(-6, 5), st.floats(0, 5), st.floats(-1, 1), st.floats(0, 1))
def test_outward_lookup_never_returns_a_box_smaller_than_requested(
    a0: float, da: float, w0: float, dw: float
) -> None:
    request = (a0, a0 + da, w0, w0 + dw)
    a_lo, a_hi, w_lo, w_hi = outward_box(request, A_LEVELS, W_LEVELS)
    # contains the request, cut to the full box
    assert a_lo <= max(request[0], A_LEVELS[0]) and a_hi >= min(request[1], A_LEVELS[-1])
    assert w_lo <= max(request[2], W_LEVELS[0]) and w_hi >= min(request[3], W_LEVELS[-1])
    assert a_lo < a_hi and w_lo < w_hi
    assert (a_lo, a_hi, w_lo, w_hi) in {tuple(b) for b in lattice_boxes(A_LEVELS, W_LEVELS)}
    # and it is the smallest: no level strictly between the (clipped) request and the sides,
    # unless the clipped request is a single value that had to be widened to an interval
    lo, hi = max(request[0], A_LEVELS[0]), min(request[1], A_LEVELS[-1])
    inner = [x for x in A_LEVELS if a_lo < x <= lo] + [x for x in A_LEVELS if hi <= x < a_hi]
    assert not inner or lo >= hi


GRID = Grid(
    (-10.0, -10.0, -math.pi, 0.0, 0.0),
    (10.0, 10.0, math.pi, 10.0, 10.0),
    (11, 11, 8, 5, 5),
    (False, False, True, False, False),
)


def test_interpolation_is_exact_for_multilinear_values_and_wraps_in_psi(
    rng: np.random.Generator,
) -> None:
    coords = np.meshgrid(*[GRID.axis(i) for i in range(5)], indexing="ij")
    values = 2 * coords[0] - coords[1] + 0.5 * coords[3] * coords[4]  # multilinear, no psi
    states = np.stack(
        [
            rng.uniform(-10, 10, 50),
            rng.uniform(-10, 10, 50),
            rng.uniform(-7, 7, 50),
            rng.uniform(0, 10, 50),
            rng.uniform(0, 10, 50),
        ],
        1,
    )
    want = 2 * states[:, 0] - states[:, 1] + 0.5 * states[:, 3] * states[:, 4]
    np.testing.assert_allclose(interpolate(values, GRID, states), want, atol=1e-9)
    # periodic: psi and psi + 2 pi agree; between the last node and -pi it interpolates across
    psi_values = np.cos(coords[2])
    s = states.copy()
    s2 = states.copy()
    s2[:, 2] += 2 * math.pi
    np.testing.assert_allclose(
        interpolate(psi_values, GRID, s), interpolate(psi_values, GRID, s2), atol=1e-12
    )
    # beyond the px, py extent: outside every BRT
    assert np.isinf(interpolate(values, GRID, np.array([[11.0, 0, 0, 1, 1]]))).all()


def test_slice_area_of_a_known_box() -> None:
    coords = np.meshgrid(*[GRID.axis(i) for i in range(5)], indexing="ij")
    values = np.maximum(np.abs(coords[0]) - 3.0, np.abs(coords[1]) - 2.0)  # 6 m x 4 m
    area = slice_area(values, GRID, 0.3, 4.0, 4.0)
    assert area == pytest.approx(3 * 3 * 4.0)  # 3 x 3 nodes inside, each a 2 m x 2 m cell


def test_many_slices_at_once_equal_the_interpolated_value_on_their_nodes(
    rng: np.random.Generator,
) -> None:
    """slice_planes against interpolate() at the (px, py) nodes (an independent path: one
    5-D stencil per state); slice_areas against counting those nodes under a level."""
    values = rng.normal(0.0, 3.0, GRID.shape)
    rows = np.stack([rng.uniform(-7, 7, 30), rng.uniform(-1, 11, 30), rng.uniform(0, 10, 30)], 1)
    planes = slice_planes(values, GRID, rows)
    px, py = np.meshgrid(GRID.axis(0), GRID.axis(1), indexing="ij")
    level = rng.normal(0.0, 1.0, (*GRID.shape[:2], len(rows)))
    cell = GRID.spacing[0] * GRID.spacing[1]
    for s, (psi, v_r, v_h) in enumerate(rows):
        nodes = np.stack([px.ravel(), py.ravel(), *np.full((3, px.size), [[psi], [v_r], [v_h]])], 1)
        want = interpolate(values, GRID, nodes).reshape(px.shape)
        np.testing.assert_allclose(planes[:, :, s], want, rtol=1e-12, atol=1e-12)
        assert slice_area(values, GRID, psi, v_r, v_h, level[:, :, s]) == (
            (planes[:, :, s] <= level[:, :, s]).sum() * cell
        )
    np.testing.assert_array_equal(
        slice_areas(values, GRID, rows, level),
        [slice_area(values, GRID, *r, level[:, :, s]) for s, r in enumerate(rows)],
    )


def test_a_level_fields_planes_equal_the_level_at_their_nodes(rng: np.random.Generator) -> None:
    nodes = rng.uniform(0.0, 2.0, (GRID.shape[0], GRID.shape[1], GRID.shape[3], GRID.shape[4]))
    level = Level(nodes_m=nodes)
    speeds = rng.uniform(-1, 11, (20, 2))
    planes = level.planes(GRID, speeds[:, 0], speeds[:, 1])
    px, py = np.meshgrid(GRID.axis(0), GRID.axis(1), indexing="ij")
    for s, (v_r, v_h) in enumerate(speeds):
        states = np.stack(
            [px.ravel(), py.ravel(), 0 * px.ravel(), 0 * px.ravel() + v_r, 0 * px.ravel() + v_h], 1
        )
        np.testing.assert_allclose(
            planes[:, :, s], level.at(GRID, states).reshape(px.shape), rtol=1e-12
        )
        np.testing.assert_array_equal(planes[:, :, s], level.plane(GRID, v_r, v_h))


@pytest.fixture(scope="module")
def tiny_bank(tiny_bank_dir: Path) -> Path:
    return tiny_bank_dir  # conftest: built once per run


def test_a_tiny_bank_builds_with_a_manifest_checksums_and_a_monotone_lattice(
    tiny_bank: Path,
) -> None:
    manifest = json.loads((tiny_bank / "manifest.json").read_text())
    assert manifest["entries"] == 9 and manifest["monotonicity"]["ok"]
    assert manifest["monotonicity"]["nesting_violations"] == 0
    bank = load_bank(tiny_bank)
    full = bank.values(0)
    assert full.dtype == np.float16 and full.shape == tuple(manifest["grid"]["shape"])
    np.load(tiny_bank / "entries" / "0000.npy", allow_pickle=False)  # no pickle in the format
    # lookups round outward and queries answer
    assert bank.lookup((-5.0, 4.0, -1.0, 1.0)) == 0
    e = bank.lookup((0.5, 1.0, 0.1, 0.2))
    assert tuple(bank.boxes[e]) == (0.0, 3.0, 0.0, 0.6)
    v = bank.value_at(0, np.array([[0.0, 0.0, 0.0, 5.0, 5.0], [11.9, 7.9, 0.0, 0.0, 0.0]]))
    assert v[0] < 0 < v[1]
    assert bank.area(0, 0.0, 5.0, 5.0) >= bank.area(e, 0.0, 5.0, 5.0) > 0


def test_many_lookups_at_once_equal_a_search_of_every_entry(
    tiny_bank: Path, rng: np.random.Generator
) -> None:
    """lookup_many against the first entry whose box np.isclose-matches the outward box,
    for requests inside, across and beyond the lattice, and on one level."""
    bank = load_bank(tiny_bank)
    r = bank.manifest["config"]["reach"]
    a, w = r["a_h_levels_mps2"], r["w_h_levels_radps"]
    lo = np.stack([rng.uniform(a[0] - 1, a[-1], 300), rng.uniform(w[0] - 0.2, w[-1], 300)], 1)
    hi = lo + rng.uniform(0.0, 3.0, (300, 2)) * [1.0, 0.3]
    boxes = np.stack([lo[:, 0], hi[:, 0], lo[:, 1], hi[:, 1]], 1)
    boxes[:20, 1] = boxes[:20, 0] = a[1]  # degenerate, on a level
    want = [
        int(np.flatnonzero(np.all(np.isclose(bank.boxes, outward_box(b, a, w)), axis=1))[0])
        for b in boxes
    ]
    np.testing.assert_array_equal(bank.lookup_many(boxes), want)
    assert [bank.lookup(b) for b in boxes[:10]] == want[:10]


def test_a_rerun_rebuilds_only_missing_or_corrupted_entries(
    tiny_bank: Path, tmp_path: Path
) -> None:
    out = tmp_path / "bank"
    shutil.copytree(tiny_bank, out)
    (out / "entries" / "0003.npy").unlink()
    manifest = build_bank(load_config(REPO / "configs" / "tiny.toml"), out, progress=False).manifest
    assert manifest["timings"]["entries_reused"] == 8
    # a corrupted entry is refused by queries, then rebuilt by build-bank
    data = bytearray((out / "entries" / "0005.npy").read_bytes())
    data[-10] ^= 0xFF
    (out / "entries" / "0005.npy").write_bytes(bytes(data))
    with pytest.raises(BankError, match="checksum"):
        load_bank(out).values(5)
    manifest = build_bank(load_config(REPO / "configs" / "tiny.toml"), out, progress=False).manifest
    assert manifest["timings"]["entries_reused"] == 8
    load_bank(out).values(5)


def test_a_bank_built_under_another_config_is_refused_naming_the_fields(
    tiny_bank: Path, tmp_path: Path
) -> None:
    cfg_path = tmp_path / "other.toml"
    cfg_path.write_text(
        (REPO / "configs" / "tiny.toml").read_text().replace("horizon_s = 1.0", "horizon_s = 1.5")
    )
    with pytest.raises(UsageError, match=r"reach\.horizon_s \(1\.0 there, 1\.5 here\)"):
        build_bank(load_config(cfg_path), tiny_bank, progress=False)
    with pytest.raises(UsageError, match="horizon_s"):
        load_bank(tiny_bank, load_config(cfg_path))


@pytest.mark.parametrize(
    ("text", "quoted"),
    [
        ("a_h_levels_mps2 = [1.0, 0.0]", "[1.0, 0.0]"),
        ("horizon_s = -2.0", "-2.0"),
        ("n_px = 5", "spacing"),
        ("scheme = 'weno9'", "'weno9'"),
        ("nonsense = 1", "nonsense"),
    ],
)
def test_invalid_bank_configs_fail_with_one_message_quoting_the_value(
    tmp_path: Path, text: str, quoted: str
) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text(f"[reach]\n{text}\n")
    result = CliRunner().invoke(
        app, ["build-bank", "--config", str(cfg), "--out", str(tmp_path / "b")]
    )
    assert result.exit_code == 2, result.output
    assert quoted in result.output and "Traceback" not in result.output


def test_bank_info_prints_the_manifest_and_draws_a_slice(tiny_bank: Path, tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app, ["bank-info", str(tiny_bank), "--plot", str(tmp_path / "s.png")]
    )
    assert result.exit_code == 0, result.output
    assert '"format": "bayesbrt-bank/3"' in result.output
    assert (tmp_path / "s.png").stat().st_size > 10_000


def test_bank_info_on_a_folder_that_is_no_bank_exits_1(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["bank-info", str(tmp_path)])
    assert result.exit_code == 1 and "not a complete bank" in result.output


def test_calibration_finds_the_level_that_restores_a_shrunken_brt() -> None:
    from bayesbrt_cli.reach.calibrate import accuracy_against_reference

    coords = np.meshgrid(*[GRID.axis(i) for i in range(5)], indexing="ij")
    reference = np.hypot(coords[0], coords[1]) - 5.0  # a 5 m disk in every slice
    same = accuracy_against_reference(reference, GRID, reference, GRID)
    assert same["sign_agreement"] == 1.0 and same["volume_error"] == 0.0 and same["delta"] == 0.0
    shrunk = accuracy_against_reference(reference + 1.5, GRID, reference, GRID, coverage=0.9999)
    assert shrunk["false_safe_share"] > 0.3 and shrunk["volume_error"] < -0.3
    # the largest shifted value on the reference BRT's nodes (the outermost node at 4.47 m)
    want = (reference + 1.5)[reference <= 0].max()
    assert shrunk["delta"] == pytest.approx(want, abs=1e-9) and 0 < want <= 1.5
    assert shrunk["over_approximation"] == pytest.approx(0.0, abs=1e-9)


def test_the_bank_records_its_calibration_and_queries_use_the_level(tiny_bank: Path) -> None:
    manifest = json.loads((tiny_bank / "manifest.json").read_text())
    cal = manifest["calibration"]
    assert [e["entry"] for e in cal["entries"]] == [0]
    assert cal["reference"]["shape"][2] == 2 * manifest["grid"]["shape"][2]
    assert manifest["level_delta"] == cal["delta"] >= 0.0
    bank = load_bank(tiny_bank)
    # the level field: checksummed, its own coverage at least the asked share, and a
    # smaller over-approximation than the scalar delta's on the calibrated entry
    field = cal["level_field"]
    assert field["sha256"] == sha256_file(tiny_bank / field["file"])
    fit = cal["entries"][0]["level_field"]
    assert fit["coverage"] >= cal["coverage"]
    assert fit["over_approximation"] < cal["entries"][0]["over_approximation"]
    assert cal["worst_over_approximation"] == field["worst_over_approximation"]
    level = bank.level
    assert level.is_field and level.nodes_m.shape == (17, 17, 5, 5)
    assert 0.0 <= level.min_m <= level.max_m == field["max_m"]
    assert bank.area(0, 0.0, 5.0, 5.0) >= bank.area(0, 0.0, 5.0, 5.0, level=0.0)
    assert bank.area(0, 0.0, 5.0, 5.0, level=level.max_m) >= bank.area(0, 0.0, 5.0, 5.0)


def test_a_corrupted_level_field_is_refused_and_recalibrated(
    tiny_bank: Path, tmp_path: Path
) -> None:
    bank_dir = tmp_path / "bank"
    shutil.copytree(tiny_bank, bank_dir)
    path = bank_dir / "level_field.npy"
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(BankError, match="level_field.npy: checksum mismatch"):
        _ = load_bank(bank_dir).level
    build_bank(load_config(REPO / "configs" / "tiny.toml"), bank_dir, progress=False)
    assert load_bank(bank_dir).level.is_field  # entries reused, field fitted again


def test_a_bank_without_a_level_field_reads_its_scalar_delta(tiny_bank: Path) -> None:
    cfg = load_config(REPO / "configs" / "tiny.toml")
    scalar = dataclasses.replace(cfg, reach=dataclasses.replace(cfg.reach, level_field_ring_m=0.0))
    manifest = json.loads((tiny_bank / "manifest.json").read_text())
    manifest["calibration"].pop("level_field")
    bank = load_bank(tiny_bank)
    bank.manifest = manifest
    bank._cache.clear()
    assert not bank.level.is_field and bank.level.constant_m == manifest["level_delta"]
    assert scalar.section_hash("vehicle", "reach") != cfg.section_hash("vehicle", "reach")


def _relative_step(
    x: np.ndarray, a_r: float, steer: float, a_h: float, w_h: float, dt: float, dyn
) -> np.ndarray:
    from bayesbrt_cli.reach.dynamics import state_derivative

    beta = math.atan(dyn.lr_m / (dyn.lr_m + dyn.lf_m) * math.tan(steer))
    x = x + dt * np.asarray(state_derivative(tuple(x), a_r, beta, a_h, w_h, dyn))
    x[2] = (x[2] + math.pi) % (2 * math.pi) - math.pi
    x[3:] = np.clip(x[3:], dyn.v_min_mps, dyn.v_max_mps)
    return x


def test_the_safe_control_keeps_a_worst_case_human_out_from_outside_the_calibrated_brt(
    tiny_bank: Path,
) -> None:
    from bayesbrt_cli.reach.query import safe_control, value_gradient
    from bayesbrt_cli.reach.target import box_signed_distance

    bank = load_bank(tiny_bank)
    grid, dyn, values = bank.grid, bank.dynamics, np.asarray(bank.values(0), np.float32)
    a_lo, a_hi, w_lo, w_hi = bank.boxes[0]
    rng = np.random.default_rng(7)
    starts = []
    while len(starts) < 15:
        s = np.array(
            [
                rng.uniform(-8, 8),
                rng.uniform(-6, 6),
                rng.uniform(-3, 3),
                rng.uniform(1, 9),
                rng.uniform(1, 9),
            ]
        )
        level = bank.level.at(grid, s[None])[0]  # the calibrated level field there
        if level + 0.2 < bank.value_at(0, s[None])[0] < level + 1.0:
            starts.append(s)
    for x in starts:
        for _ in range(20):  # the bank's horizon, 1 s, in 0.05 s steps
            a_r, steer = safe_control(values, grid, x, dyn)
            # the worst-case human: minimise the value's rate (the gradient's signs)
            grad = value_gradient(values, grid, x)
            a_h = a_lo if grad[4] > 0 else a_hi
            w_h = w_lo if grad[2] > 0 else w_hi
            x = _relative_step(x, a_r, steer, a_h, w_h, 0.05, dyn)
            assert float(box_signed_distance(x[0], x[1], x[2], 4.6, 1.8, 4.6, 1.8)) > 0.0


def test_two_workers_build_the_same_bank_byte_for_byte(tiny_bank: Path, tmp_path: Path) -> None:
    import dataclasses

    cfg = load_config(REPO / "configs" / "tiny.toml")
    small = dataclasses.replace(
        cfg, reach=dataclasses.replace(cfg.reach, memory_budget_mb=20.0, calibration_entries=0)
    )
    build_bank(small, tmp_path / "w2", workers=2, progress=False)
    a = load_bank(tiny_bank)
    b = load_bank(tmp_path / "w2")
    assert json.loads((tmp_path / "w2" / "manifest.json").read_text())["timings"]["batch_size"] < 9
    assert a.sha256 == b.sha256  # identical float16 entries


def test_two_workers_solve_the_calibration_references_as_one_process_does(
    tmp_path: Path,
) -> None:
    """With --workers 2 the missing references are solved in the workers and written
    here: in a fresh build in the same queue as the entries' batches, ahead of them; in a
    rerun with every entry kept, two at a time in the calibration. Each is the reference
    the building process solves itself, bit for bit, and the calibration reads them as it
    reads its own."""
    from bayesbrt_cli.adapters import bank_spec
    from bayesbrt_cli.reach.plan import solve_reference

    cfg = load_config(REPO / "configs" / "tiny.toml")
    two = dataclasses.replace(cfg, reach=dataclasses.replace(cfg.reach, calibration_entries=2))
    manifest = build_bank(two, tmp_path / "w2", workers=2, progress=False).manifest
    assert manifest["resources"]["reference_workers"] == 2
    assert manifest["resources"]["references_with_entries"]
    assert manifest["timings"]["batch_size"] < manifest["storage"]["entries_stored"]
    assert manifest["timings"]["references_solved_with_entries"] == 2
    first = {f.name: np.load(f) for f in (tmp_path / "w2" / "reference").glob("*.npy")}
    shutil.rmtree(tmp_path / "w2" / "reference")
    again = build_bank(two, tmp_path / "w2", workers=2, progress=False).manifest
    assert again["timings"]["entries_solved"] == 0
    assert again["timings"]["references_solved_with_entries"] == 0
    assert again["calibration"]["entries"] == manifest["calibration"]["entries"]
    boxes = load_bank(tmp_path / "w2").boxes
    files = sorted((tmp_path / "w2" / "reference").glob("*.npy"))
    assert [e["entry"] for e in manifest["calibration"]["entries"]] == [
        int(f.name[:4]) for f in files
    ]
    assert len(files) == 2
    for f in files:
        _, here = solve_reference(bank_spec(two), boxes, int(f.name[:4]))
        assert np.array_equal(np.load(f), here)
        assert np.array_equal(first[f.name], here)


def test_a_dask_cluster_builds_the_same_bank_byte_for_byte(tiny_bank: Path, tmp_path: Path) -> None:
    """--backend dask --scheduler ADDR: the batches are solved on the cluster's workers
    (here a local cluster of two processes, reached by its address as a user's cluster
    is) and written and checksummed by the client, the same files as a build on one core.
    (--backend dask without --scheduler starts such a cluster itself: the pool replay's
    dask test runs.)"""
    pytest.importorskip("dask.distributed")
    cfg = load_config(REPO / "configs" / "tiny.toml")
    small = dataclasses.replace(cfg, reach=dataclasses.replace(cfg.reach, memory_budget_mb=20.0))
    import dask
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        manifest = build_bank(
            small,
            tmp_path / "remote",
            progress=False,
            backend="dask",
            scheduler=cluster.scheduler_address,
        ).manifest
    assert manifest["timings"]["entries_solved"] == 9 and manifest["timings"]["batch_size"] < 9
    assert load_bank(tiny_bank).sha256 == load_bank(tmp_path / "remote").sha256
    # the calibration's reference was solved on the cluster too: the same file
    (reference,) = sorted((tmp_path / "remote" / "reference").glob("*.npy"))
    assert reference.read_bytes() == (tiny_bank / "reference" / reference.name).read_bytes()
    assert (
        manifest["calibration"]["entries"]
        == json.loads((tiny_bank / "manifest.json").read_text())["calibration"]["entries"]
    )
    # no scheduler at the address: one message, nothing built
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        with pytest.raises(UsageError, match="cannot reach it"):
            build_bank(
                small,
                tmp_path / "none",
                progress=False,
                backend="dask",
                scheduler="tcp://127.0.0.1:9",
            )
    assert not list((tmp_path / "none" / "entries").glob("*.npy"))


def test_bad_backend_options_of_build_bank_give_one_clear_message(tmp_path: Path) -> None:
    cases = [
        (["--backend", "slurm"], "'slurm' is not one of"),  # Typer's choice error
        (["--scheduler", "tcp://127.0.0.1:9"], "--scheduler needs --backend dask"),
    ]
    for extra, message in cases:
        result = CliRunner().invoke(
            app,
            ["build-bank", "--config", str(REPO / "configs" / "tiny.toml"), "--out",
             str(tmp_path / "b"), "--quiet", *extra],
        )  # fmt: skip
        assert result.exit_code == 2, result.output
        assert message in result.output and "Traceback" not in result.output
        assert not (tmp_path / "b" / "entries").exists()


def test_float64_is_selectable_and_agrees_with_float32() -> None:
    import jax

    from bayesbrt_cli.reach.brt import solve_relative_brts
    from bayesbrt_cli.reach.dynamics import RelativeDynamics
    from bayesbrt_cli.reach.solver import SolverSettings

    grid = relative_grid(12.0, 8.0, 10.0, (13, 13, 8, 4, 4))
    dyn = RelativeDynamics(v_max_mps=10.0)
    box = np.array([(-4.0, 3.0, -0.6, 0.6)])
    fast = SolverSettings(scheme="first_order", integrator="euler")
    single, _ = solve_relative_brts(grid, dyn, box, tuple(box[0]), 1.0, settings=fast)
    with jax.enable_x64(True):
        double, _ = solve_relative_brts(
            grid, dyn, box, tuple(box[0]), 1.0, settings=fast, dtype=np.float64
        )
        assert double.dtype == np.float64
        np.testing.assert_allclose(np.asarray(double), np.asarray(single), atol=1e-4)


def test_the_monotone_closure_lowers_a_wider_box_to_its_narrower_ones_and_is_idempotent(
    tmp_path: Path,
) -> None:
    from bayesbrt_cli.formats.bank import closure_records, closure_rewriter, entry_loader
    from bayesbrt_cli.processes import GracefulInterrupt
    from bayesbrt_cli.reach.lattice import check_monotonicity, monotone_closure

    a_levels, w_levels = (-1.0, 0.0, 1.0), (-0.5, 0.5)
    boxes = lattice_boxes(a_levels, w_levels)  # full [-1, 1] first, then [-1, 0], [0, 1]
    entries = tmp_path / "entries"
    entries.mkdir()
    rng = np.random.default_rng(5)
    narrow = rng.normal(size=(4, 4, 3, 2, 2)).astype(np.float16)
    for k, box in enumerate(boxes):
        values = narrow - np.float16(0.5) if box[0] == -1 and box[1] == 1 else narrow
        if k == 0:
            values = values.copy()
            values[1, 2, 0, 1, 1] = np.float16(3.0)  # the wide box "forgot" a point
        np.save(entries / f"{k:04d}.npy", values, allow_pickle=False)
        (entries / f"{k:04d}.json").write_text(
            json.dumps({"entry": k, "sha256": sha256_file(entries / f"{k:04d}.npy")})
        )
    sources = np.full(len(boxes), -1)
    load, rewrite = entry_loader(entries, sources), closure_rewriter(entries, GracefulInterrupt())
    before = check_monotonicity(boxes, 0.0, load)
    assert before["nesting_violations"] >= 0 and not before["ok"]
    changed = monotone_closure(boxes, a_levels, w_levels, load, rewrite)
    stats, records = closure_records(entries, sources, changed)
    assert stats["entries_lowered"] == 1 and stats["points_lowered"] == 1
    after = check_monotonicity(boxes, 0.0, load)
    assert after["ok"] and after["nesting_violations"] == 0
    full = np.load(entries / "0000.npy")
    assert full[1, 2, 0, 1, 1] == narrow[1, 2, 0, 1, 1]  # the min of its narrower boxes
    assert records[0]["sha256"] == sha256_file(entries / "0000.npy")
    again, _ = closure_records(
        entries, sources, monotone_closure(boxes, a_levels, w_levels, load, rewrite)
    )
    assert again["entries_rewritten_this_run"] == 0 and again["points_lowered"] == 1


def test_entries_are_stored_with_the_slice_plane_contiguous_and_read_back_logically(
    tiny_bank: Path,
) -> None:
    bank = load_bank(tiny_bank)
    shape = tuple(bank.manifest["grid"]["shape"])
    stored = np.load(tiny_bank / "entries" / "0000.npy", mmap_mode="r")
    assert stored.shape == (shape[2], shape[3], shape[4], shape[0], shape[1])
    assert stored.flags["C_CONTIGUOUS"]
    logical = bank.values(0)
    assert logical.shape == shape
    np.testing.assert_array_equal(logical[3, 5, 2, 1, 4], stored[2, 1, 4, 3, 5])
    # interpolation reads the strided view without copying it and agrees with a copy
    states = np.array([[1.3, -2.2, 0.4, 3.1, 6.7], [-5.0, 4.0, -2.9, 9.0, 0.5]])
    np.testing.assert_array_equal(
        interpolate(logical, bank.grid, states),
        interpolate(np.ascontiguousarray(logical), bank.grid, states),
    )


def test_a_bank_of_an_older_format_is_refused_with_how_to_fix_it(
    tiny_bank: Path, tmp_path: Path
) -> None:
    out = tmp_path / "bank"
    shutil.copytree(tiny_bank, out)
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["format"] = "bayesbrt-bank/1"
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(BankError, match="rerun build-bank"):
        load_bank(out)
