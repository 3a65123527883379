"""How a bank of BRTs is solved, as arithmetic over its sizes: what a build needs in
memory, disk and time steps (:func:`build_estimate`), the batch sizes, and, with J > 1
sub-horizons, the tree of schedules cut into independent tasks (:func:`plan_tasks`,
:func:`tree_cost`), each solved by :func:`solve_task`: every far sub-horizon's solve done
once per distinct far part of the schedules that remain and continued for every nearer
box that follows it. Also the calibration's reference solve (:func:`solve_reference`).

Nothing here reads a file or writes one: solved entries are returned, as stored (encoded,
in disk order), to the process that writes the bank.
"""

from __future__ import annotations

import functools
import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bayesbrt_cli.reach.brt import (
    ReachProblem,
    advance_relative_brts,
    in_precision,
    relative_time_step,
    relative_time_steps,
    solve_relative_brts,
    solve_relative_brts_schedule,
)
from bayesbrt_cli.reach.calibrate import CalibrationSettings
from bayesbrt_cli.reach.lattice import (
    Lattice,
    as_schedules,
    lattice_entries,
    mirror_sources,
    stored_count,
)
from bayesbrt_cli.reach.levels import reference_grid
from bayesbrt_cli.reach.solver import SolverSettings
from bayesbrt_cli.reach.storage import DISK_ORDER, STORED_DTYPES, encode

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


@dataclass(frozen=True)
class BuildSpec:
    """What a bank's build solves, stores and calibrates: the problem, the lattice of
    boxes (or schedules), the full box (a_lo, a_hi m/s^2, w_lo, w_hi rad/s), the stored
    dtype (``float16`` or ``uint8``: :mod:`~bayesbrt_cli.reach.storage`), the memory a
    batch may take (MiB) and the calibration's settings."""

    problem: ReachProblem
    lattice: Lattice
    full_box: tuple[float, float, float, float]
    storage: str
    memory_budget_mb: float
    calibration: CalibrationSettings


@dataclass(frozen=True)
class BuildPlan:
    """The solves of one build: each sub-horizon's batch size (``sizes``; ``sizes[0]``
    the batch of the nearest), each sub-horizon's share of the time steps, the boxes per
    sub-horizon, the tasks (:func:`plan_tasks`) and whether workers solve them."""

    sizes: list[int]
    shares: list[float]
    counts: list[int]
    tasks: list[tuple[int, tuple[int, ...]]]
    pooled: bool

    @property
    def tree_cost_brts(self) -> float:
        """The tasks' solver work in full-horizon BRT solves (:func:`tree_cost`)."""
        return sum(tree_cost(t, self.counts, self.shares) for t in self.tasks)


def plan_build(
    lattice: Lattice,
    todo: list[int],
    estimate: dict,
    workers: int,
    dask: bool,
) -> BuildPlan:
    """The plan of a build that solves the stored entries ``todo`` with ``estimate``'s
    batch (:func:`build_estimate`): one sub-horizon, balanced batches, the last padded to
    the same size (one compilation); the tree cut into TASKS_PER_WORKER tasks per worker
    where workers (``workers`` > 1 or ``dask``) solve, else one task, the whole tree
    (nothing repeated)."""
    counts = lattice.counts
    sizes = level_sizes(todo, counts, estimate["batch_size"])
    per_sub = estimate.get("sub_horizons", {}).get("n_steps_per_sub_horizon", [1])
    shares = [k / sum(per_sub) for k in per_sub]
    parallel = dask or workers > 1
    tasks = plan_tasks(todo, counts, shares, sizes, TASKS_PER_WORKER * workers if parallel else 1)
    pooled = dask or (workers > 1 and len(tasks) > 1)
    if not pooled:  # one process: the whole tree, nothing repeated
        tasks = plan_tasks(todo, counts, shares, sizes, 1)
    return BuildPlan(sizes, shares, counts, tasks, pooled)


