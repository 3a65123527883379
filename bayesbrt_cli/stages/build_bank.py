"""The ``build-bank`` stage: solve one BRT per box of human control bounds, make the
tubes nested, calibrate the level they are read at, and write the bank.

The stage orchestrates: the config becomes one build spec (:func:`~bayesbrt_cli.adapters.bank_spec`);
the solves, their plan and estimate are :mod:`bayesbrt_cli.reach.plan`'s, the monotone
closure and check :mod:`bayesbrt_cli.reach.lattice`'s, the calibration
:mod:`bayesbrt_cli.reach.calibrate`'s; every file, the manifest included, is written by
:mod:`bayesbrt_cli.formats.bank`; Ctrl-C is :class:`~bayesbrt_cli.processes.GracefulInterrupt`'s.

With J > 1 sub-horizons (``reach.sub_horizons_s``) an entry is a schedule, one box per
sub-horizon, and the bank is solved as a tree (:func:`~bayesbrt_cli.reach.plan.plan_tasks`):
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

import dataclasses
import time
from pathlib import Path

import numpy as np

from bayesbrt_cli.adapters import bank_spec
from bayesbrt_cli.config import Config
from bayesbrt_cli.errors import ConfigError
from bayesbrt_cli.formats.bank import (
    BuildRun,
    BuildSummary,
    Identity,
    bank_manifest,
    calibration_record,
    closure_records,
    closure_rewriter,
    entry_loader,
    entry_values_loader,
    kept_entries,
    kept_references,
    refuse_other_config,
    remove_level_field,
    store_entries,
    store_reference,
    write_index,
    write_manifest,
)
from bayesbrt_cli.formats.files import (
    ORACLE_BANK_FOLDER,
    folder_lock,
    refuse_foreign_output,
    remove_leftovers,
)
from bayesbrt_cli.formats.keys import bank_config_hash
from bayesbrt_cli.processes import (
    GracefulInterrupt,
    available_memory,
    cap_workers,
    check_backend,
    check_workers,
    free_disk,
    run_in_workers,
)
from bayesbrt_cli.reach.calibrate import calibrate_entries, reference_sample
from bayesbrt_cli.reach.lattice import (
    check_monotonicity,
    lattice_entries,
    mirror_sources,
    monotone_closure,
    stored_count,
)
from bayesbrt_cli.reach.levels import reference_grid
from bayesbrt_cli.reach.plan import (
    BYTES_PER_POINT,
    MEMORY_HEADROOM,
    BuildSpec,
    plan_build,
    solve_reference,
    solve_task,
    solve_task_list,
)
from bayesbrt_cli.reach.plan import build_estimate as spec_estimate


def build_estimate(
    cfg: Config, workers: int = 1, available: int | None = None, solved_here: bool = True
) -> dict:
    """What a build of ``cfg`` needs, from the config alone (nothing is allocated): memory
    per phase, disk and time steps (:func:`~bayesbrt_cli.reach.plan.build_estimate` of its
    spec, which gives the rules)."""
    return spec_estimate(bank_spec(cfg), workers, available, solved_here)


def _gib(n_bytes: float) -> str:
    """Bytes in words: GiB, MiB or B."""
    if n_bytes >= 2**30:
        return f"{n_bytes / 2**30:.3g} GiB"
    return f"{n_bytes / 2**20:.3g} MiB" if n_bytes >= 2**20 else f"{int(n_bytes)} B"


def _refuse_impossible(
    cfg: Config, spec: BuildSpec, out: Path, workers: int, solved_here: bool = True
) -> dict:
    """The build's estimate (:func:`build_estimate`), after refusing (ConfigError, before
    anything is allocated or written) a build whose peak memory exceeds what the machine
    has available, whose bank would not fit on the disk, or whose solver would take more
    than ``reach.max_time_steps`` steps."""
    r = cfg.reach
    available, source = available_memory()
    est = spec_estimate(spec, workers, available, solved_here)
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
    free = free_disk(out)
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
) -> BuildSummary:
    """Build (or finish building) the bank; returns its summary (the manifest in it).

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
    spec = bank_spec(cfg)
    if scheduler is None:  # a remote cluster's size is its own
        workers = cap_workers(
            workers, stored_count(spec.lattice)[1], "--workers", ("entry", "entries")
        )
    out = Path(out)
    refuse_foreign_output(out, "build-bank")  # another stage's folder, before reading it
    refuse_other_config(out, cfg, entries_decide=True)
    estimate = _refuse_impossible(cfg, spec, out, workers, solved_here=scheduler is None)
    if spec.lattice.n_sub > 1:
        # the paper's oracle is one box over T: a sub-horizon bank's far lattices need not
        # hold it, so the bank carries the one-box bank of its nearest lattice (same grid,
        # vehicle and solver), built first so that the main manifest, written last, marks
        # both complete
        out.mkdir(parents=True, exist_ok=True)
        build_bank(
            one_box_config(cfg), out / ORACLE_BANK_FOLDER, workers, progress, backend, scheduler
        )
    with folder_lock(out, "build-bank"), GracefulInterrupt() as interrupt:
        remove_leftovers(out, ("entries", "reference"))  # of an interrupted build
        manifest = _build(
            cfg, spec, out, workers, progress, estimate, interrupt, backend, scheduler
        )
    return BuildSummary.from_manifest(out, manifest)


