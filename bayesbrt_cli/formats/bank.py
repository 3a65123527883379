"""The bank on disk (written by :mod:`bayesbrt_cli.stages.build_bank`): its layout, identity,
checks and reader.

Layout of a bank folder::

    manifest.json        format, bank id, config hash and config, grid, dynamics, solver,
                         time step, timings, machine, the monotonicity check, the storage
                         error bound, the resource estimate, messages of the last build
    index.parquet        entry, a_lo, a_hi, w_lo, w_hi (m/s^2, rad/s), file, sha256,
                         v_min, v_max, brt_fraction, mirror_of (-1: stored; else the
                         stored entry whose mirror image this one is); the bank id and
                         config hash in its schema metadata. With J > 1 sub-horizons
                         (``reach.sub_horizons_s``) a_lo..w_hi are the hull of the
                         entry's schedule and sub_a_lo_mps2, sub_a_hi_mps2,
                         sub_w_lo_radps, sub_w_hi_radps hold its box per sub-horizon
                         (lists of J, the nearest first)
    entries/NNNN.npy     V at the horizon, float16 or uint8 codes (``reach.storage``),
                         stored as (psi, vR, vH, px, py) so that (px, py) slices are
                         contiguous (memory-mapped, no pickle)
    entries/NNNN.json    that entry's bank id, config hash, checksum, shape and range,
                         written after it (resume marker)
    reference/NNNN_revR.npy  the calibration references (WENO5 + TVD-RK3, psi refined),
                         each with its sidecar NNNN_revR.json (bank id, checksum)
    level_field.npy      the calibrated level per (px, py, vR, vH) node, float32 m
                         (``reach.level_field_ring_m`` > 0; checksum in the manifest), and
                         its sidecar level_field.json

Identity: a bank id (random, drawn once when a folder's first entry is solved) and the
config hash are written into every sidecar, the index's metadata and the manifest, and a
reader checks them against the manifest's before it uses a piece (:func:`load_bank`: every
entry's sidecar and .npy header; :meth:`Bank.values` and :attr:`Bank.level` on first use:
checksum, shape, dtype and finite values), so that pieces of two banks are never read
together. ``build-bank`` reuses what it can verify and solves the rest again: the bank id
is the one most of the entries carry (the manifest's on a tie). Banks written before
identities (no bank id) are refused by readers.

Storage (:mod:`bayesbrt_cli.reach.storage`): float16 keeps the sign of every value and errs
by at most 2^-11 |V|; uint8 rounds down to 1/16 m (stored <= solved: the safe side) at half
the size. With ``reach.mirror_entries`` only boxes with w_lo + w_hi >= 0 are solved and
stored; the others are read as their mirror images.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import platform
import secrets
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from bayesbrt_cli import __version__
from bayesbrt_cli.config import (
    Config,
    ReachConfig,
    VehicleConfig,
    config_differences,
    config_from_dict,
    section_dict,
)
from bayesbrt_cli.errors import BankError, ConfigError, InputError, OtherConfigError
from bayesbrt_cli.formats.files import (
    ORACLE_BANK_FOLDER,
    folder_owner,
    sha256_file,
    write_atomic,
    write_json,
    write_parquet,
)
from bayesbrt_cli.formats.keys import bank_config_hash
from bayesbrt_cli.processes import GracefulInterrupt
from bayesbrt_cli.reach.grid import Grid, relative_grid
from bayesbrt_cli.reach.storage import (
    DISK_ORDER,
    STORAGE_ERROR,
    STORED_DTYPES,
    EntryView,
    decode,
    mirror_psi_index,
    stored_problem,
)

if TYPE_CHECKING:  # the writers' argument types (their modules load JAX)
    from bayesbrt_cli.reach.brt import ReachProblem
    from bayesbrt_cli.reach.calibrate import Calibration, CalibrationSettings
    from bayesbrt_cli.reach.lattice import Lattice, Lowering
    from bayesbrt_cli.reach.plan import BuildPlan
from bayesbrt_cli.vocab import Storage

VERSION = "bayesbrt-bank/3"


# format 2 (float16, every entry stored, no mirror_of column) is read as well
OLDER_FORMATS_READ = ("bayesbrt-bank/2",)


def readable_format(fmt) -> bool:
    return fmt == VERSION or fmt in OLDER_FORMATS_READ


LOGICAL_ORDER = tuple(int(i) for i in np.argsort(DISK_ORDER))  # stored -> logical


# the numerics' revision: entries solved by another revision are solved again on resume,
# and `bayesbrt run` rebuilds the bank (2: the tight px dissipation bound)
SOLVER_REVISION = 2


# the calibration's revision: a bank calibrated by another one is recalibrated by `run` and
# `simulate` (its entries are kept; 2: the level field)
CALIBRATION_REVISION = 2


LEVEL_FIELD_FILE = "level_field.npy"


LEVEL_FIELD_META = "level_field.json"  # its sidecar: the bank's identity and its checksum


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


# with J > 1 sub-horizons: each entry's box per sub-horizon (lists of J, the nearest first)
SUB_HORIZON_COLUMNS = ("sub_a_lo_mps2", "sub_a_hi_mps2", "sub_w_lo_radps", "sub_w_hi_radps")


def index_schema(n_sub_horizons: int) -> pa.Schema:
    """The index's schema: :data:`INDEX_SCHEMA` for one sub-horizon (today's bank, the
    same bytes), with :data:`SUB_HORIZON_COLUMNS` appended for more."""
    if n_sub_horizons == 1:
        return INDEX_SCHEMA
    return pa.schema(
        [
            *INDEX_SCHEMA,
            *((name, pa.list_(pa.float64(), n_sub_horizons)) for name in SUB_HORIZON_COLUMNS),
        ]
    )


def save_npy(path: Path, values: np.ndarray) -> None:
    with path.open("wb") as f:
        np.save(f, values, allow_pickle=False)


def read_json(path: Path) -> tuple[dict | None, str | None]:
    """(the JSON object in ``path``, None), or (None, what is wrong: missing, not JSON...)."""
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return None, "missing"
    except OSError as err:
        return None, f"unreadable ({err.strerror or err})"
    except ValueError as err:
        return None, f"not valid JSON ({err})"
    if not isinstance(data, dict):
        return None, f"not a JSON object ({type(data).__name__})"
    return data, None


@dataclass(frozen=True)
class Identity:
    """Which bank a piece belongs to: the bank id (random, drawn once per bank folder) and
    the config hash of its ``[vehicle]`` and ``[reach]``."""

    bank_id: str
    config_hash: str

    def fields(self) -> dict:
        return {"bank_id": self.bank_id, "config_hash": self.config_hash}

    def problem(self, info: dict) -> str | None:
        """What makes the sidecar or metadata ``info`` another bank's, or None."""
        if "bank_id" not in info:
            return "written before bank identities (no bank id)"
        if info.get("config_hash") != self.config_hash:
            return f"of another config (config hash {info.get('config_hash')!r}, this bank's {self.config_hash!r})"
        if info.get("bank_id") != self.bank_id:
            return (
                f"of another bank (bank id {info.get('bank_id')!r}, this bank's {self.bank_id!r})"
            )
        return None


def disk_shape(grid_shape) -> tuple[int, ...]:
    """The shape an entry is stored in, (n_psi, n_vR, n_vH, n_px, n_py), from the grid's."""
    return tuple(int(grid_shape[i]) for i in DISK_ORDER)


