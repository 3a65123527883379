"""Bank storage: the uint8 codec (rounded down, bounded error), mirror-image entries, and the
bank built with both against one that stores every entry in float16."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bayesbrt_cli.config import ConfigError, config_from_dict, load_config
from bayesbrt_cli.errors import BankError
from bayesbrt_cli.formats.bank import bank_config_hash, load_bank
from bayesbrt_cli.reach.lattice import mirror_sources
from bayesbrt_cli.reach.query import interpolate, lattice_boxes, slice_plane
from bayesbrt_cli.reach.storage import (
    UINT8_OFFSET_M,
    UINT8_STEP_M,
    UINT8_TOP_M,
    EntryView,
    decode,
    encode,
    mirror_psi_index,
)
from bayesbrt_cli.stages.build_bank import build_bank

REPO = Path(__file__).resolve().parents[1]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-10, 40, allow_nan=False, width=32), min_size=1, max_size=50))
def test_uint8_rounds_down_by_at_most_one_step_inside_its_range(values: list[float]) -> None:
    v = np.array(values, dtype=np.float32)
    back = decode(encode(v, "uint8"), "uint8").astype(np.float64)
    inside = (v >= UINT8_OFFSET_M) & (v <= UINT8_TOP_M)
    assert (back[inside] <= v[inside]).all()  # never above the solved value: the safe side
    assert (v[inside] - back[inside] <= UINT8_STEP_M).all()
    assert (back[v > UINT8_TOP_M] == UINT8_TOP_M).all()  # far away: still below the truth
    assert (back[v < UINT8_OFFSET_M] == UINT8_OFFSET_M).all()  # deep inside: still inside
    # monotone: the order of values is kept, so minima of codes are codes of minima
    order = np.argsort(v, kind="stable")
    assert (np.diff(encode(v, "uint8")[order].astype(int)) >= 0).all()


def test_uint8_keeps_every_zero_level_point_inside() -> None:
    v = np.array([-1e-6, 0.0, 1e-6, 0.03, 0.0625, 0.07], dtype=np.float32)
    assert (decode(encode(v, "uint8"), "uint8")[:2] <= 0).all()  # inside stays inside
    # just outside may round onto the zero level (over-approximation < 1/16 m), never below
    assert (decode(encode(v, "uint8"), "uint8") <= v).all()


def _mirror_copy(values: np.ndarray) -> np.ndarray:
    return values[:, ::-1][:, :, mirror_psi_index(values.shape[2])]


def test_a_mirrored_view_reads_like_a_mirrored_copy_for_every_index_kind(
    rng: np.random.Generator,
) -> None:
    values = rng.normal(size=(5, 7, 6, 3, 4)).astype(np.float16)
    view = EntryView(values, "float16", mirror=True)
    want = _mirror_copy(values)
    np.testing.assert_array_equal(np.asarray(view), want)
    np.testing.assert_array_equal(view[2, 3, 1, 0, 2], want[2, 3, 1, 0, 2])
    np.testing.assert_array_equal(view[:, :, 4, 1, 3], want[:, :, 4, 1, 3])
    np.testing.assert_array_equal(view[:, 1:6:2, :, 2], want[:, 1:6:2, :, 2])
    np.testing.assert_array_equal(view[1, :, 2:5], want[1, :, 2:5])
    np.testing.assert_array_equal(view[..., 1], want[..., 1])
    at = tuple(rng.integers(0, n, 20) for n in values.shape)
    np.testing.assert_array_equal(view[at], want[at])
    assert view.shape == values.shape and view.ndim == 5


def test_a_uint8_view_decodes_what_it_reads(rng: np.random.Generator) -> None:
    values = rng.uniform(-3, 10, size=(4, 5, 6, 3, 3))
    codes = encode(values, "uint8")
    view = EntryView(codes, "uint8")
    np.testing.assert_array_equal(np.asarray(view), decode(codes, "uint8"))
    np.testing.assert_array_equal(view[1, 2, 3, 0, 1], decode(codes[1, 2, 3, 0, 1], "uint8"))


def test_mirror_sources_pair_each_box_with_its_mirror_image() -> None:
    boxes = lattice_boxes((-4.0, -1.0, 3.0), (-0.6, -0.1, 0.1, 0.6))
    sources = mirror_sources(boxes, True)
    for k, s in enumerate(sources):
        a_lo, a_hi, w_lo, w_hi = boxes[k]
        if w_lo + w_hi >= 0:
            assert s == -1
        else:
            assert sources[s] == -1
            np.testing.assert_allclose(boxes[s], (a_lo, a_hi, -w_hi, -w_lo))
    assert (mirror_sources(boxes, False) == -1).all()
    # 6 yaw-rate pairs, of which 2 are mirror images of others: 2/3 of the entries stored
    assert (sources == -1).sum() * 3 == len(boxes) * 2


def _tiny(**reach) -> object:
    cfg = load_config(REPO / "configs" / "tiny.toml")
    return dataclasses.replace(cfg, reach=dataclasses.replace(cfg.reach, **reach))


@pytest.fixture(scope="module")
def two_banks(tmp_path_factory: pytest.TempPathFactory, tiny_bank_dir: Path) -> tuple[Path, Path]:
    """tiny's float16 bank (conftest, built once per run) and its compact twin."""
    assert _tiny().reach.storage == "float16"
    out = tmp_path_factory.mktemp("banks")
    build_bank(_tiny(storage="uint8", mirror_entries=True), out / "compact", progress=False)
    return tiny_bank_dir, out / "compact"


