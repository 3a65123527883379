"""The replay stage: every recorded interaction through every monitor, in parallel.

One interaction is replayed by :func:`replay_interaction` (pure given its arrays and the
bank): the monitors' human boxes come from :func:`bayesbrt_cli.human.monitors.monitor_trace`,
each box is rounded outward to a bank entry, and V and the (px, py) slice area are read at
the recorded relative state. A monitor whose BRT contains the state (V <= level, the
level being the bank's calibrated field at the state, or a given constant) is
breached at that step and its replay stops there; the others go on. The boxes do not
depend on the BRT, so the trace is computed once for all steps and cut per monitor.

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

import dataclasses
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from bayesbrt_cli.config import Config
from bayesbrt_cli.errors import (
    InputError,
    NothingUsableError,
    UsageError,
)
from bayesbrt_cli.formats.bank import Bank, check_sub_horizons, load_bank
from bayesbrt_cli.formats.files import (
    current_generation,
    folder_lock,
    link_or_copy,
    publish_generation,
    refuse_foreign_output,
    remove_leftovers,
    sha256_file,
    stage_generation,
    verify_generation,
    write_atomic,
    write_parquet,
)
from bayesbrt_cli.formats.ingest import (
    InteractionData,
    ingest_generation,
    load_interactions,
    pair_trajectory,
    read_interaction_data,
)
from bayesbrt_cli.formats.keys import replay_config_hash, replay_run_key
from bayesbrt_cli.formats.replay import (
    BOX_COLUMNS,
    PUBLISHED_NAMES,
    REPLAY_FORMAT,
    SKIPPED_SCHEMA,
    STATE_COLUMNS,
    STEPS_SCHEMA,
    added_result_columns,
    owned,
    replay_manifest,
    results_schema,
    table_metadata,
    write_manifest,
    write_table,
)
from bayesbrt_cli.processes import cap_workers, check_backend, run_in_workers
from bayesbrt_cli.report.metrics import (
    MonitorSteps,
    overconservatism_pct,
    result_columns,
    sub_box_misses,
)
from bayesbrt_cli.vocab import (
    ORACLE_MONITOR,
    REFERENCE_MONITOR,
    Backend,
    RouteSource,
    monitor_names,
)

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
# one interaction
# ---------------------------------------------------------------------------------------


def _skip_reason(data: InteractionData, horizon_steps: int) -> str | None:
    frame_ids = data.frames["frame_id"]
    if frame_ids.size == 0:
        return "no frames"
    if np.any(np.diff(frame_ids) != 1):
        return "frames are not consecutive"
    if frame_ids.size < 2 * horizon_steps + 1:
        return (
            f"too short: {frame_ids.size} frames, {2 * horizon_steps + 1} needed for "
            f"T of history and T of future"
        )
    for name, values in data.frames.items():
        if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
            return f"non-finite {name}"
    return None


def interaction_trace(
    data: InteractionData, cfg: Config, monitors: tuple[str, ...], period_s: float
):
    """The monitors' trace; with ``human.route_source = "map"`` the model monitors keep
    one belief per route hypothesis slot and guard against the union of their boxes (the
    worst case over the routes the map allows); beliefs and kept counts are those of slot
    0. The slots share one game per frame: only the human's own rewards depend on the
    route (:func:`bayesbrt_cli.human.game.game`)."""
    from bayesbrt_cli.adapters import (
        cached_human_model,
        monitor_settings,
        needs_oracle_controls,
        oracle_controls,
        route_paths,
    )
    from bayesbrt_cli.human.monitors import monitor_trace

    traj = pair_trajectory(data, period_s)
    model, settings = cached_human_model(cfg, period_s), monitor_settings(cfg)
    oracle = oracle_controls(traj, cfg) if needs_oracle_controls(monitors) else None
    if cfg.human.route_source != RouteSource.MAP:  # the recorded route: an upper bound
        return monitor_trace(traj, model, settings, monitors, oracle)
    # without a map (no hypotheses) every frame takes route_hypothesis_paths' heading line
    slots = route_paths(data, cfg)
    # 1, 2 or 4 slots (the last one repeated: the union is the same): few shapes compile
    slots += slots[-1:] * ((len(slots) if len(slots) <= 2 else 4) - len(slots))
    paths = slots[0] if len(slots) == 1 else np.stack(slots)
    return monitor_trace(
        dataclasses.replace(traj, human_local_paths=paths), model, settings, monitors, oracle
    )


def bank_schedules(bank: Bank) -> np.ndarray:
    """(E, J, 4) each entry's box per sub-horizon (a bank of one sub-horizon: its boxes)."""
    schedules = getattr(bank, "schedules", None)
    return np.asarray(bank.boxes)[:, None, :] if schedules is None else np.asarray(schedules)