def npy_header(path: Path) -> tuple[tuple[int, ...], bool, np.dtype]:
    """(shape, fortran_order, dtype) of a .npy file from its header, without reading or
    mapping the data (an object dtype is reported, never loaded)."""
    with path.open("rb") as f:
        version = np.lib.format.read_magic(f)
        read = (
            np.lib.format.read_array_header_1_0
            if version == (1, 0)
            else np.lib.format.read_array_header_2_0
        )
        return read(f)


def header_problem(path: Path, shape: tuple[int, ...], dtype: np.dtype) -> str | None:
    """What is wrong with the .npy file's header against the expected shape and dtype."""
    try:
        found, fortran, found_dtype = npy_header(path)
    except FileNotFoundError:
        return "missing"
    except OSError as err:
        return f"unreadable ({err.strerror or err})"
    except ValueError as err:
        return f"not a .npy file ({err})"
    if found_dtype != dtype:
        return f"dtype {found_dtype}, expected {dtype}"
    if tuple(found) != tuple(shape):
        return f"shape {tuple(found)}, expected {tuple(shape)}"
    if fortran and len(shape) > 1:
        return "Fortran order, expected C order"
    return None


def stored_file_problem(
    path: Path, shape: tuple[int, ...], storage: str
) -> tuple[np.ndarray | None, str | None]:
    """(the stored entry memory-mapped, None) once its header, shape, dtype and values are
    checked (:func:`~bayesbrt_cli.reach.storage.stored_problem`), or (None, what is wrong)."""
    problem = header_problem(path, shape, STORED_DTYPES[storage])
    if problem is not None:
        return None, problem
    try:
        stored = np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError) as err:
        return None, f"unreadable ({err})"
    problem = stored_problem(stored, shape, storage)
    return (stored, None) if problem is None else (None, problem)


def _map_checked(path: Path, shape: tuple[int, ...], storage: str) -> np.ndarray:
    """The checked stored entry (:func:`stored_file_problem`); BankError naming the file
    and what is wrong otherwise."""
    stored, problem = stored_file_problem(path, shape, storage)
    if problem is not None:
        raise BankError(f"{path}: bank entry {problem}; rerun build-bank to rebuild it")
    return stored


def entry_state(
    entries: Path,
    k: int,
    identity: Identity,
    shape: tuple[int, ...],
    storage: str,
    legacy_sha: dict[int, str],
) -> tuple[dict | None, str | None]:
    """(the sidecar of a finished entry that can be reused, None), or (None, why it cannot:
    None where nothing of it is on disk). Reusable: this bank's identity (or, for a bank
    written before identities, the checksum its own index lists), this solver revision, a
    file that matches its checksum, the bank's shape and dtype, finite values. A legacy
    entry that passes gets this bank's identity in its sidecar."""
    meta, data = entries / f"{k:04d}.json", entries / f"{k:04d}.npy"
    info, problem = read_json(meta)
    if info is None:
        if problem == "missing":
            return None, None if not data.exists() else "no sidecar (unfinished)"
        return None, f"sidecar {problem}"
    if not readable_format(info.get("format")):
        return None, f"bank format {info.get('format')!r}"
    if info.get("solver_revision", 1) != SOLVER_REVISION:
        return None, f"solved by solver revision {info.get('solver_revision', 1)}"
    legacy = "bank_id" not in info
    if legacy and legacy_sha.get(k) != info.get("sha256"):
        return None, "written before bank identities and not listed by this bank's index"
    if not legacy and (problem := identity.problem(info)) is not None:
        return None, problem
    try:
        if sha256_file(data) != info.get("sha256"):
            return None, "checksum mismatch"
    except OSError as err:
        return None, f"unreadable ({err.strerror or err})"
    _, problem = stored_file_problem(data, shape, storage)
    if problem is not None:
        return None, problem
    if legacy:  # adopted: from now on it carries the identity like every other piece
        info = {**info, **identity.fields(), "format": VERSION, "shape": list(shape)}
        write_json(meta, info)
    return info, None


def stored_entry(entries: Path, k: int, sources: np.ndarray) -> np.ndarray:
    """Entry ``k`` as stored (disk order (psi, vR, vH, px, py), values or codes),
    memory-mapped; a mirror image is read from its source with py and psi mirrored."""
    source = int(sources[k])
    if source < 0:
        return np.load(entries / f"{k:04d}.npy", mmap_mode="r", allow_pickle=False)
    stored = np.load(entries / f"{source:04d}.npy", mmap_mode="r", allow_pickle=False)
    return stored[mirror_psi_index(stored.shape[0])][..., ::-1]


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


_MANIFEST_KEYS = ("format", "config_hash", "grid", "entries")


def read_manifest(path: Path) -> tuple[dict | None, str | None]:
    """(the manifest, None), or (None, what is wrong with it: missing, not JSON, keys)."""
    manifest, problem = read_json(path)
    if manifest is not None:
        missing = [k for k in _MANIFEST_KEYS if k not in manifest]
        if missing:
            return None, f"no {', '.join(missing)}"
    return manifest, problem


def entries_owner(entries: Path) -> tuple[str, str] | None:
    """(bank id, config hash) that most sidecars in ``entries`` carry, or None."""
    owners: Counter = Counter()
    for meta in entries.glob("[0-9]*.json"):
        info, _ = read_json(meta)
        if info is not None and info.get("bank_id"):
            owners[(info["bank_id"], info.get("config_hash"))] += 1
    return max(owners, key=owners.get) if owners else None


def refuse_other_config(out: Path, cfg: Config, entries_decide: bool = False) -> None:
    """OtherConfigError where ``out`` holds a readable manifest of another config (naming the
    fields that differ); a missing or damaged manifest passes (build-bank rebuilds it).
    With ``entries_decide`` (build-bank), so does a manifest of another bank laid over
    entries of this config: the folder is this config's bank with a foreign piece."""
    old, _ = read_manifest(out / "manifest.json")
    config_hash = bank_config_hash(cfg)
    if old is None or old.get("config_hash") == config_hash:
        return
    if entries_decide:
        owner = entries_owner(out / "entries")
        if owner is not None and owner[1] == config_hash and owner[0] != old.get("bank_id"):
            return
    new = {"vehicle": section_dict(cfg.vehicle), "reach": section_dict(cfg.reach)}
    defaults = {
        "vehicle": dataclasses.asdict(VehicleConfig()),
        "reach": dataclasses.asdict(ReachConfig()),
    }
    stored = old.get("config") or {}
    diffs = config_differences({k: stored.get(k, {}) for k in new}, new, defaults)
    raise OtherConfigError(out, "holds a bank built", diffs, "choose another --out or remove it")


def index_metadata(path: Path) -> dict:
    """The index's schema metadata as text (empty where it cannot be read)."""
    try:
        meta = pq.read_schema(path).metadata or {}
    except (OSError, ValueError, pa.ArrowException):
        return {}
    return {k.decode(errors="replace"): v.decode(errors="replace") for k, v in meta.items()}


