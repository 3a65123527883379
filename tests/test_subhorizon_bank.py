"""The sub-horizon bank: schedules of boxes (one per sub-horizon of look-ahead) solved as a
tree, their lookup, nesting along every sub-horizon's lattice, mirror images, resume, and
the one-sub-horizon bank, which stays today's byte for byte."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from bayesbrt_cli.adapters import bank_spec, reach_problem
from bayesbrt_cli.cli import app
from bayesbrt_cli.config import (
    ConfigError,
    config_from_dict,
    load_config,
    overlay,
    read_toml,
)
from bayesbrt_cli.formats.bank import INDEX_SCHEMA, bank_config_hash, entry_loader, load_bank
from bayesbrt_cli.reach.brt import solve_relative_brts, solve_relative_brts_schedule
from bayesbrt_cli.reach.lattice import (
    check_monotonicity,
    children,
    lattice_entries,
    mirror_sources,
    stored_count,
)
from bayesbrt_cli.reach.plan import level_sizes, plan_tasks, solve_task, tree_cost
from bayesbrt_cli.reach.query import lattice_boxes, outward_box, schedule_boxes
from bayesbrt_cli.reach.storage import DISK_ORDER, encode, mirror_psi_index
from bayesbrt_cli.stages.build_bank import build_bank, build_estimate

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "configs" / "tiny.toml"
# tiny's lattice on [0, 0.5] s of look-ahead, a far lattice of 3 boxes (the full box and
# its two yaw-rate halves) on [0.5, 1] s: 9 x 3 = 27 schedules, 15 stored
SUB2 = {
    "sub_horizons_s": [0.5],
    "far_a_h_levels_mps2": [[-4.0, 3.0]],
    "far_w_h_levels_radps": [[-0.6, 0.0, 0.6]],
    "mirror_entries": True,
}
TODAYS_TINY_HASH = "ecaeabc5888378a3"  # tiny.toml's bank config hash before sub-horizons


def _tiny(**reach):
    return config_from_dict(overlay(read_toml(TINY), {"reach": reach}), source=str(TINY))


def _stored(values: np.ndarray, storage: str) -> np.ndarray:
    """Solved values (B, *grid) as the bank stores them (encoded, disk order)."""
    return np.stack([encode(v, storage).transpose(DISK_ORDER) for v in np.asarray(values)])


def _task_entries(cfg, boxes, tasks, sizes) -> dict[int, np.ndarray]:
    got: dict[int, np.ndarray] = {}
    for task in tasks:
        for batch in solve_task(bank_spec(cfg), boxes, task, sizes):
            for values, rec in batch:
                assert rec["entry"] not in got  # every schedule solved once
                got[rec["entry"]] = values
    return got


@pytest.fixture(scope="module")
def sub2_bank(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sub2") / "bank"
    build_bank(_tiny(**SUB2), out, progress=False)
    return out


# --------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    ("reach", "quoted"),
    [
        ({"sub_horizons_s": [1.0]}, "strictly inside (0, horizon_s = 1)"),
        ({"sub_horizons_s": [0.0]}, "must be a number > 0"),
        ({"sub_horizons_s": [0.6, 0.3]}, "strictly increasing"),
        ({"sub_horizons_s": [0.5], "far_a_h_levels_mps2": [[-4.0, 3.0]] * 2}, "one level list"),
        ({"far_w_h_levels_radps": [[-0.6, 0.6]]}, "one level list"),
        ({"sub_horizons_s": [0.5], "far_a_h_levels_mps2": [[-4.0, 2.0]]}, "main lattice's ends"),
        ({"sub_horizons_s": [0.5], "far_a_h_levels_mps2": [[-4.0, 3.0, 1.0]]}, "increasing"),
        ({"sub_horizons_s": [0.5], "far_a_h_levels_mps2": [[-4.0, -9.0, 3.0]]}, "increasing"),
        ({"sub_horizons_s": [0.5], "far_w_h_levels_radps": [[-0.6, 9.0]]}, "<= 5"),
        ({"sub_horizons_s": [0.5], "far_a_h_levels_mps2": [-4.0, 3.0]}, "list of lists"),
        (
            {
                "sub_horizons_s": [0.5],
                "far_w_h_levels_radps": [[-0.6, 0.1, 0.6]],
                "mirror_entries": True,
            },
            "far yaw-rate lattice symmetric",
        ),
    ],
)
def test_a_bad_sub_horizon_setting_is_one_message_and_exit_2(
    tmp_path: Path, reach: dict, quoted: str
) -> None:
    with pytest.raises(ConfigError) as info:
        _tiny(**reach)
    assert quoted in str(info.value) and "\n" not in str(info.value)
    path = tmp_path / "bad.toml"
    lines = [f"{k} = {json.dumps(v)}" for k, v in {**read_toml(TINY)["reach"], **reach}.items()]
    path.write_text("[reach]\n" + "\n".join(lines) + "\n")
    result = CliRunner().invoke(
        app, ["build-bank", "--config", str(path), "--out", str(tmp_path / "b")]
    )
    assert result.exit_code == 2, result.output
    assert quoted in result.output and "Traceback" not in result.output


def test_the_presets_state_their_entry_counts_and_the_middle_yaw_lattice_mirrors() -> None:
    base = load_config(REPO / "configs" / "real.toml").to_dict()
    counts = {}
    for name in ("sub2_near05", "sub2_near1", "sub3"):
        preset = REPO / "configs" / "presets" / f"{name}.toml"
        cfg = config_from_dict(overlay(base, read_toml(preset)), source=str(preset))
        assert cfg.reach.mirror_entries
        counts[name] = stored_count(bank_spec(cfg).lattice)
        text = preset.read_text()
        assert f"{counts[name][0]} entries" in text and f"{counts[name][1]} solved" in text
    assert counts == {"sub2_near05": (420, 252), "sub2_near1": (420, 252), "sub3": (324, 180)}


# --------------------------------------------------------------------------- one sub-horizon


def test_the_sub_horizon_keys_at_their_defaults_build_todays_bank_byte_for_byte(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """tiny.toml as is and with the three keys written out at their defaults: the same
    config hash as before they existed, today's index schema and config, and every file
    the same bytes (the manifest's timings and the sidecars' seconds aside)."""
    import secrets

    monkeypatch.setattr(secrets, "token_hex", lambda n=8: "0123456789abcdef")
    plain = load_config(TINY)
    spelled = _tiny(sub_horizons_s=[], far_a_h_levels_mps2=[], far_w_h_levels_radps=[])
    assert bank_config_hash(plain) == bank_config_hash(spelled) == TODAYS_TINY_HASH
    assert plain.hash == spelled.hash and "sub_horizons_s" not in plain.to_dict()["reach"]
    build_bank(plain, tmp_path / "a", progress=False)
    build_bank(spelled, tmp_path / "b", progress=False)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*.*"))
    assert files == sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*.*"))
    assert len(files) > 20
    for name in files:
        a, b = (tmp_path / "a" / name).read_bytes(), (tmp_path / "b" / name).read_bytes()
        if a == b:
            continue
        assert name.suffix == ".json", name
        ja, jb = json.loads(a), json.loads(b)
        for j in (ja, jb):
            j.pop("seconds", None)
            if name.name == "manifest.json":
                j.pop("timings")
                j["resources"].pop("available_memory_bytes")
                j["calibration"].pop("seconds")
        assert ja == jb, name
    manifest = json.loads((tmp_path / "a" / "manifest.json").read_text())
    assert "sub_horizons_s" not in manifest["config"]["reach"] and "sub_horizons" not in manifest
    assert pq.read_schema(tmp_path / "a" / "index.parquet").remove_metadata() == INDEX_SCHEMA
    bank = load_bank(tmp_path / "a")
    np.testing.assert_array_equal(bank.sub_horizons_s, [0.0, 1.0])
    np.testing.assert_array_equal(bank.schedules[:, 0], bank.boxes)


def test_one_sub_horizon_through_the_tree_gives_todays_entries_bit_for_bit() -> None:
    cfg = load_config(TINY)
    boxes, a_levels, w_levels = lattice_entries(bank_spec(cfg).lattice)
    np.testing.assert_array_equal(boxes, lattice_boxes(a_levels, w_levels))
    todo = list(range(len(boxes)))
    sizes = level_sizes(todo, [len(boxes)], 4)
    tasks = plan_tasks(todo, [len(boxes)], [1.0], sizes, parts=4)
    assert sizes == [3] and sorted(len(t[1]) for t in tasks) == [3, 3, 3]  # today's batches
    got = _task_entries(cfg, boxes, tasks, sizes)
    p = reach_problem(cfg)
    grid, dyn, feet, settings = p.grid, p.dynamics, p.footprints, p.settings
    want, _ = solve_relative_brts(
        grid, dyn, boxes, cfg.reach.full_box, cfg.reach.horizon_s, feet, settings
    )
    want = _stored(want, cfg.reach.storage)
    for k in todo:
        np.testing.assert_array_equal(got[k], want[k])


# --------------------------------------------------------------------------- the tree


def test_a_two_sub_horizon_trees_entries_are_each_schedule_solved_whole_bit_for_bit() -> None:
    """The whole tree in one process and the tree cut into tasks for four workers both
    give, for every stored schedule, what solving that schedule whole gives."""
    cfg = _tiny(**SUB2)
    r = cfg.reach
    schedules, _, _ = lattice_entries(bank_spec(cfg).lattice)
    assert schedules.shape == (27, 2, 4)
    np.testing.assert_array_equal(schedules[0], [r.full_box, r.full_box])
    # far-major: the schedules that share a far box are contiguous
    assert all((schedules[9 * i : 9 * i + 9, 1] == schedules[9 * i, 1]).all() for i in range(3))
    sources = mirror_sources(schedules, True)
    todo = [e for e in range(27) if sources[e] < 0]
    assert len(todo) == stored_count(bank_spec(cfg).lattice)[1] == 15
    counts, shares = [9, 3], [0.5, 0.5]
    sizes = level_sizes(todo, counts, 4)
    whole = plan_tasks(todo, counts, shares, sizes, parts=1)
    cut = plan_tasks(todo, counts, shares, sizes, parts=4)
    assert len(whole) == 1 and len(cut) >= 4
    assert sorted(e for t in cut for e in t[1]) == todo
    flat = len(todo)
    assert tree_cost(whole[0], counts, shares) < sum(tree_cost(t, counts, shares) for t in cut)
    assert sum(tree_cost(t, counts, shares) for t in cut) < flat
    p = reach_problem(cfg)
    grid, dyn, feet, settings = p.grid, p.dynamics, p.footprints, p.settings
    want, _ = solve_relative_brts_schedule(
        grid, dyn, schedules[todo], r.sub_horizon_boundaries_s, r.full_box, feet, settings
    )
    want = dict(zip(todo, _stored(want, r.storage), strict=True))
    for tasks in (whole, cut):
        got = _task_entries(cfg, schedules, tasks, sizes)
        assert sorted(got) == todo
        for e in todo:
            np.testing.assert_array_equal(got[e], want[e])


def test_the_estimate_counts_the_values_the_tree_holds_and_its_cost() -> None:
    one = build_estimate(_tiny(mirror_entries=True))
    two = build_estimate(_tiny(**SUB2))
    grid_nodes = one["grid_nodes"]
    assert "tree_held_bytes" not in one and "sub_horizons" not in one
    # one batch of far values (3 far boxes, at most the batch) held while the near solves run
    assert two["tree_held_bytes"] == min(two["batch_size"], 3) * grid_nodes * 4
    assert two["memory_bytes"]["solve"] >= one["memory_bytes"]["solve"] + two["tree_held_bytes"]
    tree = two["sub_horizons"]
    assert tree["flat_cost_brts"] == 15 and tree["boxes_per_sub_horizon"] == [9, 3]
    # the far half once per far box stored or self-mirrored (2), the near half per entry
    assert tree["tree_cost_brts"] == pytest.approx(0.5 * 2 + 0.5 * 15, abs=0.05)
    assert two["n_steps"] == sum(tree["n_steps_per_sub_horizon"])


# --------------------------------------------------------------------------- the bank


def test_a_two_sub_horizon_bank_reads_its_schedules_and_boundaries(sub2_bank: Path) -> None:
    bank = load_bank(sub2_bank)
    manifest = json.loads((sub2_bank / "manifest.json").read_text())
    np.testing.assert_array_equal(bank.sub_horizons_s, [0.0, 0.5, 1.0])
    levels = [((-4.0, 0.0, 3.0), (-0.6, 0.0, 0.6)), ((-4.0, 3.0), (-0.6, 0.0, 0.6))]
    np.testing.assert_array_equal(bank.schedules, schedule_boxes(levels))
    hull = bank.schedules
    np.testing.assert_array_equal(bank.boxes[:, 0], hull[:, :, 0].min(1))
    np.testing.assert_array_equal(bank.boxes[:, 3], hull[:, :, 3].max(1))
    assert manifest["entries"] == 27 and manifest["storage"]["entries_stored"] == 15
    assert manifest["sub_horizons"]["boxes_per_sub_horizon"] == [9, 3]
    assert manifest["timings"]["entries_solved"] == 15
    assert len(manifest["solver"]["n_steps"]) == 2
    assert bank.verify()["entries_verified"] == 15


def test_lookup_many_rounds_each_sub_horizon_outward_on_its_own_lattice(
    sub2_bank: Path, rng: np.random.Generator
) -> None:
    bank = load_bank(sub2_bank)
    levels = [((-4.0, 0.0, 3.0), (-0.6, 0.0, 0.6)), ((-4.0, 3.0), (-0.6, 0.0, 0.6))]
    a = np.sort(rng.uniform(-5.0, 4.0, size=(200, 2, 2)), axis=2)
    w = np.sort(rng.uniform(-0.7, 0.7, size=(200, 2, 2)), axis=2)
    requests = np.concatenate([a, w], axis=2)  # (N, J, 4)
    entries = bank.lookup_many(requests)
    for n, e in enumerate(entries):
        for k, (a_k, w_k) in enumerate(levels):
            assert tuple(bank.schedules[e, k]) == outward_box(requests[n, k], a_k, w_k)
    # one box for the whole horizon: that box on every sub-horizon, each rounded on its own
    same = bank.lookup_many(requests[:, 0])
    np.testing.assert_array_equal(same, bank.lookup_many(requests[:, [0, 0]]))
    inside = bank.lookup_many([[-1.0, 1.0, 0.1, 0.2]])[0]
    np.testing.assert_array_equal(bank.schedules[inside], [[-4, 3, 0, 0.6], [-4, 3, 0, 0.6]])
    assert bank.lookup([[-3.0, -1.0, -0.5, -0.1], [-1.0, 1.0, 0.1, 0.2]]) == 1 + 9 * 2
    with pytest.raises(ValueError, match=r"\(N, 2, 4\)"):
        bank.lookup_many(np.zeros((3, 3, 4)))


def test_the_monotonicity_check_passes_a_two_sub_horizon_bank_and_catches_a_planted_break(
    sub2_bank: Path, tmp_path: Path
) -> None:
    """Every schedule against each one with a single sub-horizon's box one level narrower:
    12 near pairs per far box and 2 far pairs per near box (12 x 3 + 2 x 9). A point of
    the all-full schedule lifted out of its BRT where the schedule with only the FAR box
    narrowed is inside it is a violation."""
    manifest = json.loads((sub2_bank / "manifest.json").read_text())
    assert manifest["monotonicity"]["ok"] and manifest["monotonicity"]["pairs_checked"] == 54
    assert manifest["monotonicity"]["nesting_violations"] == 0
    out = tmp_path / "bank"
    shutil.copytree(sub2_bank, out)
    bank = load_bank(out)
    schedules = bank.schedules
    a_levels, w_levels = [(-4.0, 0.0, 3.0), (-4.0, 3.0)], [(-0.6, 0.0, 0.6)] * 2
    far_narrowed = int(np.flatnonzero((schedules[:, 0] == schedules[0, 0]).all(1))[2])
    assert far_narrowed in children(schedules, a_levels, w_levels)[0]
    assert bank.mirror_of[far_narrowed] == -1
    inside = np.load(out / "entries" / f"{far_narrowed:04d}.npy")
    at = np.unravel_index(int(np.argmin(inside)), inside.shape)
    full = np.load(out / "entries" / "0000.npy")
    assert full[at] <= 0
    full[at] = np.float16(5.0)
    np.save(out / "entries" / "0000.npy", full, allow_pickle=False)
    load = entry_loader(out / "entries", bank.mirror_of)
    check = check_monotonicity(schedules, 0.1, load, a_levels, w_levels, "float16")
    assert check["pairs_checked"] == 54
    assert not check["ok"] and check["nesting_violations"] >= 1


def test_mirror_schedules_read_as_their_images(sub2_bank: Path) -> None:
    """A mirror entry is its source with every sub-horizon's yaw-rate box mirrored, read as
    the source's values with py and psi mirrored; and it is the mirror schedule's own
    solution up to the scheme's rounding (the same zero set but for a few nodes)."""
    bank = load_bank(sub2_bank)
    mirrors = np.flatnonzero(bank.mirror_of >= 0)
    assert len(mirrors) == 12
    for e in mirrors:
        source = int(bank.mirror_of[e])
        s, m = bank.schedules[source], bank.schedules[e]
        np.testing.assert_array_equal(m[:, :2], s[:, :2])
        np.testing.assert_allclose(m[:, 2:], -s[:, :1:-1])
        got = np.asarray(bank.values(int(e)))
        src = np.asarray(bank.values(source))
        np.testing.assert_array_equal(got, src[:, ::-1][:, :, mirror_psi_index(src.shape[2])])
    cfg = _tiny(**SUB2)
    r = cfg.reach
    p = reach_problem(cfg)
    grid, dyn, feet, settings = p.grid, p.dynamics, p.footprints, p.settings
    e = int(mirrors[-1])
    direct, _ = solve_relative_brts_schedule(
        grid, dyn, bank.schedules[[e]], r.sub_horizon_boundaries_s, r.full_box, feet, settings
    )
    agree = (np.asarray(direct[0]) <= 0) == (np.asarray(bank.values(e), np.float32) <= 0)
    assert agree.mean() > 0.999