def _steps_table(parts: list[dict]) -> pa.Table:
    """The step records (STEPS_SCHEMA) of one interaction from each monitor's columns:
    numpy arrays (``belief`` (n, C)), or the row count n for a column the monitor does
    not have (``belief`` and ``n_candidates_kept`` of full and least_conservative: null
    rows). Built in Arrow directly: a pandas frame per monitor, and its list column of
    per-step arrays, cost more than the rest of the interaction's records."""

    def column(values, type_) -> pa.Array:
        if isinstance(values, int):
            return pa.nulls(values, type_)
        if pa.types.is_list(type_):  # (n, C) rows: one list of C per step
            values = np.asarray(values, dtype=np.float64)
            offsets = np.arange(values.shape[0] + 1, dtype=np.int32) * values.shape[1]
            return pa.ListArray.from_arrays(offsets, values.ravel(), type=type_)
        return pa.array(values, type_)

    columns = {
        f.name: pa.chunked_array([column(part[f.name], f.type) for part in parts], f.type)
        for f in STEPS_SCHEMA
    }
    return pa.Table.from_pydict(columns, schema=STEPS_SCHEMA)


def replay_interaction(
    data: InteractionData, bank: Bank, cfg: Config, monitors: tuple[str, ...], level: Level
) -> tuple[pa.Table | None, pd.DataFrame | None, str | None]:
    """Replay one interaction at ``level`` (the bank's calibrated one, or a constant).
    Returns (step records (an Arrow table of STEPS_SCHEMA), result rows, None), or (None,
    None, reason) when it cannot be replayed. A monitor's result row holds every
    registered per-interaction quantity of its :class:`~bayesbrt_cli.report.metrics.MonitorSteps`
    (:func:`~bayesbrt_cli.report.metrics.result_columns`)."""

    from bayesbrt_cli.adapters import horizon_steps as steps_of_horizon

    period_s = cfg.ingest.frame_period_s
    horizon_steps = steps_of_horizon(cfg, period_s)  # the monitors' H, one rule
    reason = _skip_reason(data, horizon_steps)
    if reason is not None:
        return None, None, reason
    # the oracle scores the others; full is the paired reference
    wanted = tuple(dict.fromkeys((*monitors, ORACLE_MONITOR, REFERENCE_MONITOR)))
    trace = interaction_trace(data, cfg, wanted, period_s)
    frames = trace.frames
    n_steps = int(frames.size)
    if n_steps == 0:
        return None, None, "too short for T of history and T of future"
    f = data.frames
    states = np.stack([f[c][frames] for c in STATE_COLUMNS], axis=1)  # (S, 5)
    level_at_states = level.at(bank.grid, states)  # (S,) m

    n_sub = check_sub_horizons(bank, trace.boundaries_s)

    def lookup(m: str) -> np.ndarray:
        """The entry of monitor m's boxes: one per sub-horizon on a sub-horizon bank."""
        return bank.lookup_many(trace.sub_boxes[m] if n_sub > 1 else trace.boxes[m])

    entries = {m: lookup(m) for m in wanted}
    # the paper's oracle: its one box over T, read from the bank's one-box bank (this
    # bank for J = 1); the time-varying oracle, its box per sub-horizon, is a second
    # reference (the same entry for J = 1)
    paper = bank.paper_oracle
    entries[ORACLE_MONITOR] = paper.lookup_many(trace.boxes[ORACLE_MONITOR])
    tv_entries = lookup(ORACLE_MONITOR)
    # every (entry, step) slice any monitor needs, its area computed once; the level's
    # planes once per step for all monitors (the oracle's own, from its bank, apart)
    level_planes = level.planes(bank.grid, states[:, 3], states[:, 4])
    pairs = np.unique(
        np.concatenate(
            [
                e.astype(np.int64) * n_steps + np.arange(n_steps)
                for m, e in (*entries.items(), ("tv", tv_entries))
                if paper is bank or m != ORACLE_MONITOR
            ]
        )
    )
    pair_area = np.empty(pairs.shape[0])
    for e in np.unique(pairs // n_steps):
        at = np.flatnonzero(pairs // n_steps == e)
        steps = pairs[at] % n_steps
        planes = level_planes if np.ndim(level_planes) == 0 else level_planes[:, :, steps]
        pair_area[at] = bank.areas(int(e), states[steps, 2:], planes)

    def areas_of(e_m: np.ndarray) -> np.ndarray:
        return pair_area[
            np.searchsorted(pairs, e_m.astype(np.int64) * n_steps + np.arange(n_steps))
        ]

    def oracle_areas(e_m: np.ndarray) -> np.ndarray:
        out = np.empty(n_steps)
        for e in np.unique(e_m):
            rows = np.flatnonzero(e_m == e)
            planes = level_planes if np.ndim(level_planes) == 0 else level_planes[:, :, rows]
            out[rows] = paper.areas(int(e), states[rows, 2:], planes)
        return out

    def evaluate(m: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        e_m, source = entries[m], paper if m == ORACLE_MONITOR else bank
        values = np.empty(n_steps)
        for e in np.unique(e_m):
            rows = np.flatnonzero(e_m == e)
            values[rows] = source.value_at(int(e), states[rows])
        apart = source is not bank
        return e_m, values, oracle_areas(e_m) if apart else areas_of(e_m)

    evaluated = {m: evaluate(m) for m in wanted}
    lc_areas = evaluated[ORACLE_MONITOR][2]
    tv_areas = areas_of(tv_entries)
    # the time-varying oracle against the paper's: <= 0 where the bank is monotone
    tv_over = overconservatism_pct(tv_areas, lc_areas)
    # what the driver did, per sub-horizon: what each sub-horizon's box must contain
    oracle_sub = trace.sub_boxes[ORACLE_MONITOR]

    full_inside = evaluated[REFERENCE_MONITOR][1] <= level_at_states
    full_breach = int(np.argmax(full_inside)) if full_inside.any() else None
    full_over = overconservatism_pct(evaluated[REFERENCE_MONITOR][2], lc_areas)
    time_s = f["time_s"][frames]
    columns = result_columns()
    step_parts, result_rows = [], []
    for m in monitors:
        entries, values, areas = evaluated[m]
        # the entry's box on each sub-horizon, and the box the monitor asked for before
        # rounding to the lattice, against the oracle's box on the same sub-horizon
        source = paper if m == ORACLE_MONITOR else bank
        # the one-box oracle's entries hold their box on every sub-horizon
        entry_sub = np.broadcast_to(bank_schedules(source)[entries], (n_steps, n_sub, 4))
        steps = MonitorSteps(
            monitor=m,
            time_s=time_s,
            states=states,
            boxes=trace.boxes[m],
            inside=values <= level_at_states,
            area_m2=areas,
            overconservatism_pct=overconservatism_pct(areas, lc_areas),
            reference_overconservatism_pct=full_over,
            reference_breach_step=full_breach,
            tv_oracle_area_m2=tv_areas,
            tv_oracle_overconservatism_pct=tv_over,
            box_miss_by_sub_horizon=sub_box_misses(entry_sub, oracle_sub),  # (S, J)
            box_miss_requested_by_sub_horizon=sub_box_misses(trace.sub_boxes[m], oracle_sub),
        )
        n_kept_steps, sl = steps.n_steps, steps.replayed
        belief = trace.beliefs.get(m)
        kept = trace.n_kept.get(m)
        boxes_m, entry_boxes = trace.boxes[m][sl], source.boxes[entries[sl]]
        step_parts.append(
            {
                "interaction_id": np.full(n_kept_steps, data.interaction_id, dtype=object),
                "scenario": np.full(n_kept_steps, data.scenario, dtype=object),
                "step": np.arange(n_kept_steps, dtype=np.int32),
                "frame_id": f["frame_id"][frames][sl],
                "time_s": time_s[sl],
                "monitor": np.full(n_kept_steps, m, dtype=object),
                **{c: states[sl, j] for j, c in enumerate(STATE_COLUMNS)},
                **{c: boxes_m[:, j] for j, c in enumerate(BOX_COLUMNS)},
                "entry": entries[sl],
                **{f"entry_{c}": entry_boxes[:, j] for j, c in enumerate(BOX_COLUMNS)},
                "value": values[sl],
                "level_m": level_at_states[sl],
                "area_m2": areas[sl],
                "inside": steps.inside[sl],
                "box_miss": steps.box_miss[sl],
                "box_miss_requested": steps.box_miss_requested[sl],
                "tv_oracle_area_m2": tv_areas[sl],
                "belief": belief[sl] if belief is not None else n_kept_steps,
                "n_candidates_kept": kept[sl] if kept is not None else n_kept_steps,
            }
        )
        # one row per monitor: every registered per-interaction quantity of its steps
        result_rows.append(
            {"interaction_id": data.interaction_id, "scenario": data.scenario, "monitor": m}
            | {c.name: c.value(steps) for c in columns}
        )
    return (
        _steps_table(step_parts),
        pd.DataFrame(result_rows, columns=results_schema().names),
        None,
    )


# ---------------------------------------------------------------------------------------
# inputs
# ---------------------------------------------------------------------------------------


# ---------------------------------------------------------------------------------------
# shards
# ---------------------------------------------------------------------------------------


def _metadata(run_key: str, cfg: Config, bank_hash: str) -> dict[bytes, bytes]:
    from bayesbrt_cli.adapters import monitor_settings
    from bayesbrt_cli.human.monitors import belief_labels

    labels = belief_labels(monitor_settings(cfg))
    return table_metadata(run_key, replay_config_hash(cfg), bank_hash, labels)


_SHARD_FILE = re.compile(r"^\d{5}\.((steps|results|skipped)\.parquet|json)$")  # under shards/


def _shard_paths(out: Path, k: int) -> dict[str, Path]:
    """A shard's cached files under ``OUT/shards/`` (the resumable part of a replay)."""
    return {
        "steps": out / "shards" / f"{k:05d}.steps.parquet",
        "results": out / "shards" / f"{k:05d}.results.parquet",
        "skipped": out / "shards" / f"{k:05d}.skipped.parquet",
    }


def _checksum_path(out: Path, k: int) -> Path:
    """A shard's checksums (``shards/NNNNN.json``): its run key and the SHA-256 of each of
    its three files, written after them."""
    return out / "shards" / f"{k:05d}.json"


def _shard_done(out: Path, k: int, run_key: str) -> bool | None:
    """True: finished with this key and its files verify; False: absent, unfinished (no
    checksums yet) or of another key; None: unreadable, or a file whose checksum differs
    from the one written with it (edited since: recomputed, never trusted)."""
    paths = _shard_paths(out, k)
    if not all(p.exists() for p in paths.values()):
        return False
    try:
        keys = {pq.read_schema(p).metadata.get(b"run_key", b"").decode() for p in paths.values()}
        for p in paths.values():
            pq.ParquetFile(p).metadata  # noqa: B018  (footer readable)
    except (OSError, pa.ArrowException, AttributeError):
        return None
    if keys != {run_key}:
        return False
    try:
        sums = json.loads(_checksum_path(out, k).read_text(encoding="utf-8"))
    except FileNotFoundError:
        return False  # killed before its checksums were written
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not isinstance(sums, dict) or sums.get("run_key") != run_key:
        return None
    try:
        verified = all(
            sums.get("sha256", {}).get(name) == sha256_file(p) for name, p in paths.items()
        )
    except (OSError, AttributeError):
        return None
    return True if verified else None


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
    """Replay one shard and write its three files atomically (results last); ``level_m``
    a constant level, or ``None`` for the bank's calibrated one."""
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
    paths = _shard_paths(Path(out), k)
    meta = _metadata(run_key, cfg, bank.manifest["config_hash"])
    steps_table = pa.concat_tables(steps).combine_chunks() if steps else STEPS_SCHEMA.empty_table()
    write_parquet(paths["steps"], steps_table, meta)
    write_table(
        paths["skipped"], pd.DataFrame(skipped, columns=SKIPPED_SCHEMA.names), SKIPPED_SCHEMA, meta
    )
    schema = results_schema()
    write_table(
        paths["results"],
        pd.concat(results, ignore_index=True) if results else schema.empty_table().to_pandas(),
        schema,
        meta,
    )
    sums = {"run_key": run_key, "sha256": {n: sha256_file(p) for n, p in paths.items()}}
    text = json.dumps(sums, indent=1) + "\n"
    write_atomic(_checksum_path(Path(out), k), lambda p: p.write_text(text, encoding="utf-8"))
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
        REPLAY_FORMAT,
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
    states = [_shard_done(out, k, key) for k, key in enumerate(keys)]
    todo = [k for k, s in enumerate(states) if s is not True]
    n_corrupt = sum(s is None for s in states)
    messages = []
    if n_corrupt:  # a warning even with --quiet: what was on disk was not what replay wrote
        bad = [
            str(_shard_paths(out, k)["results"].parent / f"{k:05d}.*")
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
        [pd.read_parquet(_shard_paths(out, k)["results"]) for k in range(len(cuts))],
        ignore_index=True,
    )
    skipped = pd.concat(
        [pd.read_parquet(_shard_paths(out, k)["skipped"]) for k in range(len(cuts))],
        ignore_index=True,
    )
    # the shards of an earlier, larger selection go; only this stage's own shard files
    wanted = {
        p.name
        for k in range(len(cuts))
        for p in (*_shard_paths(out, k).values(), _checksum_path(out, k))
    }
    for f in (out / "shards").iterdir():
        if _SHARD_FILE.match(f.name) and f.name not in wanted:
            f.unlink()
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


def _steps_checksum(out: Path, k: int) -> str:
    """The SHA-256 of shard ``k``'s steps file, as its checksums record it (hashed again
    where they cannot be read)."""
    try:
        return str(
            json.loads(_checksum_path(out, k).read_text(encoding="utf-8"))["sha256"]["steps"]
        )
    except (OSError, ValueError, KeyError, TypeError):
        return sha256_file(_shard_paths(out, k)["steps"])


def _publish(out: Path, cfg: Config, bank: Bank, cuts, results, skipped, manifest: dict) -> None:
    """Stage the combined tables, the manifest and links to the shards' steps files, then
    publish them as the new generation of ``out`` in one switch, sealed with every file's
    checksum (the steps files' from the shards' checksums, verified at this run's start)."""
    checksums = {}
    with stage_generation(out) as staged:
        (staged / "steps").mkdir()
        for k in range(len(cuts)):
            link_or_copy(_shard_paths(out, k)["steps"], staged / "steps" / f"{k:05d}.parquet")
            checksums[f"steps/{k:05d}.parquet"] = _steps_checksum(out, k)
        meta = _metadata("combined", cfg, bank.manifest["config_hash"])
        write_table(staged / "results.parquet", results, results_schema(), meta)
        write_table(staged / "skipped.parquet", skipped, SKIPPED_SCHEMA, meta)
        write_manifest(staged / "manifest.json", manifest)
        publish_generation(out, staged, PUBLISHED_NAMES, owned, checksums=checksums)