@dataclass
class Bank:
    """A loaded bank: lookups and queries. :func:`load_bank` has checked every piece's
    identity and every entry's header; entries are memory-mapped and checksummed (and
    their values checked) on first use, the level field too."""

    folder: Path
    manifest: dict
    boxes: np.ndarray  # (E, 4); with J > 1 sub-horizons the hull of each schedule
    sha256: list[str]
    _cache: dict
    mirror_of: np.ndarray | None = None  # (E,) the stored source of a mirror image, or -1
    schedules_: np.ndarray | None = None  # (E, J, 4) from the index; None: boxes[:, None]

    @property
    def schedules(self) -> np.ndarray:
        """(E, J, 4) float64: each entry's box (a_lo, a_hi, w_lo, w_hi) per sub-horizon,
        the nearest first (J = 1: :attr:`boxes` as (E, 1, 4))."""
        return self.boxes[:, None] if self.schedules_ is None else self.schedules_

    @property
    def sub_horizons_s(self) -> np.ndarray:
        """(J + 1,) float64 look-ahead boundaries [0, b_1, ..., T], s."""
        r = self.manifest["config"]["reach"]
        return np.array([0.0, *r.get("sub_horizons_s", ()), r["horizon_s"]], dtype=np.float64)

    @property
    def paper_oracle(self) -> Bank:
        """The bank the paper's least-conservative oracle (one box over T) is read from:
        this bank with one sub-horizon; a sub-horizon bank's one-box bank of its nearest
        lattice (``oracle/``, built with it; the same grid, vehicle and solver), whose
        entries hold every box of that lattice over the whole horizon."""
        if len(self.sub_horizons_s) == 2:
            return self
        if "paper_oracle" not in self._cache:
            folder = self.folder / ORACLE_BANK_FOLDER
            if not (folder / "manifest.json").is_file():
                raise BankError(
                    f"{folder}: a sub-horizon bank's one-box bank (the paper's oracle) is "
                    "missing; rerun build-bank, which builds it"
                )
            oracle = load_bank(folder)
            mine, its = self.manifest["config"], oracle.manifest["config"]
            same = its["vehicle"] == mine["vehicle"] and all(
                its["reach"].get(k) == v
                for k, v in mine["reach"].items()
                if k not in ("sub_horizons_s", "far_a_h_levels_mps2", "far_w_h_levels_radps")
            )
            if not same or oracle.manifest["grid"] != self.manifest["grid"]:
                raise BankError(
                    f"{folder}: its config is not this bank's with one sub-horizon; rerun "
                    "build-bank"
                )
            self._cache["paper_oracle"] = oracle
        return self._cache["paper_oracle"]

    @property
    def sub_horizon_levels(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(a levels, w levels) of each sub-horizon's lattice, the nearest first."""
        r = self.manifest["config"]["reach"]
        n_far = len(r.get("sub_horizons_s", ()))
        a = r.get("far_a_h_levels_mps2") or [r["a_h_levels_mps2"]] * n_far
        w = r.get("far_w_h_levels_radps") or [r["w_h_levels_radps"]] * n_far
        near = (r["a_h_levels_mps2"], r["w_h_levels_radps"])
        return [
            (np.asarray(ak, dtype=np.float64), np.asarray(wk, dtype=np.float64))
            for ak, wk in (near, *zip(a, w, strict=True))
        ]

    @property
    def storage(self) -> str:
        return self.manifest.get("storage", {}).get("dtype", str(Storage.FLOAT16))

    @property
    def identity(self) -> Identity:
        return Identity(self.manifest["bank_id"], self.manifest["config_hash"])

    @property
    def grid(self):

        g = self.manifest["grid"]
        return Grid(tuple(g["lo"]), tuple(g["hi"]), tuple(g["shape"]), tuple(g["periodic"]))

    @property
    def dynamics(self):
        from bayesbrt_cli.reach.dynamics import RelativeDynamics

        return RelativeDynamics(**self.manifest["dynamics"])

    def value_range(self) -> tuple[float, float]:
        """(min, max) of V over every entry (m), from the index: a constant level outside
        it makes every set empty (below) or the whole grid (above)."""
        if "value_range" not in self._cache:
            table = pq.read_table(self.folder / "index.parquet", columns=["v_min", "v_max"])
            self._cache["value_range"] = (
                float(np.min(table.column("v_min").to_numpy())),
                float(np.max(table.column("v_max").to_numpy())),
            )
        return self._cache["value_range"]

    def lookup(self, box) -> int:
        """Entry of the smallest lattice box containing ``box`` (outward rounding)."""
        return int(self.lookup_many(np.asarray(box, dtype=np.float64)[None])[0])

    def lookup_many(self, boxes) -> np.ndarray:
        """(N,) int32 entries of the smallest lattice boxes containing ``boxes``: (N, 4),
        one box over the whole horizon (with J > 1 sub-horizons: that box on every
        sub-horizon), or (N, J, 4), one box per sub-horizon (the nearest first), each
        rounded outward on its own sub-horizon's lattice."""
        from bayesbrt_cli.reach.query import outward_boxes

        boxes = np.asarray(boxes, dtype=np.float64)
        n_sub = len(self.sub_horizons_s) - 1
        if boxes.ndim == 3 and boxes.shape[1:] != (n_sub, 4):
            raise ValueError(
                f"boxes per sub-horizon must be (N, {n_sub}, 4) for this bank's {n_sub} "
                f"sub-horizons; got {boxes.shape}"
            )
        if n_sub > 1:
            return self._lookup_schedules(boxes)
        if boxes.ndim == 3:
            boxes = boxes[:, 0]
        r = self.manifest["config"]["reach"]
        a, w = np.asarray(r["a_h_levels_mps2"]), np.asarray(r["w_h_levels_radps"])
        i = outward_boxes(boxes, a, w)
        entries = self._entry_table(a, w)[i[:, 0], i[:, 1], i[:, 2], i[:, 3]]
        if (entries < 0).any():  # every lattice box is an entry: a bank missing one is broken
            box = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)[int(np.argmax(entries < 0))]
            raise BankError(f"{self.folder}: no entry holds the lattice box around {box.tolist()}")
        return entries

    def _lookup_schedules(self, boxes: np.ndarray) -> np.ndarray:
        """:meth:`lookup_many` with J > 1 sub-horizons: each sub-horizon's box rounded
        outward on its lattice, then the entry of that schedule."""
        from bayesbrt_cli.reach.query import outward_schedules

        levels = self.sub_horizon_levels
        n_sub = len(levels)
        if boxes.ndim != 3:
            boxes = np.repeat(boxes.reshape(-1, 4)[:, None], n_sub, axis=1)
        indices = outward_schedules(boxes, levels)  # (N, J, 4) level indices
        tables, schedule_table = self._schedule_tables(levels)
        digits = tuple(
            tables[k][indices[:, k, 0], indices[:, k, 1], indices[:, k, 2], indices[:, k, 3]]
            for k in range(n_sub)
        )
        entries = schedule_table[digits]
        if (entries < 0).any():  # every lattice schedule is an entry: else the bank is broken
            bad = boxes[int(np.argmax(entries < 0))]
            raise BankError(
                f"{self.folder}: no entry holds the lattice schedule around {bad.tolist()}"
            )
        return entries

    def _schedule_tables(self, levels) -> tuple[list[np.ndarray], np.ndarray]:
        """Per sub-horizon k, (n_a, n_a, n_w, n_w) int: the index of each box of its
        lattice (:func:`~bayesbrt_cli.reach.query.lattice_boxes` order) by its level
        indices; and the (n_0, ..., n_J-1) int32 table of the entry holding each
        combination of boxes (-1 for none), from the index's schedules."""
        from bayesbrt_cli.reach.query import lattice_boxes

        if "schedule_tables" not in self._cache:
            tables, positions = [], []
            for a, w in levels:
                boxes = lattice_boxes(list(a), list(w))
                table = np.full((len(a), len(a), len(w), len(w)), -1, dtype=np.int64)
                ia = np.searchsorted(a, boxes[:, :2])
                iw = np.searchsorted(w, boxes[:, 2:])
                table[ia[:, 0], ia[:, 1], iw[:, 0], iw[:, 1]] = np.arange(len(boxes))
                tables.append(table)
                positions.append({tuple(np.round(b, 9)): i for i, b in enumerate(boxes)})
            schedule_table = np.full([len(p) for p in positions], -1, dtype=np.int32)
            for e in range(len(self.schedules) - 1, -1, -1):  # the first match wins
                at = tuple(
                    positions[k].get(tuple(np.round(b, 9)), -1)
                    for k, b in enumerate(self.schedules[e])
                )
                if min(at) >= 0:
                    schedule_table[at] = e
            self._cache["schedule_tables"] = (tables, schedule_table)
        return self._cache["schedule_tables"]

    def _entry_table(self, a_levels: np.ndarray, w_levels: np.ndarray) -> np.ndarray:
        """(n_a, n_a, n_w, n_w) int32: the entry of every lattice box by its level indices
        (the first entry whose box matches, as np.isclose judges; -1 for none)."""
        if "entry_table" not in self._cache:
            n_a, n_w = len(a_levels), len(w_levels)
            table = np.full((n_a, n_a, n_w, n_w), -1, dtype=np.int32)
            close_a = np.isclose(self.boxes[:, :2, None], a_levels[None, None, :])
            close_w = np.isclose(self.boxes[:, 2:, None], w_levels[None, None, :])
            for e in range(len(self.boxes) - 1, -1, -1):  # the first match wins
                a_pairs = np.argwhere(close_a[e, 0][:, None] & close_a[e, 1][None])
                w_pairs = np.argwhere(close_w[e, 0][:, None] & close_w[e, 1][None])
                for i0, i1 in a_pairs:
                    for j0, j1 in w_pairs:
                        table[i0, i1, j0, j1] = e
            self._cache["entry_table"] = table
        return self._cache["entry_table"]

    def _source(self, entry: int) -> int:
        """The stored entry that holds ``entry`` (itself, or the source of its mirror)."""
        source = -1 if self.mirror_of is None else int(self.mirror_of[entry])
        return entry if source < 0 else source

    def stored_entries(self) -> list[int]:
        return sorted({self._source(k) for k in range(len(self.boxes))})

    def _check_sidecar(self, stored: int) -> None:
        """The sidecar of stored entry ``stored``: this bank's identity and the checksum the
        index lists; BankError naming the file otherwise."""
        meta = self.folder / "entries" / f"{stored:04d}.json"
        info, problem = read_json(meta)
        if info is None:
            raise BankError(f"{meta}: bank entry sidecar {problem}; rerun build-bank")
        if (problem := self.identity.problem(info)) is not None:
            raise BankError(
                f"{meta}: {problem}: this folder mixes pieces of two banks; rerun build-bank "
                "(it keeps this bank's verified entries and solves the others again)"
            )
        if info.get("sha256") != self.sha256[stored]:
            raise BankError(
                f"{meta}: its checksum is not the one index.parquet lists for entry {stored}; "
                "rerun build-bank"
            )

    def check_pieces(self) -> None:
        """Cheap checks of every stored entry (no data read): its sidecar's identity and
        checksum against the index, its .npy header's shape and dtype against the grid
        and storage. BankError naming the first file that fails."""
        shape, dtype = disk_shape(self.manifest["grid"]["shape"]), STORED_DTYPES[self.storage]
        for k in self.stored_entries():
            self._check_sidecar(k)
            path = self.folder / "entries" / f"{k:04d}.npy"
            if (problem := header_problem(path, shape, dtype)) is not None:
                raise BankError(f"{path}: bank entry {problem}; rerun build-bank to rebuild it")

    def values(self, entry: int) -> np.ndarray | EntryView:
        """Entry ``entry`` in the logical order (px, py, psi, vR, vH), metres: the
        memory-mapped float16 array itself, or an :class:`EntryView` that decodes uint8
        codes and reads mirror images as they are indexed. On first use: its sidecar's
        identity, its checksum, shape, dtype and finite values are checked (BankError)."""
        if entry not in self._cache:
            source = self._source(entry)
            path = self.folder / "entries" / f"{source:04d}.npy"
            self._check_sidecar(source)
            try:
                ok = sha256_file(path) == self.sha256[entry]
            except OSError as err:
                raise BankError(f"{path}: cannot read bank entry ({err})") from None
            if not ok:
                raise BankError(
                    f"{path}: checksum mismatch, the entry is corrupted; rerun build-bank to rebuild it"
                )
            stored = _map_checked(path, disk_shape(self.manifest["grid"]["shape"]), self.storage)
            logical = stored.transpose(LOGICAL_ORDER)
            if self.storage == Storage.FLOAT16 and source == entry:
                self._cache[entry] = logical
            else:
                self._cache[entry] = EntryView(logical, self.storage, mirror=source != entry)
        return self._cache[entry]

    def value_at(self, entry: int, states) -> np.ndarray:
        from bayesbrt_cli.reach.query import interpolate

        return interpolate(self.values(entry), self.grid, states)

    def area(self, entry: int, psi_rad: float, v_r: float, v_h: float, level=None) -> float:
        """m^2 of {V <= level} in the (px, py) slice. ``level``: ``None`` for the calibrated
        one, a :class:`~bayesbrt_cli.reach.levels.Level`, a number, or the level already
        on the slice's (n_px, n_py) nodes (``Level.plane`` at these speeds)."""
        from bayesbrt_cli.reach.levels import Level
        from bayesbrt_cli.reach.query import slice_area

        if level is None:
            level = self.level
        if isinstance(level, Level):
            level = level.plane(self.grid, v_r, v_h)
        return slice_area(self.values(entry), self.grid, psi_rad, v_r, v_h, level)

    def areas(self, entry: int, psi_v_r_v_h, level_planes) -> np.ndarray:
        """(N,) m^2 of {V <= level} in the (px, py) slices at N (psi, vR, vH) rows
        (N, 3); ``level_planes``: a number, or (n_px, n_py, N) (``Level.planes`` at these
        speeds: replay computes them once per interaction for all its monitors)."""
        from bayesbrt_cli.reach.query import slice_areas

        return slice_areas(self.values(entry), self.grid, psi_v_r_v_h, level_planes)

    @property
    def level(self):
        """The calibrated :class:`~bayesbrt_cli.reach.levels.Level`: the level field when
        the calibration fitted one (its sidecar's identity, checksum, shape, dtype and
        finite values checked on first use), else the scalar delta."""
        from bayesbrt_cli.reach.levels import Level, field_shape

        if "level" not in self._cache:
            info = self.manifest.get("calibration", {}).get("level_field")
            if info is None:
                self._cache["level"] = Level.constant(self.manifest.get("level_delta", 0.0))
            else:
                path = self.folder / info["file"]
                meta = path.with_suffix(".json")
                side, problem = read_json(meta)
                if side is not None:
                    problem = self.identity.problem(side)
                    if problem is None and side.get("sha256") != info["sha256"]:
                        problem = "its checksum is not the manifest's"
                if problem is not None:
                    raise BankError(
                        f"{meta}: level field sidecar {problem}; rerun build-bank to recalibrate"
                    )
                try:
                    ok = sha256_file(path) == info["sha256"]
                except OSError as err:
                    raise BankError(f"{path}: cannot read the level field ({err})") from None
                if not ok:
                    raise BankError(
                        f"{path}: checksum mismatch, the level field is corrupted; "
                        "rerun build-bank to recalibrate"
                    )
                shape = field_shape(self.grid)
                problem = header_problem(path, shape, np.dtype(np.float32))
                nodes = np.load(path, allow_pickle=False) if problem is None else None
                if nodes is not None and not np.isfinite(nodes).all():
                    problem = "non-finite values (NaN or infinity)"
                if problem is not None:
                    raise BankError(
                        f"{path}: level field {problem} for grid {self.grid.shape}; "
                        "rerun build-bank to recalibrate"
                    )
                self._cache["level"] = Level(nodes_m=nodes)
        return self._cache["level"]

    def verify(self) -> dict:
        """Read and check every stored entry (checksum, shape, dtype, finite values: what
        :meth:`values` checks on first use) and the level field; BankError at the first
        that fails. Returns what was checked."""
        stored = self.stored_entries()
        for k in stored:
            self.values(k)
        self._cache.clear()  # only the checks were wanted, not the mappings
        return {
            "entries_verified": len(stored),
            "level_field": self.level.is_field,
        }


