"""The ``build-bank`` stage and the bank on disk: one BRT per box of human control bounds.

Layout of a bank folder::

    manifest.json        format, bank id, config hash and config, grid, dynamics, solver,
                         time step, timings, machine, the monotonicity check, the storage
                         error bound, the resource estimate, messages of the last build
    index.parquet        entry, a_lo, a_hi, w_lo, w_hi (m/s^2, rad/s), file, sha256,
                         v_min, v_max, brt_fraction, mirror_of (-1: stored; else the
                         stored entry whose mirror image this one is); the bank id and
                         config hash in its schema metadata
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
is the one most of the entries carry (the manifest's on a tie), and a damaged manifest is
rebuilt from the entries. Banks written before identities (no bank id) are refused by
readers; ``build-bank`` adopts their entries that match their own index.

Before any work, ``build-bank`` estimates the build's memory and disk and the solver's time
steps from the config alone (:func:`build_estimate`) and refuses one that cannot finish;
Ctrl-C stops it within about a second (exit 130), finished entries kept.

Storage (:mod:`bayesbrt_cli.reach.storage`): float16 keeps the sign of every value and errs
by at most 2^-11 |V|; uint8 rounds down to 1/16 m (stored <= solved: the safe side) at half
the size. With ``reach.mirror_entries`` only boxes with w_lo + w_hi >= 0 are solved and
stored; the others are read as their mirror images.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import math
import os
import platform
import secrets
import shutil
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from bayesbrt_cli import __version__
from bayesbrt_cli.config import Config, ReachConfig, VehicleConfig, config_differences
from bayesbrt_cli.errors import BankError, ConfigError, UsageError
from bayesbrt_cli.files import folder_lock, remove_leftovers, sha256_file, write_atomic
from bayesbrt_cli.processes import check_workers, in_worker, owned_workers
from bayesbrt_cli.reach.storage import (
    STORAGE_ERROR,
    STORED_DTYPES,
    EntryView,
    decode,
    encode,
    mirror_psi_index,
    stored_problem,
)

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
LEVEL_FIELD_META = "level_field.json"  # its sidecar: the bank's identity and its checksum
BYTES_PER_POINT = 300  # alive per grid point and member while solving (FACTS.md)
# what a build may use at most of the memory available when it starts: the rest is for
# the JAX runtime, the interpreter and the page cache of the memory-mapped entries
MEMORY_HEADROOM = 0.9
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
    # max_time_steps bounds the work, it never changes a BRT: not part of a bank's identity
    reach = dataclasses.replace(cfg.reach, max_time_steps=ReachConfig.max_time_steps)
    return dataclasses.replace(cfg, reach=reach).section_hash("vehicle", "reach")


def _save_npy(path: Path, values: np.ndarray) -> None:
    with path.open("wb") as f:
        np.save(f, values, allow_pickle=False)


def _write_json(path: Path, record: dict) -> None:
    write_atomic(path, lambda p: p.write_text(json.dumps(record)))


def _read_json(path: Path) -> tuple[dict | None, str | None]:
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


def _npy_header(path: Path) -> tuple[tuple[int, ...], bool, np.dtype]:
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


def _header_problem(path: Path, shape: tuple[int, ...], dtype: np.dtype) -> str | None:
    """What is wrong with the .npy file's header against the expected shape and dtype."""
    try:
        found, fortran, found_dtype = _npy_header(path)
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


def _stored_file_problem(
    path: Path, shape: tuple[int, ...], storage: str
) -> tuple[np.ndarray | None, str | None]:
    """(the stored entry memory-mapped, None) once its header, shape, dtype and values are
    checked (:func:`~bayesbrt_cli.reach.storage.stored_problem`), or (None, what is wrong)."""
    problem = _header_problem(path, shape, STORED_DTYPES[storage])
    if problem is not None:
        return None, problem
    try:
        stored = np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError) as err:
        return None, f"unreadable ({err})"
    problem = stored_problem(stored, shape, storage)
    return (stored, None) if problem is None else (None, problem)


def _map_checked(path: Path, shape: tuple[int, ...], storage: str) -> np.ndarray:
    """The checked stored entry (:func:`_stored_file_problem`); BankError naming the file
    and what is wrong otherwise."""
    stored, problem = _stored_file_problem(path, shape, storage)
    if problem is not None:
        raise BankError(f"{path}: bank entry {problem}; rerun build-bank to rebuild it")
    return stored