def _build(
    cfg: Config,
    spec: BuildSpec,
    out: Path,
    workers: int,
    progress: bool,
    estimate: dict,
    interrupt: GracefulInterrupt,
    backend: str,
    scheduler: str | None,
) -> dict:
    """Solve what is missing, close and check the lattice, calibrate, write the index and
    then the manifest; returns the manifest."""
    from tqdm.auto import tqdm

    entries = out / "entries"
    entries.mkdir(parents=True, exist_ok=True)
    problem, lattice, storage = spec.problem, spec.lattice, spec.storage
    boxes, a_levels, w_levels = lattice_entries(lattice)  # (E, 4), or (E, J, 4) schedules
    sources = mirror_sources(boxes, lattice.mirror)
    stored = [k for k in range(len(boxes)) if sources[k] < 0]
    kept = kept_entries(
        out, bank_config_hash(cfg), stored, problem.grid.shape, storage, interrupt.check
    )
    identity, done, legacy = kept.identity, kept.done, bool(kept.legacy_sha)
    todo = [k for k in stored if k not in done]
    plan = plan_build(lattice, todo, estimate, workers, backend == "dask")
    sample = reference_sample(sources, spec.calibration.entries)
    ref_shape = reference_grid(
        problem.grid, spec.calibration.psi_factor, spec.calibration.pxy_factor
    ).shape
    references: dict[int, Path] = {}
    if plan.pooled and estimate.get("references_with_entries"):
        # the calibration's missing references first in the same queue (the longest tasks
        # first: no core idles at the end); the calibration then finds them kept
        paths, kept_refs = kept_references(out, sample, ref_shape, identity, legacy)
        references = {k: path for k, path in paths.items() if kept_refs[k] is None}
        del kept_refs  # the kept references are read again by the calibration
    t0 = time.perf_counter()
    with tqdm(
        total=len(stored), initial=len(done), desc="build-bank", unit="BRT", disable=not progress
    ) as bar:
        if references:  # the bar stands still while the workers start on them
            bar.set_postfix_str(f"references 0/{len(references)} (solved first)")
        if plan.pooled:
            # the workers solve (each exits if this process dies); this process writes
            calls = [(solve_reference, (spec, boxes, k)) for k in references]
            calls += [(solve_task_list, (spec, boxes, task, plan.sizes)) for task in plan.tasks]
            results = run_in_workers(calls, workers, backend, scheduler)
        else:
            poll = interrupt.check if interrupt.installed else None
            results = (
                solved
                for task in plan.tasks
                for solved in solve_task(spec, boxes, task, plan.sizes, poll, interrupt.run)
            )
        arrived = 0
        for solved in results:
            interrupt.check()  # a KeyboardInterrupt dropped in a gc callback is raised here
            if isinstance(solved, tuple):  # a reference: (entry, values); a batch: a list
                store_reference(references[solved[0]], solved[1], identity, interrupt)
                arrived += 1
                bar.set_postfix_str(f"references {arrived}/{len(references)}")
                continue
            for rec in store_entries(entries, solved, identity, interrupt):
                done[rec["entry"]] = rec
            bar.update(len(solved))
    run = BuildRun(
        time.perf_counter() - t0, len(stored) - len(todo), kept.rebuilt, len(todo), plan,
        len(references),
    )  # fmt: skip
    load = entry_loader(entries, sources)
    changed = monotone_closure(
        boxes, a_levels, w_levels, load, closure_rewriter(entries, interrupt), storage,
        sources, interrupt.check,
    )  # fmt: skip
    closure, records = closure_records(entries, sources, changed)
    write_index(out, boxes, sources, records, identity)
    checks = (
        closure,
        check_monotonicity(boxes, 0.1, load, a_levels, w_levels, storage, interrupt.check),
    )
    calibration = _calibrate(
        spec, out, boxes, sources, sample, ref_shape, identity, interrupt, legacy,
        progress, workers, estimate["reference_workers"], backend, scheduler,
    )  # fmt: skip
    manifest = bank_manifest(
        cfg, identity, problem, lattice, records, stored, run, estimate, kept.messages,
        checks, calibration, entries,
    )  # fmt: skip
    interrupt.check()
    write_manifest(out, manifest)
    return manifest