def check_bank_folder(bank: Path) -> None:
    """InputError (exit 1) where ``bank`` is another stage's output folder (a replay or an
    ingest folder passed as a bank): named for what it is, instead of a damaged bank that
    build-bank would "rebuild" (it refuses a foreign folder)."""
    owner = folder_owner(bank)
    if owner and owner != "build-bank":
        raise InputError(
            str(bank),
            "",
            f"this is the output folder of `bayesbrt {owner}`, not a bank; "
            "pass the --out folder of build-bank",
        )


def revisions(folder: str | Path) -> tuple[int, int] | None:
    """(solver revision, calibration revision) a bank's manifest records, or None where it
    has no readable manifest with both."""
    manifest, _ = read_json(Path(folder) / "manifest.json")
    try:
        return (manifest["solver"].get("revision", 1), manifest["calibration"].get("revision", 1))
    except (KeyError, TypeError, AttributeError):
        return None


def bank_config(folder: str | Path) -> Config:
    """The config a bank was built under, from its manifest (the vehicle and reach sections;
    the others at their defaults). The bank's own BankError where it is broken; ConfigError
    where its manifest stores no config (a bank written before manifests did)."""

    folder = Path(folder)
    manifest, _ = read_manifest(folder / "manifest.json")
    stored = manifest.get("config") if isinstance(manifest, dict) else None
    if not isinstance(stored, dict):
        load_bank(folder)  # raises the bank's own message where the bank is broken
        raise ConfigError(f"{folder}: the bank's manifest stores no config; pass --config")
    return config_from_dict(stored, source=f"{folder / 'manifest.json'}")


