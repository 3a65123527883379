"""The replay stage: every recorded interaction through every monitor, in parallel.

One interaction is evaluated by :func:`bayesbrt_cli.evaluate.replay_interaction` (the
monitors' boxes, the bank's look-ups, the step records and the registered metrics'
result columns); this module orchestrates: options, the lock, shards, the worker pool,
resuming and publishing.

The driver (:func:`replay`) cuts the selected interactions, sorted by id, into fixed
shards of ``replay.interactions_per_shard``; a shard is the unit of parallelism and of
resuming. Its step records and result rows are written atomically and carry a key of
everything they depend on; a rerun skips shards whose files are present, readable and
keyed alike and whose checksums (``shards/NNNNN.json``, written last) verify; a shard
that is unreadable or fails its checksum (edited since it was written) is recomputed,
with a warning on stderr, counted in the manifest. The shard cut does not depend on
``--workers`` or the backend, and each interaction is computed on its own, so results are
identical whatever runs them.

Before any work the inputs and the output folder are checked: an output folder of
another stage, or inside one, is refused (exit 2); an ``interactions.parquet`` (or its
sibling tables) that is not the one its ingest published with the others, such as one
copied from another ingest, is refused (exit 1) by the generation's checksums or, where
the folder has none, by the ingest report's interaction count.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd

from bayesbrt_cli.config import Config
from bayesbrt_cli.errors import InputError, NothingUsableError, UsageError
from bayesbrt_cli.evaluate import replay_interaction
from bayesbrt_cli.formats.bank import Bank, load_bank
from bayesbrt_cli.formats.files import (
    current_generation,
    folder_lock,
    link_or_copy,
    publish_generation,
    refuse_foreign_output,
    remove_leftovers,
    stage_generation,
    verify_generation,
)
from bayesbrt_cli.formats.ingest import (
    InteractionData,
    ingest_generation,
    load_interactions,
    read_interaction_data,
)
from bayesbrt_cli.formats.keys import replay_config_hash, replay_run_key
from bayesbrt_cli.formats.replay import (
    PUBLISHED_NAMES,
    SKIPPED_SCHEMA,
    added_result_columns,
    owned,
    remove_other_shards,
    replay_manifest,
    results_schema,
    shard_done,
    shard_paths,
    shard_steps_checksum,
    table_metadata,
    write_manifest,
    write_shard,
    write_table,
)
from bayesbrt_cli.formats.replay import VERSION as REPLAY_VERSION
from bayesbrt_cli.processes import cap_workers, check_backend, run_in_workers
from bayesbrt_cli.vocab import ORACLE_MONITOR, Backend, monitor_names

if TYPE_CHECKING:  # the Level module imports JAX; replay loads it only when it runs
    from bayesbrt_cli.reach.levels import Level


def enable_compilation_cache() -> None:
    """Persist XLA programs across processes (each replay worker would otherwise compile
    the human model again): $BAYESBRT_JAX_CACHE or ~/.cache/bayesbrt/jax."""
    import jax

    folder = os.environ.get("BAYESBRT_JAX_CACHE") or str(
        Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "bayesbrt" / "jax"
    )
    try:
        Path(folder).mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    except OSError:  # an unwritable home: compile in every process, nothing lost
        pass


# ---------------------------------------------------------------------------------------
# shards
# ---------------------------------------------------------------------------------------


def _metadata(run_key: str, cfg: Config, bank_hash: str) -> dict[bytes, bytes]:
    from bayesbrt_cli.adapters import monitor_settings
    from bayesbrt_cli.human.monitors import belief_labels

    labels = belief_labels(monitor_settings(cfg))
    return table_metadata(run_key, replay_config_hash(cfg), bank_hash, labels)


_BANKS: dict[str, Bank] = {}  # per worker process: each bank opened once


def _worker_bank(folder: str) -> Bank:
    if folder not in _BANKS:
        _BANKS[folder] = load_bank(folder)
    return _BANKS[folder]


def _run_shard(
    k: int,
    shard: list[InteractionData],
    bank_folder: str,
    cfg: Config,
    monitors: tuple[str, ...],
    level_m: float | None,
    out: str,
    run_key: str,
) -> dict:
    """Replay one shard and write its files (:func:`~bayesbrt_cli.formats.replay.write_shard`);
    ``level_m`` a constant level, or ``None`` for the bank's calibrated one."""
    enable_compilation_cache()
    bank = _worker_bank(bank_folder)
    level = bank.level if level_m is None else _constant_level(level_m)
    steps, results, skipped = [], [], []
    for data in shard:
        s, r, reason = replay_interaction(data, bank, cfg, monitors, level)
        if reason is not None:
            skipped.append(
                {"interaction_id": data.interaction_id, "scenario": data.scenario, "reason": reason}
            )
        else:
            steps.append(s)
            results.append(r)
    meta = _metadata(run_key, cfg, bank.manifest["config_hash"])
    write_shard(Path(out), k, steps, results, skipped, meta, run_key)
    return {"shard": k, "replayed": len(results), "skipped": len(skipped)}