def _entry_state(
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
    info, problem = _read_json(meta)
    if info is None:
        if problem == "missing":
            return None, None if not data.exists() else "no sidecar (unfinished)"
        return None, f"sidecar {problem}"
    if not _readable(info.get("format")):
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
    _, problem = _stored_file_problem(data, shape, storage)
    if problem is not None:
        return None, problem
    if legacy:  # adopted: from now on it carries the identity like every other piece
        info = {**info, **identity.fields(), "format": BANK_FORMAT, "shape": list(shape)}
        _write_json(meta, info)
    return info, None


SOLVER_THREAD = "bayesbrt-solve"  # the helper thread of _Interrupt.run


class _Interrupt:
    """Ctrl-C during a build, handled so that it always stops the build within about a
    second and never half-writes an entry.

    Python runs a SIGINT handler only on the main thread, between bytecodes: a compiled
    JAX call (XLA compiling for seconds, a solve for minutes) holds it, and the
    KeyboardInterrupt of the default handler can land in a garbage-collection callback
    (JAX's ``_xla_gc_callback``), where it is printed and dropped. So, while the build
    runs: the handler records the request and raises; :meth:`check` raises again wherever
    the build polls it (between solver chunks, entries, references), in case the first
    one was dropped; :meth:`run` runs a long JAX call on a helper thread (which polls
    :meth:`check` between chunks of steps) while this one waits in short, interruptible
    waits; :meth:`deferred` holds the interrupt while an entry and its sidecar are written.
    The previous handler is restored at the end. Not installed off the main thread, or
    where SIGINT is ignored (``nohup``)."""

    def __init__(self) -> None:
        self.requested = False
        self.installed = False
        self._previous = None
        self._holding = 0

    def __enter__(self) -> _Interrupt:
        if threading.current_thread() is threading.main_thread():
            previous = signal.getsignal(signal.SIGINT)
            if previous is not signal.SIG_IGN:
                self._previous = previous
                signal.signal(signal.SIGINT, self._handle)
                self.installed = True
        return self

    def __exit__(self, *exc) -> None:
        if self.installed:
            previous = self._previous if self._previous is not None else signal.SIG_DFL
            signal.signal(signal.SIGINT, previous)
            self.installed = False

    def _handle(self, signum, frame) -> None:
        self.requested = True
        if not self._holding:
            raise KeyboardInterrupt

    def check(self) -> None:
        if self.requested:
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def deferred(self):
        """A block that finishes before an interrupt is raised (a file and its sidecar)."""
        self._holding += 1
        try:
            yield
        finally:
            self._holding -= 1
        self.check()

    def run(self, fn: Callable, *args, **kwargs):
        """``fn(*args, **kwargs)`` on a helper thread while this one waits; ``fn`` must
        poll :meth:`check` (the solver's ``between_chunks``) to stop once interrupted. The
        helper is not a daemon: an exit waits for its current chunk (or compilation)
        unless the CLI leaves at once (``os._exit``, as ``build-bank`` does with one
        worker)."""
        if not self.installed:
            return fn(*args, **kwargs)
        result: dict = {}
        finished = threading.Event()

        def target() -> None:
            # SIGINT is for the main thread: none of it reaches XLA's threads (EINTR)
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            try:
                result["value"] = fn(*args, **kwargs)
            except BaseException as err:  # handed to the waiting thread
                result["error"] = err
            finally:
                finished.set()

        helper = threading.Thread(target=target, name=SOLVER_THREAD)
        with self.deferred():  # not inside start(): a helper left starting is never joined
            helper.start()
        # wait on an Event, not on join(timeout): a KeyboardInterrupt raised inside
        # Thread.join can mark a running thread stopped (CPython 3.11, bpo-45274's
        # cleanup), and the interpreter's exit then kills it mid-compilation (abort)
        while not finished.wait(0.05):
            self.check()
        helper.join()
        if "error" in result:
            raise result["error"]
        return result["value"]


def _available_memory() -> tuple[int | None, str]:
    """(bytes this process may allocate now, where the number comes from): /proc/meminfo's
    MemAvailable, else the physical memory (os.sysconf), capped by a cgroup v2 limit."""
    available, source = None, "unknown"
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                available, source = int(line.split()[1]) * 1024, "MemAvailable"
    except (OSError, ValueError, IndexError):
        pass
    if available is None:
        try:
            available = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
            source = "physical memory"
        except (ValueError, OSError, AttributeError):
            return None, source
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit != "max":
            room = int(limit) - int(Path("/sys/fs/cgroup/memory.current").read_text())
            if room < available:
                available, source = max(room, 0), "the cgroup's memory.max"
    except (OSError, ValueError):
        pass
    return available, source


def _free_disk(folder: Path) -> int | None:
    """Free bytes on the file system that will hold ``folder`` (its nearest existing
    ancestor), or None where it cannot be told."""
    folder = Path(folder).absolute()
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return None


def _stored_count(r: ReachConfig) -> tuple[int, int]:
    """(boxes of the lattice, boxes stored) by counting, without listing them (a lattice
    of many levels is refused before it is built)."""
    n_a, n_w = len(r.a_h_levels_mps2), len(r.w_h_levels_radps)
    n_boxes = math.comb(n_a, 2) * math.comb(n_w, 2)
    if not r.mirror_entries:
        return n_boxes, n_boxes
    w = np.asarray(r.w_h_levels_radps)
    first = np.maximum(np.arange(n_w) + 1, np.searchsorted(w, -w - 1e-9, side="left"))
    w_pairs = int(np.maximum(n_w - first, 0).sum())  # pairs i < j with w_i + w_j >= 0
    return n_boxes, math.comb(n_a, 2) * w_pairs


def build_estimate(cfg: Config, workers: int = 1, available: int | None = None) -> dict:
    """What a build of ``cfg`` needs, from the config alone (nothing is allocated):

    * memory, bytes, per phase; N nodes (grid.size), N_ref the reference's nodes (N x
      reference_psi_factor x about reference_pxy_factor^2),
      f = 2 for float64 (else 1), B the batch:
      solve = workers x B x N x (BYTES_PER_POINT + 4) x f + 6 N (the solver's working
      arrays per member, 300 B per node measured, its float result on the host, then
      one member encoded and transposed); calibration = N_ref x BYTES_PER_POINT x f (one
      reference) + calibration_entries x N_ref x 5 (each sample's V at the reference
      nodes, float32, and its reference BRT, bool, kept for the level field's fit) + 12
      N_ref (the fit's bins and one decoded entry); closure and checks = 24 N (two
      entries, their decoded copies and masks); peak = the largest;
    * disk: every stored entry (N x 1 or 2 B) and reference (N_ref x 4 B);
    * time steps: the CFL rule's count of the bank's solver and of the reference
      (:func:`~bayesbrt_cli.reach.brt.relative_time_step`).

    The batch B is as the build sizes it: at most MAX_BATCH members and the stored entries,
    within ``reach.memory_budget_mb`` and ``available`` bytes (at least one member).
    """
    from bayesbrt_cli.reach.brt import relative_time_step
    from bayesbrt_cli.reach.levels import reference_grid

    r = cfg.reach
    grid, dyn, _, _, dtype = reach_problem(cfg)
    wide = 2 if dtype == np.float64 else 1
    ref = reference_grid(grid, r.reference_psi_factor, r.reference_pxy_factor)
    n, n_ref = grid.size, ref.size
    n_boxes, n_stored = _stored_count(r)
    per_member = n * (BYTES_PER_POINT + 4) * wide
    fit = min(MAX_BATCH, n_stored, int(r.memory_budget_mb * 2**20 // per_member))
    if available is not None:
        fit = min(fit, int(available * MEMORY_HEADROOM // (per_member * max(workers, 1))))
    batch = max(1, fit)
    n_cal = min(r.calibration_entries, n_stored)
    phases = {
        "solve": max(workers, 1) * batch * per_member + 6 * n,
        "calibration": (n_ref * (BYTES_PER_POINT * wide + 5 * n_cal + 12) if n_cal else 0),
        "closure_and_checks": 24 * n,
    }
    phase = max(phases, key=phases.get)
    estimate = {
        "grid_nodes": n,
        "reference_nodes": n_ref,
        "entries": n_boxes,
        "entries_stored": n_stored,
        "batch_size": batch,
        "memory_bytes": phases,
        "peak_memory_bytes": phases[phase],
        "peak_phase": phase,
        "disk_bytes": n_stored * n * STORED_DTYPES[r.storage].itemsize + n_cal * n_ref * 4,
    }
    if available is not None and phases[phase] > available * MEMORY_HEADROOM:
        return estimate  # the steps are not counted for a build refused for its memory
    dt, steps = relative_time_step(grid, dyn, r.full_box, r.horizon_s, r.cfl)
    ref_dt, ref_steps = relative_time_step(ref, dyn, r.full_box, r.horizon_s, r.cfl)
    estimate.update(
        dt_s=dt,
        n_steps=steps,
        reference_dt_s=ref_dt,
        reference_n_steps=ref_steps if n_cal else 0,
    )
    return estimate


def _gib(n_bytes: float) -> str:
    """Bytes in words: GiB, MiB or B."""
    if n_bytes >= 2**30:
        return f"{n_bytes / 2**30:.3g} GiB"
    return f"{n_bytes / 2**20:.3g} MiB" if n_bytes >= 2**20 else f"{int(n_bytes)} B"


def _refuse_impossible(cfg: Config, out: Path, workers: int) -> dict:
    """The build's estimate (:func:`build_estimate`), after refusing (ConfigError, before
    anything is allocated or written) a build whose peak memory exceeds what the machine
    has available, whose bank would not fit on the disk, or whose solver would take more
    than ``reach.max_time_steps`` steps."""
    r = cfg.reach
    available, source = _available_memory()
    est = build_estimate(cfg, workers, available)
    shape = f"{r.n_px}x{r.n_py}x{r.n_psi}x{r.n_v}x{r.n_v}"
    if available is not None and est["peak_memory_bytes"] > available * MEMORY_HEADROOM:
        raise ConfigError(
            f"reach: a bank on the {shape} grid ({est['grid_nodes']:,} nodes) needs about "
            f"{_gib(est['peak_memory_bytes'])} of memory at its peak ({est['peak_phase']}: "
            f"{BYTES_PER_POINT} B per node and member while solving, batches of "
            f"{est['batch_size']}, reach.memory_budget_mb = {r.memory_budget_mb:g}); this "
            f"machine has {_gib(available)} available ({source}): coarsen the grid "
            "(reach.n_px, n_py, n_psi, n_v) or lower reach.reference_psi_factor / "
            "reference_pxy_factor"
        )
    if est["n_steps"] > r.max_time_steps or est["reference_n_steps"] > r.max_time_steps:
        which, steps, dt = (
            ("the bank's solver", est["n_steps"], est["dt_s"])
            if est["n_steps"] >= est["reference_n_steps"]
            else ("the calibration reference", est["reference_n_steps"], est["reference_dt_s"])
        )
        raise ConfigError(
            f"reach.horizon_s = {r.horizon_s:g} s takes {steps:,} time steps in {which} "
            f"(dt {dt:.3g} s from the CFL rule, reach.cfl = {r.cfl:g}), more than "
            f"reach.max_time_steps = {r.max_time_steps:,}: shorten the horizon, coarsen the "
            "grid, or raise reach.max_time_steps"
        )
    on_disk = sum(f.stat().st_size for f in (out / "entries").glob("*.npy")) + sum(
        f.stat().st_size for f in (out / "reference").glob("*.npy")
    )  # rewritten in place where they are rebuilt
    free = _free_disk(out)
    if free is not None and est["disk_bytes"] - on_disk > free:
        raise ConfigError(
            f"reach: the bank needs about {_gib(est['disk_bytes'])} on disk "
            f"({est['entries_stored']:,} entries of {est['grid_nodes']:,} nodes), "
            f"{_gib(est['disk_bytes'] - on_disk)} more than {out} holds now; its file system "
            f"has {_gib(free)} free: free space, choose another --out or coarsen the grid"
        )
    est["available_memory_bytes"] = available
    est["available_memory_source"] = source
    return est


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


def _in_precision(dtype, fn, /, *args, **kwargs):
    """``fn(*args, **kwargs)`` with JAX's 64-bit types on for a float64 bank
    (``reach.dtype``) and off otherwise, in this thread only: the process's own setting is
    left as it was. Call it where the solve runs (a helper thread does not inherit it)."""
    import jax

    with jax.enable_x64(dtype == np.float64):
        return fn(*args, **kwargs)


def _solve_batch(
    cfg: Config,
    boxes: np.ndarray,
    ids: list[int],
    entries: Path,
    size: int | None = None,
    identity: Identity | None = None,
    interrupt: _Interrupt | None = None,
) -> list[dict]:
    """Solve a batch of boxes in one compiled program and store each entry atomically,
    its sidecar (the bank's identity, checksum, shape, range) after it.
    A batch shorter than ``size`` is padded with its last box (same shapes: no recompile).
    With ``interrupt`` (in the building process), the solve runs in chunks on a helper
    thread and Ctrl-C stops it after the current chunk."""
    from bayesbrt_cli.reach.brt import solve_relative_brts

    grid, dyn, feet, settings, dtype = reach_problem(cfg)
    t0 = time.perf_counter()
    padded = list(ids) + [ids[-1]] * max(0, (size or len(ids)) - len(ids))
    solve = functools.partial(
        _in_precision,
        dtype,
        solve_relative_brts,
        grid, dyn, boxes[padded], cfg.reach.full_box, cfg.reach.horizon_s, feet, settings,
        dtype=dtype,
        between_chunks=interrupt.check if interrupt is not None and interrupt.installed else None,
    )  # fmt: skip
    values, info = solve() if interrupt is None else interrupt.run(solve)
    values = np.asarray(values)[: len(ids)]
    seconds = (time.perf_counter() - t0) / len(ids)
    out = []
    for j, k in enumerate(ids):
        v = np.ascontiguousarray(encode(values[j], cfg.reach.storage).transpose(DISK_ORDER))
        data = entries / f"{k:04d}.npy"
        rec = {
            "entry": k,
            "format": BANK_FORMAT,
            **(identity.fields() if identity is not None else {}),
            "solver_revision": SOLVER_REVISION,
            "shape": list(v.shape),
            "v_min": float(values[j].min()),
            "v_max": float(values[j].max()),
            "brt_fraction": float((values[j] <= 0).mean()),
            "seconds": seconds,
            "dt_s": info["dt_s"],
            "n_steps": info["n_steps"],
        }
        with interrupt.deferred() if interrupt is not None else contextlib.nullcontext():
            write_atomic(data, lambda p, v=v: _save_npy(p, v))
            rec["sha256"] = sha256_file(data)
            _write_json(entries / f"{k:04d}.json", rec)
        out.append(rec)
    return out


def _target_floor(cfg: Config, out: Path, boxes, sources, grid, ref_grid):
    """The level field's least level per bin that holds the target's boundary layer inside
    {V <= level} for every entry (``reach.level_target_floor_m``;
    :func:`~bayesbrt_cli.reach.levels.target_floor`), from the narrowest entries (the
    lattice's leaves: every other box contains one, so its V is lower). Points: every
    0.1 m in (px, py) where the footprints' signed distance is in (-depth, 0], at the
    reference's psi nodes and the grid's (vR, vH) nodes. Returns (floor, a note)."""
    from bayesbrt_cli.reach.levels import target_floor
    from bayesbrt_cli.reach.target import target_boundary_points

    r, v = cfg.reach, cfg.vehicle
    a_levels, w_levels = np.unique(boxes[:, :2]), np.unique(boxes[:, 2:])
    leaves = [k for k, kids in enumerate(_children(boxes, a_levels, w_levels)) if not kids]
    sizes = (v.length_m, v.width_m, v.length_m, v.width_m)
    reach_m = 0.5 * math.hypot(v.length_m, v.width_m)  # a footprint's circumradius
    planar = target_boundary_points(
        v.length_m / 2 + reach_m,
        v.width_m / 2 + reach_m,
        ref_grid.axis(2),
        sizes,
        r.level_target_floor_m,
    )
    speeds = np.array(np.meshgrid(grid.axis(3), grid.axis(4), indexing="ij")).reshape(2, -1).T
    points = np.concatenate(
        [np.repeat(planar, len(speeds), 0), np.tile(speeds, (len(planar), 1))], axis=1
    )
    top = None  # the leaves' nodewise maximum, one entry in memory at a time
    for k in leaves:
        v_k = decode(_stored(out / "entries", k, sources), r.storage).transpose(LOGICAL_ORDER)
        top = np.asarray(v_k, np.float32) if top is None else np.maximum(top, v_k)
    floor = target_floor(top, grid, points, r.level_field_ring_m)
    note = {
        "depth_m": r.level_target_floor_m,
        "points": int(points.shape[0]),
        "entries": len(leaves),
        "max_floor_m": float(floor.max()),
        "bins_raised": int((floor > 0).sum()),
    }
    return floor, note


def _calibration_sample(n_entries: int, k: int) -> list[int]:
    """Deterministic sample: the full box (entry 0) and entries spread over the lattice."""
    if k <= 0:
        return []
    return sorted({0, *np.linspace(0, n_entries - 1, k).round().astype(int).tolist()})[:k]


def _reference_ok(
    path: Path, shape: tuple[int, ...], identity: Identity, legacy: bool
) -> np.ndarray | None:
    """A kept calibration reference that can be reused: its sidecar's identity and checksum
    (a legacy bank's reference without a sidecar is adopted), float32 of the reference
    grid's shape, finite values; None otherwise (it is solved again)."""
    info, problem = _read_json(path.with_suffix(".json"))
    if info is not None and (identity.problem(info) is not None or not path.is_file()):
        return None
    if info is None and not (legacy and problem == "missing" and path.is_file()):
        return None
    try:
        if info is not None and sha256_file(path) != info.get("sha256"):
            return None
        if _header_problem(path, shape, np.dtype(np.float32)) is not None:
            return None
        reference = np.load(path, allow_pickle=False)
    except (OSError, ValueError):
        return None
    if not np.isfinite(reference).all():
        return None
    if info is None:  # adopted from a bank written before identities
        _write_reference_sidecar(path, identity)
    return reference


def _write_reference_sidecar(path: Path, identity: Identity) -> None:
    _write_json(
        path.with_suffix(".json"),
        {**identity.fields(), "sha256": sha256_file(path), "solver_revision": SOLVER_REVISION},
    )


def _calibrate(
    cfg: Config,
    out: Path,
    boxes: np.ndarray,
    progress: bool,
    identity: Identity | None = None,
    interrupt: _Interrupt | None = None,
    legacy: bool = False,
) -> dict:
    """Compare sampled entries with a WENO5 + TVD-RK3 reference on a grid with psi refined
    ``reference_psi_factor`` times; the scalar delta is the largest delta over them, and
    with ``reach.level_field_ring_m`` > 0 a level field is fitted to them as well
    (:func:`~bayesbrt_cli.reach.levels.fit_level_field`), written to ``LEVEL_FIELD_FILE``
    with its sidecar. References are kept under ``reference/`` with their sidecars (a
    rerun reuses those of this bank)."""
    from tqdm.auto import tqdm

    from bayesbrt_cli.reach.brt import solve_relative_brts
    from bayesbrt_cli.reach.calibrate import accuracy_at_reference_nodes, values_at_reference_nodes
    from bayesbrt_cli.reach.levels import fit_level_field, reference_grid
    from bayesbrt_cli.reach.solver import SolverSettings

    r = cfg.reach
    identity = identity or Identity("", bank_config_hash(cfg))
    interrupt = interrupt or _Interrupt()
    sources = mirror_sources(boxes, r.mirror_entries)
    # a mirror image has the accuracy of its source: calibrate on stored entries
    sample = sorted(
        {
            k if sources[k] < 0 else int(sources[k])
            for k in _calibration_sample(len(boxes), r.calibration_entries)
        }
    )
    for stale in (LEVEL_FIELD_FILE, LEVEL_FIELD_META):  # never left from another calibration
        (out / stale).unlink(missing_ok=True)
    if not sample:
        return {
            "delta": 0.0,
            "entries": [],
            "note": "no calibration (reach.calibration_entries = 0)",
            "revision": CALIBRATION_REVISION,
        }
    grid, dyn, feet, _, dtype = reach_problem(cfg)
    ref_grid = reference_grid(grid, r.reference_psi_factor, r.reference_pxy_factor)
    ref_dir = out / "reference"
    ref_dir.mkdir(exist_ok=True)
    results, coarse_all, inside_all = [], [], []
    t0 = time.perf_counter()
    for k in tqdm(sample, desc="calibrate", unit="reference", disable=not progress):
        interrupt.check()
        path = ref_dir / f"{k:04d}_rev{SOLVER_REVISION}.npy"  # another revision: solved again
        reference = _reference_ok(path, ref_grid.shape, identity, legacy)
        if reference is None:
            solve = functools.partial(
                _in_precision,
                dtype,
                solve_relative_brts,
                ref_grid, dyn, boxes[[k]], r.full_box, r.horizon_s, feet,
                SolverSettings(scheme="weno5", integrator="rk3", cfl=r.cfl), dtype=dtype,
                between_chunks=interrupt.check if interrupt.installed else None,
            )  # fmt: skip
            values, _ = interrupt.run(solve)
            reference = np.asarray(values)[0].astype(np.float32)
            with interrupt.deferred():
                write_atomic(path, lambda p, v=reference: _save_npy(p, v))
                _write_reference_sidecar(path, identity)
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
        floor, floor_note = None, None
        if r.level_target_floor_m > 0:
            floor, floor_note = _target_floor(cfg, out, boxes, sources, grid, ref_grid)
        field, per_entry = fit_level_field(
            coarse_all,
            inside_all,
            ref_grid,
            grid,
            r.level_field_ring_m,
            r.calibration_coverage,
            r.level_field_bin_coverage,
            floor_m=floor,
        )
        del coarse_all, inside_all
        for acc, fit in zip(results, per_entry, strict=True):
            acc["level_field"] = fit
        worst_field = max(f["over_approximation"] for f in per_entry)
        if worst_field < worst_scalar:  # else the scalar serves (a field is never worse)
            with interrupt.deferred():
                write_atomic(out / LEVEL_FIELD_FILE, lambda p: _save_npy(p, field))
                field_sha = sha256_file(out / LEVEL_FIELD_FILE)
                _write_json(
                    out / LEVEL_FIELD_META,
                    {**identity.fields(), "sha256": field_sha, "shape": list(field.shape)},
                )
            worst = worst_field
            calibration["level_field"] = {
                "file": LEVEL_FIELD_FILE,
                "sha256": field_sha,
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
            if floor_note is not None:
                calibration["level_field"]["target_floor"] = floor_note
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


_MANIFEST_KEYS = ("format", "config_hash", "grid", "entries")


def _read_manifest(path: Path) -> tuple[dict | None, str | None]:
    """(the manifest, None), or (None, what is wrong with it: missing, not JSON, keys)."""
    manifest, problem = _read_json(path)
    if manifest is not None:
        missing = [k for k in _MANIFEST_KEYS if k not in manifest]
        if missing:
            return None, f"no {', '.join(missing)}"
    return manifest, problem


def _entries_owner(entries: Path) -> tuple[str, str] | None:
    """(bank id, config hash) that most sidecars in ``entries`` carry, or None."""
    owners: Counter = Counter()
    for meta in entries.glob("[0-9]*.json"):
        info, _ = _read_json(meta)
        if info is not None and info.get("bank_id"):
            owners[(info["bank_id"], info.get("config_hash"))] += 1
    return max(owners, key=owners.get) if owners else None


def _refuse_other_config(out: Path, cfg: Config, entries_decide: bool = False) -> None:
    """UsageError where ``out`` holds a readable manifest of another config (naming the
    fields that differ); a missing or damaged manifest passes (build-bank rebuilds it).
    With ``entries_decide`` (build-bank), so does a manifest of another bank laid over
    entries of this config: the folder is this config's bank with a foreign piece."""
    old, _ = _read_manifest(out / "manifest.json")
    config_hash = bank_config_hash(cfg)
    if old is None or old.get("config_hash") == config_hash:
        return
    if entries_decide:
        owner = _entries_owner(out / "entries")
        if owner is not None and owner[1] == config_hash and owner[0] != old.get("bank_id"):
            return
    new = {"vehicle": dataclasses.asdict(cfg.vehicle), "reach": dataclasses.asdict(cfg.reach)}
    defaults = {
        "vehicle": dataclasses.asdict(VehicleConfig()),
        "reach": dataclasses.asdict(ReachConfig()),
    }
    stored = old.get("config") or {}
    diffs = config_differences({k: stored.get(k, {}) for k in new}, new, defaults)
    raise UsageError(
        f"{out}: holds a bank built under another config ({', '.join(diffs[:8]) or 'unknown fields'}); "
        "choose another --out or remove it"
    )


def _index_metadata(path: Path) -> dict:
    """The index's schema metadata as text (empty where it cannot be read)."""
    try:
        meta = pq.read_schema(path).metadata or {}
    except (OSError, ValueError, pa.ArrowException):
        return {}
    return {k.decode(errors="replace"): v.decode(errors="replace") for k, v in meta.items()}


def _build_identity(
    out: Path, cfg: Config, stored: list[int]
) -> tuple[Identity, dict[int, str], list[str]]:
    """The identity a (re)build of ``out`` writes, the checksums of a legacy bank's index
    (entries written before identities that may be adopted), and messages.

    The bank id is the one most of the entries' sidecars of this config carry (the
    manifest's on a tie, as the entries are the expensive part), else the manifest's, else
    the index's, else a new random one. A bank written before identities gets a new id."""
    config_hash = bank_config_hash(cfg)
    messages = []
    manifest, problem = _read_manifest(out / "manifest.json")
    if manifest is not None and manifest.get("config_hash") != config_hash:
        manifest, problem = None, f"of another config (config hash {manifest.get('config_hash')!r})"
    if problem not in (None, "missing"):
        messages.append(f"{out / 'manifest.json'}: {problem}; rebuilt from the entries that verify")
    manifest_id = (manifest or {}).get("bank_id")
    meta = _index_metadata(out / "index.parquet")
    counts: Counter = Counter()
    for k in stored:
        info, _ = _read_json(out / "entries" / f"{k:04d}.json")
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


def monotone_closure(
    entries: Path,
    boxes: np.ndarray,
    a_levels,
    w_levels,
    storage: str = "float16",
    sources: np.ndarray | None = None,
    interrupt: _Interrupt | None = None,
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
    interrupt = interrupt or _Interrupt()
    for k in sorted(range(len(boxes)), key=lambda i: (width[i], i)):
        interrupt.check()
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
        with interrupt.deferred():  # the entry and its sidecar's checksum together
            write_atomic(data, lambda p, v=lowest: _save_npy(p, v))
            rec.update(
                sha256=sha256_file(data),
                v_min=float(low_m.min()),
                brt_fraction=float((low_m <= 0).mean()),
                closure=closure,
            )
            _write_json(meta, rec)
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


def check_monotonicity(
    entries: Path,
    boxes: np.ndarray,
    tolerance: float,
    a_levels=None,
    w_levels=None,
    storage: str = "float16",
    sources: np.ndarray | None = None,
    interrupt: _Interrupt | None = None,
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
        if interrupt is not None:
            interrupt.check()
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
    """Build (or finish building) the bank; returns the manifest.

    Before any work, refuses a folder holding a bank of another config (UsageError) and a
    build that cannot finish on this machine (ConfigError: memory, disk, time steps;
    :func:`build_estimate`). Reuses every entry that verifies (this bank's identity,
    checksum, shape, dtype, finite values) and solves the others again, naming each in the
    manifest's ``messages``; a damaged manifest is rebuilt from the entries. Ctrl-C
    raises KeyboardInterrupt within about a second (finished entries kept; a rerun
    resumes)."""
    check_workers(workers)
    out = Path(out)
    _refuse_other_config(out, cfg, entries_decide=True)
    estimate = _refuse_impossible(cfg, out, workers)
    with folder_lock(out, "build-bank"), _Interrupt() as interrupt:
        remove_leftovers(out, ("entries", "reference"))  # of an interrupted build
        return _build(cfg, out, workers, progress, estimate, interrupt)


def _build(
    cfg: Config, out: Path, workers: int, progress: bool, estimate: dict, interrupt: _Interrupt
) -> dict:
    import jax
    from joblib import Parallel, delayed
    from tqdm.auto import tqdm

    from bayesbrt_cli.reach.query import lattice_boxes

    entries = out / "entries"
    entries.mkdir(parents=True, exist_ok=True)
    grid, dyn, feet, settings, dtype = reach_problem(cfg)
    boxes = lattice_boxes(cfg.reach.a_h_levels_mps2, cfg.reach.w_h_levels_radps)
    sources = mirror_sources(boxes, cfg.reach.mirror_entries)
    stored = [k for k in range(len(boxes)) if sources[k] < 0]
    identity, legacy_sha, messages = _build_identity(out, cfg, stored)
    shape = disk_shape(grid.shape)
    done, rebuilt = {}, 0
    for k in stored:
        interrupt.check()
        rec, problem = _entry_state(entries, k, identity, shape, cfg.reach.storage, legacy_sha)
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
    todo = [k for k in stored if k not in done]
    batch = estimate["batch_size"]
    if todo:  # balanced batches; the last is padded to the same size (one compilation)
        batch = math.ceil(len(todo) / math.ceil(len(todo) / batch))
    batches = [todo[i : i + batch] for i in range(0, len(todo), batch)]
    t0 = time.perf_counter()
    with (
        owned_workers(),  # the workers exit if this process dies
        tqdm(
            total=len(stored),
            initial=len(done),
            desc="build-bank",
            unit="BRT",
            disable=not progress,
        ) as bar,
    ):
        if workers > 1 and len(batches) > 1:
            results = Parallel(n_jobs=workers, return_as="generator_unordered")(
                delayed(in_worker)(_solve_batch, cfg, boxes, ids, entries, batch, identity)
                for ids in batches
            )
        else:
            results = (
                _solve_batch(cfg, boxes, ids, entries, batch, identity, interrupt)
                for ids in batches
            )
        for recs in results:
            interrupt.check()  # a KeyboardInterrupt dropped in a gc callback is raised here
            for rec in recs:
                done[rec["entry"]] = rec
            bar.update(len(recs))
    build_seconds = time.perf_counter() - t0
    closure, records = monotone_closure(
        entries,
        boxes,
        cfg.reach.a_h_levels_mps2,
        cfg.reach.w_h_levels_radps,
        cfg.reach.storage,
        sources,
        interrupt,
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
        {
            b"config_hash": identity.config_hash.encode(),
            b"bank_id": identity.bank_id.encode(),
            b"units": b"m/s^2, rad/s",
        }
    )
    write_atomic(out / "index.parquet", lambda p: pq.write_table(table, p, compression="zstd"))
    seconds = [done[k]["seconds"] for k in stored]
    manifest = {
        "format": BANK_FORMAT,
        "bayesbrt_version": __version__,
        "bank_id": identity.bank_id,
        "config_hash": identity.config_hash,
        "identity_note": "every sidecar, the index and the level field carry this bank id "
        "and config hash; readers refuse a piece of another bank",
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
            "entries_rebuilt": rebuilt,
            "entries_solved": len(todo),
            "batch_size": batch,
        },
        "resources": {
            **estimate,
            "max_time_steps": cfg.reach.max_time_steps,
            "note": "estimated before the build from the config (bank.build_estimate)",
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
        "monotonicity": check_monotonicity(
            entries,
            boxes,
            0.1,
            cfg.reach.a_h_levels_mps2,
            cfg.reach.w_h_levels_radps,
            cfg.reach.storage,
            sources,
            interrupt,
        ),
    }
    calibration = _calibrate(cfg, out, boxes, progress, identity, interrupt, bool(legacy_sha))
    manifest["calibration"] = calibration
    manifest["level_delta"] = calibration["delta"]
    manifest["level_delta_note"] = (
        "queries count {V <= level_delta} as inside the BRT by default (or {V <= level(x)} "
        "with calibration.level_field); level 0 is the raw set"
    )
    interrupt.check()
    write_atomic(
        out / "manifest.json", lambda p: p.write_text(json.dumps(manifest, indent=2) + "\n")
    )
    return manifest


@dataclass
class Bank:
    """A loaded bank: lookups and queries. :func:`load_bank` has checked every piece's
    identity and every entry's header; entries are memory-mapped and checksummed (and
    their values checked) on first use, the level field too."""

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
    def identity(self) -> Identity:
        return Identity(self.manifest["bank_id"], self.manifest["config_hash"])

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
        info, problem = _read_json(meta)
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
            if (problem := _header_problem(path, shape, dtype)) is not None:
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
            if self.storage == "float16" and source == entry:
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
                side, problem = _read_json(meta)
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
                problem = _header_problem(path, shape, np.dtype(np.float32))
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


def bank_config(folder: str | Path) -> Config:
    """The config a bank was built under, from its manifest (the vehicle and reach sections;
    the others at their defaults). The bank's own BankError where it is broken; ConfigError
    where its manifest stores no config (a bank written before manifests did)."""
    from bayesbrt_cli.config import config_from_dict

    folder = Path(folder)
    manifest, _ = _read_manifest(folder / "manifest.json")
    stored = manifest.get("config") if isinstance(manifest, dict) else None
    if not isinstance(stored, dict):
        load_bank(folder)  # raises the bank's own message where the bank is broken
        raise ConfigError(f"{folder}: the bank's manifest stores no config; pass --config")
    return config_from_dict(stored, source=f"{folder / 'manifest.json'}")


def load_bank(folder: str | Path, cfg: Config | None = None) -> Bank:
    """Open a bank; with ``cfg``, refuse one built under another config.

    Checks, before returning, what needs no data read: the manifest (readable, a format
    this version reads, a bank id), the index (this bank's id and config hash in its
    metadata, one row per entry), and every stored entry's sidecar (identity, checksum as
    in the index) and .npy header (shape, dtype). BankError naming the file otherwise."""
    folder = Path(folder)
    path = folder / "manifest.json"
    manifest, problem = _read_manifest(path)
    if problem == "missing":
        raise BankError(f"{folder}: not a complete bank (no manifest.json); run build-bank")
    if manifest is None:
        raise BankError(
            f"{path}: damaged ({problem}); rerun build-bank, which rebuilds it from the "
            "entries that verify"
        )
    if not _readable(manifest.get("format")):
        raise BankError(
            f"{folder}: bank format {manifest.get('format')!r}, this version reads "
            f"{' and '.join(map(repr, (BANK_FORMAT, *OLDER_FORMATS_READ)))}; "
            "rerun build-bank on it (its entries are rebuilt in the current format)"
        )
    if not manifest.get("bank_id"):
        raise BankError(
            f"{path}: a bank written before bank identities; rerun build-bank on it (it "
            "keeps the entries its index lists and gives every piece the bank's identity)"
        )
    if cfg is not None and manifest["config_hash"] != bank_config_hash(cfg):
        _refuse_other_config(folder, cfg)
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
    bank = Bank(folder, manifest, boxes, list(index["sha256"]), {}, mirror_of)
    bank.check_pieces()
    return bank