def _check_manifest_config(path: Path, manifest: dict) -> None:
    """The manifest's config must be the one its pieces were built under (it hashes to
    the config hash every piece carries) and its grid the one that config gives: a hand
    edit of either would make readers interpret the entries on another grid."""
    try:
        stored = config_from_dict(manifest.get("config") or {}, source=str(path))
    except ConfigError as err:
        raise BankError(f"{path}: its config does not load ({err}); rerun build-bank") from None
    if (got := bank_config_hash(stored)) != manifest["config_hash"]:
        raise BankError(
            f"{path}: its config hashes to {got}, not to the config hash {manifest['config_hash']} "
            "its pieces were built under: the manifest was edited; rerun build-bank"
        )
    r = stored.reach
    grid = relative_grid(
        r.px_half_extent_m, r.py_half_extent_m, r.v_max_mps, (r.n_px, r.n_py, r.n_psi, r.n_v, r.n_v)
    )
    g = manifest.get("grid") or {}
    stated = (g.get("lo"), g.get("hi"), g.get("shape"), g.get("periodic"))
    if stated != (list(grid.lo), list(grid.hi), list(grid.shape), list(grid.periodic)):
        raise BankError(
            f"{path}: its grid {g.get('shape')} is not the grid {list(grid.shape)} of its "
            "config: the manifest was edited; rerun build-bank"
        )


def load_bank(folder: str | Path, cfg: Config | None = None) -> Bank:
    """Open a bank; with ``cfg``, refuse one built under another config.

    Checks, before returning, what needs no data read: the manifest (readable, a format
    this version reads, a bank id), the index (this bank's id and config hash in its
    metadata, one row per entry), and every stored entry's sidecar (identity, checksum as
    in the index) and .npy header (shape, dtype). BankError naming the file otherwise."""
    folder = Path(folder)
    path = folder / "manifest.json"
    manifest, problem = read_manifest(path)
    if problem == "missing":
        raise BankError(f"{folder}: not a complete bank (no manifest.json); run build-bank")
    if manifest is None:
        raise BankError(
            f"{path}: damaged ({problem}); rerun build-bank, which rebuilds it from the "
            "entries that verify"
        )
    if not readable_format(manifest.get("format")):
        raise BankError(
            f"{folder}: bank format {manifest.get('format')!r}, this version reads "
            f"{' and '.join(map(repr, (VERSION, *OLDER_FORMATS_READ)))}; "
            "rerun build-bank on it (its entries are rebuilt in the current format)"
        )
    if not manifest.get("bank_id"):
        raise BankError(
            f"{path}: a bank written before bank identities; rerun build-bank on it (it "
            "keeps the entries its index lists and gives every piece the bank's identity)"
        )
    _check_manifest_config(path, manifest)
    if cfg is not None and manifest["config_hash"] != bank_config_hash(cfg):
        refuse_other_config(folder, cfg)
    index_path = folder / "index.parquet"
    try:
        table = pq.read_table(index_path)
    except (OSError, ValueError, pa.ArrowException) as err:
        raise BankError(
            f"{folder}: not a complete bank ({index_path.name}: {err}); run build-bank"
        ) from None
    meta = {
        k.decode(errors="replace"): v.decode(errors="replace")
        for k, v in (table.schema.metadata or {}).items()
    }
    identity = Identity(manifest["bank_id"], manifest["config_hash"])
    if (problem := identity.problem(meta)) is not None:
        raise BankError(
            f"{index_path}: {problem}, the bank of manifest.json: this folder mixes pieces "
            "of two banks; rerun build-bank"
        )
    index = table.to_pydict()
    if len(index.get("entry", [])) != manifest["entries"]:
        raise BankError(
            f"{index_path}: {len(index.get('entry', []))} entries, manifest.json lists "
            f"{manifest['entries']}; rerun build-bank"
        )
    boxes = np.stack([index[c] for c in ("a_lo_mps2", "a_hi_mps2", "w_lo_radps", "w_hi_radps")], 1)
    mirror_of = np.asarray(index.get("mirror_of", [-1] * len(boxes)), dtype=np.int64)
    schedules = None
    if all(c in index for c in SUB_HORIZON_COLUMNS):  # J > 1 sub-horizons
        schedules = np.stack(
            [
                np.asarray(index[c], dtype=np.float64).reshape(len(boxes), -1)
                for c in SUB_HORIZON_COLUMNS
            ],
            axis=2,
        )
    bank = Bank(folder, manifest, boxes, list(index["sha256"]), {}, mirror_of, schedules)
    n_sub = len(bank.sub_horizons_s) - 1
    if bank.schedules.shape[1] != n_sub:
        raise BankError(
            f"{index_path}: boxes of {bank.schedules.shape[1]} sub-horizon(s), manifest.json's "
            f"config has {n_sub}; rerun build-bank"
        )
    bank.check_pieces()
    return bank