@dataclass(frozen=True)
class ReplaySummary:
    out: Path
    n_interactions: int
    n_replayed: int
    n_skipped: int
    n_shards: int
    n_shards_reused: int
    n_shards_rebuilt_corrupt: int
    violations: dict[str, int]
    seconds: float


def _constant_level(level_m: float) -> Level:
    from bayesbrt_cli.reach.levels import Level  # imports JAX: not at module level

    return Level.constant(level_m)


def _run_key(cfg: Config, bank: Bank, monitors, level: Level, ids: list[str]) -> str:
    # a sub-horizon bank's one-box oracle bank's checksums too (none for one sub-horizon:
    # the bank is its own, and one-sub-horizon run keys stay as they were)
    oracle = bank.paper_oracle
    oracle_sha256 = None if oracle is bank else oracle.sha256
    return replay_run_key(
        cfg,
        bank.manifest["config_hash"],
        bank.sha256,
        oracle_sha256,
        monitors,
        level.key,
        ids,
        REPLAY_VERSION,
        added_columns=added_result_columns(),
    )


def _parallel_map(tasks, n_jobs: int, backend: str, scheduler: str | None, progress: bool):
    """Run the shard tasks (here, or in :func:`~bayesbrt_cli.processes.run_in_workers`'s
    pool); yields their summaries as they finish."""
    from tqdm import tqdm

    if scheduler is None:  # a remote cluster's size is its own
        n_jobs = cap_workers(n_jobs, len(tasks), "--workers", ("shard to run", "shards to run"))
    bar = tqdm(total=len(tasks), desc="replay", unit="shard", disable=not progress)
    try:
        if n_jobs == 1 and backend != Backend.DASK:
            done = (_run_shard(*task) for task in tasks)
        else:
            done = run_in_workers(
                [(_run_shard, task) for task in tasks], n_jobs, backend, scheduler
            )
        for summary in done:
            bar.update()
            yield summary
    finally:
        bar.close()


