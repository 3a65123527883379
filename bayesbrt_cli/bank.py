"""The ``build-bank`` stage and the bank on disk: one BRT per box of human control bounds.

Layout of a bank folder::

    manifest.json        format, config hash and config, grid, dynamics, solver, time step,
                         timings, machine, the monotonicity check, the storage error bound
    index.parquet        entry, a_lo, a_hi, w_lo, w_hi (m/s^2, rad/s), file, sha256,
                         v_min, v_max, brt_fraction, mirror_of (-1: stored; else the
                         stored entry whose mirror image this one is)
    entries/NNNN.npy     V at the horizon, float16 or uint8 codes (``reach.storage``),
                         stored as (psi, vR, vH, px, py) so that (px, py) slices are
                         contiguous (memory-mappable, no pickle)
    entries/NNNN.json    that entry's checksum and range, written after it (resume marker)
    reference/NNNN_revR.npy  the calibration references (WENO5 + TVD-RK3, psi refined)
    level_field.npy      the calibrated level per (px, py, vR, vH) node, float32 m
                         (``reach.level_field_ring_m`` > 0; checksum in the manifest)

Storage (:mod:`bayesbrt_cli.reach.storage`): float16 keeps the sign of every value and errs
by at most 2^-11 |V|; uint8 rounds down to 1/16 m (stored <= solved: the safe side) at half
the size. With ``reach.mirror_entries`` only boxes with w_lo + w_hi >= 0 are solved and
stored; the others are read as their mirror images.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from bayesbrt_cli import __version__
from bayesbrt_cli.config import Config
from bayesbrt_cli.errors import BayesbrtError, UsageError
from bayesbrt_cli.files import sha256_file, write_atomic
from bayesbrt_cli.reach.storage import STORAGE_ERROR, EntryView, decode, encode, mirror_psi_index

BANK_FORMAT = "bayesbrt-bank/3"
# format 2 (float16, every entry stored, no mirror_of column) is read as well
OLDER_FORMATS_READ = ("bayesbrt-bank/2",)


def _readable(fmt) -> bool:
    return fmt == BANK_FORMAT or fmt in OLDER_FORMATS_READ


# entries are stored with the (px, py) plane innermost, so that a slice (the BRT's area at
# a (psi, vR, vH), read at every replay step) is 8 contiguous blocks instead of a stride
# through the whole file; Bank.values returns the logical (px, py, psi, vR, vH) view
DISK_ORDER = (2, 3, 4, 0, 1)  # logical axes in the order they are stored
LOGICAL_ORDER = tuple(int(i) for i in np.argsort(DISK_ORDER))  # stored -> logical
# the numerics' revision: entries solved by another revision are solved again on resume,
# and `bayesbrt run` rebuilds the bank (2: the tight px dissipation bound)
SOLVER_REVISION = 2
# the calibration's revision: a bank calibrated by another one is recalibrated by `run` and
# `simulate` (its entries are kept; 2: the level field)
CALIBRATION_REVISION = 2
LEVEL_FIELD_FILE = "level_field.npy"
BYTES_PER_POINT = 300  # alive per grid point and member while solving (FACTS.md)
MAX_BATCH = 8  # members per compiled batch: batching gains little beyond (FACTS.md), and
# smaller batches let the progress bar move and a killed build lose less
INDEX_SCHEMA = pa.schema(
    [
        ("entry", pa.int64()),
        ("a_lo_mps2", pa.float64()),
        ("a_hi_mps2", pa.float64()),
        ("w_lo_radps", pa.float64()),
        ("w_hi_radps", pa.float64()),
        ("file", pa.string()),
        ("sha256", pa.string()),
        ("v_min", pa.float64()),
        ("v_max", pa.float64()),
        ("brt_fraction", pa.float64()),
        ("mirror_of", pa.int64()),
    ]
)


class BankError(BayesbrtError):
    """A bank that cannot be used: missing, from another config, or corrupted."""


def reach_problem(cfg: Config):
    """(grid, dynamics, footprints, solver settings, numpy dtype) from the config."""
    from bayesbrt_cli.reach.brt import Footprints
    from bayesbrt_cli.reach.dynamics import RelativeDynamics
    from bayesbrt_cli.reach.grid import relative_grid
    from bayesbrt_cli.reach.solver import SolverSettings

    r, v = cfg.reach, cfg.vehicle
    grid = relative_grid(
        r.px_half_extent_m, r.py_half_extent_m, r.v_max_mps, (r.n_px, r.n_py, r.n_psi, r.n_v, r.n_v)
    )
    dyn = RelativeDynamics(
        lr_m=v.lr_m,
        lf_m=v.lf_m,
        beta_max_rad=r.beta_max_rad,
        a_r_lo=r.a_r_lo_mps2,
        a_r_hi=r.a_r_hi_mps2,
        v_min_mps=0.0,
        v_max_mps=r.v_max_mps,
    )
    feet = Footprints(v.length_m, v.width_m, v.length_m, v.width_m)
    settings = SolverSettings(scheme=r.scheme, integrator=r.integrator, cfl=r.cfl)
    return grid, dyn, feet, settings, np.dtype(r.dtype)


def bank_config_hash(cfg: Config) -> str:
    return cfg.section_hash("vehicle", "reach")


def _save_npy(path: Path, values: np.ndarray) -> None:
    with path.open("wb") as f:
        np.save(f, values, allow_pickle=False)


def _entry_done(entries: Path, k: int) -> dict | None:
    """The sidecar of a finished entry whose file still matches its checksum."""
    meta, data = entries / f"{k:04d}.json", entries / f"{k:04d}.npy"
    try:
        info = json.loads(meta.read_text())
        if (
            _readable(info.get("format"))
            and info.get("solver_revision", 1) == SOLVER_REVISION
            and info.get("sha256") == sha256_file(data)
        ):
            return info
    except (OSError, ValueError):
        pass
    return None


def mirror_sources(boxes: np.ndarray, mirror: bool) -> np.ndarray:
    """(E,) int: for each box, the stored entry whose mirror image it is, or -1 where the
    box is stored itself (all boxes without ``mirror``; else those with w_lo + w_hi >= 0)."""
    sources = np.full(len(boxes), -1, dtype=np.int64)
    if not mirror:
        return sources
    index = {tuple(np.round(b, 9)): k for k, b in enumerate(boxes)}
    for k, (a_lo, a_hi, w_lo, w_hi) in enumerate(boxes):
        if w_lo + w_hi < -1e-9:
            sources[k] = index[tuple(np.round((a_lo, a_hi, -w_hi, -w_lo), 9))]
    return sources


def _stored(entries: Path, k: int, sources: np.ndarray) -> np.ndarray:
    """Entry ``k`` as stored (disk order (psi, vR, vH, px, py), values or codes),
    memory-mapped; a mirror image is read from its source with py and psi mirrored."""
    source = int(sources[k])
    if source < 0:
        return np.load(entries / f"{k:04d}.npy", mmap_mode="r", allow_pickle=False)
    stored = np.load(entries / f"{source:04d}.npy", mmap_mode="r", allow_pickle=False)
    return stored[mirror_psi_index(stored.shape[0])][..., ::-1]


def _solve_batch(
    cfg: Config, boxes: np.ndarray, ids: list[int], entries: Path, size: int | None = None
) -> list[dict]:
    """Solve a batch of boxes in one compiled program and store each entry atomically.
    A batch shorter than ``size`` is padded with its last box (same shapes: no recompile)."""
    import jax

    from bayesbrt_cli.reach.brt import solve_relative_brts

    grid, dyn, feet, settings, dtype = reach_problem(cfg)
    if dtype == np.float64:
        jax.config.update("jax_enable_x64", True)
    t0 = time.perf_counter()
    padded = list(ids) + [ids[-1]] * max(0, (size or len(ids)) - len(ids))
    values, info = solve_relative_brts(
        grid, dyn, boxes[padded], cfg.reach.full_box, cfg.reach.horizon_s, feet, settings,
        dtype=dtype,
    )  # fmt: skip
    values = np.asarray(values)[: len(ids)]
    seconds = (time.perf_counter() - t0) / len(ids)
    out = []
    for j, k in enumerate(ids):
        v = np.ascontiguousarray(encode(values[j], cfg.reach.storage).transpose(DISK_ORDER))
        data = entries / f"{k:04d}.npy"
        write_atomic(data, lambda p, v=v: _save_npy(p, v))
        rec = {
            "entry": k,
            "format": BANK_FORMAT,
            "solver_revision": SOLVER_REVISION,
            "sha256": sha256_file(data),
            "v_min": float(values[j].min()),
            "v_max": float(values[j].max()),
            "brt_fraction": float((values[j] <= 0).mean()),
            "seconds": seconds,
            "dt_s": info["dt_s"],
            "n_steps": info["n_steps"],
        }
        write_atomic(entries / f"{k:04d}.json", lambda p, rec=rec: p.write_text(json.dumps(rec)))
        out.append(rec)
    return out


def _calibration_sample(n_entries: int, k: int) -> list[int]:
    """Deterministic sample: the full box (entry 0) and entries spread over the lattice."""
    if k <= 0:
        return []
    return sorted({0, *np.linspace(0, n_entries - 1, k).round().astype(int).tolist()})[:k]


def _calibrate(cfg: Config, out: Path, boxes: np.ndarray, progress: bool) -> dict:
    """Compare sampled entries with a WENO5 + TVD-RK3 reference on a grid with psi refined
    ``reference_psi_factor`` times; the scalar delta is the largest delta over them, and
    with ``reach.level_field_ring_m`` > 0 a level field is fitted to them as well
    (:func:`~bayesbrt_cli.reach.levels.fit_level_field`), written to ``LEVEL_FIELD_FILE``.
    References are kept under ``reference/`` (a rerun reuses them)."""
    from tqdm.auto import tqdm

    from bayesbrt_cli.reach.brt import solve_relative_brts
    from bayesbrt_cli.reach.calibrate import accuracy_at_reference_nodes, values_at_reference_nodes
    from bayesbrt_cli.reach.grid import Grid
    from bayesbrt_cli.reach.levels import fit_level_field
    from bayesbrt_cli.reach.solver import SolverSettings

    r = cfg.reach
    sources = mirror_sources(boxes, r.mirror_entries)
    # a mirror image has the accuracy of its source: calibrate on stored entries
    sample = sorted(
        {
            k if sources[k] < 0 else int(sources[k])
            for k in _calibration_sample(len(boxes), r.calibration_entries)
        }
    )
    (out / LEVEL_FIELD_FILE).unlink(missing_ok=True)  # never left from another calibration
    if not sample:
        return {
            "delta": 0.0,
            "entries": [],
            "note": "no calibration (reach.calibration_entries = 0)",
            "revision": CALIBRATION_REVISION,
        }
    grid, dyn, feet, _, dtype = reach_problem(cfg)
    shape = list(grid.shape)
    shape[2] *= r.reference_psi_factor
    ref_grid = Grid(grid.lo, grid.hi, tuple(shape), grid.periodic)
    ref_dir = out / "reference"
    ref_dir.mkdir(exist_ok=True)
    results, coarse_all, inside_all = [], [], []
    t0 = time.perf_counter()
    for k in tqdm(sample, desc="calibrate", unit="reference", disable=not progress):
        path = ref_dir / f"{k:04d}_rev{SOLVER_REVISION}.npy"  # another revision: solved again
        try:
            reference = np.load(path, allow_pickle=False)
            assert reference.shape == ref_grid.shape
        except (OSError, ValueError, AssertionError):
            values, _ = solve_relative_brts(
                ref_grid, dyn, boxes[[k]], r.full_box, r.horizon_s, feet,
                SolverSettings(scheme="weno5", integrator="rk3", cfl=r.cfl), dtype=dtype,
            )  # fmt: skip
            reference = np.asarray(values)[0].astype(np.float32)
            write_atomic(path, lambda p, v=reference: _save_npy(p, v))
        bank_values = (
            decode(_stored(out / "entries", k, sources), r.storage)
            .transpose(LOGICAL_ORDER)
            .astype(np.float32)
        )
        coarse = values_at_reference_nodes(bank_values, grid, ref_grid).astype(np.float32)
        acc = accuracy_at_reference_nodes(coarse, reference, r.calibration_coverage)
        results.append({"entry": k, **acc})
        if r.level_field_ring_m > 0:
            coarse_all.append(coarse)
            inside_all.append(np.asarray(reference).ravel() <= 0)
    delta = max(a["delta"] for a in results)
    worst_scalar = max(a["over_approximation"] for a in results)
    calibration = {
        "delta": delta,
        "coverage": r.calibration_coverage,
        "reference": {"scheme": "weno5", "integrator": "rk3", "shape": list(ref_grid.shape)},
        "entries": results,
        "worst_over_approximation_at_delta": worst_scalar,
    }
    worst = worst_scalar
    if coarse_all:
        field, per_entry = fit_level_field(
            coarse_all,
            inside_all,
            ref_grid,
            grid,
            r.level_field_ring_m,
            r.calibration_coverage,
            r.level_field_bin_coverage,
        )
        del coarse_all, inside_all
        for acc, fit in zip(results, per_entry, strict=True):
            acc["level_field"] = fit
        worst_field = max(f["over_approximation"] for f in per_entry)
        if worst_field < worst_scalar:  # else the scalar serves (a field is never worse)
            write_atomic(out / LEVEL_FIELD_FILE, lambda p: _save_npy(p, field))
            worst = worst_field
            calibration["level_field"] = {
                "file": LEVEL_FIELD_FILE,
                "sha256": sha256_file(out / LEVEL_FIELD_FILE),
                "shape": list(field.shape),
                "axes": ["px_m", "py_m", "v_r_mps", "v_h_mps"],
                "ring_m": r.level_field_ring_m,
                "bin_coverage": r.level_field_bin_coverage,
                "min_m": float(field.min()),
                "max_m": float(field.max()),
                "worst_over_approximation": worst_field,
                "note": "the level per ring of max(|px|, |py|) and (vR, vH) node pair; "
                "queries read {V <= level(x)} by default",
            }
        else:
            calibration["level_field_note"] = (
                f"a field did not beat the scalar delta ({worst_field:+.1%} against "
                f"{worst_scalar:+.1%}): the scalar is used"
            )
    calibration["worst_over_approximation"] = worst
    calibration["bound_met"] = worst <= 0.20
    calibration["revision"] = CALIBRATION_REVISION
    calibration["seconds"] = round(time.perf_counter() - t0, 3)
    return calibration


def level_summary(manifest: dict) -> str:
    """One line on a bank's calibrated level, from its manifest: the field's range (or the
    scalar delta) and the worst over-approximation of the sampled references."""
    cal = manifest.get("calibration", {})
    field = cal.get("level_field")
    worst = cal.get("worst_over_approximation", cal.get("worst_over_approximation_at_delta"))
    text = (
        f"level field {field['min_m']:.3g}-{field['max_m']:.3g} m (rings of "
        f"{field['ring_m']:g} m x (vR, vH) nodes); scalar delta {manifest['level_delta']:.3g}"
        if field
        else f"level delta {manifest['level_delta']:.3g}"
    )
    if worst is not None:
        text += f"; worst over-approximation {worst:+.1%}"
    if not cal.get("bound_met", True):
        text += " (the 20 % over-approximation bound is NOT met: refine the grid)"
    return text


def _refuse_other_config(out: Path, cfg: Config) -> None:
    manifest = out / "manifest.json"
    if not manifest.is_file():
        return
    try:
        old = json.loads(manifest.read_text())
    except ValueError:
        raise BankError(
            f"{manifest}: not valid JSON; remove the folder or choose another --out"
        ) from None
    if old.get("config_hash") == bank_config_hash(cfg):
        return
    new = {"vehicle": dataclasses.asdict(cfg.vehicle), "reach": dataclasses.asdict(cfg.reach)}
    diffs = [
        f"{section}.{key}: {old.get('config', {}).get(section, {}).get(key)!r} -> {value!r}"
        for section, values in new.items()
        for key, value in values.items()
        if json.dumps(old.get("config", {}).get(section, {}).get(key)) != json.dumps(value)
    ]
    raise UsageError(
        f"{out}: holds a bank built under another config ({', '.join(diffs[:8]) or 'unknown fields'}); "
        "choose another --out or remove it"
    )


def _children(boxes: np.ndarray, a_levels, w_levels) -> list[list[int]]:
    """For each box, the boxes one level narrower on exactly one side (lo < hi kept)."""
    index = {tuple(np.round(b, 9)): k for k, b in enumerate(boxes)}
    a = list(np.round(a_levels, 9))
    w = list(np.round(w_levels, 9))
    out = []
    for b in np.round(boxes, 9):
        ia, ja, iw, jw = a.index(b[0]), a.index(b[1]), w.index(b[2]), w.index(b[3])
        kids = []
        for lo_a, hi_a, lo_w, hi_w in (
            (ia + 1, ja, iw, jw),
            (ia, ja - 1, iw, jw),
            (ia, ja, iw + 1, jw),
            (ia, ja, iw, jw - 1),
        ):
            if lo_a < hi_a and lo_w < hi_w:
                kids.append(index[(a[lo_a], a[hi_a], w[lo_w], w[hi_w])])
        out.append(kids)
    return out


def _monotone_closure(
    entries: Path,
    boxes: np.ndarray,
    a_levels,
    w_levels,
    storage: str = "float16",
    sources: np.ndarray | None = None,
) -> dict:
    """Make the stored tubes nested: V_B <- min(V_B, V_b) for every box b inside B.

    The exact value function is monotone in the human box (more human controls, a larger
    BRT), but a non-monotone scheme (ENO2, WENO5) can break it by a few points near the
    zero level. Taking the minimum over the narrower boxes only grows a wider box's BRT
    (the safe side) and restores what the outward lookup relies on. Boxes are processed
    from narrow to wide, one level step at a time, so the closure is transitive; it is
    idempotent, so a resumed build simply runs it again. Entries that change are
    rewritten atomically with their checksums; what changed is kept in their sidecars.
    Only stored entries are rewritten; on a mirror-symmetric lattice the closure of a
    mirror image is the mirror image of its source's closure, once the boxes that are
    their own mirror images are made exactly symmetric (also the lower of the two). Both codecs are monotone,
    so the minimum of stored values (or codes) is the stored minimum.
    """
    if sources is None:
        sources = mirror_sources(boxes, False)
    kids = _children(boxes, a_levels, w_levels)
    a = list(np.round(a_levels, 9))
    w = list(np.round(w_levels, 9))
    width = [
        (a.index(round(b[1], 9)) - a.index(round(b[0], 9)))
        + (w.index(round(b[3], 9)) - w.index(round(b[2], 9)))
        for b in boxes
    ]
    changed = 0
    # a box that is its own mirror image (w_lo = -w_hi) is made exactly symmetric, the
    # lower of V and its mirror image: the scheme is symmetric only up to rounding, and a
    # mirrored wider box is compared with it, not with its mirror image
    self_mirror = (sources >= 0).any() & (np.abs(boxes[:, 2] + boxes[:, 3]) <= 1e-9)
    for k in sorted(range(len(boxes)), key=lambda i: (width[i], i)):
        if (not kids[k] and not self_mirror[k]) or sources[k] >= 0:
            continue
        data, meta = entries / f"{k:04d}.npy", entries / f"{k:04d}.json"
        values = np.load(data, allow_pickle=False)
        lowest = values.copy()
        for c in kids[k]:
            np.minimum(lowest, _stored(entries, c, sources), out=lowest)
        if self_mirror[k]:
            np.minimum(lowest, lowest[mirror_psi_index(lowest.shape[0])][..., ::-1], out=lowest)
        lowered = lowest < values
        if not lowered.any():
            continue
        rec = json.loads(meta.read_text())
        closure = rec.get("closure", {"points_lowered": 0, "nesting_fixed": 0, "max_lowering": 0.0})
        closure["points_lowered"] += int(lowered.sum())
        low_m, values_m = decode(lowest, storage), decode(values, storage)
        closure["nesting_fixed"] += int(((low_m <= 0) & (values_m > 0)).sum())
        closure["max_lowering"] = max(
            closure["max_lowering"],
            float((values_m.astype(np.float32) - low_m.astype(np.float32)).max()),
        )
        write_atomic(data, lambda p, v=lowest: _save_npy(p, v))
        rec.update(
            sha256=sha256_file(data),
            v_min=float(low_m.min()),
            brt_fraction=float((low_m <= 0).mean()),
            closure=closure,
        )
        write_atomic(meta, lambda p, r=rec: p.write_text(json.dumps(r)))
        changed += 1
    stored = {
        k: json.loads((entries / f"{k:04d}.json").read_text())
        for k in range(len(boxes))
        if sources[k] < 0
    }
    records = [stored[k] if sources[k] < 0 else stored[int(sources[k])] for k in range(len(boxes))]
    closures = [r["closure"] for r in stored.values() if "closure" in r]
    return {
        "entries_lowered": len(closures),
        "entries_rewritten_this_run": changed,
        "points_lowered": int(sum(c["points_lowered"] for c in closures)),
        "nesting_violations_fixed": int(sum(c["nesting_fixed"] for c in closures)),
        "max_lowering": float(max((c["max_lowering"] for c in closures), default=0.0)),
        "note": "V_B = min(V_B, V_b) over narrower boxes b: the BRTs nest; only grows BRTs",
    }, records


def _monotonicity(
    entries: Path,
    boxes: np.ndarray,
    tolerance: float,
    a_levels=None,
    w_levels=None,
    storage: str = "float16",
    sources: np.ndarray | None = None,
) -> dict:
    """Nesting of the zero sets and values for every box and each box one level narrower
    on one side (nesting is transitive, so these pairs cover the whole lattice)."""
    if a_levels is None or w_levels is None:  # the levels are the boxes' distinct bounds
        a_levels = np.unique(boxes[:, :2])
        w_levels = np.unique(boxes[:, 2:])
    kids = _children(boxes, a_levels, w_levels)
    if sources is None:
        sources = mirror_sources(boxes, False)
    pairs = 0
    nesting_violations = 0
    worst = 0.0
    for i, narrower in enumerate(kids):
        if not narrower:
            continue
        vi = decode(_stored(entries, i, sources), storage).astype(np.float32)
        wide_out = vi > 0
        for j in narrower:
            vj = decode(_stored(entries, j, sources), storage)
            nesting_violations += int(np.count_nonzero((vj <= 0) & wide_out))
            worst = max(worst, float(np.max(vi - vj)))
            pairs += 1
    return {
        "pairs_checked": pairs,
        "nesting_violations": nesting_violations,
        "max_value_increase": worst,
        "tolerance": tolerance,
        "ok": nesting_violations == 0 and worst <= tolerance,
    }


def build_bank(cfg: Config, out: str | Path, workers: int = 1, progress: bool = True) -> dict:
    """Build (or finish building) the bank; returns the manifest."""
    import jax
    from joblib import Parallel, delayed
    from tqdm.auto import tqdm

    from bayesbrt_cli.reach.query import lattice_boxes

    out = Path(out)
    _refuse_other_config(out, cfg)
    entries = out / "entries"
    entries.mkdir(parents=True, exist_ok=True)
    grid, dyn, feet, settings, dtype = reach_problem(cfg)
    boxes = lattice_boxes(cfg.reach.a_h_levels_mps2, cfg.reach.w_h_levels_radps)
    sources = mirror_sources(boxes, cfg.reach.mirror_entries)
    stored = [k for k in range(len(boxes)) if sources[k] < 0]
    done = {k: rec for k in stored if (rec := _entry_done(entries, k)) is not None}
    todo = [k for k in stored if k not in done]
    per_member = grid.size * BYTES_PER_POINT * (2 if dtype == np.float64 else 1)
    batch = max(1, min(MAX_BATCH, int(cfg.reach.memory_budget_mb * 2**20 // per_member)))
    if todo:  # balanced batches; the last is padded to the same size (one compilation)
        batch = math.ceil(len(todo) / math.ceil(len(todo) / batch))
    batches = [todo[i : i + batch] for i in range(0, len(todo), batch)]
    t0 = time.perf_counter()
    with tqdm(
        total=len(stored), initial=len(done), desc="build-bank", unit="BRT", disable=not progress
    ) as bar:
        if workers > 1 and len(batches) > 1:
            results = Parallel(n_jobs=workers, return_as="generator_unordered")(
                delayed(_solve_batch)(cfg, boxes, ids, entries, batch) for ids in batches
            )
        else:
            results = (_solve_batch(cfg, boxes, ids, entries, batch) for ids in batches)
        for recs in results:
            for rec in recs:
                done[rec["entry"]] = rec
            bar.update(len(recs))
    build_seconds = time.perf_counter() - t0
    closure, records = _monotone_closure(
        entries,
        boxes,
        cfg.reach.a_h_levels_mps2,
        cfg.reach.w_h_levels_radps,
        cfg.reach.storage,
        sources,
    )
    done = {k: records[k] for k in range(len(boxes))}
    rows = [
        {
            "entry": k,
            "a_lo_mps2": boxes[k, 0],
            "a_hi_mps2": boxes[k, 1],
            "w_lo_radps": boxes[k, 2],
            "w_hi_radps": boxes[k, 3],
            "file": f"entries/{(k if sources[k] < 0 else int(sources[k])):04d}.npy",
            "sha256": done[k]["sha256"],
            "v_min": done[k]["v_min"],
            "v_max": done[k]["v_max"],
            "brt_fraction": done[k]["brt_fraction"],
            "mirror_of": int(sources[k]),
        }
        for k in range(len(boxes))
    ]
    table = pa.Table.from_pylist(rows, schema=INDEX_SCHEMA).replace_schema_metadata(
        {b"config_hash": bank_config_hash(cfg).encode(), b"units": b"m/s^2, rad/s"}
    )
    write_atomic(out / "index.parquet", lambda p: pq.write_table(table, p, compression="zstd"))
    seconds = [done[k]["seconds"] for k in stored]
    manifest = {
        "format": BANK_FORMAT,
        "bayesbrt_version": __version__,
        "config_hash": bank_config_hash(cfg),
        "config": {
            "vehicle": dataclasses.asdict(cfg.vehicle),
            "reach": dataclasses.asdict(cfg.reach),
        },
        "grid": {
            "axes": ["px_m", "py_m", "psi_rel_rad", "v_r_mps", "v_h_mps"],
            "lo": list(grid.lo),
            "hi": list(grid.hi),
            "shape": list(grid.shape),
            "periodic": list(grid.periodic),
        },
        "dynamics": dataclasses.asdict(dyn),
        "footprints": dataclasses.asdict(feet),
        "solver": {
            **dataclasses.asdict(settings),
            "dtype": str(dtype),
            "dt_s": done[0]["dt_s"],
            "n_steps": done[0]["n_steps"],
            "dissipation": "local Lax-Friedrichs, shared full-box bounds",
            "revision": SOLVER_REVISION,
        },
        "entries": len(boxes),
        "storage": {
            "dtype": cfg.reach.storage,
            "axis_order_on_disk": [
                ["px_m", "py_m", "psi_rel_rad", "v_r_mps", "v_h_mps"][i] for i in DISK_ORDER
            ],
            **STORAGE_ERROR[cfg.reach.storage],
            "entries_stored": len(stored),
            "entries_mirrored": len(boxes) - len(stored),
            "bytes_on_disk": int(sum((entries / f"{k:04d}.npy").stat().st_size for k in stored)),
        },
        "timings": {
            "seconds_this_run": round(build_seconds, 3),
            "seconds_per_entry_mean": float(np.mean(seconds)),
            "entries_reused": len(stored) - len(todo),
            "batch_size": batch,
        },
        "machine": {
            "platform": platform.platform(),
            "processor": platform.machine(),
            "cpus": os.cpu_count(),
            "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
        },
        "monotone_closure": closure,
        "monotonicity": _monotonicity(
            entries,
            boxes,
            0.1,
            cfg.reach.a_h_levels_mps2,
            cfg.reach.w_h_levels_radps,
            cfg.reach.storage,
            sources,
        ),
    }
    calibration = _calibrate(cfg, out, boxes, progress)
    manifest["calibration"] = calibration
    manifest["level_delta"] = calibration["delta"]
    manifest["level_delta_note"] = (
        "queries count {V <= level_delta} as inside the BRT by default (or {V <= level(x)} "
        "with calibration.level_field); level 0 is the raw set"
    )
    write_atomic(
        out / "manifest.json", lambda p: p.write_text(json.dumps(manifest, indent=2) + "\n")
    )
    return manifest


@dataclass
class Bank:
    """A loaded bank: lookups and queries; entries are memory-mapped and checksummed on
    first use."""

    folder: Path
    manifest: dict
    boxes: np.ndarray  # (E, 4)
    sha256: list[str]
    _cache: dict
    mirror_of: np.ndarray | None = None  # (E,) the stored source of a mirror image, or -1

    @property
    def storage(self) -> str:
        return self.manifest.get("storage", {}).get("dtype", "float16")

    @property
    def grid(self):
        from bayesbrt_cli.reach.grid import Grid

        g = self.manifest["grid"]
        return Grid(tuple(g["lo"]), tuple(g["hi"]), tuple(g["shape"]), tuple(g["periodic"]))

    @property
    def dynamics(self):
        from bayesbrt_cli.reach.dynamics import RelativeDynamics

        return RelativeDynamics(**self.manifest["dynamics"])

    def lookup(self, box) -> int:
        """Entry of the smallest lattice box containing ``box`` (outward rounding)."""
        from bayesbrt_cli.reach.query import outward_box

        r = self.manifest["config"]["reach"]
        target = np.array(outward_box(box, r["a_h_levels_mps2"], r["w_h_levels_radps"]))
        return int(np.flatnonzero(np.all(np.isclose(self.boxes, target), axis=1))[0])

    def values(self, entry: int) -> np.ndarray | EntryView:
        """Entry ``entry`` in the logical order (px, py, psi, vR, vH), metres: the
        memory-mapped float16 array itself, or an :class:`EntryView` that decodes uint8
        codes and reads mirror images as they are indexed."""
        if entry not in self._cache:
            source = -1 if self.mirror_of is None else int(self.mirror_of[entry])
            path = self.folder / "entries" / f"{(entry if source < 0 else source):04d}.npy"
            try:
                ok = sha256_file(path) == self.sha256[entry]
            except OSError as err:
                raise BankError(f"{path}: cannot read bank entry ({err})") from None
            if not ok:
                raise BankError(
                    f"{path}: checksum mismatch, the entry is corrupted; rerun build-bank to rebuild it"
                )
            logical = np.load(path, mmap_mode="r", allow_pickle=False).transpose(LOGICAL_ORDER)
            if self.storage == "float16" and source < 0:
                self._cache[entry] = logical
            else:
                self._cache[entry] = EntryView(logical, self.storage, mirror=source >= 0)
        return self._cache[entry]

    def value_at(self, entry: int, states) -> np.ndarray:
        from bayesbrt_cli.reach.query import interpolate

        return interpolate(self.values(entry), self.grid, states)

    def area(self, entry: int, psi_rad: float, v_r: float, v_h: float, level=None) -> float:
        """m^2 of {V <= level} in the (px, py) slice. ``level``: ``None`` for the calibrated
        one, a :class:`~bayesbrt_cli.reach.levels.Level`, a number, or the level already
        on the slice's (n_px, n_py) nodes (``Level.plane`` at these speeds: replay computes
        it once per step for all its monitors)."""
        from bayesbrt_cli.reach.levels import Level
        from bayesbrt_cli.reach.query import slice_area

        if level is None:
            level = self.level
        if isinstance(level, Level):
            level = level.plane(self.grid, v_r, v_h)
        return slice_area(self.values(entry), self.grid, psi_rad, v_r, v_h, level)

    @property
    def level(self):
        """The calibrated :class:`~bayesbrt_cli.reach.levels.Level`: the level field when
        the calibration fitted one (checksummed on first use), else the scalar delta."""
        from bayesbrt_cli.reach.levels import Level, field_shape

        if "level" not in self._cache:
            info = self.manifest.get("calibration", {}).get("level_field")
            if info is None:
                self._cache["level"] = Level.constant(self.manifest.get("level_delta", 0.0))
            else:
                path = self.folder / info["file"]
                try:
                    ok = sha256_file(path) == info["sha256"]
                except OSError as err:
                    raise BankError(f"{path}: cannot read the level field ({err})") from None
                if not ok:
                    raise BankError(
                        f"{path}: checksum mismatch, the level field is corrupted; "
                        "rerun build-bank to recalibrate"
                    )
                nodes = np.load(path, allow_pickle=False)
                if nodes.shape != field_shape(self.grid):
                    raise BankError(
                        f"{path}: level field of shape {nodes.shape} for grid {self.grid.shape}"
                    )
                self._cache["level"] = Level(nodes_m=nodes)
        return self._cache["level"]


def load_bank(folder: str | Path, cfg: Config | None = None) -> Bank:
    """Open a bank; with ``cfg``, refuse one built under another config."""
    folder = Path(folder)
    try:
        manifest = json.loads((folder / "manifest.json").read_text())
        index = pq.read_table(folder / "index.parquet").to_pydict()
    except (OSError, ValueError, pa.ArrowException) as err:
        raise BankError(f"{folder}: not a complete bank ({err}); run build-bank") from None
    if not _readable(manifest.get("format")):
        raise BankError(
            f"{folder}: bank format {manifest.get('format')!r}, this version reads "
            f"{' and '.join(map(repr, (BANK_FORMAT, *OLDER_FORMATS_READ)))}; "
            "rerun build-bank on it (its entries are rebuilt in the current format)"
        )
    if cfg is not None and manifest["config_hash"] != bank_config_hash(cfg):
        _refuse_other_config(folder, cfg)
    boxes = np.stack([index[c] for c in ("a_lo_mps2", "a_hi_mps2", "w_lo_radps", "w_hi_radps")], 1)
    mirror_of = np.asarray(index.get("mirror_of", [-1] * len(boxes)), dtype=np.int64)
    return Bank(folder, manifest, boxes, list(index["sha256"]), {}, mirror_of)