def check_sub_horizons(bank, boundaries_s, section_of: str = "the replay's") -> int:
    """J, the bank's number of sub-horizons, once its look-ahead boundaries
    (``Bank.sub_horizons_s``) are checked against the monitors' (``boundaries_s`` (J + 1,)
    s, from ``reach.sub_horizons_s`` and ``horizon_s``): BankError when either side has
    more than one sub-horizon and they differ, since each sub-horizon's box must be solved
    over the look-ahead the monitor bounded it for. Replay and the closed loop both ask
    (``section_of`` names whose [reach] section the bank should be built with)."""
    mine = np.asarray(boundaries_s, dtype=np.float64)
    theirs = getattr(bank, "sub_horizons_s", None)
    theirs = np.array([0.0, np.nan]) if theirs is None else np.asarray(theirs, np.float64)
    if mine.size == 2 and theirs.size == 2:
        return 1  # one sub-horizon each: a one-box bank and one-box monitors

    def seconds(b: np.ndarray) -> str:
        return "[0, T] (one)" if np.isnan(b).any() else "[" + ", ".join(f"{x:g}" for x in b) + "]"

    if mine.shape != theirs.shape or not np.allclose(mine, theirs, rtol=0, atol=1e-9):
        raise BankError(
            f"{getattr(bank, 'folder', 'the bank')}: the bank's sub-horizons {seconds(theirs)} s "
            f"differ from the monitors' {seconds(mine)} s ([reach] sub_horizons_s and "
            f"horizon_s): build the bank with {section_of} [reach] section"
        )
    return theirs.size - 1


# --- writing a bank: its identity on a rebuild, entries, references, the level field,
# the index and the manifest (build-bank's files; the solves are reach.plan's) -----------


def build_identity(
    out: Path, config_hash: str, stored: list[int]
) -> tuple[Identity, dict[int, str], list[str]]:
    """The identity a (re)build of ``out`` writes, the checksums of a legacy bank's index
    (entries written before identities that may be adopted), and messages.

    The bank id is the one most of the entries' sidecars of this config carry (the
    manifest's on a tie, as the entries are the expensive part), else the manifest's, else
    the index's, else a new random one. A bank written before identities gets a new id."""
    messages = []
    manifest, problem = read_manifest(out / "manifest.json")
    if manifest is not None and manifest.get("config_hash") != config_hash:
        manifest, problem = None, f"of another config (config hash {manifest.get('config_hash')!r})"
    if problem not in (None, "missing"):
        messages.append(f"{out / 'manifest.json'}: {problem}; rebuilt from the entries that verify")
    manifest_id = (manifest or {}).get("bank_id")
    meta = index_metadata(out / "index.parquet")
    counts: Counter = Counter()
    for k in stored:
        info, _ = read_json(out / "entries" / f"{k:04d}.json")
        if info is not None and info.get("config_hash") == config_hash and info.get("bank_id"):
            counts[info["bank_id"]] += 1
    if counts:
        bank_id = max(counts, key=lambda i: (counts[i], i == manifest_id))
    elif manifest_id:
        bank_id = manifest_id
    elif meta.get("bank_id") and meta.get("config_hash") == config_hash:
        bank_id = meta["bank_id"]
    else:
        bank_id = secrets.token_hex(8)
    if manifest_id and manifest_id != bank_id:
        messages.append(
            f"{out / 'manifest.json'}: of another bank (bank id {manifest_id!r}, the entries' "
            f"{bank_id!r}); rebuilt from the entries that verify"
        )
    legacy_sha: dict[int, str] = {}
    if "bank_id" not in meta and meta.get("config_hash") == config_hash and not manifest_id:
        try:  # a bank written before identities: its index lists its own entries
            index = pq.read_table(out / "index.parquet", columns=["entry", "sha256"]).to_pydict()
            legacy_sha = dict(zip(index["entry"], index["sha256"], strict=True))
        except (OSError, ValueError, KeyError, pa.ArrowException):
            legacy_sha = {}
    return Identity(bank_id, config_hash), legacy_sha, messages


@dataclass(frozen=True)
class KeptEntries:
    """What a (re)build finds in a bank folder: its identity, the sidecars of the stored
    entries that verify (entry -> record), how many were on disk but not usable, the
    checksums of a legacy bank's index (non-empty: adopted) and messages naming what
    was found wrong."""

    identity: Identity
    done: dict[int, dict]
    rebuilt: int
    legacy_sha: dict[int, str]
    messages: list[str]


def kept_entries(
    out: Path,
    config_hash: str,
    stored: list[int],
    grid_shape,
    storage: str,
    poll: Callable[[], None],
) -> KeptEntries:
    """The entries of ``out`` that a build of ``config_hash`` reuses (:func:`entry_state`:
    this bank's identity, checksum, shape, dtype), the others named; ``poll`` is called
    before each (an interrupt's check)."""
    identity, legacy_sha, messages = build_identity(out, config_hash, stored)
    entries = out / "entries"
    shape = disk_shape(grid_shape)
    done, rebuilt = {}, 0
    for k in stored:
        poll()
        rec, problem = entry_state(entries, k, identity, shape, storage, legacy_sha)
        if rec is not None:
            done[k] = rec
        elif problem is not None:  # on disk but not usable: counted and named
            rebuilt += 1
            messages.append(f"{entries / f'{k:04d}.npy'}: {problem}; solved again")
    if legacy_sha and done:
        messages.append(
            f"{out}: a bank written before bank identities; {len(done)} entries matching its "
            f"index were adopted as bank {identity.bank_id}"
        )
    return KeptEntries(identity, done, rebuilt, legacy_sha, messages)


def store_entries(
    entries: Path,
    solved: list[tuple[np.ndarray, dict]],
    identity: Identity,
    interrupt: GracefulInterrupt,
) -> list[dict]:
    """Write each solved entry (values as stored, its record) atomically and its sidecar
    (the bank's identity, solver revision, checksum, shape, range) after it, the pair
    never split by Ctrl-C; returns the sidecars."""
    out = []
    for values, solved_rec in solved:
        k = solved_rec["entry"]
        rec = {
            "entry": k,
            "format": VERSION,
            **identity.fields(),
            "solver_revision": SOLVER_REVISION,
            **{key: v for key, v in solved_rec.items() if key != "entry"},
        }
        data = entries / f"{k:04d}.npy"
        with interrupt.deferred():
            write_atomic(data, lambda p, v=values: save_npy(p, v))
            rec["sha256"] = sha256_file(data)
            write_json(entries / f"{k:04d}.json", rec)
        out.append(rec)
    return out


def entry_loader(entries: Path, sources: np.ndarray) -> Callable[[int], np.ndarray]:
    """Entry index -> its values as stored (:func:`stored_entry`)."""
    return functools.partial(stored_entry, entries, sources=sources)


def entry_values_loader(
    entries: Path, sources: np.ndarray, storage: str
) -> Callable[[int], np.ndarray]:
    """Entry index -> its V, m, float32, on the grid's logical axes (px, py, psi, vR, vH)."""

    def load(k: int) -> np.ndarray:
        stored = stored_entry(entries, k, sources)
        return decode(stored, storage).transpose(LOGICAL_ORDER).astype(np.float32)

    return load


def closure_rewriter(
    entries: Path, interrupt: GracefulInterrupt
) -> Callable[[int, np.ndarray, Lowering], None]:
    """The writer :func:`~bayesbrt_cli.reach.lattice.monotone_closure` hands a lowered
    entry to: the entry rewritten atomically with its new checksum, range and BRT share,
    what the closure changed added up in its sidecar's ``closure`` (both or, after
    Ctrl-C, neither)."""

    def rewrite(k: int, lowest: np.ndarray, lowering: Lowering) -> None:
        data, meta = entries / f"{k:04d}.npy", entries / f"{k:04d}.json"
        rec = json.loads(meta.read_text())
        closure = rec.get("closure", {"points_lowered": 0, "nesting_fixed": 0, "max_lowering": 0.0})
        closure["points_lowered"] += lowering.points_lowered
        closure["nesting_fixed"] += lowering.nesting_fixed
        closure["max_lowering"] = max(closure["max_lowering"], lowering.max_lowering)
        with interrupt.deferred():  # the entry and its sidecar's checksum together
            write_atomic(data, lambda p, v=lowest: save_npy(p, v))
            rec.update(
                sha256=sha256_file(data),
                v_min=lowering.v_min,
                brt_fraction=lowering.brt_fraction,
                closure=closure,
            )
            write_json(meta, rec)

    return rewrite