def replay(
    interactions_dir: str | Path,
    bank_dir: str | Path,
    out_dir: str | Path,
    cfg: Config,
    monitors: tuple[str, ...] | None = None,
    n_jobs: int = 1,
    backend: str = "loky",
    scheduler: str | None = None,
    limit: int | None = None,
    scenarios: tuple[str, ...] | None = None,
    level: float | None = None,
    progress: bool = True,
) -> ReplaySummary:
    """Replay the ingested interactions through the monitors; see the module docstring."""
    t0 = time.perf_counter()
    monitors = tuple(monitors or cfg.replay.monitors)
    known = monitor_names()
    unknown = [m for m in monitors if m not in known]
    if unknown or not monitors:
        raise UsageError(f"unknown monitor(s) {unknown!r}; known: {', '.join(known)}")
    check_backend(backend, scheduler)
    if n_jobs < 1:
        raise UsageError(f"--workers must be >= 1, got {n_jobs}")
    if limit is not None and limit < 1:
        raise UsageError(f"--limit must be >= 1, got {limit}")
    if level is not None and not (
        isinstance(level, int | float) and not isinstance(level, bool) and math.isfinite(level)
    ):
        raise UsageError(f"--level must be a finite number of metres, got {level!r}")
    interactions_dir, out = Path(interactions_dir), Path(out_dir)
    refuse_foreign_output(out, "replay")  # before any work; checked again under the lock
    source = ingest_generation(interactions_dir)
    sealed = verify_generation(source, INGEST_TABLES, shown=interactions_dir)
    rows, paths = load_interactions(source, cfg)
    bank = load_bank(bank_dir, cfg)
    level_m = None if level is None else float(level)  # None: the calibrated level
    if level_m is not None:
        v_lo, v_hi = bank.value_range()
        if not v_lo <= level_m <= v_hi:
            raise UsageError(
                f"--level {level_m:g} m lies outside the bank's values [{v_lo:.3g}, {v_hi:.3g}] m: "
                f"every set would be {'empty' if level_m < v_lo else 'the whole grid'}; "
                "give a level inside that range (0: the raw BRT)"
            )
    level = bank.level if level_m is None else _constant_level(level_m)

    n_rows = len(rows)
    if scenarios:
        missing = sorted(set(scenarios) - set(rows["scenario"]))
        if missing:
            raise UsageError(
                f"--scenarios {missing!r} not in {interactions_dir} "
                f"(has: {', '.join(sorted(set(rows['scenario'])))})"
            )
        rows = rows[rows["scenario"].isin(scenarios)]
    rows = rows.sort_values("interaction_id", kind="stable")
    if limit is not None:  # first `limit` per scenario, so every scenario is represented
        rows = rows.groupby("scenario", sort=True, group_keys=False).head(limit)
        rows = rows.sort_values("interaction_id", kind="stable")
    if rows.empty:
        raise NothingUsableError(f"{interactions_dir}: no interactions to replay")
    if not sealed:
        _check_ingest_report(source, interactions_dir, n_rows)

    with folder_lock(out, "replay"):
        return _replay_locked(
            out,
            source=source,
            rows=rows,
            paths=paths,
            bank=bank,
            cfg=cfg,
            monitors=monitors,
            level=level,
            level_m=level_m,
            n_jobs=n_jobs,
            backend=backend,
            scheduler=scheduler,
            progress=progress,
            t0=t0,
            interactions_dir=interactions_dir,
        )


# what replay reads of an ingest generation (the frames are read by interaction id)
INGEST_TABLES = (
    "interactions.parquet",
    "reference_paths.parquet",
    "route_hypotheses.parquet",
    "ingest_report.json",
)


def _check_ingest_report(source: Path, shown: Path, n_rows: int) -> None:
    """Where an ingest folder has no checksums (an older layout or a copy), its report
    must at least count the interactions its table holds: a table copied from another
    ingest is refused (InputError) instead of being replayed against this one's frames."""
    try:
        report = json.loads((source / "ingest_report.json").read_text(encoding="utf-8"))
        counted = report["totals"]["interactions"]
    except (OSError, ValueError, KeyError, TypeError):
        return  # no (readable) report: nothing to compare with
    if isinstance(counted, int) and counted != n_rows:
        raise InputError(
            str(shown / "interactions.parquet"),
            "rows",
            f"{n_rows} interaction(s), and the folder's ingest_report.json counts {counted}: "
            "the table is not the one this ingest wrote (copied from another?); rerun "
            "bayesbrt ingest into this folder",
        )