def test_a_compact_bank_stores_a_third_fewer_entries_at_half_the_bytes(
    two_banks: tuple[Path, Path],
) -> None:
    full, compact = two_banks
    m_full = json.loads((full / "manifest.json").read_text())
    m = json.loads((compact / "manifest.json").read_text())
    assert m["format"] == "bayesbrt-bank/3" and m["entries"] == 9
    assert m["storage"]["entries_stored"] == 6 and m["storage"]["entries_mirrored"] == 3
    assert len(list((compact / "entries").glob("*.npy"))) == 6
    # 6 of 9 entries at 1 of 2 bytes per point (plus the .npy headers)
    assert m["storage"]["bytes_on_disk"] < 0.34 * m_full["storage"]["bytes_on_disk"]
    assert m["monotonicity"]["ok"] and m["monotonicity"]["pairs_checked"] == 12
    # exact nesting, mirror images included: a box that is its own mirror image is made
    # exactly symmetric, so a mirrored wider box never exceeds it
    assert m["monotonicity"]["max_value_increase"] <= 0.0
    bank = load_bank(compact)
    for e in np.flatnonzero(np.abs(bank.boxes[:, 2] + bank.boxes[:, 3]) < 1e-9):
        values = np.asarray(bank.values(int(e)))
        np.testing.assert_array_equal(values, _mirror_copy(values))


def test_every_compact_entry_is_the_float16_one_rounded_down_within_one_step(
    two_banks: tuple[Path, Path],
) -> None:
    full, compact = load_bank(two_banks[0]), load_bank(two_banks[1])
    np.testing.assert_array_equal(full.boxes, compact.boxes)
    assert (compact.mirror_of >= 0).sum() == 3
    states = np.random.default_rng(3).uniform(compact.grid.lo, compact.grid.hi, size=(500, 5))
    for e in range(len(full.boxes)):
        want = np.clip(np.asarray(full.values(e), np.float32), UINT8_OFFSET_M, UINT8_TOP_M)
        got = np.asarray(compact.values(e), np.float32)
        # mirror images equal the directly solved entries up to the scheme's rounding
        assert (got <= want + 1e-3).all() and (want - got < UINT8_STEP_M + 1e-3).all()
        lo = interpolate(compact.values(e), compact.grid, states)
        hi = interpolate(
            np.clip(np.asarray(full.values(e), np.float64), -4, 11.9375), full.grid, states
        )
        assert (lo <= hi + 1e-3).all() and (hi - lo < UINT8_STEP_M + 1e-3).all()
        plane = slice_plane(compact.values(e), compact.grid, 0.7, 3.0, 6.0)
        assert plane.shape == compact.grid.shape[:2]


def test_a_corrupted_source_is_refused_for_its_mirror_image_and_rebuilt(
    two_banks: tuple[Path, Path], tmp_path: Path
) -> None:
    import shutil

    out = tmp_path / "bank"
    shutil.copytree(two_banks[1], out)
    bank = load_bank(out)
    mirror = int(np.flatnonzero(bank.mirror_of >= 0)[0])
    source = int(bank.mirror_of[mirror])
    path = out / "entries" / f"{source:04d}.npy"
    data = bytearray(path.read_bytes())
    data[-3] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(BankError, match="checksum"):
        load_bank(out).values(mirror)
    manifest = build_bank(_tiny(storage="uint8", mirror_entries=True), out, progress=False).manifest
    assert manifest["timings"]["entries_reused"] == 5
    load_bank(out).values(mirror)


def test_mirror_entries_need_symmetric_yaw_rate_levels_and_storage_is_checked() -> None:
    with pytest.raises(ConfigError, match="symmetric"):
        config_from_dict({"reach": {"mirror_entries": True, "w_h_levels_radps": [-0.6, 0.0, 0.3]}})
    with pytest.raises(ConfigError, match="storage"):
        config_from_dict({"reach": {"storage": "int4"}})


def test_the_new_storage_fields_at_their_defaults_keep_an_older_banks_hash() -> None:
    cfg = load_config(REPO / "configs" / "tiny.toml")
    explicit = _tiny(storage="float16", mirror_entries=False)
    assert bank_config_hash(explicit) == bank_config_hash(cfg)
    assert bank_config_hash(_tiny(storage="uint8")) != bank_config_hash(cfg)
    assert bank_config_hash(_tiny(mirror_entries=True)) != bank_config_hash(cfg)
