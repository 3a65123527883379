"""The ``ingest`` stage: recordings (of the dataset layout ``[ingest] layout`` names:
:mod:`bayesbrt_cli.datasets`) -> pairwise interactions (Parquet).

Per file, :func:`~bayesbrt_cli.interaction.transform.process_file` reads, cleans, pairs
and tabulates (files in a process pool, or one file on threads). Every file's results are cached under
``OUT/_parts/`` keyed by the file's content, the map and the config hash, so an interrupted
or repeated ingest redoes only what changed. The tables are published as one generation
(:mod:`bayesbrt_cli.formats.files`): a reader of ``OUT`` sees the previous complete set or the new
complete set, never a mix, and a run that fails or finds nothing usable leaves the previous
set as it was.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from bayesbrt_cli import __version__, datasets
from bayesbrt_cli.config import Config
from bayesbrt_cli.datasets import discover_inputs, missing_map_warnings, recording_names
from bayesbrt_cli.errors import NothingUsableError, UsageError
from bayesbrt_cli.formats.files import (
    current_generation,
    folder_lock,
    publish_generation,
    remove_leftovers,
    sha256_file,
    stage_generation,
    write_json,
)
from bayesbrt_cli.formats.ingest import (
    FAILED_REPORT,
    FRAMES_SCHEMA,
    PARTS_FOLDER,
    PUBLISHED_NAMES,
    load_part,
    owned,
    part_key,
    save_part,
    table_metadata,
    write_parquet_parts,
    write_tables,
)
from bayesbrt_cli.formats.keys import ingest_config_hash
from bayesbrt_cli.interaction.transform import FileOutcome, process_file
from bayesbrt_cli.processes import owned_workers, thread_pool, worker_count, worker_pool

__all__ = ["IngestSummary", "ingest", "run_one_file"]

FILES = ("file", "files")  # the unit of ingest's work, as --workers' capping names it


@dataclass(frozen=True)
class IngestSummary:
    """What :func:`ingest` did; ``report`` is what ``ingest_report.json`` holds;
    ``messages``: one line per problem found (file, place, what)."""

    out_dir: Path
    report: dict
    messages: tuple[str, ...] = ()

    @property
    def n_interactions(self) -> int:
        return int(self.report["totals"]["interactions"])


# ---------------------------------------------------------------------------------------
# the stage
# ---------------------------------------------------------------------------------------


def _part_key(path: Path, map_path: Path | None, config_hash: str, recording: str = "") -> str:
    """The cache key of one file's part (:func:`~bayesbrt_cli.formats.ingest.part_key`),
    its map hashed once per process."""
    map_digest = None if map_path is None else _file_digest(map_path, map_path.stat().st_mtime_ns)
    return part_key(path, map_digest, config_hash, recording)


def _part_keys(
    files: list[Path], map_paths: list[Path | None], config_hash: str, recordings: list[str]
) -> list[str]:
    """:func:`_part_key` of every file, each map hashed once (before the threads), the files
    hashed by two threads (hashlib releases the GIL on large blocks: the hashing is ahead
    of all work)."""
    for m in set(map_paths) - {None}:
        _file_digest(m, m.stat().st_mtime_ns)
    with ThreadPoolExecutor(max_workers=2) as pool:
        return list(
            pool.map(lambda f, m, r: _part_key(f, m, config_hash, r), files, map_paths, recordings)
        )


def _save_part(part_dir: Path, outcome: FileOutcome, cfg: Config, threads: bool = True) -> dict:
    """Write one file's tables into its part folder, then its report last: the report marks
    the part finished. Its frames are streamed by row group into Parquet files that are
    never rewritten (each generation's ``frames.parquet/`` holds hard links to them);
    interactions and paths are small, cached as Arrow IPC and combined into Parquet at the
    end."""
    part_dir.mkdir(parents=True, exist_ok=True)
    frames_files = []
    if outcome.frames is not None:
        frames_files = write_parquet_parts(
            outcome.frames,
            FRAMES_SCHEMA,
            part_dir,
            f"part-{part_dir.name}",
            table_metadata(cfg, "frames"),
            threads=threads,
        )
    if isinstance(outcome.interactions, Future):  # computed in a thread meanwhile
        outcome.interactions = outcome.interactions.result()
    tables = {name: getattr(outcome, name) for name in ("interactions", "paths", "routes")}
    return save_part(part_dir, outcome.report, tables, frames_files)


def run_one_file(
    path: Path,
    cfg: Config,
    map_path: Path | None,
    out: Path,
    part_dir: Path | None = None,
    threads: bool = True,
    recording: str | None = None,
) -> tuple[Path, dict]:
    """Process and save one file into the output folder ``out``; returns its part folder
    and report. Without ``part_dir`` (nothing to reuse: see :func:`ingest`) the part's key
    is computed here, with ``threads`` in a thread while the file is processed (hashing a
    5 M-row file takes ~0.4 s). ``recording`` names the interactions (see
    :func:`~bayesbrt_cli.datasets.recording_names`; ``<scenario>/<file stem>`` when ``None``)."""
    recording = recording or f"{datasets.layout(cfg.ingest.layout).scenario(path)}/{path.stem}"
    key = None
    if part_dir is None:
        pool = thread_pool(threads, 1)
        key = pool.submit(_part_key, path, map_path, ingest_config_hash(cfg), recording)
        pool.shutdown(wait=False)
    read = datasets.layout(cfg.ingest.layout).read
    outcome = process_file(path, cfg, map_path, threads, recording=recording, read=read)
    if key is not None:
        part_dir = out / PARTS_FOLDER / key.result()
    return part_dir, _save_part(part_dir, outcome, cfg, threads)


@lru_cache(maxsize=16)
def _file_digest(path: Path, mtime_ns: int) -> str:
    """A map's SHA-256, once per run and process (a worker keys many recordings of a
    scenario; :func:`ingest` empties the cache at its start)."""
    del mtime_ns  # part of the cache key only
    return sha256_file(path)


def ingest(
    paths: list[str | Path],
    out_dir: str | Path,
    cfg: Config,
    maps_dir: str | Path | None = None,
    n_jobs: int = 1,
    progress: bool = True,
) -> IngestSummary:
    """Run the ingest stage; returns the summary (also written as ``ingest_report.json``).

    Files run in parallel in ``n_jobs`` worker processes, each without threads of its own;
    a single process (``n_jobs=1`` or one file) uses threads within a file instead. Each
    file's results are kept under ``OUT/_parts/`` so that a rerun only processes what is
    new or changed. The tables are published as one new generation of ``OUT`` when the
    whole set is written (see :mod:`bayesbrt_cli.formats.files`).
    Raises :class:`NothingUsableError` when no file had a usable row: the previous output
    is then left as it was, and this run's report is ``OUT/ingest_report.failed.json``.
    """
    t0 = time.perf_counter()
    worker_count(n_jobs, 1, FILES, say=False)  # a bad --workers is refused before any work
    warnings: list[str] = []
    layout = datasets.layout(cfg.ingest.layout)
    files = discover_inputs(paths, warnings, layout)
    maps = Path(maps_dir) if maps_dir is not None else None
    if maps is not None and not maps.is_dir():
        raise UsageError(f"{maps}: --maps must be a folder of <scenario>{layout.map_suffix} files")
    out = Path(out_dir)
    with folder_lock(out, "ingest"):
        remove_leftovers(out, (PARTS_FOLDER,))
        return _ingest_locked(files, out, cfg, maps, n_jobs, progress, t0, warnings)


def _ingest_locked(
    files: list[Path],
    out: Path,
    cfg: Config,
    maps: Path | None,
    n_jobs: int,
    progress: bool,
    t0: float,
    warnings: list[str] | None = None,
) -> IngestSummary:
    """:func:`ingest` while it holds the output folder's lock; ``warnings``: the stage's
    own so far (inputs skipped while searching), reported and printed."""
    from tqdm.auto import tqdm

    warnings = [] if warnings is None else warnings
    _file_digest.cache_clear()  # maps are hashed once per run, not trusted from a run before
    layout = datasets.layout(cfg.ingest.layout)
    config_hash = ingest_config_hash(cfg)
    part_dirs: list[Path | None] = [None] * len(files)
    reports: dict[int, dict] = {}
    jobs = []
    recordings, copies = recording_names(files, layout.scenario)
    for i, message in copies.items():
        reports[i] = _copy_report(files[i], message, layout.scenario(files[i]))
    map_paths = [layout.map_for(layout.scenario(f), maps) for f in files]
    warnings.extend(missing_map_warnings(files, map_paths, maps, copies, layout))
    todo = [i for i in range(len(files)) if i not in copies]
    parts = out / PARTS_FOLDER
    # an output folder without parts has nothing to reuse: each job keys its own file then
    # (its hashing overlaps the work instead of delaying all of it)
    if not parts.is_dir() or next(parts.iterdir(), None) is None:
        jobs = [(i, files[i], map_paths[i], None) for i in todo]
    else:
        keys = _part_keys(
            [files[i] for i in todo],
            [map_paths[i] for i in todo],
            config_hash,
            [recordings[i] for i in todo],
        )
        for i, key in zip(todo, keys, strict=True):
            f, map_path = files[i], map_paths[i]
            part_dirs[i] = parts / key
            cached = load_part(parts / key)
            if cached is not None:
                reports[i] = cached
            else:
                jobs.append((i, f, map_path, parts / key))
    n_reused = len(reports) - len(copies)
    workers = worker_count(n_jobs, len(jobs), FILES)
    pool = None
    if workers == 1:
        results: Iterator[tuple[int, tuple[Path, dict]]] = (
            (i, run_one_file(f, cfg, m, out, d, recording=recordings[i])) for i, f, m, d in jobs
        )
    else:  # the workers start here, before the progress bar's thread (see worker_pool)
        with owned_workers():  # forked at the submits: they exit if this process dies
            pool = worker_pool(workers)
            futures = [
                pool.submit(_indexed, i, f, cfg, m, out, d, False, recordings[i])
                for i, f, m, d in jobs
            ]
        results = (future.result() for future in as_completed(futures))
    try:
        with tqdm(
            total=len(files), initial=n_reused, desc="ingest", unit="file", disable=not progress
        ) as bar:
            for i, (part_dir, report) in results:
                part_dirs[i], reports[i] = part_dir, report
                bar.update(1)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    ordered = [reports[i] for i in range(len(files))]
    usable = any(r.get("rows_kept", 0) for r in ordered)
    had_output = current_generation(out) is not None or (out / "interactions.parquet").exists()
    with stage_generation(out) as staged:
        report, messages = _combine(
            ordered, part_dirs, staged, cfg, time.perf_counter() - t0, n_reused, warnings
        )
        summary = IngestSummary(out, report, tuple(messages))
        failed_report = out / FAILED_REPORT
        if usable or not had_output:
            publish_generation(out, staged, PUBLISHED_NAMES, owned)
            with contextlib.suppress(FileNotFoundError):
                failed_report.unlink()  # a failed run's report from before: superseded
        else:  # the previous output stays as it was; this run's report beside it
            os.replace(staged / "ingest_report.json", failed_report)
    if not usable:
        where = out / ("ingest_report.json" if not had_output else FAILED_REPORT)
        kept = "" if not had_output else "; the previous output is kept"
        raise NothingUsableError(
            f"nothing usable in {len(files)} file(s){kept}; see {where}"
            + "".join(f"\n  {m}" for m in summary.messages[:10])
        )
    return summary


def _indexed(i: int, *args) -> tuple[int, tuple[Path, dict]]:
    return i, run_one_file(*args)


def _copy_report(path: Path, message: str, scenario: str) -> dict:
    """The report of a file left out as a copy of another
    (:func:`~bayesbrt_cli.datasets.recording_names`)."""
    return {
        "path": str(path),
        "layout": "unknown",
        "scenario": scenario,
        "status": "rejected",
        "rows_read": 0,
        "rows_kept": 0,
        "rows_rejected": {},
        "interactions": 0,
        "rejections": [{"place": "file", "reason": "copy of another input", "message": message}],
        "error": message,
    }


def _combine(
    reports: list[dict],
    part_dirs: list[Path],
    out: Path,
    cfg: Config,
    seconds: float,
    n_reused: int,
    warnings: list[str] | None = None,
) -> tuple[dict, list[str]]:
    """Write the final tables (:func:`~bayesbrt_cli.formats.ingest.write_tables`) and the
    report into the folder ``out`` (a staged generation); ``warnings``: the stage's own
    (inputs skipped, maps missing), first among the messages."""
    interactions = write_tables(reports, part_dirs, out, cfg)
    totals: Counter = Counter()
    rows_rejected: Counter = Counter()
    tracks_rejected: Counter = Counter()
    tracks_corrected: Counter = Counter()
    tracks_flagged: Counter = Counter()
    warnings = list(warnings or [])
    messages = [f"warning: {w}" for w in warnings]
    clean_reports = [{k: v for k, v in rep.items() if not k.startswith("_")} for rep in reports]
    for rep in clean_reports:
        totals["files"] += 1
        totals[f"files_{rep['status']}"] += 1
        for k in (
            "rows_read",
            "rows_kept",
            "tracks_read",
            "tracks_kept",
            "pedestrian_tracks",
            "interactions",
        ):
            totals[k] += int(rep.get(k, 0))
        rows_rejected.update(rep.get("rows_rejected", {}))
        tracks_rejected.update(rep.get("tracks_rejected", {}))
        tracks_corrected.update(rep.get("tracks_corrected", {}))
        tracks_flagged.update(rep.get("tracks_flagged", {}))
        totals["rows_flagged"] += sum(rep.get("rows_flagged", {}).values())
        fit = rep.get("map") or {}
        if "rows_tested" in fit:
            totals["files_with_map"] += 1
            totals["map_rows_tested"] += int(fit["rows_tested"])
            totals["map_rows_on_lanelet"] += int(fit["rows_on_lanelet"])
        totals["warnings"] += len(rep.get("warnings", []))
        messages.extend(_messages_for(rep))
    totals["rows_rejected"] = sum(rows_rejected.values())
    totals["warnings"] += len(warnings)
    classes = Counter(interactions.column("path_class").to_pylist())
    report = {
        "bayesbrt_version": __version__,
        "config_hash": ingest_config_hash(cfg),
        "seconds": round(seconds, 3),
        "files_reused_from_cache": n_reused,
        "totals": dict(totals),
        "rows_rejected_by_reason": dict(rows_rejected),
        "tracks_rejected_by_reason": dict(tracks_rejected),
        "tracks_corrected_by_reason": dict(tracks_corrected),
        "tracks_flagged_by_reason": dict(tracks_flagged),
        "warnings": warnings,
        "path_classes": dict(classes),
        "files": clean_reports,
    }
    write_json(out / "ingest_report.json", report, indent=2, allow_nan=False)
    return report, messages


def _messages_for(rep: dict) -> list[str]:
    """One message per file problem: file, place, what is wrong (and how many more)."""
    path = rep["path"]
    if rep["status"] == "rejected":
        if "error" in rep:
            return [rep["error"]]
    msgs = []
    rejections = rep.get("rejections", [])
    counts = rep.get("rows_rejected", {})
    by_reason: dict[str, dict] = {}
    for r in rejections:
        by_reason.setdefault(r["reason"], r)
    for reason, count in counts.items():
        first = by_reason.get(reason)
        place = f"{first['place']}: {first['message']}" if first else reason
        more = f" ({count} rows with this problem)" if count > 1 else ""
        msgs.append(f"{path}: {place}{more}")
    for reason, count in rep.get("tracks_corrected", {}).items():
        what = "heading of " if reason.endswith("flip") else ""
        msgs.append(f"{path}: corrected {what}{count} track(s) ({reason})")
    for warning in rep.get("warnings", []):
        msgs.append(f"{path}: warning: {warning}")
    for note in rep.get("notes", []):
        msgs.append(f"{path}: note: {note}")
    if rep.get("map") and rep["map"].get("warnings"):
        for w in rep["map"]["warnings"][:5]:
            msgs.append(f"map warning: {w}")
    return msgs