def closure_records(entries: Path, sources: np.ndarray, changed: int) -> tuple[dict, list[dict]]:
    """(the manifest's ``monotone_closure``: what the closure changed over every run, from
    the sidecars; ``changed``: the entries rewritten this run) and every entry's sidecar
    record (a mirror image's is its source's)."""
    n = len(sources)
    stored = {
        k: json.loads((entries / f"{k:04d}.json").read_text()) for k in range(n) if sources[k] < 0
    }
    records = [stored[k] if sources[k] < 0 else stored[int(sources[k])] for k in range(n)]
    closures = [r["closure"] for r in stored.values() if "closure" in r]
    return {
        "entries_lowered": len(closures),
        "entries_rewritten_this_run": changed,
        "points_lowered": int(sum(c["points_lowered"] for c in closures)),
        "nesting_violations_fixed": int(sum(c["nesting_fixed"] for c in closures)),
        "max_lowering": float(max((c["max_lowering"] for c in closures), default=0.0)),
        "note": "V_B = min(V_B, V_b) over narrower boxes b: the BRTs nest; only grows BRTs",
    }, records


def kept_reference(
    path: Path, shape: tuple[int, ...], identity: Identity, legacy: bool
) -> np.ndarray | None:
    """A kept calibration reference that can be reused: its sidecar's identity and checksum
    (a legacy bank's reference without a sidecar is adopted), float32 of the reference
    grid's shape, finite values; None otherwise (it is solved again)."""
    info, problem = read_json(path.with_suffix(".json"))
    if info is not None and (identity.problem(info) is not None or not path.is_file()):
        return None
    if info is None and not (legacy and problem == "missing" and path.is_file()):
        return None
    try:
        if info is not None and sha256_file(path) != info.get("sha256"):
            return None
        if header_problem(path, shape, np.dtype(np.float32)) is not None:
            return None
        reference = np.load(path, allow_pickle=False)
    except (OSError, ValueError):
        return None
    if not np.isfinite(reference).all():
        return None
    if info is None:  # adopted from a bank written before identities
        write_reference_sidecar(path, identity)
    return reference


def write_reference_sidecar(path: Path, identity: Identity) -> None:
    write_json(
        path.with_suffix(".json"),
        {**identity.fields(), "sha256": sha256_file(path), "solver_revision": SOLVER_REVISION},
    )


def kept_references(
    out: Path, sample: list[int], shape: tuple[int, ...], identity: Identity, legacy: bool
) -> tuple[dict[int, Path], dict[int, np.ndarray | None]]:
    """For each entry of the calibration ``sample``, its reference's path under
    ``out/reference`` (one per solver revision) and the reference kept there if it can be
    reused (else None; :func:`kept_reference`)."""
    if not sample:
        return {}, {}
    ref_dir = out / "reference"
    ref_dir.mkdir(exist_ok=True)
    paths = {k: ref_dir / f"{k:04d}_rev{SOLVER_REVISION}.npy" for k in sample}
    return paths, {k: kept_reference(paths[k], shape, identity, legacy) for k in sample}


def store_reference(
    path: Path, reference: np.ndarray, identity: Identity, interrupt: GracefulInterrupt
) -> None:
    """Write a calibration reference and its sidecar (both or, after Ctrl-C, neither)."""
    with interrupt.deferred():
        write_atomic(path, lambda p: save_npy(p, reference))
        write_reference_sidecar(path, identity)


def remove_level_field(out: Path) -> None:
    """The level field and its sidecar removed: never left from another calibration."""
    for stale in (LEVEL_FIELD_FILE, LEVEL_FIELD_META):
        (out / stale).unlink(missing_ok=True)


def calibration_record(
    out: Path,
    calibration: Calibration | None,
    settings: CalibrationSettings,
    identity: Identity,
    interrupt: GracefulInterrupt,
    seconds: float,
) -> dict:
    """The manifest's ``calibration`` (None: no entry sampled), the level field written to
    ``LEVEL_FIELD_FILE`` with its sidecar where it beats the scalar delta."""
    if calibration is None:
        return {
            "delta": 0.0,
            "entries": [],
            "note": "no calibration (reach.calibration_entries = 0)",
            "revision": CALIBRATION_REVISION,
        }
    record = {
        "delta": calibration.delta,
        "coverage": settings.coverage,
        "reference": {
            "scheme": "weno5",
            "integrator": "rk3",
            "shape": list(calibration.reference_shape),
        },
        "entries": calibration.entries,
        "worst_over_approximation_at_delta": calibration.worst_scalar,
    }
    worst, field = calibration.worst_scalar, calibration.field
    if field is not None:
        with interrupt.deferred():
            write_atomic(out / LEVEL_FIELD_FILE, lambda p: save_npy(p, field))
            field_sha = sha256_file(out / LEVEL_FIELD_FILE)
            write_json(
                out / LEVEL_FIELD_META,
                {**identity.fields(), "sha256": field_sha, "shape": list(field.shape)},
            )
        worst = calibration.worst_field
        record["level_field"] = {
            "file": LEVEL_FIELD_FILE,
            "sha256": field_sha,
            "shape": list(field.shape),
            "axes": ["px_m", "py_m", "v_r_mps", "v_h_mps"],
            "ring_m": settings.ring_m,
            "bin_coverage": settings.bin_coverage,
            "min_m": float(field.min()),
            "max_m": float(field.max()),
            "worst_over_approximation": calibration.worst_field,
            "note": "the level per ring of max(|px|, |py|) and (vR, vH) node pair; "
            "queries read {V <= level(x)} by default",
        }
        if calibration.floor_note is not None:
            record["level_field"]["target_floor"] = calibration.floor_note
    elif calibration.worst_field is not None:
        record["level_field_note"] = (
            f"a field did not beat the scalar delta ({calibration.worst_field:+.1%} against "
            f"{calibration.worst_scalar:+.1%}): the scalar is used"
        )
    record["worst_over_approximation"] = worst
    record["bound_met"] = worst <= 0.20
    record["revision"] = CALIBRATION_REVISION
    record["seconds"] = round(seconds, 3)
    return record


def write_index(
    out: Path, boxes: np.ndarray, sources: np.ndarray, records: list[dict], identity: Identity
) -> None:
    """``index.parquet``: one row per entry (its box, or its schedule's hull and boxes per
    sub-horizon; its file, checksum and range from ``records``, the sidecars), the
    bank's identity in the schema's metadata."""
    from bayesbrt_cli.reach.lattice import as_schedules

    schedules = as_schedules(boxes)
    n_sub = schedules.shape[1]
    hull = np.stack(
        [
            schedules[:, :, 0].min(1),
            schedules[:, :, 1].max(1),
            schedules[:, :, 2].min(1),
            schedules[:, :, 3].max(1),
        ],
        axis=1,
    )
    rows = [
        {
            "entry": k,
            "a_lo_mps2": hull[k, 0],
            "a_hi_mps2": hull[k, 1],
            "w_lo_radps": hull[k, 2],
            "w_hi_radps": hull[k, 3],
            "file": f"entries/{(k if sources[k] < 0 else int(sources[k])):04d}.npy",
            "sha256": records[k]["sha256"],
            "v_min": records[k]["v_min"],
            "v_max": records[k]["v_max"],
            "brt_fraction": records[k]["brt_fraction"],
            "mirror_of": int(sources[k]),
            **(
                {name: schedules[k, :, i].tolist() for i, name in enumerate(SUB_HORIZON_COLUMNS)}
                if n_sub > 1
                else {}
            ),
        }
        for k in range(len(boxes))
    ]
    write_parquet(
        out / "index.parquet",
        pa.Table.from_pylist(rows, schema=index_schema(n_sub)),
        {"config_hash": identity.config_hash, "bank_id": identity.bank_id, "units": "m/s^2, rad/s"},
    )