def test_a_resumed_build_after_deleting_entries_equals_a_fresh_one(
    sub2_bank: Path, tmp_path: Path
) -> None:
    out = tmp_path / "bank"
    shutil.copytree(sub2_bank, out)
    fresh = load_bank(sub2_bank)
    gone = [0, 20, 23]  # the all-full schedule and two under the far box w in [0, 0.6]
    assert all(fresh.mirror_of[k] == -1 for k in gone)
    for k in gone:
        (out / "entries" / f"{k:04d}.npy").unlink()
        (out / "entries" / f"{k:04d}.json").unlink()
    manifest = build_bank(_tiny(**SUB2), out, progress=False).manifest
    assert manifest["timings"]["entries_solved"] == 3
    assert manifest["timings"]["entries_reused"] == 12
    # only what is missing: two far solves (of their far boxes) and three near ones
    assert manifest["timings"]["tree_cost_brts_this_run"] == pytest.approx(
        0.5 * 2 + 0.5 * 3, abs=0.05
    )
    assert load_bank(out).sha256 == fresh.sha256
    assert manifest["monotonicity"]["ok"]


def test_a_sub_horizon_bank_carries_the_one_box_bank_of_its_nearest_lattice(
    sub2_bank: Path, tmp_path: Path
) -> None:
    from bayesbrt_cli.errors import BankError, UsageError
    from bayesbrt_cli.stages.build_bank import one_box_config

    bank = load_bank(sub2_bank)
    oracle = bank.paper_oracle
    assert oracle.folder == sub2_bank / "oracle" and len(oracle.sub_horizons_s) == 2
    assert oracle.manifest["config_hash"] == bank_config_hash(one_box_config(_tiny(**SUB2)))
    assert oracle.grid == bank.grid
    # every box of the nearest lattice, over the whole horizon, is one of its entries
    near_a, near_w = bank.sub_horizon_levels[0]
    for box in oracle.boxes:
        assert np.isin(box[:2], near_a).all() and np.isin(box[2:], near_w).all()
    assert len(oracle.boxes) == len({tuple(b) for b in bank.schedules[:, 0]})
    # without it the bank cannot give the paper's oracle; build-bank builds it again
    broken = tmp_path / "bank"
    shutil.copytree(sub2_bank, broken, symlinks=True)
    shutil.rmtree(broken / "oracle")
    with pytest.raises(BankError, match="one-box bank"):
        _ = load_bank(broken).paper_oracle
    build_bank(_tiny(**SUB2), broken, progress=False)
    assert load_bank(broken).paper_oracle.sha256 == oracle.sha256
    # the one nesting allowed is that folder: a bank inside a bank elsewhere is refused
    with pytest.raises(UsageError, match="inside the output folder"):
        build_bank(_tiny(), broken / "entries" / "x", progress=False)