def build_estimate(
    spec: BuildSpec, workers: int = 1, available: int | None = None, solved_here: bool = True
) -> dict:
    """What a build of ``spec`` needs, from its sizes alone (nothing is allocated):

    * memory, bytes, per phase; N nodes (grid.size), N_ref the reference's nodes (N x
      the calibration's psi_factor x about pxy_factor^2),
      f = 2 for float64 (else 1), B the batch, W_ref the references solved at once (one
      per worker, at most the calibration's entries, as many as ``available`` holds):
      solve = workers x B x N x (BYTES_PER_POINT + 4) x f + 6 N (the solver's working
      arrays per member, 300 B per node measured, its float result on the host, then
      one member encoded and transposed); calibration = W_ref x N_ref x BYTES_PER_POINT x
      f (the references being solved; none here where a remote cluster solves them) +
      entries x N_ref x 5 (each sample's V at the reference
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
    within ``spec.memory_budget_mb`` and ``available`` bytes (at least one member). Without
    ``solved_here`` (a remote Dask cluster solves), this machine's solve phase is one
    returned batch as stored (B x N x 1 or 2 B) + 6 N, and ``available`` does not bound B;
    the calibration's comparison still runs here (its references on the cluster).
    """

    lattice, cal, problem = spec.lattice, spec.calibration, spec.problem
    grid, dyn, cfl = problem.grid, problem.dynamics, problem.settings.cfl
    wide = 2 if problem.dtype == np.float64 else 1
    ref = reference_grid(grid, cal.psi_factor, cal.pxy_factor)
    n, n_ref = grid.size, ref.size
    n_boxes, n_stored = stored_count(lattice)
    itemsize = STORED_DTYPES[spec.storage].itemsize
    per_member = n * (BYTES_PER_POINT + 4) * wide
    fit = min(MAX_BATCH, n_stored, int(spec.memory_budget_mb * 2**20 // per_member))
    if available is not None and solved_here:
        fit = min(fit, int(available * MEMORY_HEADROOM // (per_member * max(workers, 1))))
    batch = max(1, fit)
    n_cal = min(cal.entries, n_stored)
    held = returned = 0
    n_sub = lattice.n_sub
    if n_sub > 1:  # the tree's intermediate values and a worker's returned entries
        held = sum(min(batch, count) * n * 4 * wide for count in lattice.counts[1:])
        if workers > 1 or not solved_here:
            share = math.ceil(n_stored / (TASKS_PER_WORKER * max(workers, 1)))
            returned = share * n * itemsize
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
            else batch * n * itemsize + returned + 6 * n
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
        "disk_bytes": n_stored * n * itemsize + n_cal * n_ref * 4,
    }
    if n_sub > 1:
        estimate["tree_held_bytes"] = held
        estimate["tree_returned_bytes"] = returned
    if available is not None and phases[phase] > available * MEMORY_HEADROOM:
        return estimate  # the steps are not counted for a build refused for its memory
    if n_sub > 1:
        bounds = lattice.boundaries_s
        per_sub = relative_time_steps(grid, dyn, spec.full_box, bounds, cfl)
        ref_per_sub = relative_time_steps(ref, dyn, spec.full_box, bounds, cfl)
        dt, steps = [d for d, _ in per_sub], sum(k for _, k in per_sub)
        ref_dt, ref_steps = [d for d, _ in ref_per_sub], sum(k for _, k in ref_per_sub)
        boxes, _, _ = lattice_entries(lattice)
        sources = mirror_sources(boxes, lattice.mirror)
        stored_ids = [e for e in range(len(boxes)) if sources[e] < 0]
        counts = lattice.counts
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
        dt, steps = relative_time_step(grid, dyn, spec.full_box, lattice.horizon_s, cfl)
        ref_dt, ref_steps = relative_time_step(ref, dyn, spec.full_box, lattice.horizon_s, cfl)
    estimate.update(
        dt_s=dt,
        n_steps=steps,
        reference_dt_s=ref_dt,
        reference_n_steps=ref_steps if n_cal else 0,
    )
    return estimate


def strides(counts: list[int]) -> list[int]:
    """Entry e = sum_k i_k * stride[k] (:func:`~bayesbrt_cli.reach.query.schedule_boxes`:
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
    stride = strides(counts)
    cost = sum(shares[m:])
    for k in range(m):
        cost += shares[k] * len({e // stride[k] for e in leaves})
    return cost


def split(task, counts: list[int], sizes: list[int]) -> list:
    """A task split in independent parts (:func:`plan_tasks`): at the prefix's nearest
    end into one task per box of the next nearer sub-horizon (each repeating the
    prefix), or where that is the leaves (m = 1) into two halves, cut at a whole batch;
    a task without a prefix (m = J) into its parts at no extra cost: one task per far box,
    or for one sub-horizon one per batch (today's batches). [] where it cannot be split."""
    m, leaves = task
    n_sub = len(counts)
    stride = strides(counts)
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
        groups.setdefault(e // stride[m - 1], []).append(e)
    if len(groups) == 1 and m < n_sub:  # one box on the next sub-horizon: extend the prefix
        return [(m - 1, leaves)]
    return [(m - 1, tuple(g)) for g in groups.values()]


def plan_tasks(
    todo: list[int], counts: list[int], shares: list[float], sizes: list[int], parts: int
) -> list[tuple[int, tuple[int, ...]]]:
    """The schedules to solve, ``todo`` (entries, increasing), as independent tasks for
    the workers: subtrees of the tree of schedules, each ``(m, leaves)`` solved by
    :func:`solve_task`. The tree is first cut at its root (free), then the costliest
    task (:func:`tree_cost`) is split (:func:`split`) until there are ``parts`` tasks
    or none can be split; splitting repeats a task's prefix, the price of independence.
    ``parts`` = 1: one task, the whole tree (one process: nothing repeated). Longest
    first."""
    if not todo:
        return []
    n_sub = len(counts)
    tasks = [(n_sub, tuple(todo))]
    if parts <= 1:
        return tasks
    tasks = split(tasks[0], counts, sizes)
    while len(tasks) < parts:
        costs = [tree_cost(t, counts, shares) for t in tasks]
        for i in sorted(range(len(tasks)), key=lambda i: -costs[i]):
            pieces = split(tasks[i], counts, sizes)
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
    stride = strides(counts)
    sizes = []
    for k in range(len(counts)):
        groups = Counter(p // counts[k] for p in {e // stride[k] for e in todo})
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
    spec: BuildSpec,
    boxes: np.ndarray,
    task: tuple[int, tuple[int, ...]],
    sizes: list[int],
    poll: Callable[[], None] | None = None,
    run: Callable | None = None,
):
    """Solve one task of the tree (:func:`plan_tasks`), yielding each batch of finished
    entries as (values as stored: encoded, in disk order, record: shape, range, seconds,
    time steps) pairs. Nothing is written here: the building process stores what a
    worker returns.

    The task's prefix (its boxes on sub-horizons m..J-1) is solved once from the target
    (:func:`~bayesbrt_cli.reach.brt.advance_relative_brts`), then, depth first, the
    values at each sub-horizon's near end are continued for every box of the next nearer
    sub-horizon that the leaves use, ``sizes[k]`` boxes at a time (padded with the last:
    one compiled program per sub-horizon), down to the nearest: each schedule's values,
    bit for bit what solving it whole gives. One sub-horizon: today's batches. ``poll``
    is called between chunks of steps, and ``run(solve)`` (a helper thread's runner, in
    the building process) runs each solve, so that an interrupt stops it after the
    current chunk."""
    p = spec.problem
    grid, dyn, feet, settings, dtype = p.grid, p.dynamics, p.footprints, p.settings, p.dtype
    schedules = as_schedules(boxes)
    n_sub = schedules.shape[1]
    stride = strides(spec.lattice.counts)
    bounds = spec.lattice.boundaries_s
    steps: dict[int, tuple[float, int]] = {}
    clock = [time.perf_counter()]

    def advance(rows: np.ndarray, first: int, values):
        solve = functools.partial(
            in_precision,
            dtype,
            advance_relative_brts,
            grid, dyn, rows, bounds, spec.full_box, values, first, feet, settings,
            dtype=dtype,
            between_chunks=poll,
        )  # fmt: skip
        out, info = solve() if run is None else run(solve)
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
            v = np.ascontiguousarray(encode(values[j], spec.storage).transpose(DISK_ORDER))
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
            groups.setdefault(e // stride[level], []).append(e)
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


def solve_task_list(
    spec: BuildSpec, boxes: np.ndarray, task: tuple[int, tuple[int, ...]], sizes: list[int]
) -> list[tuple[np.ndarray, dict]]:
    """:func:`solve_task` in a worker: all its entries at once."""
    return [item for batch in solve_task(spec, boxes, task, sizes) for item in batch]


def solve_reference(
    spec: BuildSpec,
    boxes: np.ndarray,
    k: int,
    poll: Callable[[], None] | None = None,
    run: Callable | None = None,
) -> tuple[int, np.ndarray]:
    """(k, entry k's WENO5 + TVD-RK3 reference on the reference grid, float32): ``boxes``
    (E, 4), or schedules (E, J, 4) solved over their sub-horizons. Nothing
    is written here: a worker returns it and the building process stores it. ``poll`` and
    ``run`` as in :func:`solve_task`."""
    p, cal = spec.problem, spec.calibration
    grid, dyn, feet, dtype = p.grid, p.dynamics, p.footprints, p.dtype
    ref_grid = reference_grid(grid, cal.psi_factor, cal.pxy_factor)
    reference = SolverSettings(scheme="weno5", integrator="rk3", cfl=p.settings.cfl)
    if np.ndim(boxes) == 3 and np.shape(boxes)[1] > 1:  # a schedule: its own sub-horizons
        solve = functools.partial(
            in_precision,
            dtype,
            solve_relative_brts_schedule,
            ref_grid, dyn, np.asarray(boxes)[[k]], spec.lattice.boundaries_s, spec.full_box,
            feet, reference, dtype=dtype, between_chunks=poll,
        )  # fmt: skip
    else:
        solve = functools.partial(
            in_precision,
            dtype,
            solve_relative_brts,
            ref_grid, dyn, as_schedules(boxes)[[k], 0], spec.full_box, spec.lattice.horizon_s,
            feet, reference, dtype=dtype, between_chunks=poll,
        )  # fmt: skip
    values, _ = solve() if run is None else run(solve)
    return k, np.asarray(values)[0].astype(np.float32)