@dataclass(frozen=True)
class BuildRun:
    """What one run of ``build-bank`` did (the manifest's ``timings``): its seconds, the
    stored entries reused, rebuilt (on disk but not usable) and solved, the plan of its
    solves and the calibration references solved in the entries' queue."""

    seconds: float
    entries_reused: int
    entries_rebuilt: int
    entries_solved: int
    plan: BuildPlan
    references_solved_with_entries: int


def bank_manifest(
    cfg: Config,
    identity: Identity,
    problem: ReachProblem,
    lattice: Lattice,
    records: list[dict],
    stored: list[int],
    run: BuildRun,
    estimate: dict,
    messages: list[str],
    checks: tuple[dict, dict],
    calibration: dict,
    entries: Path,
) -> dict:
    """The manifest of a bank built for ``cfg`` (its vehicle and reach sections): its
    identity, the problem solved, every entry's sidecar ``records`` (the stored ones:
    ``stored``), what this ``run`` did, the build's ``estimate``, ``messages``, the
    monotone closure's and the monotonicity check's records (``checks``), the lattice's
    sub-horizons and the ``calibration`` (:func:`calibration_record`)."""
    import jax

    grid, settings = problem.grid, problem.settings
    storage = cfg.reach.storage
    closure, monotonicity = checks
    manifest = {
        "format": VERSION,
        "bayesbrt_version": __version__,
        "bank_id": identity.bank_id,
        "config_hash": identity.config_hash,
        "identity_note": "every sidecar, the index and the level field carry this bank id "
        "and config hash; readers refuse a piece of another bank",
        "config": {
            "vehicle": section_dict(cfg.vehicle),
            "reach": section_dict(cfg.reach),
        },
        "grid": {
            "axes": ["px_m", "py_m", "psi_rel_rad", "v_r_mps", "v_h_mps"],
            "lo": list(grid.lo),
            "hi": list(grid.hi),
            "shape": list(grid.shape),
            "periodic": list(grid.periodic),
        },
        "dynamics": dataclasses.asdict(problem.dynamics),
        "footprints": dataclasses.asdict(problem.footprints),
        "solver": {
            **dataclasses.asdict(settings),
            "dtype": str(problem.dtype),
            "dt_s": records[0]["dt_s"],
            "n_steps": records[0]["n_steps"],
            "dissipation": "local Lax-Friedrichs, shared full-box bounds",
            "revision": SOLVER_REVISION,
        },
        "entries": len(records),
        "storage": {
            "dtype": storage,
            "axis_order_on_disk": [
                ["px_m", "py_m", "psi_rel_rad", "v_r_mps", "v_h_mps"][i] for i in DISK_ORDER
            ],
            **STORAGE_ERROR[storage],
            "entries_stored": len(stored),
            "entries_mirrored": len(records) - len(stored),
            "bytes_on_disk": int(sum((entries / f"{k:04d}.npy").stat().st_size for k in stored)),
        },
        "timings": {
            "seconds_this_run": round(run.seconds, 3),
            "seconds_per_entry_mean": float(np.mean([records[k]["seconds"] for k in stored])),
            "entries_reused": run.entries_reused,
            "entries_rebuilt": run.entries_rebuilt,
            "entries_solved": run.entries_solved,
            "batch_size": run.plan.sizes[0],
            "references_solved_with_entries": run.references_solved_with_entries,
        },
        "resources": {
            **estimate,
            "max_time_steps": cfg.reach.max_time_steps,
            "note": "estimated before the build from the config (stages.build_bank.build_estimate)",
        },
        "messages": messages,
        "machine": {
            "platform": platform.platform(),
            "processor": platform.machine(),
            "cpus": os.cpu_count(),
            "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
        },
        "monotone_closure": closure,
        "monotonicity": monotonicity,
    }
    if lattice.n_sub > 1:
        manifest["sub_horizons"] = {
            "boundaries_s": list(lattice.boundaries_s),
            "levels": [
                {"a_h_levels_mps2": list(a), "w_h_levels_radps": list(w)} for a, w in lattice.levels
            ],
            "boxes_per_sub_horizon": run.plan.counts,
            "order": "far-major: entry = sum_k i_k n_0 ... n_k-1 (i_k: sub-horizon k's box, "
            "the nearest k = 0); the all-full schedule is entry 0",
            "mirror": "a schedule's mirror image mirrors every sub-horizon's box; of each "
            "pair the one stored has w_lo + w_hi > 0 on the farthest sub-horizon whose box "
            "is not its own image",
            "note": "the monotone closure and check run along every axis of every "
            "sub-horizon's lattice (one sub-horizon's box narrowed, the others fixed)",
        }
        manifest["timings"].update(
            batch_sizes_per_sub_horizon=run.plan.sizes,
            tasks=len(run.plan.tasks),
            tree_cost_brts_this_run=round(run.plan.tree_cost_brts, 3),
        )
    manifest["calibration"] = calibration
    manifest["level_delta"] = calibration["delta"]
    manifest["level_delta_note"] = (
        "queries count {V <= level_delta} as inside the BRT by default (or {V <= level(x)} "
        "with calibration.level_field); level 0 is the raw set"
    )
    return manifest


def write_manifest(out: Path, manifest: dict) -> None:
    """``out/manifest.json``, written last: it marks the bank complete."""
    write_atomic(
        out / "manifest.json", lambda p: p.write_text(json.dumps(manifest, indent=2) + "\n")
    )


@dataclass(frozen=True)
class BuildSummary:
    """What ``build-bank`` reports of the bank it built in ``folder``: its entries and
    grid, this run's reuse and mean solve time (s per entry), the storage, the monotone
    closure's and the monotonicity check's records, each sampled entry's calibration,
    the level in one line (:func:`level_summary`), the build's messages, and the
    manifest as written."""

    folder: Path
    entries: int
    grid_shape: tuple[int, ...]
    entries_reused: int
    entries_rebuilt: int
    entries_solved: int
    seconds_per_entry_mean: float
    storage: str
    entries_stored: int
    entries_mirrored: int
    bytes_on_disk: int
    closure: dict
    monotonicity: dict
    calibration_entries: tuple[dict, ...]
    level_summary: str
    messages: tuple[str, ...]
    manifest: dict

    @classmethod
    def from_manifest(cls, folder: Path, manifest: dict) -> BuildSummary:
        timings, storage = manifest["timings"], manifest["storage"]
        return cls(
            folder=Path(folder),
            entries=manifest["entries"],
            grid_shape=tuple(manifest["grid"]["shape"]),
            entries_reused=timings["entries_reused"],
            entries_rebuilt=timings["entries_rebuilt"],
            entries_solved=timings["entries_solved"],
            seconds_per_entry_mean=timings["seconds_per_entry_mean"],
            storage=storage["dtype"],
            entries_stored=storage["entries_stored"],
            entries_mirrored=storage["entries_mirrored"],
            bytes_on_disk=storage["bytes_on_disk"],
            closure=manifest["monotone_closure"],
            monotonicity=manifest["monotonicity"],
            calibration_entries=tuple(manifest["calibration"]["entries"]),
            level_summary=level_summary(manifest),
            messages=tuple(manifest["messages"]),
            manifest=manifest,
        )