def _calibrate(
    spec: BuildSpec,
    out: Path,
    boxes: np.ndarray,
    sources: np.ndarray,
    sample: list[int],
    ref_shape: tuple[int, ...],
    identity: Identity,
    interrupt: GracefulInterrupt,
    legacy: bool,
    progress: bool,
    workers: int,
    reference_workers: int,
    backend: str,
    scheduler: str | None,
) -> dict:
    """The manifest's calibration: sampled entries against WENO5 + TVD-RK3 references on a
    grid with psi refined ``reference_psi_factor`` times (:func:`~bayesbrt_cli.reach.calibrate.calibrate_entries`),
    the level field written where it beats the scalar delta. References are kept under
    ``reference/`` with their sidecars (a rerun reuses those of this bank); with
    ``reference_workers`` > 1 (the estimate's: at most ``workers``, as many as this
    machine's memory holds) the missing ones are solved in that many of the build's
    workers, with the dask backend on its cluster, and written here as they arrive;
    references that the build solved in its queue with the entries are found kept."""
    from tqdm.auto import tqdm

    t0 = time.perf_counter()
    remove_level_field(out)  # never left from another calibration
    paths, kept = kept_references(out, sample, ref_shape, identity, legacy)
    load = entry_values_loader(out / "entries", sources, spec.storage)
    missing = [k for k in sample if kept[k] is None]
    # on a cluster even one reference is solved there: this machine's estimate excludes it
    if missing and (backend == "dask" or (len(missing) > 1 and reference_workers > 1)):
        calls = [(solve_reference, (spec, boxes, k)) for k in missing]
        n_jobs = workers if backend == "dask" else reference_workers
        solved = run_in_workers(calls, n_jobs, backend, scheduler)
    else:
        poll = interrupt.check if interrupt.installed else None
        solved = (solve_reference(spec, boxes, k, poll, interrupt.run) for k in missing)
    for k, reference in tqdm(
        solved, total=len(missing), desc="references", unit="reference", disable=not progress
    ):
        interrupt.check()
        store_reference(paths[k], reference, identity, interrupt)
        kept[k] = reference
    calibration = None
    if sample:
        calibration = calibrate_entries(
            sample, kept, load, boxes, spec.problem.grid, spec.problem.footprints,
            spec.calibration, interrupt.check,
        )  # fmt: skip
    return calibration_record(
        out, calibration, spec.calibration, identity, interrupt, time.perf_counter() - t0
    )
