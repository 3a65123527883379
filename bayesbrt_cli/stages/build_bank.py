"""The ``build-bank`` stage: solve one BRT per box of human control bounds, make the
tubes nested, calibrate the level they are read at, and write the bank (its format and
reader: :mod:`bayesbrt_cli.formats.bank`).

With J > 1 sub-horizons (``reach.sub_horizons_s``) an entry is a schedule, one box per
sub-horizon, and the bank is solved as a tree (:func:`plan_tasks`, :func:`solve_task`):
each far sub-horizon's solve is done once per distinct far part of the schedules that
remain to be solved and continued for every nearer box that follows it.

Before any work, ``build-bank`` estimates the build's memory and disk and the solver's time
steps from the config alone (:func:`build_estimate`) and refuses one that cannot finish;
Ctrl-C stops it within about a second (exit 130), finished entries kept. It reuses what it
can verify and solves the rest again: the bank id is the one most of the entries carry
(the manifest's on a tie), and a damaged manifest is rebuilt from the entries. Banks
written before identities are adopted where their entries match their own index.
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
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from bayesbrt_cli import __version__
from bayesbrt_cli.adapters import reach_problem
from bayesbrt_cli.config import Config, ReachConfig, section_dict
from bayesbrt_cli.errors import ConfigError
from bayesbrt_cli.formats.bank import (
    BANK_FORMAT,
    CALIBRATION_REVISION,
    DISK_ORDER,
    LEVEL_FIELD_FILE,
    LEVEL_FIELD_META,
    LOGICAL_ORDER,
    SOLVER_REVISION,
    SUB_HORIZON_COLUMNS,
    Identity,
    bank_config_hash,
    disk_shape,
    entry_state,
    header_problem,
    index_metadata,
    index_schema,
    read_json,
    read_manifest,
    refuse_other_config,
    save_npy,
    stored_entry,
    write_json,
)
from bayesbrt_cli.formats.files import (
    ORACLE_BANK_FOLDER,
    folder_lock,
    refuse_foreign_output,
    remove_leftovers,
    sha256_file,
    write_atomic,
    write_parquet,
)
from bayesbrt_cli.processes import (
    cap_workers,
    check_backend,
    check_workers,
    in_dropping_context,
    run_in_workers,
)
from bayesbrt_cli.reach.brt import (
    advance_relative_brts,
    relative_time_step,
    relative_time_steps,
    solve_relative_brts,
    solve_relative_brts_schedule,
)
from bayesbrt_cli.reach.calibrate import accuracy_at_reference_nodes, values_at_reference_nodes
from bayesbrt_cli.reach.lattice import (
    as_schedules,
    children,
    mirror_sources,
    narrow_to_wide,
    nested_minimum,
    self_mirrored,
)
from bayesbrt_cli.reach.levels import fit_level_field, reference_grid, target_floor
from bayesbrt_cli.reach.query import lattice_boxes, schedule_boxes
from bayesbrt_cli.reach.solver import SolverSettings
from bayesbrt_cli.reach.storage import (
    STORAGE_ERROR,
    STORED_DTYPES,
    decode,
    encode,
    mirror_psi_index,
)
from bayesbrt_cli.reach.target import target_boundary_points
from bayesbrt_cli.vocab import Backend, Integrator, Scheme

BYTES_PER_POINT = 300  # alive per grid point and member while solving (FACTS.md)
# what a build may use at most of the memory available when it starts: the rest is for
# the JAX runtime, the interpreter and the page cache of the memory-mapped entries
MEMORY_HEADROOM = 0.9
MAX_BATCH = 8  # members per compiled batch: batching gains little beyond (FACTS.md), and
# smaller batches let the progress bar move and a killed build lose less
# a tree of schedules (J > 1 sub-horizons) is split into about this many independent
# tasks per worker: enough to balance the workers, few enough that the far solves each
# task repeats stay a small share
TASKS_PER_WORKER = 2


SOLVER_THREAD = "bayesbrt-solve"  # the helper thread of BuildInterrupt.run


class BuildInterrupt:
    """Ctrl-C during a build, handled so that it always stops the build within about a
    second and never half-writes an entry.

    Python runs a SIGINT handler only on the main thread, between bytecodes: a compiled
    JAX call (XLA compiling for seconds, a solve for minutes) holds it, and the
    KeyboardInterrupt of the default handler can land in a garbage-collection callback
    (JAX's ``_xla_gc_callback``), where it is printed and dropped. So, while the build
    runs: the handler records the request and raises, except inside a gc callback or a
    ``__del__`` (where the exception would be printed and dropped) or the import system's
    own code; one dropped where it cannot tell (a weakref callback) is not printed
    (``sys.unraisablehook``, restored at the end) and stands; :meth:`check` raises
    wherever the build polls it (between solver chunks, entries, references, and every
    0.05 s while a solve runs); :meth:`run` runs a long JAX call on a helper thread (which polls
    :meth:`check` between chunks of steps) while this one waits in short, interruptible
    waits; :meth:`deferred` holds the interrupt while an entry and its sidecar are written.
    SIGTERM (``kill``, a scheduler's stop) is handled the same way. The previous handlers
    are restored at the end. Not installed off the main thread, or where SIGINT is ignored
    (``nohup``); SIGTERM's only where it is not ignored."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested = False
        self.installed = False
        self._previous: dict = {}
        self._previous_hook = None
        self._holding = 0

    def __enter__(self) -> BuildInterrupt:
        if threading.current_thread() is threading.main_thread():
            if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
                for signum in self.SIGNALS:
                    previous = signal.getsignal(signum)
                    if previous is not signal.SIG_IGN:
                        self._previous[signum] = previous
                        signal.signal(signum, self._handle)
                self._previous_hook = sys.unraisablehook
                sys.unraisablehook = self._unraisable
                self.installed = True
        return self

    def __exit__(self, *exc) -> None:
        if self.installed:
            for signum, previous in self._previous.items():
                signal.signal(signum, previous if previous is not None else signal.SIG_DFL)
            self._previous.clear()
            sys.unraisablehook = self._previous_hook
            self.installed = False

    def _unraisable(self, unraisable) -> None:
        """Where the interrupt still landed in a context that drops exceptions (a weakref
        callback that :func:`~bayesbrt_cli.processes.in_dropping_context` cannot tell),
        nothing is printed: the request stands and the build's next :meth:`check` raises
        it."""
        if not (self.requested and unraisable.exc_type is KeyboardInterrupt):
            self._previous_hook(unraisable)

    def _handle(self, signum, frame) -> None:
        self.requested = True
        if not self._holding and not in_dropping_context(frame):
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
            # SIGINT and SIGTERM are for the main thread: none reaches XLA's (EINTR)
            signal.pthread_sigmask(signal.SIG_BLOCK, set(BuildInterrupt.SIGNALS))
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


def bank_lattice(r: ReachConfig) -> tuple[np.ndarray, list, list]:
    """(boxes, a levels, w levels) of the bank's entries. One sub-horizon: the lattice's
    boxes (E, 4) and its two level lists (today's bank). J > 1: the schedules (E, J, 4)
    (:func:`~bayesbrt_cli.reach.query.schedule_boxes`, far-major, the all-full schedule
    first) and one level list per sub-horizon, the nearest first."""
    levels = r.sub_horizon_levels
    if len(levels) == 1:
        a, w = levels[0]
        return lattice_boxes(a, w), a, w
    return schedule_boxes(levels), [a for a, _ in levels], [w for _, w in levels]


def _lattice_count(a_levels, w_levels) -> tuple[int, int]:
    """(boxes, boxes that are their own mirror images: w_lo = -w_hi) of one lattice."""
    w = np.asarray(w_levels, dtype=np.float64)
    own = int(sum(abs(w[i] + w[j]) <= 1e-9 for i in range(len(w)) for j in range(i + 1, len(w))))
    pairs_a = math.comb(len(a_levels), 2)
    return pairs_a * math.comb(len(w), 2), pairs_a * own


def stored_count(r: ReachConfig) -> tuple[int, int]:
    """(boxes of the lattice, boxes stored) by counting, without listing them (a lattice
    of many levels is refused before it is built). J > 1 sub-horizons: schedules, the
    product of the sub-horizons' lattices; with ``mirror_entries`` one of each mirror
    pair is stored, (E + the schedules that are their own images) / 2."""
    if len(r.sub_horizon_levels) > 1:
        counts = [_lattice_count(a, w) for a, w in r.sub_horizon_levels]
        n_schedules = math.prod(n for n, _ in counts)
        if not r.mirror_entries:
            return n_schedules, n_schedules
        return n_schedules, (n_schedules + math.prod(own for _, own in counts)) // 2
    n_a, n_w = len(r.a_h_levels_mps2), len(r.w_h_levels_radps)
    n_boxes = math.comb(n_a, 2) * math.comb(n_w, 2)
    if not r.mirror_entries:
        return n_boxes, n_boxes
    w = np.asarray(r.w_h_levels_radps)
    first = np.maximum(np.arange(n_w) + 1, np.searchsorted(w, -w - 1e-9, side="left"))
    w_pairs = int(np.maximum(n_w - first, 0).sum())  # pairs i < j with w_i + w_j >= 0
    return n_boxes, math.comb(n_a, 2) * w_pairs


def build_estimate(
    cfg: Config, workers: int = 1, available: int | None = None, solved_here: bool = True
) -> dict:
    """What a build of ``cfg`` needs, from the config alone (nothing is allocated):

    * memory, bytes, per phase; N nodes (grid.size), N_ref the reference's nodes (N x
      reference_psi_factor x about reference_pxy_factor^2),
      f = 2 for float64 (else 1), B the batch, W_ref the references solved at once (one
      per worker, at most calibration_entries, as many as ``available`` holds):
      solve = workers x B x N x (BYTES_PER_POINT + 4) x f + 6 N (the solver's working
      arrays per member, 300 B per node measured, its float result on the host, then
      one member encoded and transposed); calibration = W_ref x N_ref x BYTES_PER_POINT x
      f (the references being solved; none here where a remote cluster solves them) +
      calibration_entries x N_ref x 5 (each sample's V at the reference
      nodes, float32, and its reference BRT, bool, kept for the level field's fit) + 24
      N_ref (the interpolation onto the reference's nodes: three float64 arrays; the
      fit's bins and one decoded entry need less); closure and checks = 24 N (two
      entries, their decoded copies and masks); peak = the largest. With
      ``references_with_entries`` (more than one worker, each able to hold a reference,
      or a remote cluster) the missing references are solved in the workers' queue
      ahead of the entries, and the solve phase is workers x max(B x N x
      (BYTES_PER_POINT + 4), N_ref x BYTES_PER_POINT) x f + 6 N;
    * disk: every stored entry (N x 1 or 2 B) and reference (N_ref x 4 B);
    * time steps: the CFL rule's count of the bank's solver and of the reference
      (:func:`~bayesbrt_cli.reach.brt.relative_time_step`).

    With J > 1 sub-horizons the solve phase also counts what the tree holds (per
    worker): the values at the end of every sub-horizon after the nearest along the path
    being solved, one batch of them per level (``tree_held``: the sum over k >= 1 of
    B_k x N x 4 x f, B_k = min(B, boxes of sub-horizon k)), and where workers solve, the
    entries a worker returns at once (``tree_returned``: a task's share of the stored
    entries x N x 1 or 2 B). ``sub_horizons`` gives the tree's cost in full-horizon BRT
    solves (:func:`tree_cost`) beside the flat count (every stored entry solved whole).
    The time steps are then the sum over the sub-horizons (and dt_s one per sub-horizon).

    The batch B is as the build sizes it: at most MAX_BATCH members and the stored entries,
    within ``reach.memory_budget_mb`` and ``available`` bytes (at least one member). Without
    ``solved_here`` (a remote Dask cluster solves), this machine's solve phase is one
    returned batch as stored (B x N x 1 or 2 B) + 6 N, and ``available`` does not bound B;
    the calibration's comparison still runs here (its references on the cluster).
    """

    r = cfg.reach
    grid, dyn, _, _, dtype = reach_problem(cfg)
    wide = 2 if dtype == np.float64 else 1
    ref = reference_grid(grid, r.reference_psi_factor, r.reference_pxy_factor)
    n, n_ref = grid.size, ref.size
    n_boxes, n_stored = stored_count(r)
    per_member = n * (BYTES_PER_POINT + 4) * wide
    fit = min(MAX_BATCH, n_stored, int(r.memory_budget_mb * 2**20 // per_member))
    if available is not None and solved_here:
        fit = min(fit, int(available * MEMORY_HEADROOM // (per_member * max(workers, 1))))
    batch = max(1, fit)
    n_cal = min(r.calibration_entries, n_stored)
    held = returned = 0
    n_sub = len(r.sub_horizon_levels)
    if n_sub > 1:  # the tree's intermediate values and a worker's returned entries
        held = sum(
            min(batch, _lattice_count(a, w)[0]) * n * 4 * wide for a, w in r.sub_horizon_levels[1:]
        )
        if workers > 1 or not solved_here:
            share = math.ceil(n_stored / (TASKS_PER_WORKER * max(workers, 1)))
            returned = share * n * STORED_DTYPES[r.storage].itemsize
        per_worker = batch * per_member + held + returned
    else:
        per_worker = batch * per_member
    per_reference = n_ref * BYTES_PER_POINT * wide
    # references solved at once: one per worker (a remote cluster's memory is its own),
    # as many as this machine holds
    ref_workers = max(1, min(max(workers, 1), n_cal)) if n_cal else 1
    if available is not None and solved_here:
        ref_workers = max(1, min(ref_workers, int(available * MEMORY_HEADROOM // per_reference)))
    # the missing references go into the workers' queue with the entries (no core idles
    # while the last reference is solved alone) where every worker can hold one: each
    # worker then holds a batch or a reference; a remote cluster's memory is its own
    together = max(workers, 1) * max(per_worker, per_reference) + 6 * n
    with_entries = n_cal > 0 and (
        not solved_here
        or (
            workers > 1
            and ref_workers >= min(workers, n_cal)
            and (available is None or together <= available * MEMORY_HEADROOM)
        )
    )
    phases = {
        "solve": (
            (together if with_entries else max(workers, 1) * per_worker + 6 * n)
            if solved_here
            else batch * n * STORED_DTYPES[r.storage].itemsize + returned + 6 * n
        ),
        "calibration": (
            (ref_workers if solved_here else 0) * per_reference + n_ref * (5 * n_cal + 24)
            if n_cal
            else 0
        ),
        "closure_and_checks": 24 * n,
    }
    phase = max(phases, key=phases.get)
    estimate = {
        "grid_nodes": n,
        "reference_nodes": n_ref,
        "entries": n_boxes,
        "entries_stored": n_stored,
        "batch_size": batch,
        "reference_workers": ref_workers,
        "references_with_entries": with_entries,
        "memory_bytes": phases,
        "peak_memory_bytes": phases[phase],
        "peak_phase": phase,
        "disk_bytes": n_stored * n * STORED_DTYPES[r.storage].itemsize + n_cal * n_ref * 4,
    }
    if n_sub > 1:
        estimate["tree_held_bytes"] = held
        estimate["tree_returned_bytes"] = returned
    if available is not None and phases[phase] > available * MEMORY_HEADROOM:
        return estimate  # the steps are not counted for a build refused for its memory
    if n_sub > 1:
        bounds = r.sub_horizon_boundaries_s
        per_sub = relative_time_steps(grid, dyn, r.full_box, bounds, r.cfl)
        ref_per_sub = relative_time_steps(ref, dyn, r.full_box, bounds, r.cfl)
        dt, steps = [d for d, _ in per_sub], sum(k for _, k in per_sub)
        ref_dt, ref_steps = [d for d, _ in ref_per_sub], sum(k for _, k in ref_per_sub)
        boxes, _, _ = bank_lattice(r)
        sources = mirror_sources(boxes, r.mirror_entries)
        stored_ids = [e for e in range(len(boxes)) if sources[e] < 0]
        counts = [_lattice_count(a, w)[0] for a, w in r.sub_horizon_levels]
        shares = [k / steps for _, k in per_sub]
        estimate["sub_horizons"] = {
            "boundaries_s": list(bounds),
            "boxes_per_sub_horizon": counts,
            "n_steps_per_sub_horizon": [k for _, k in per_sub],
            "tree_cost_brts": round(tree_cost((n_sub, tuple(stored_ids)), counts, shares), 3),
            "flat_cost_brts": len(stored_ids),
            "note": "solver work in full-horizon BRT solves (time steps x members): the "
            "tree solves each distinct far part of the stored schedules once",
        }
    else:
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


def _refuse_impossible(cfg: Config, out: Path, workers: int, solved_here: bool = True) -> dict:
    """The build's estimate (:func:`build_estimate`), after refusing (ConfigError, before
    anything is allocated or written) a build whose peak memory exceeds what the machine
    has available, whose bank would not fit on the disk, or whose solver would take more
    than ``reach.max_time_steps`` steps."""
    r = cfg.reach
    available, source = _available_memory()
    est = build_estimate(cfg, workers, available, solved_here)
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


def _in_precision(dtype, fn, /, *args, **kwargs):
    """``fn(*args, **kwargs)`` with JAX's 64-bit types on for a float64 bank
    (``reach.dtype``) and off otherwise, in this thread only: the process's own setting is
    left as it was. Call it where the solve runs (a helper thread does not inherit it)."""

    with jax.enable_x64(dtype == np.float64):
        return fn(*args, **kwargs)


def _strides(counts: list[int]) -> list[int]:
    """Entry e = sum_k i_k * strides[k] (:func:`~bayesbrt_cli.reach.query.schedule_boxes`:
    far-major), for sub-horizon k's box i_k of counts[k]."""
    return [math.prod(counts[:k]) for k in range(len(counts))]


def tree_cost(task: tuple[int, tuple[int, ...]], counts: list[int], shares: list[float]) -> float:
    """A task's solver work in full-horizon BRT solves (time steps x members).

    A task ``(m, leaves)`` solves the schedules ``leaves`` (entries; their boxes on
    sub-horizons m..J-1, the prefix, are the same, m = J: none fixed): the prefix once,
    then every distinct part of the leaves nearer than m once per sub-horizon, so the
    work is the sum over k >= m of shares[k] plus, per k < m, shares[k] x the distinct
    boxes on sub-horizons k..J-1 among the leaves. ``counts``: boxes per sub-horizon;
    ``shares``: each sub-horizon's share of the horizon's time steps (sum 1)."""
    m, leaves = task
    strides = _strides(counts)
    cost = sum(shares[m:])
    for k in range(m):
        cost += shares[k] * len({e // strides[k] for e in leaves})
    return cost


def _split(task, counts: list[int], sizes: list[int]) -> list:
    """A task split in independent parts (:func:`plan_tasks`): at the prefix's nearest
    end into one task per box of the next nearer sub-horizon (each repeating the
    prefix), or where that is the leaves (m = 1) into two halves, cut at a whole batch;
    a task without a prefix (m = J) into its parts at no extra cost: one task per far box,
    or for one sub-horizon one per batch (today's batches). [] where it cannot be split."""
    m, leaves = task
    n_sub = len(counts)
    strides = _strides(counts)
    if m == 1:
        size = sizes[0]
        if len(leaves) <= size:
            return []
        if n_sub == 1:  # no prefix to repeat: every batch its own task
            return [(1, leaves[i : i + size]) for i in range(0, len(leaves), size)]
        cut = size * math.ceil(len(leaves) / 2 / size)
        return [(1, leaves[:cut]), (1, leaves[cut:])]
    groups: dict[int, list[int]] = {}
    for e in leaves:
        groups.setdefault(e // strides[m - 1], []).append(e)
    if len(groups) == 1 and m < n_sub:  # one box on the next sub-horizon: extend the prefix
        return [(m - 1, leaves)]
    return [(m - 1, tuple(g)) for g in groups.values()]


def plan_tasks(
    todo: list[int], counts: list[int], shares: list[float], sizes: list[int], parts: int
) -> list[tuple[int, tuple[int, ...]]]:
    """The schedules to solve, ``todo`` (entries, increasing), as independent tasks for
    the workers: subtrees of the tree of schedules, each ``(m, leaves)`` solved by
    :func:`solve_task`. The tree is first cut at its root (free), then the costliest
    task (:func:`tree_cost`) is split (:func:`_split`) until there are ``parts`` tasks
    or none can be split; splitting repeats a task's prefix, the price of independence.
    ``parts`` = 1: one task, the whole tree (one process: nothing repeated). Longest
    first."""
    if not todo:
        return []
    n_sub = len(counts)
    tasks = [(n_sub, tuple(todo))]
    if parts <= 1:
        return tasks
    tasks = _split(tasks[0], counts, sizes)
    while len(tasks) < parts:
        costs = [tree_cost(t, counts, shares) for t in tasks]
        for i in sorted(range(len(tasks)), key=lambda i: -costs[i]):
            pieces = _split(tasks[i], counts, sizes)
            if pieces:
                tasks[i : i + 1] = pieces
                break
        else:
            break
    return sorted(tasks, key=lambda t: -tree_cost(t, counts, shares))


def level_sizes(todo: list[int], counts: list[int], batch: int) -> list[int]:
    """The batch of each sub-horizon's solves (members continued from one value at
    once, padded to it: one compiled program per sub-horizon). One sub-horizon: the
    entries in balanced batches of at most ``batch`` (today's rule). J > 1: per
    sub-horizon k the size in 1..batch that solves the fewest members, counting padding
    and half a member per batch, over the groups of ``todo`` that share their boxes on
    k+1..J-1."""
    if len(counts) == 1:
        return [math.ceil(len(todo) / math.ceil(len(todo) / batch))] if todo else [batch]
    strides = _strides(counts)
    sizes = []
    for k in range(len(counts)):
        groups = Counter(p // counts[k] for p in {e // strides[k] for e in todo})
        sizes.append(
            min(
                range(1, batch + 1),
                key=lambda b: (
                    sum(math.ceil(c / b) * (b + 0.5) for c in groups.values()),
                    -b,
                ),
            )
        )
    return sizes


def solve_task(
    cfg: Config,
    boxes: np.ndarray,
    task: tuple[int, tuple[int, ...]],
    sizes: list[int],
    interrupt: BuildInterrupt | None = None,
):
    """Solve one task of the tree (:func:`plan_tasks`), yielding each batch of finished
    entries as (values as stored: encoded, in disk order, record: shape, range, seconds,
    time steps) pairs. Nothing is written here: the building process stores what a
    worker returns (:func:`_store_entries`).

    The task's prefix (its boxes on sub-horizons m..J-1) is solved once from the target
    (:func:`~bayesbrt_cli.reach.brt.advance_relative_brts`), then, depth first, the
    values at each sub-horizon's near end are continued for every box of the next nearer
    sub-horizon that the leaves use, ``sizes[k]`` boxes at a time (padded with the last:
    one compiled program per sub-horizon), down to the nearest: each schedule's values,
    bit for bit what solving it whole gives. One sub-horizon: today's batches. With
    ``interrupt`` (in the building process) each solve runs in chunks on a helper thread
    and Ctrl-C stops it after the current chunk."""
    r = cfg.reach
    grid, dyn, feet, settings, dtype = reach_problem(cfg)
    schedules = as_schedules(boxes)
    n_sub = schedules.shape[1]
    counts = [_lattice_count(a, w)[0] for a, w in r.sub_horizon_levels]
    strides = _strides(counts)
    bounds = r.sub_horizon_boundaries_s
    check = interrupt.check if interrupt is not None and interrupt.installed else None
    steps: dict[int, tuple[float, int]] = {}
    clock = [time.perf_counter()]

    def advance(rows: np.ndarray, first: int, values):
        solve = functools.partial(
            _in_precision,
            dtype,
            advance_relative_brts,
            grid, dyn, rows, bounds, r.full_box, values, first, feet, settings,
            dtype=dtype,
            between_chunks=check,
        )  # fmt: skip
        out, info = solve() if interrupt is None else interrupt.run(solve)
        for j in range(rows.shape[1]):
            steps[first + j] = (info["dt_s"][j], info["n_steps"][j])
        return out

    def finished(values, ids: list[int]) -> list[tuple[np.ndarray, dict]]:
        values = np.asarray(values)[: len(ids)]
        now = time.perf_counter()
        seconds, clock[0] = (now - clock[0]) / len(ids), now
        if n_sub == 1:
            dt_s, n_steps = steps[0]
        else:
            dt_s = [steps[k][0] for k in range(n_sub)]
            n_steps = [steps[k][1] for k in range(n_sub)]
        out = []
        for j, k in enumerate(ids):
            v = np.ascontiguousarray(encode(values[j], r.storage).transpose(DISK_ORDER))
            rec = {
                "entry": k,
                "shape": list(v.shape),
                "v_min": float(values[j].min()),
                "v_max": float(values[j].max()),
                "brt_fraction": float((values[j] <= 0).mean()),
                "seconds": seconds,
                "dt_s": dt_s,
                "n_steps": n_steps,
            }
            out.append((v, rec))
        return out

    def descend(values, m: int, ids: list[int]):
        level = m - 1
        groups: dict[int, list[int]] = {}
        for e in ids:
            groups.setdefault(e // strides[level], []).append(e)
        parts = list(groups.values())
        size = sizes[level]
        for i in range(0, len(parts), size):
            chunk = parts[i : i + size]
            heads = [g[0] for g in chunk]
            padded = heads + [heads[-1]] * (size - len(heads))
            out = advance(schedules[padded, level][:, None], level, values)
            if level == 0:
                yield finished(out, heads)
            else:
                for j, g in enumerate(chunk):
                    yield from descend(out[j], level, g)
            del out

    m, leaves = task
    values = None
    if m < n_sub:  # the prefix, solved once from the target
        values = advance(schedules[[leaves[0]], m:], m, None)[0]
    yield from descend(values, m, list(leaves))


def _solve_task_list(
    cfg: Config, boxes: np.ndarray, task: tuple[int, tuple[int, ...]], sizes: list[int]
) -> list[tuple[np.ndarray, dict]]:
    """:func:`solve_task` in a worker: all its entries at once."""
    return [item for batch in solve_task(cfg, boxes, task, sizes) for item in batch]


def _store_entries(
    entries: Path,
    solved: list[tuple[np.ndarray, dict]],
    identity: Identity,
    interrupt: BuildInterrupt,
) -> list[dict]:
    """Write each solved entry atomically and its sidecar (the bank's identity, solver
    revision, checksum, shape, range) after it, the pair never split by Ctrl-C; returns
    the sidecars."""
    out = []
    for values, solved_rec in solved:
        k = solved_rec["entry"]
        rec = {
            "entry": k,
            "format": BANK_FORMAT,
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


def _target_floor(cfg: Config, out: Path, boxes, sources, grid, ref_grid):
    """The level field's least level per bin that holds the target's boundary layer inside
    {V <= level} for every entry (``reach.level_target_floor_m``;
    :func:`~bayesbrt_cli.reach.levels.target_floor`), from the narrowest entries (the
    lattice's leaves: every other box contains one, so its V is lower). Points: every
    0.1 m in (px, py) where the footprints' signed distance is in (-depth, 0], at the
    reference's psi nodes and the grid's (vR, vH) nodes. Returns (floor, a note)."""

    r, v = cfg.reach, cfg.vehicle
    a_levels, w_levels = _distinct_levels(boxes)
    leaves = [k for k, kids in enumerate(children(boxes, a_levels, w_levels)) if not kids]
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
        v_k = decode(stored_entry(out / "entries", k, sources), r.storage).transpose(LOGICAL_ORDER)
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


def _distinct_levels(boxes: np.ndarray) -> tuple:
    """(a levels, w levels) as the boxes' distinct bounds: two arrays for boxes (E, 4),
    one array per sub-horizon for schedules (E, J, 4)."""
    if np.ndim(boxes) == 2:
        return np.unique(boxes[:, :2]), np.unique(boxes[:, 2:])
    return (
        [np.unique(boxes[:, k, :2]) for k in range(boxes.shape[1])],
        [np.unique(boxes[:, k, 2:]) for k in range(boxes.shape[1])],
    )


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
        _write_reference_sidecar(path, identity)
    return reference


def _write_reference_sidecar(path: Path, identity: Identity) -> None:
    write_json(
        path.with_suffix(".json"),
        {**identity.fields(), "sha256": sha256_file(path), "solver_revision": SOLVER_REVISION},
    )


def _kept_references(
    cfg: Config, out: Path, boxes: np.ndarray, identity: Identity, legacy: bool
) -> tuple[dict[int, Path], dict[int, np.ndarray | None]]:
    """For each entry of the calibration sample (stored entries only: a mirror image has
    the accuracy of its source), its reference's path under ``out/reference`` (one per
    solver revision) and the reference kept there if it can be reused (else None)."""
    r = cfg.reach
    sources = mirror_sources(boxes, r.mirror_entries)
    sample = sorted(
        {
            k if sources[k] < 0 else int(sources[k])
            for k in _calibration_sample(len(boxes), r.calibration_entries)
        }
    )
    if not sample:
        return {}, {}
    ref_dir = out / "reference"
    ref_dir.mkdir(exist_ok=True)
    grid = reach_problem(cfg)[0]
    shape = reference_grid(grid, r.reference_psi_factor, r.reference_pxy_factor).shape
    paths = {k: ref_dir / f"{k:04d}_rev{SOLVER_REVISION}.npy" for k in sample}
    return paths, {k: _reference_ok(paths[k], shape, identity, legacy) for k in sample}


def _store_reference(
    path: Path, reference: np.ndarray, identity: Identity, interrupt: BuildInterrupt
) -> None:
    """Write a calibration reference and its sidecar (both or, after Ctrl-C, neither)."""
    with interrupt.deferred():
        write_atomic(path, lambda p: save_npy(p, reference))
        _write_reference_sidecar(path, identity)


def solve_reference(
    cfg: Config, boxes: np.ndarray, k: int, interrupt: BuildInterrupt | None = None
) -> tuple[int, np.ndarray]:
    """(k, entry k's WENO5 + TVD-RK3 reference on the reference grid, float32): ``boxes``
    (E, 4), or schedules (E, J, 4) solved over their sub-horizons. Nothing
    is written here: a worker returns it and the building process stores it. With
    ``interrupt`` (in the building process) Ctrl-C stops it after the current chunk."""
    r = cfg.reach
    grid, dyn, feet, _, dtype = reach_problem(cfg)
    ref_grid = reference_grid(grid, r.reference_psi_factor, r.reference_pxy_factor)
    reference = SolverSettings(scheme=Scheme.WENO5, integrator=Integrator.RK3, cfl=r.cfl)
    check = interrupt.check if interrupt is not None and interrupt.installed else None
    if np.ndim(boxes) == 3 and np.shape(boxes)[1] > 1:  # a schedule: its own sub-horizons
        solve = functools.partial(
            _in_precision,
            dtype,
            solve_relative_brts_schedule,
            ref_grid, dyn, np.asarray(boxes)[[k]], r.sub_horizon_boundaries_s, r.full_box,
            feet, reference, dtype=dtype, between_chunks=check,
        )  # fmt: skip
    else:
        solve = functools.partial(
            _in_precision,
            dtype,
            solve_relative_brts,
            ref_grid, dyn, as_schedules(boxes)[[k], 0], r.full_box, r.horizon_s, feet,
            reference, dtype=dtype, between_chunks=check,
        )  # fmt: skip
    values, _ = solve() if interrupt is None else interrupt.run(solve)
    return k, np.asarray(values)[0].astype(np.float32)


def _calibrate(
    cfg: Config,
    out: Path,
    boxes: np.ndarray,
    progress: bool,
    identity: Identity | None = None,
    interrupt: BuildInterrupt | None = None,
    legacy: bool = False,
    workers: int = 1,
    reference_workers: int = 1,
    backend: str = "loky",
    scheduler: str | None = None,
) -> dict:
    """Compare sampled entries with a WENO5 + TVD-RK3 reference on a grid with psi refined
    ``reference_psi_factor`` times; the scalar delta is the largest delta over them, and
    with ``reach.level_field_ring_m`` > 0 a level field is fitted to them as well
    (:func:`~bayesbrt_cli.reach.levels.fit_level_field`), written to ``LEVEL_FIELD_FILE``
    with its sidecar. References are kept under ``reference/`` with their sidecars (a
    rerun reuses those of this bank). With ``reference_workers`` > 1 (the estimate's: at
    most ``workers``, as many as this machine's memory holds) the missing references are
    solved in that many of the build's workers, with the dask backend on its cluster,
    and written here as they arrive; the comparison is the same. References that the
    build solved in its queue with the entries (``references_with_entries``) are found
    here as kept ones."""
    from tqdm.auto import tqdm

    r = cfg.reach
    identity = identity or Identity("", bank_config_hash(cfg))
    interrupt = interrupt or BuildInterrupt()
    for stale in (LEVEL_FIELD_FILE, LEVEL_FIELD_META):  # never left from another calibration
        (out / stale).unlink(missing_ok=True)
    sources = mirror_sources(boxes, r.mirror_entries)
    paths, kept = _kept_references(cfg, out, boxes, identity, legacy)
    sample = sorted(paths)
    if not sample:
        return {
            "delta": 0.0,
            "entries": [],
            "note": "no calibration (reach.calibration_entries = 0)",
            "revision": CALIBRATION_REVISION,
        }
    grid = reach_problem(cfg)[0]
    ref_grid = reference_grid(grid, r.reference_psi_factor, r.reference_pxy_factor)
    results, coarse_all, inside_all = [], [], []
    t0 = time.perf_counter()

    def store(k: int, reference: np.ndarray) -> None:
        _store_reference(paths[k], reference, identity, interrupt)

    missing = [k for k in sample if kept[k] is None]
    # on a cluster even one reference is solved there: this machine's estimate excludes it
    if missing and (backend == Backend.DASK or (len(missing) > 1 and reference_workers > 1)):
        calls = [(solve_reference, (cfg, boxes, k)) for k in missing]
        n_jobs = workers if backend == Backend.DASK else reference_workers
        for k, reference in tqdm(
            run_in_workers(calls, n_jobs, backend, scheduler),
            total=len(missing),
            desc="references",
            unit="reference",
            disable=not progress,
        ):
            interrupt.check()
            store(k, reference)
            kept[k] = reference
    for k in tqdm(sample, desc="calibrate", unit="reference", disable=not progress):
        interrupt.check()
        reference = kept[k]
        if reference is None:
            _, reference = solve_reference(cfg, boxes, k, interrupt)
            store(k, reference)
        bank_values = (
            decode(stored_entry(out / "entries", k, sources), r.storage)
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
        "reference": {
            "scheme": str(Scheme.WENO5),
            "integrator": str(Integrator.RK3),
            "shape": list(ref_grid.shape),
        },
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
                write_atomic(out / LEVEL_FIELD_FILE, lambda p: save_npy(p, field))
                field_sha = sha256_file(out / LEVEL_FIELD_FILE)
                write_json(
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


def monotone_closure(
    entries: Path,
    boxes: np.ndarray,
    a_levels,
    w_levels,
    storage: str = "float16",
    sources: np.ndarray | None = None,
    interrupt: BuildInterrupt | None = None,
) -> dict:
    """Make the stored tubes nested: V_B <- min(V_B, V_b) for every box b inside B (for
    schedules, (E, J, 4) with one level list per sub-horizon: every schedule b with each
    sub-horizon's box inside B's, one sub-horizon narrowed one level at a time).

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
    kids = children(boxes, a_levels, w_levels)
    changed = 0
    # a box that is its own mirror image (w_lo = -w_hi) is made exactly symmetric, the
    # lower of V and its mirror image: the scheme is symmetric only up to rounding, and a
    # mirrored wider box is compared with it, not with its mirror image
    self_mirror = self_mirrored(boxes, sources)
    interrupt = interrupt or BuildInterrupt()
    for k in narrow_to_wide(boxes, a_levels, w_levels):
        interrupt.check()
        if (not kids[k] and not self_mirror[k]) or sources[k] >= 0:
            continue
        data, meta = entries / f"{k:04d}.npy", entries / f"{k:04d}.json"
        values = np.load(data, allow_pickle=False)
        lowest = nested_minimum(
            values,
            (stored_entry(entries, c, sources) for c in kids[k]),
            bool(self_mirror[k]),
            mirror_psi_index(values.shape[0]),
        )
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
            write_atomic(data, lambda p, v=lowest: save_npy(p, v))
            rec.update(
                sha256=sha256_file(data),
                v_min=float(low_m.min()),
                brt_fraction=float((low_m <= 0).mean()),
                closure=closure,
            )
            write_json(meta, rec)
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
    interrupt: BuildInterrupt | None = None,
) -> dict:
    """Nesting of the zero sets and values for every box and each box one level narrower
    on one side (nesting is transitive, so these pairs cover the whole lattice). For
    schedules (``boxes`` (E, J, 4), the levels one list per sub-horizon): every schedule
    and each with one sub-horizon's box one level narrower on one side, along every
    axis of every sub-horizon's lattice."""
    if a_levels is None or w_levels is None:  # the levels are the boxes' distinct bounds
        a_levels, w_levels = _distinct_levels(boxes)
    kids = children(boxes, a_levels, w_levels)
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
        vi = decode(stored_entry(entries, i, sources), storage).astype(np.float32)
        wide_out = vi > 0
        for j in narrower:
            vj = decode(stored_entry(entries, j, sources), storage)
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


def one_box_config(cfg: Config) -> Config:
    """``cfg`` with one sub-horizon (the box over the whole horizon) on its nearest
    lattice: the config of a sub-horizon bank's one-box oracle bank."""
    reach = dataclasses.replace(
        cfg.reach, sub_horizons_s=(), far_a_h_levels_mps2=(), far_w_h_levels_radps=()
    )
    return dataclasses.replace(cfg, reach=reach)


def build_bank(
    cfg: Config,
    out: str | Path,
    workers: int = 1,
    progress: bool = True,
    backend: str = "loky",
    scheduler: str | None = None,
) -> dict:
    """Build (or finish building) the bank; returns the manifest.

    The batches are solved here (``workers`` = 1), in ``workers`` loky processes, or with
    ``backend="dask"`` on the Dask cluster at ``scheduler`` (a local cluster of
    ``workers`` processes without one): the same pool as replay's
    (:func:`~bayesbrt_cli.processes.run_in_workers`). Whoever solves, this process writes
    and checksums every entry, so the bank is the same file for file.

    Before any work, refuses a folder holding a bank of another config (UsageError) and a
    build that cannot finish on this machine (ConfigError: memory, disk, time steps;
    :func:`build_estimate`). Reuses every entry that verifies (this bank's identity,
    checksum, shape, dtype, finite values) and solves the others again, naming each in the
    manifest's ``messages``; a damaged manifest is rebuilt from the entries. Ctrl-C or
    SIGTERM raises KeyboardInterrupt within about a second (finished entries kept; a rerun
    resumes). ``workers`` is capped by the stored entries and this machine's cores (one
    line on stderr says so; :func:`~bayesbrt_cli.processes.cap_workers`)."""
    check_workers(workers)
    check_backend(backend, scheduler)
    if scheduler is None:  # a remote cluster's size is its own
        workers = cap_workers(
            workers, stored_count(cfg.reach)[1], "--workers", ("entry", "entries")
        )
    out = Path(out)
    refuse_foreign_output(out, "build-bank")  # another stage's folder, before reading it
    refuse_other_config(out, cfg, entries_decide=True)
    estimate = _refuse_impossible(cfg, out, workers, solved_here=scheduler is None)
    if cfg.reach.sub_horizons_s:
        # the paper's oracle is one box over T: a sub-horizon bank's far lattices need not
        # hold it, so the bank carries the one-box bank of its nearest lattice (same grid,
        # vehicle and solver), built first so that the main manifest, written last, marks
        # both complete
        out.mkdir(parents=True, exist_ok=True)
        build_bank(
            one_box_config(cfg), out / ORACLE_BANK_FOLDER, workers, progress, backend, scheduler
        )
    with folder_lock(out, "build-bank"), BuildInterrupt() as interrupt:
        remove_leftovers(out, ("entries", "reference"))  # of an interrupted build
        return _build(cfg, out, workers, progress, estimate, interrupt, backend, scheduler)


def _build(
    cfg: Config,
    out: Path,
    workers: int,
    progress: bool,
    estimate: dict,
    interrupt: BuildInterrupt,
    backend: str,
    scheduler: str | None,
) -> dict:
    from tqdm.auto import tqdm

    entries = out / "entries"
    entries.mkdir(parents=True, exist_ok=True)
    grid, dyn, feet, settings, dtype = reach_problem(cfg)
    boxes, a_levels, w_levels = bank_lattice(cfg.reach)  # (E, 4), or (E, J, 4) schedules
    n_sub = len(cfg.reach.sub_horizon_levels)
    sources = mirror_sources(boxes, cfg.reach.mirror_entries)
    stored = [k for k in range(len(boxes)) if sources[k] < 0]
    identity, legacy_sha, messages = _build_identity(out, cfg, stored)
    shape = disk_shape(grid.shape)
    done, rebuilt = {}, 0
    for k in stored:
        interrupt.check()
        rec, problem = entry_state(entries, k, identity, shape, cfg.reach.storage, legacy_sha)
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
    # the batch of each sub-horizon's solves (one sub-horizon: balanced batches, the last
    # padded to the same size: one compilation) and the tree cut into independent tasks
    counts = [_lattice_count(a, w)[0] for a, w in cfg.reach.sub_horizon_levels]
    sizes = level_sizes(todo, counts, estimate["batch_size"])
    batch = sizes[0]
    per_sub = estimate.get("sub_horizons", {}).get("n_steps_per_sub_horizon", [1])
    shares = [k / sum(per_sub) for k in per_sub]
    parallel = backend == Backend.DASK or workers > 1
    tasks = plan_tasks(todo, counts, shares, sizes, TASKS_PER_WORKER * workers if parallel else 1)
    t0 = time.perf_counter()
    pooled = backend == Backend.DASK or (workers > 1 and len(tasks) > 1)
    if not pooled:  # one process: the whole tree, nothing repeated
        tasks = plan_tasks(todo, counts, shares, sizes, 1)
    references: dict[int, Path] = {}
    arrived = 0
    if pooled and estimate.get("references_with_entries"):
        # the calibration's missing references first in the same queue (the longest tasks
        # first: no core idles at the end); _calibrate then finds them kept
        paths, kept = _kept_references(cfg, out, boxes, identity, bool(legacy_sha))
        references = {k: path for k, path in paths.items() if kept[k] is None}
        del kept  # the kept references are read again by the calibration
    with tqdm(
        total=len(stored), initial=len(done), desc="build-bank", unit="BRT", disable=not progress
    ) as bar:
        if references:  # the bar stands still while the workers start on them
            bar.set_postfix_str(f"references 0/{len(references)} (solved first)")
        if pooled:
            # the workers solve (each exits if this process dies); this process writes
            calls = [(solve_reference, (cfg, boxes, k)) for k in references]
            calls += [(_solve_task_list, (cfg, boxes, task, sizes)) for task in tasks]
            results = run_in_workers(calls, workers, backend, scheduler)
        else:
            results = (
                solved
                for task in tasks
                for solved in solve_task(cfg, boxes, task, sizes, interrupt)
            )
        for solved in results:
            interrupt.check()  # a KeyboardInterrupt dropped in a gc callback is raised here
            if isinstance(solved, tuple):  # a reference: (entry, values); a batch: a list
                _store_reference(references[solved[0]], solved[1], identity, interrupt)
                arrived += 1
                bar.set_postfix_str(f"references {arrived}/{len(references)}")
                continue
            for rec in _store_entries(entries, solved, identity, interrupt):
                done[rec["entry"]] = rec
            bar.update(len(solved))
    build_seconds = time.perf_counter() - t0
    closure, records = monotone_closure(
        entries, boxes, a_levels, w_levels, cfg.reach.storage, sources, interrupt
    )
    done = {k: records[k] for k in range(len(boxes))}
    schedules = as_schedules(boxes)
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
            "sha256": done[k]["sha256"],
            "v_min": done[k]["v_min"],
            "v_max": done[k]["v_max"],
            "brt_fraction": done[k]["brt_fraction"],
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
    seconds = [done[k]["seconds"] for k in stored]
    manifest = {
        "format": BANK_FORMAT,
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
            "references_solved_with_entries": len(references),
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
        "monotonicity": check_monotonicity(
            entries, boxes, 0.1, a_levels, w_levels, cfg.reach.storage, sources, interrupt
        ),
    }
    if n_sub > 1:
        manifest["sub_horizons"] = {
            "boundaries_s": list(cfg.reach.sub_horizon_boundaries_s),
            "levels": [
                {"a_h_levels_mps2": list(a), "w_h_levels_radps": list(w)}
                for a, w in cfg.reach.sub_horizon_levels
            ],
            "boxes_per_sub_horizon": counts,
            "order": "far-major: entry = sum_k i_k n_0 ... n_k-1 (i_k: sub-horizon k's box, "
            "the nearest k = 0); the all-full schedule is entry 0",
            "mirror": "a schedule's mirror image mirrors every sub-horizon's box; of each "
            "pair the one stored has w_lo + w_hi > 0 on the farthest sub-horizon whose box "
            "is not its own image",
            "note": "the monotone closure and check run along every axis of every "
            "sub-horizon's lattice (one sub-horizon's box narrowed, the others fixed)",
        }
        manifest["timings"].update(
            batch_sizes_per_sub_horizon=sizes,
            tasks=len(tasks),
            tree_cost_brts_this_run=round(sum(tree_cost(t, counts, shares) for t in tasks), 3),
        )
    calibration = _calibrate(
        cfg,
        out,
        boxes,
        progress,
        identity,
        interrupt,
        bool(legacy_sha),
        workers=workers,
        reference_workers=estimate["reference_workers"],
        backend=backend,
        scheduler=scheduler,
    )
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