def _replay_locked(
    out: Path,
    *,
    source: Path,
    rows: pd.DataFrame,
    paths: pd.DataFrame,
    bank: Bank,
    cfg: Config,
    monitors: tuple[str, ...],
    level: Level,
    level_m: float | None,
    n_jobs: int,
    backend: str,
    scheduler: str | None,
    progress: bool,
    t0: float,
    interactions_dir: Path,
) -> ReplaySummary:
    """:func:`replay` while it holds the output folder's lock: the shards (resumable), then
    the combined tables published as one generation of ``out``."""
    remove_leftovers(out, ("shards",))
    (out / "shards").mkdir(exist_ok=True)
    ids = rows["interaction_id"].tolist()
    size = cfg.replay.interactions_per_shard
    cuts = [ids[i : i + size] for i in range(0, len(ids), size)]
    keys = [_run_key(cfg, bank, monitors, level, c) for c in cuts]
    states = [shard_done(out, k, key) for k, key in enumerate(keys)]
    todo = [k for k, s in enumerate(states) if s is not True]
    n_corrupt = sum(s is None for s in states)
    messages = []
    if n_corrupt:  # a warning even with --quiet: what was on disk was not what replay wrote
        bad = [
            str(shard_paths(out, k)["results"].parent / f"{k:05d}.*")
            for k, s in enumerate(states)
            if s is None
        ]
        messages.append(
            f"{n_corrupt} shard(s) unreadable or failing their checksums (changed since "
            f"they were written), recomputed: {', '.join(bad[:5])}"
            + (f" and {len(bad) - 5} more" if len(bad) > 5 else "")
        )
        print(f"replay: warning: {messages[-1]}", file=sys.stderr)

    if todo:
        todo_ids = [i for k in todo for i in cuts[k]]
        data = read_interaction_data(
            source, rows[rows["interaction_id"].isin(set(todo_ids))], paths
        )
        by_id = {d.interaction_id: d for d in data}
        tasks = [
            (
                k,
                [by_id[i] for i in cuts[k]],
                str(bank.folder.resolve()),
                cfg,
                monitors,
                level_m,
                str(out),
                keys[k],
            )
            for k in todo
        ]
        for _ in _parallel_map(tasks, n_jobs, backend, scheduler, progress):
            pass

    results = pd.concat(
        [pd.read_parquet(shard_paths(out, k)["results"]) for k in range(len(cuts))],
        ignore_index=True,
    )
    skipped = pd.concat(
        [pd.read_parquet(shard_paths(out, k)["skipped"]) for k in range(len(cuts))],
        ignore_index=True,
    )
    remove_other_shards(out, len(cuts))  # those of an earlier, larger selection
    violations = {m: int(results.loc[results["monitor"] == m, "violated"].sum()) for m in monitors}
    seconds = time.perf_counter() - t0
    manifest = replay_manifest(
        config_hash=replay_config_hash(cfg),
        config=cfg.to_dict(),
        interactions=interactions_dir,
        bank_folder=bank.folder,
        bank_config_hash=bank.manifest["config_hash"],
        level=level,
        monitors=monitors,
        oracle_monitor=ORACLE_MONITOR,
        n_interactions=len(ids),
        results=results,
        skipped=skipped,
        n_shards=len(cuts),
        n_shards_reused=len(cuts) - len(todo),
        n_shards_recomputed_damaged=n_corrupt,
        messages=messages,
        violations=violations,
        n_jobs=n_jobs,
        backend=backend,
        seconds=seconds,
    )
    had_output = current_generation(out) is not None or (out / "results.parquet").exists()
    if not results.empty or not had_output:
        _publish(out, cfg, bank, cuts, results, skipped, manifest)
    if results.empty:
        kept = "; the previous replay output is kept" if had_output else ""
        raise NothingUsableError(
            f"{interactions_dir}: none of {len(ids)} interaction(s) could be replayed "
            f"({', '.join(f'{k}: {v}' for k, v in manifest['skipped_reasons'].items())}){kept}"
        )
    return ReplaySummary(
        out=out,
        n_interactions=len(ids),
        n_replayed=manifest["n_replayed"],
        n_skipped=len(skipped),
        n_shards=len(cuts),
        n_shards_reused=len(cuts) - len(todo),
        n_shards_rebuilt_corrupt=n_corrupt,
        violations=violations,
        seconds=seconds,
    )


def _publish(out: Path, cfg: Config, bank: Bank, cuts, results, skipped, manifest: dict) -> None:
    """Stage the combined tables, the manifest and links to the shards' steps files, then
    publish them as the new generation of ``out`` in one switch, sealed with every file's
    checksum (the steps files' from the shards' checksums, verified at this run's start)."""
    checksums = {}
    with stage_generation(out) as staged:
        (staged / "steps").mkdir()
        for k in range(len(cuts)):
            link_or_copy(shard_paths(out, k)["steps"], staged / "steps" / f"{k:05d}.parquet")
            checksums[f"steps/{k:05d}.parquet"] = shard_steps_checksum(out, k)
        meta = _metadata("combined", cfg, bank.manifest["config_hash"])
        write_table(staged / "results.parquet", results, results_schema(), meta)
        write_table(staged / "skipped.parquet", skipped, SKIPPED_SCHEMA, meta)
        write_manifest(staged / "manifest.json", manifest)
        publish_generation(out, staged, PUBLISHED_NAMES, owned, checksums=checksums)
